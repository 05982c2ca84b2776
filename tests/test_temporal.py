"""The temporal transform (coding/temporal.py, preset wavelet-pca): principal components over time
of the geometry images. A range decode equals the same frames of a full decode, seams are closed,
a segment boundary leaves no jump in the error, --bpv lands within 5 %, lossless is refused in one
line, damaged segments and sidebands are refused; aligned segments (align) decode bit for bit as the
encoder reconstructs them, and "auto" keeps the smaller way."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.framing import unframe_block
from geovideo_bridge.coding.temporal import (MAGIC, Segment, TemporalPlan, component_count, decode_segment, encode_segment,
                                             segment_starts, temporal_plan)
from geovideo_bridge.container.sideband import Temporal, check
from geovideo_bridge.coding import CODECS, temporal
from geovideo_bridge.errors import GvbError
from geovideo_bridge.pipeline import file_info, pack, unpack
from geovideo_bridge.pipeline.unpack import decode_codes, open_packed
from geovideo_bridge.samples import deforming_sphere

SIZE = 65


@pytest.fixture(scope="module")
def sheet():
    return deforming_sphere(frames=24)


@pytest.fixture(scope="module")
def packed(sheet, tmp_path_factory):
    """(lossless reference, wavelet-pca with 3 segments of 8 frames), on one chart."""
    folder = tmp_path_factory.mktemp("temporal")
    ref = pack(sheet, folder / "ref.mkv", preset="ffv1-lossless", size=SIZE)
    pca = pack(sheet, folder / "pca.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas,
               overrides={"segment": 8, "quality": 8.0})
    return ref, pca


def frame_errors(ref_path, path) -> np.ndarray:
    """Per-frame rms error (code units) of a file's decoded codes against the lossless reference's."""
    ref = dict(decode_codes(ref_path, open_packed(ref_path)[1]))
    return np.array([np.sqrt(np.mean((codes - ref[t]) ** 2)) for t, codes in decode_codes(path, open_packed(path)[1])])


def test_segment_starts_are_balanced_and_bounded():
    assert segment_starts(24, SIZE, 8) == [0, 8, 16]
    assert segment_starts(25, SIZE, 8) == [0, 6, 12, 19]
    assert segment_starts(175, 257) == [0]  # 175 frames of 257 x 257 fit the memory bound
    assert len(segment_starts(175, 513)) == 3


def test_components_follow_the_noise():
    lam = np.array([100.0, 25.0, 4.0, 1.0]) ** 2 * 4 * 10  # rms 100, 25, 4, 1 over T = 4, D = 10
    assert component_count(lam, 10, noise=5.0, keep=1.0, limit=3) == 2
    assert component_count(lam, 10, noise=0.1, keep=1.0, limit=3) == 3


def test_segment_block_round_trip_is_the_encoders_reconstruction():
    rng = np.random.default_rng(1)
    t, n = 10, 17
    base = rng.normal(size=(3, n * n * 3)) * 3000
    x = (32768 + rng.normal(size=(t, 3)) @ base).astype(np.float32)
    codec = get_codec("wavelet")
    block, seg = encode_segment(x, n, codec, {"step": 4.0}, TemporalPlan())
    back = decode_segment(block, codec, n, t, len(seg.bases))
    assert len(seg.bases) >= 3
    for (i, a), (j, b) in zip(seg.frames(range(t)), back.frames(range(t))):
        assert i == j and np.array_equal(a, b)
    assert np.sqrt(np.mean((np.stack([a for _, a in back.frames(range(t))]).reshape(t, -1) - x) ** 2)) < 4
    with pytest.raises(GvbError, match="damaged"):
        decode_segment(block[:-3] + b"xyz", codec, n, t, len(seg.bases))
    with pytest.raises(GvbError, match="sideband says"):
        decode_segment(block, codec, n, t + 1, len(seg.bases))


def test_the_transform_runs_blas_on_one_thread_whatever_the_callers(sheet, packed, tmp_path, monkeypatch):
    """Its sums round differently on 1 and 2 BLAS threads (a Dask worker of gvb batch has one, gvb
    pack one a core): the analysis (eigh), the coefficients (lstsq) and the frames' products
    (matmul, encoder and decoder) see one thread under a caller's limit of two."""
    from threadpoolctl import threadpool_info, threadpool_limits

    if not any(i["user_api"] == "blas" for i in threadpool_info()):
        pytest.skip("numpy's BLAS is not one that threadpoolctl controls")
    seen = {}

    def spy(name, fn):
        def call(*args, **kwargs):
            if sys._getframe(1).f_code.co_filename == temporal.__file__:  # the transform's calls
                seen.setdefault(name, set()).update(i["num_threads"] for i in threadpool_info()
                                                    if i["user_api"] == "blas")
            return fn(*args, **kwargs)
        monkeypatch.setattr(np.linalg if name != "matmul" else np, name, call)

    for name, fn in (("eigh", np.linalg.eigh), ("lstsq", np.linalg.lstsq), ("matmul", np.matmul)):
        spy(name, fn)
    ref = packed[0]
    with threadpool_limits(2, "blas"):
        done = pack(sheet, tmp_path / "pca.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas,
                    overrides={"segment": 8, "quality": 8.0})
        unpack(done.path)
        assert {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"} == {2}  # (restored)
    assert seen == {"eigh": {1}, "lstsq": {1}, "matmul": {1}}
    assert done.path.read_bytes() == packed[1].path.read_bytes()


def test_a_segment_without_bases_codes_and_decodes_to_its_mean(sheet, packed, tmp_path):
    """A still sequence, and a single frame, have no component above the coding noise: each
    segment is its mean alone (k = 0), packed at a target rate too (it crashed reshaping no bases),
    and every frame decodes to that mean."""
    ref, _ = packed
    still = replace(sheet, positions=np.repeat(sheet.positions[:1], 6, axis=0))
    for anim, bpv in ((still, None), (still, 2.0), (replace(sheet, positions=sheet.positions[:1]), None)):
        out = pack(anim, tmp_path / f"{anim.n_frames}-{bpv}.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas,
                   overrides={"bpv": bpv} if bpv else None)
        assert out.sideband.temporal.components == (0,)
        images = unpack(out.path, keep_images=True).images
        assert len(images) == anim.n_frames and np.array_equal(images, np.repeat(images[:1], anim.n_frames, axis=0))


def test_frames_reconstructed_ahead_are_the_batches_in_order():
    rng = np.random.default_rng(2)
    t, n = 70, 9  # five batches: the worker thread runs ahead of the caller
    seg = Segment(n, rng.normal(size=n * n * 3) + 32768, rng.normal(size=(4, n * n * 3)), rng.normal(size=(t, 4)))
    whole = np.concatenate([seg.batch(f) for f in range(0, t, 16)])
    got = list(seg.frames(range(t)))
    assert [i for i, _ in got] == list(range(t)) and all(np.array_equal(a, whole[i]) for i, a in got)
    assert all(np.array_equal(a, whole[i]) for i, a in seg.frames([3, 40, 69]))
    early = seg.frames(range(t))
    assert next(early)[0] == 0
    early.close()  # stopping early leaves no thread behind


def test_a_forked_decode_gives_the_threads_frames(sheet, tmp_path, monkeypatch):
    """A segment of three batches decodes on a forked child (temporal.forked_frames: the bases
    shared out, then the products made ahead) with the frames of the threads' path bit for bit,
    at levels 0 and 1, for a range too; a damaged basis is refused there as on the threads."""
    from geovideo_bridge import forked
    from test_forked import forked_decode_is_the_threads

    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)  # see test_forked.needs_fork
    if not forked.can_fork():
        pytest.skip("forking needs Linux and 2 cores")
    long = deforming_sphere(frames=40, subdivisions=2)
    path = pack(long, tmp_path / "long.mkv", preset="wavelet-pca", size=33, overrides={"quality": 8.0}).path
    sb = open_packed(path)[1]
    assert sb.temporal.segments == (0,) and sb.temporal.components[0] >= 2
    forks = []
    real = temporal.forked_frames
    monkeypatch.setattr(temporal, "forked_frames", lambda *a: forks.append(real(*a)) or forks[-1])
    forked_decode_is_the_threads(path, sb, [3, 17, 18, 39], monkeypatch)
    assert [f is not None for f in forks] == [True, False] * 4  # forked, then the threads
    codec = type(get_codec("wavelet"))
    real_into = codec.decode_into

    def damaged(self, data, size, is_residual, level, out, path=None):
        if is_residual:  # every basis, on the child and here: the child's items come back here
            raise GvbError("wavelet block is corrupted", path)
        real_into(self, data, size, is_residual, level, out, path)

    monkeypatch.setattr(codec, "decode_into", damaged)
    with pytest.raises(GvbError, match="long.mkv: wavelet block is corrupted"):
        list(decode_codes(path, sb))
    assert forks[-1] is not None


def test_sideband_and_info_describe_the_segments(packed, capsys):
    _, pca = packed
    tmp = pca.sideband.temporal
    assert tmp.transform == "pca" and tmp.segments == (0, 8, 16) and tmp.segment == 8
    assert all(1 <= k <= 7 for k in tmp.components)
    info = file_info(pca.path)
    assert info["temporal"]["components"] == list(tmp.components)
    assert main(["info", str(pca.path)]) == 0
    assert "transform:   pca over time, 3 segments (at most 8 frames, starting at 0, 8, 16)" in capsys.readouterr().out
    bad = replace(pca.sideband, temporal=replace(tmp, segments=(1, 8, 16)))
    with pytest.raises(GvbError, match="temporal.segments must start at 0"):
        check(bad, "x.mkv", CODECS)
    with pytest.raises(GvbError, match="components"):
        check(replace(pca.sideband, temporal=replace(tmp, components=(9, 1, 1))), "x.mkv", CODECS)


def test_a_range_decode_equals_the_same_frames_of_a_full_decode(packed):
    _, pca = packed
    full = unpack(pca.path, keep_images=True)
    part = unpack(pca.path, frames="6:19:2", keep_images=True)
    assert part.frames == list(range(6, 19, 2))
    assert np.array_equal(part.images, full.images[6:19:2])
    assert np.array_equal(part.positions, full.positions[6:19:2])
    lod = unpack(pca.path, level=1, frames="3:5")
    assert lod.positions.shape[1] < full.positions.shape[1]


def test_seams_are_closed_after_coding(packed):
    _, pca = packed
    images = unpack(pca.path, keep_images=True).images.reshape(24, -1, 3)
    groups = pca.sideband.seams.groups
    assert groups
    for g in groups:
        assert np.array_equal(images[:, list(g)], np.repeat(images[:, [g[0]]], len(g), axis=1))


def test_a_segment_boundary_leaves_no_jump_in_the_error(packed):
    ref, pca = packed
    db = 20 * np.log10(frame_errors(ref.path, pca.path))
    for b in pca.sideband.temporal.segments[1:]:
        assert abs(db[b] - db[b - 1]) <= 1.0, (b, db[b - 3:b + 3])


def test_rate_control_lands_within_5_percent(sheet, packed, tmp_path):
    ref, pca = packed
    target = 0.6 * pca.bpv
    out = pack(sheet, tmp_path / "r.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas, overrides={"bpv": target})
    assert abs(out.bpv / target - 1) <= 0.05


def test_lossless_is_refused_in_one_line(sheet, tmp_path, capsys):
    preset = tmp_path / "pca-lossless.toml"
    preset.write_text('codec = "wavelet"\nlossless = true\n[temporal]\ntransform = "pca"\n')
    with pytest.raises(GvbError, match="temporal transform is lossy"):
        pack(sheet, tmp_path / "x.mkv", preset=str(preset), size=SIZE)
    assert not (tmp_path / "x.mkv").exists()
    npz = tmp_path / "sheet.npz"
    np.savez(npz, positions=sheet.positions, faces=sheet.faces)
    assert main(["pack", str(npz), "-o", str(tmp_path / "y.mkv"), "--preset-file", str(preset), "--size", "65"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "temporal transform is lossy" in err[-1] and not any("Traceback" in line for line in err)


def test_temporal_options_are_checked(sheet, tmp_path):
    with pytest.raises(GvbError, match="need a temporal-transform preset"):
        pack(sheet, tmp_path / "x.mkv", preset="wavelet-pb", size=SIZE, overrides={"segment": 4})
    with pytest.raises(GvbError, match="frame codec"):
        pack(sheet, tmp_path / "x.mkv", preset=_stream_pca(tmp_path), size=SIZE)
    with pytest.raises(GvbError, match="unknown"):
        temporal_plan({"transform": "pca", "windows": 3})


def _stream_pca(folder) -> str:
    path = folder / "x265-pca.toml"
    path.write_text('codec = "x265"\nlossless = false\n[temporal]\ntransform = "pca"\n')
    return str(path)


def test_all_components_with_a_fine_step_come_close(sheet, packed, tmp_path):
    """k = all components and a fine step: the transform itself loses nothing (what is left is
    the codec's rounding)."""
    ref, _ = packed
    out = pack(sheet, tmp_path / "fine.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas,
               overrides={"quality": 0.25, "components": 23})
    assert out.sideband.temporal.components[0] >= 12  # every component the sphere's motion has
    assert frame_errors(ref.path, out.path).max() < 0.5


def test_j2k_pca_codes_the_same_transform(sheet, packed, tmp_path):
    ref, _ = packed
    out = pack(sheet, tmp_path / "j.mkv", preset="j2k-pca", size=SIZE, chart=ref.atlas, overrides={"segment": 12})
    assert out.sideband.codec.name == "j2k" and out.sideband.temporal.segments == (0, 12)
    full = unpack(out.path, keep_images=True)
    assert np.array_equal(unpack(out.path, frames="11:13", keep_images=True).images, full.images[11:13])
    assert frame_errors(ref.path, out.path).max() < 200


def test_gvb_compare_runs_the_transform(tmp_path):
    anim = deforming_sphere(frames=8)
    src = tmp_path / "sphere.npz"
    np.savez(src, positions=anim.positions, faces=anim.faces, fps=np.float64(anim.fps))
    out = tmp_path / "report"
    assert main(["compare", str(src), "-p", "wavelet-pca", "--bpv", "8", "--size", "33", "--eval-frames", "2",
                 "--no-baselines", "-o", str(out), "-q"]) == 0
    run = next(r for r in json.loads((out / "results.json").read_text())["runs"] if r["family"] == "wavelet-pca")
    assert run["status"] == "ok" and run["params"]["segments"] == [0] and run["params"]["k"][0] >= 1
    assert abs(run["bpv"] / 8 - 1) <= 0.05


def test_gvb_frames_writes_a_range_of_a_transform_file(packed, tmp_path):
    """gvb frames --frames on a transform file: its images are I-frames with no temporal part left,
    and they are the same frames' codes as a full decode."""
    from geovideo_bridge.pipeline.frames_out import write_frames
    from geovideo_bridge.formats.images import read_image

    _, pca = packed
    write_frames(pca.path, tmp_path / "f", "png16", frames="2:5")
    side = json.loads((tmp_path / "f" / "sideband.json").read_text())
    assert side["frames"] == 3 and side.get("temporal") is None
    full = dict(decode_codes(pca.path, open_packed(pca.path)[1]))
    for k, t in enumerate(range(2, 5)):
        assert np.array_equal(read_image(sorted((tmp_path / "f").glob("frame_*"))[k])[0], np.clip(np.rint(full[t]), 0, 65535))


def _turning(anim, frames: int = 24):
    """anim's frames turned about z by 0.08 rad a frame and moved along x: affine motion on top."""
    a = 0.08 * np.arange(frames)
    rot = np.zeros((frames, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a), 1
    moved = np.einsum("tij,tvj->tvi", rot, anim.positions[:frames]) + np.stack([0.05 * a, 0 * a, 0 * a], 1)[:, None]
    return replace(anim, positions=moved.astype(anim.positions.dtype))


def test_an_aligned_segment_decodes_as_the_encoder_reconstructs_it():
    """align: a version 2 block with the maps, decoded bit for bit as the encoder's reconstruction;
    on frames that only turn, far closer than the plain transform at the same k."""
    n, t = 17, 12
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    surface = np.stack([u, v, 0.3 * np.sin(2 * u) * v], -1).reshape(-1, 3)
    a = 0.1 * np.arange(t)
    x = np.stack([32768 + 12000 * (surface @ np.array([[np.cos(b), np.sin(b), 0], [-np.sin(b), np.cos(b), 0], [0, 0, 1]]))
                  for b in a]).reshape(t, -1).astype(np.float32)
    codec = get_codec("wavelet")
    errors = {}
    for align in (False, True):
        block, seg = encode_segment(x, n, codec, {"step": 2.0}, TemporalPlan(components=1, align=align))
        assert unframe_block(block, MAGIC, "test")[0] == (2 if align else 1)
        back = decode_segment(block, codec, n, t, 1)
        ours, theirs = dict(seg.frames(range(t))), dict(back.frames([3, 7]))
        assert all(np.array_equal(ours[i], theirs[i]) for i in theirs)
        errors[align] = np.sqrt(np.mean((np.stack([ours[i] for i in range(t)]).reshape(t, -1) - x) ** 2))
    assert errors[True] < 0.2 * errors[False], errors


def _align_preset(folder, align: str) -> str:
    path = folder / f"pca-align-{align.strip(chr(34))}.toml"
    path.write_text(f'codec = "wavelet"\nlossless = false\n[temporal]\ntransform = "pca"\nalign = {align}\n'
                    '[wavelet]\nstep = 8.0\n')
    return str(path)


def test_an_aligned_file_range_decodes_as_a_full_decode(sheet, packed, tmp_path):
    """align = true: a range decode equals a full decode; "auto" keeps the smaller block of each
    segment (here no larger than either way's file)."""
    ref, _ = packed
    sizes = {}
    for align in ("false", "true", '"auto"'):
        out = pack(_turning(sheet), tmp_path / f"{align}.mkv", preset=_align_preset(tmp_path, align), size=SIZE,
                   chart=ref.atlas, overrides={"segment": 12})
        sizes[align] = out.path.stat().st_size
    assert sizes['"auto"'] <= min(sizes["false"], sizes["true"]) and sizes["false"] != sizes["true"]
    full = unpack(tmp_path / "true.mkv", keep_images=True)
    part = unpack(tmp_path / "true.mkv", frames="5:15:3", keep_images=True)
    assert np.array_equal(part.images, full.images[5:15:3])
    assert unpack(tmp_path / "true.mkv", level=1, frames="13").positions.shape[1] < full.positions.shape[1]
    with pytest.raises(GvbError, match="align"):
        temporal_plan({"transform": "pca", "align": 1})
    assert temporal_plan({"transform": "pca", "align": "auto"}).align == "auto"


def test_auto_codes_both_ways_once_then_the_way_it_chose(monkeypatch):
    """align = "auto": the first coding of a segment tries both ways, later codings of the same frames
    (the rate search's trials, the final pass) only the way whose block was smaller."""
    n, t = 17, 12
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    surface = np.stack([u, v, 0.3 * np.sin(2 * u) * v], -1).reshape(-1, 3)
    turn = lambda b: np.array([[np.cos(b), np.sin(b), 0], [-np.sin(b), np.cos(b), 0], [0, 0, 1]])
    frames = [(32768 + 12000 * (surface @ turn(0.1 * i))).reshape(n, n, 3) for i in range(t)]

    def codes_of(i):  # a function, as pack's: the choice is kept per codes_of (weakly)
        return frames[i]

    calls = []
    real = temporal.encode_segment
    monkeypatch.setattr(temporal, "encode_segment", lambda x, *a: calls.append(a[-1][0] is not None) or real(x, *a))
    plan = TemporalPlan(components=1, align="auto")
    first = temporal.encode(codes_of, t, n, get_codec("wavelet"), {"step": 4.0}, plan)
    assert calls == [False, True]
    again = temporal.encode(codes_of, t, n, get_codec("wavelet"), {"step": 8.0}, plan)
    assert calls[2:] == [True]  # frames that turn: the aligned block was the smaller
    assert unframe_block(again.blocks[0], MAGIC, "test")[0] == unframe_block(first.blocks[0], MAGIC, "test")[0] == 2
