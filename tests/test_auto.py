"""wavelet-auto (pipeline/auto.py): the better of wavelet-pb and wavelet-pca measured at the target
rate, within 5 % of it, an ordinary file of the chosen preset with the choice in its sideband;
the sideband replaced without recoding keeps every other byte; 513 works for the transform."""

from __future__ import annotations

import json

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.container.sideband import encode_sideband
from geovideo_bridge.container.track import copy_with_sideband
from geovideo_bridge.pipeline import file_info, pack, unpack
from geovideo_bridge.pipeline.auto import SurfaceMeasure, eval_frames
from geovideo_bridge.pipeline.unpack import decode_images, open_packed
from geovideo_bridge.samples import deforming_sphere

SIZE = 65


@pytest.fixture(scope="module")
def sphere():
    return deforming_sphere(frames=24)


@pytest.fixture(scope="module")
def chosen(sphere, tmp_path_factory):
    """(wavelet-auto, wavelet-pb, wavelet-pca) at 2 bpv on one chart, --size given."""
    folder = tmp_path_factory.mktemp("auto")
    pb = pack(sphere, folder / "pb.mkv", preset="wavelet-pb", size=SIZE, overrides={"bpv": 2.0})
    pca = pack(sphere, folder / "pca.mkv", preset="wavelet-pca", size=SIZE, chart=pb.atlas, overrides={"bpv": 2.0})
    auto = pack(sphere, folder / "auto.mkv", preset="wavelet-auto", size=SIZE, chart=pb.atlas,
                overrides={"bpv": 2.0})
    return auto, pb, pca


def measured(result) -> float:
    file, sideband = open_packed(result.path)
    frames = list(range(sideband.frames))
    return SurfaceMeasure(result.atlas, result.prepared.anim.positions).psnr(decode_images(file, sideband, frames))


def test_auto_keeps_the_better_mode_within_the_rate(chosen):
    auto, pb, pca = chosen
    note = auto.sideband.codec.auto
    assert note["by"] == "wavelet-auto" and note["size"] == SIZE
    assert [t[0] for t in note["trials"]] == ["wavelet-pb", "wavelet-pca"]
    assert auto.sideband.codec.preset == note["chose"]
    assert abs(auto.bpv / 2.0 - 1) <= 0.05
    # never worse than either mode alone at the same rate (the choice's own measure, every frame)
    assert measured(auto) >= max(measured(pb), measured(pca)) - 0.3
    d = unpack(auto.path)
    assert d.positions.shape[0] == 24 and np.isfinite(d.positions).all()


def test_info_says_what_auto_chose(chosen, capsys):
    auto = chosen[0]
    info = file_info(auto.path)
    assert info["codec"]["auto"]["chose"] in ("wavelet-pb", "wavelet-pca")
    assert main(["info", str(auto.path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("auto:"))
    assert "wavelet-auto chose" in line and "wavelet-pb" in line and "wavelet-pca" in line


def test_replaced_sideband_keeps_the_file(chosen, tmp_path):
    pb = chosen[1]
    copy = tmp_path / "copy.mkv"
    copy_with_sideband(pb.path, copy, encode_sideband(pb.sideband, copy))
    assert copy.read_bytes() == pb.path.read_bytes()


def test_eval_frames_are_whole_runs():
    assert eval_frames(20) == list(range(20))
    frames = eval_frames(175)
    assert len(frames) == 48 and all(f % 16 == 0 for f in frames[::16])


def test_wavelet_pca_at_513(tmp_path):
    """513 is a size like the others: the transform lands within 5 % and a range decode equals the
    full decode's frames."""
    anim = deforming_sphere(frames=6)
    r = pack(anim, tmp_path / "big.mkv", preset="wavelet-pca", size=513, overrides={"bpv": 32.0})
    assert r.sideband.image.size == 513 and abs(r.bpv / 32.0 - 1) <= 0.05
    whole = unpack(r.path)
    part = unpack(r.path, frames="2:4")
    np.testing.assert_array_equal(part.positions, whole.positions[2:4])


def test_gvb_compare_runs_wavelet_auto(tmp_path):
    anim = deforming_sphere(frames=8)
    src = tmp_path / "sphere.npz"
    np.savez(src, positions=anim.positions, faces=anim.faces, fps=np.float64(anim.fps))
    out = tmp_path / "report"
    assert main(["compare", str(src), "-p", "wavelet-auto", "--bpv", "8", "--size", "33", "--eval-frames", "2",
                 "--no-baselines", "-o", str(out), "-q"]) == 0
    run = next(r for r in json.loads((out / "results.json").read_text())["runs"] if r["family"] == "wavelet-auto")
    assert run["status"] == "ok" and run["params"]["chose"].split()[0] in ("wavelet-pb", "wavelet-pca")
    assert abs(run["bpv"] / 8 - 1) <= 0.05


def test_a_pack_reusing_an_earlier_ones_setup_writes_the_same_bytes(sphere, chosen, tmp_path):
    _, pb, pca = chosen
    reuse: dict = {}
    pack(sphere, tmp_path / "first.mkv", preset="wavelet-pb", size=SIZE, chart=pb.atlas, overrides={"bpv": 2.0},
         reuse=reuse)
    assert reuse["setup"]["atlas"] is pb.atlas and "prepared" in reuse
    again = pack(sphere, tmp_path / "pca.mkv", preset="wavelet-pca", size=SIZE, chart=pb.atlas,
                 overrides={"bpv": 2.0}, reuse=reuse)
    assert again.path.read_bytes() == pca.path.read_bytes()
