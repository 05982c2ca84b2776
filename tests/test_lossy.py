"""Lossy and predicted coding through the whole pipeline: presets, rate control, closed loop, seams, B-frames."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.sequence import Plan, encode_sequence
from geovideo_bridge.gim.quantize import quantize
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.pipeline import decode_codes, non_b_frames, pack, read_header, unpack
from geovideo_bridge.presets import load_preset, preset_names
from geovideo_bridge.samples import bending_torus, deforming_sphere

SIZE = 65


@pytest.fixture(scope="module")
def sphere():
    anim = deforming_sphere(frames=8)
    return anim, build_chart(anim, SIZE - 1, ChartOptions())


def expected_codes(anim, chart, sideband, t):
    q = sideband.quantization
    s = sampling_matrix(chart, anim.n_vertices, SIZE)
    return quantize((s @ anim.positions[t]).reshape(SIZE, SIZE, 3), q.bbox_min, q.bbox_max, q.bits)


@pytest.mark.parametrize("preset", [p for p in preset_names() if load_preset(p).get("lossless")])
def test_every_lossless_preset_round_trips_exactly(tmp_path, sphere, preset):
    anim, chart = sphere
    r = pack(anim, tmp_path / "x.mkv", preset=preset, size=SIZE, chart=chart)
    codec = get_codec(r.sideband.codec.name)
    for t, codes in decode_codes(r.path, read_header(r.path)):
        assert np.array_equal(codes, codec.round_to_depth(expected_codes(anim, chart, r.sideband, t))), f"{preset} frame {t}"


@pytest.mark.parametrize("preset,target,tolerance", [("wavelet", 30.0, 0.05), ("wavelet-i", 60.0, 0.05),
                                                     ("x265-crf", 6.0, 0.10), ("j2k-lossy", 60.0, 0.10)])
# (x265 at crf 0 gives about 7 bpv on this 33 x 33 sphere: 12 was in reach only with the 3 KB sideband of version 1)
def test_rate_control_hits_the_target(tmp_path, sphere, preset, target, tolerance):
    anim, chart = sphere
    r = pack(anim, tmp_path / "x.mkv", preset=preset, size=SIZE, chart=chart, overrides={"bpv": target})
    real = (tmp_path / "x.mkv").stat().st_size * 8 / (anim.n_vertices * anim.n_frames)
    assert real == pytest.approx(r.bpv)
    assert abs(real / target - 1) <= tolerance, f"{preset}: {real:.2f} bpv for a target of {target}"


def test_p_frames_beat_i_frames_at_equal_rate(tmp_path, sphere):
    anim, chart = sphere
    errs = {}
    for preset in ("wavelet-i", "wavelet"):
        r = pack(anim, tmp_path / f"{preset}.mkv", preset=preset, size=SIZE, chart=chart, overrides={"bpv": 20})
        err = [np.sqrt(np.mean((codes - expected_codes(anim, chart, r.sideband, t)) ** 2))
               for t, codes in decode_codes(r.path, read_header(r.path))]
        errs[preset] = np.mean(err)
    assert "P" in read_header(tmp_path / "wavelet.mkv").frame_types
    assert errs["wavelet"] < 0.7 * errs["wavelet-i"]


def test_closed_loop_decoder_matches_encoder_reconstruction(sphere):
    """What the encoder predicted from is exactly what the decoder rebuilds, so nothing drifts."""
    anim, chart = sphere
    s = sampling_matrix(chart, anim.n_vertices, SIZE)
    lo, hi = anim.positions.reshape(-1, 3).min(0), anim.positions.reshape(-1, 3).max(0)
    frames = [quantize((s @ anim.positions[t]).reshape(SIZE, SIZE, 3), lo, hi).astype(np.float64)
              for t in range(anim.n_frames)]
    codec = get_codec("wavelet")
    plan = Plan(gop=8, bframes=1, options={"step": 40.0})
    recon: dict = {}
    coded = encode_sequence(lambda t: frames[t], anim.n_frames, SIZE, 30.0, codec, plan, recon_out=recon)
    from geovideo_bridge.coding.sequence import decode_sequence
    from geovideo_bridge.gim.atlas import single_atlas
    from geovideo_bridge.pipeline.pack import coded_sideband, make_sideband
    from geovideo_bridge.repair import prepare

    base = make_sideband(prepare(anim), single_atlas(chart, SIZE), load_preset("wavelet"), codec, lo, hi, 16)
    sideband = coded_sideband(base, coded, plan)
    types = sideband.frame_types
    loads = ((lambda b=b, f=f: codec.decode(b, SIZE, types[f] != "I")) for f, b in zip(sideband.coding.order, coded.track))
    decoded = dict(decode_sequence(loads, sideband, "memory"))
    assert set(decoded) == set(range(anim.n_frames))
    for t in range(anim.n_frames):
        assert np.array_equal(decoded[t], recon[t]), f"frame {t} ({types[t]})"
    # no drift: the last frame of the GOP is about as good as the second
    err = [np.sqrt(np.mean((decoded[t] - frames[t]) ** 2)) for t in range(anim.n_frames)]
    assert err[-1] < 2.5 * max(err[1], 1.0)


def test_dropping_b_frames_leaves_the_others_unchanged(tmp_path, sphere):
    anim, chart = sphere
    r = pack(anim, tmp_path / "x.mkv", preset="wavelet-pb", size=SIZE, chart=chart)
    sb = read_header(r.path)
    full = dict(decode_codes(r.path, sb))
    no_b = dict(decode_codes(r.path, sb, non_b_frames(sb)))
    b_frames = {t for t, k in enumerate(sb.frame_types) if k == "B"}
    assert b_frames and set(no_b) == set(full) - b_frames
    for t, codes in no_b.items():
        assert np.array_equal(codes, full[t])


@pytest.mark.parametrize("preset,target", [("wavelet", 8.0), ("x265-crf", None), ("j2k-lossy", 20.0)])
def test_seams_stay_closed_after_lossy_decoding(tmp_path, preset, target):
    anim = bending_torus(frames=6)
    r = pack(anim, tmp_path / "x.mkv", preset=preset, size=SIZE, overrides={"bpv": target} if target else {})
    dec = unpack(r.path, keep_images=True)
    for t in range(anim.n_frames):
        flat = dec.images[t].reshape(-1, 3)
        for g in map(list, r.sideband.seams.groups):
            assert np.array_equal(flat[g], np.broadcast_to(flat[g[0]], flat[g].shape))
        m = trimesh.Trimesh(dec.positions[t], dec.grid.faces, process=False)
        assert m.is_watertight and m.euler_number == 0, f"{preset} frame {t}"


def test_damaged_wavelet_file_gives_a_clear_error(tmp_path, sphere):
    anim, chart = sphere
    r = pack(anim, tmp_path / "x.mkv", preset="wavelet", size=SIZE, chart=chart)
    data = bytearray(r.path.read_bytes())
    data[len(data) - 200] ^= 0x5A  # inside the last cluster's blocks
    bad = tmp_path / "bad.mkv"
    bad.write_bytes(bytes(data))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "geovideo_bridge.cli", "unpack", str(bad), "-o", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gvb: error: ") and "bad.mkv" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()
