"""Mixed files (coding/mixed.py, preset wavelet-mix): each temporal segment the transform or closed
GOPs of I/P/B frames. On a procedural sequence whose first half moves rigidly (affine P-frames
predict it) and whose second half deforms softly with noise, the two segments take different modes;
the file decodes, a range decode across the mode boundary equals a full decode (levels of detail
too), seams are closed, the error is continuous across the boundary, --bpv lands within 5 %, the
sideband is version 4 only for mixed files and is checked, gvb info names each segment's mode."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS
from geovideo_bridge.coding.mixed import mix_plan
from geovideo_bridge.container.sideband import check
from geovideo_bridge.errors import GvbError
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.pipeline.unpack import decode_codes, open_packed
from geovideo_bridge.samples import rigid_then_soft

SIZE = 65


@pytest.fixture(scope="module")
def clip():
    return rigid_then_soft(frames=32)


@pytest.fixture(scope="module")
def packed(clip, tmp_path_factory):
    """(lossless reference, wavelet-mix with 2 segments of 16 frames at step 6, wavelet-pca the same)."""
    folder = tmp_path_factory.mktemp("mixed")
    ref = pack(clip, folder / "ref.mkv", preset="ffv1-lossless", size=SIZE)
    mix = pack(clip, folder / "mix.mkv", preset="wavelet-mix", size=SIZE, chart=ref.atlas,
               overrides={"segment": 16, "quality": 6.0})
    return ref, mix


def frame_db(ref_path, path) -> np.ndarray:
    """Per-frame error (dB of the rms in code units) of a file's decoded codes against the reference's."""
    ref = dict(decode_codes(ref_path, open_packed(ref_path)[1]))
    return np.array([20 * np.log10(np.sqrt(np.mean((codes - ref[t]) ** 2)))
                     for t, codes in decode_codes(path, open_packed(path)[1])])


def test_segments_take_different_modes(packed):
    _, mix = packed
    t = mix.sideband.temporal
    assert t.segments == (0, 16) and t.modes == ("frames", "transform")
    assert t.components[0] == 0 and t.components[1] >= 1
    assert mix.sideband.frame_types[:16].count("P") >= 4 and mix.sideband.frame_types[16:] == "I" * 16
    assert mix.sideband.version == 4


def test_a_mixed_file_decodes_close_to_the_input(packed):
    ref, mix = packed
    assert frame_db(ref.path, mix.path).max() < 20 * np.log10(8.0)  # rms under 8 code units everywhere


def test_a_range_decode_across_the_mode_boundary_equals_a_full_decode(packed):
    _, mix = packed
    full = unpack(mix.path, keep_images=True)
    part = unpack(mix.path, frames="13:19", keep_images=True)
    assert part.frames == list(range(13, 19))
    assert np.array_equal(part.images, full.images[13:19])
    assert np.array_equal(part.positions, full.positions[13:19])
    lod_full = unpack(mix.path, level=1, keep_images=True)
    lod = unpack(mix.path, level=1, frames="14:18", keep_images=True)
    assert lod.images.shape[1] == (SIZE - 1) // 2 + 1 and np.array_equal(lod.images, lod_full.images[14:18])


def test_seams_are_closed_in_both_kinds_of_segment(packed):
    _, mix = packed
    images = unpack(mix.path, keep_images=True).images.reshape(32, -1, 3)
    groups = mix.sideband.seams.groups
    assert groups
    for g in groups:
        assert np.array_equal(images[:, list(g)], np.repeat(images[:, [g[0]]], len(g), axis=1))


def test_the_error_is_continuous_across_the_mode_boundary(packed):
    ref, mix = packed
    db = frame_db(ref.path, mix.path)
    assert abs(db[16] - db[15]) <= 1.0, db[12:20]


def test_rate_control_on_a_mixed_file_lands_within_5_percent(clip, packed, tmp_path):
    ref, mix = packed
    target = 0.8 * mix.bpv
    out = pack(clip, tmp_path / "r.mkv", preset="wavelet-mix", size=SIZE, chart=ref.atlas,
               overrides={"bpv": target, "segment": 16})
    assert abs(out.bpv / target - 1) <= 0.05


def test_only_mixed_files_are_version_4_and_the_sideband_is_checked(clip, packed, tmp_path):
    ref, mix = packed
    pca = pack(clip, tmp_path / "pca.mkv", preset="wavelet-pca", size=SIZE, chart=ref.atlas,
               overrides={"segment": 16, "quality": 6.0})
    assert pca.sideband.version == 3 and pca.sideband.temporal.modes == ()
    sb, t = mix.sideband, mix.sideband.temporal
    with pytest.raises(GvbError, match="modes"):
        check(replace(sb, temporal=replace(t, modes=("frames",))), "x.mkv", CODECS)
    with pytest.raises(GvbError, match="I-frames"):  # a transform segment with P-frames
        check(replace(sb, temporal=replace(t, modes=("transform", "transform"), components=(1, t.components[1]))),
              "x.mkv", CODECS)
    refs = list(sb.coding.references)
    refs[16] = (15,)  # a frame of the transform segment referring into the frames segment
    with pytest.raises(GvbError):
        check(replace(sb, frame_types=sb.frame_types[:16] + "P" + sb.frame_types[17:],
                      coding=replace(sb.coding, references=tuple(refs))), "x.mkv", CODECS)
    with pytest.raises(GvbError, match="mix rule"):
        mix_plan({"rule": "psnr"})


def test_info_names_each_segments_mode(packed, capsys):
    _, mix = packed
    assert main(["info", str(mix.path)]) == 0
    out = capsys.readouterr().out
    assert "format version 4" in out
    assert "mixed: 0 I/P/B frames, 16 pca k = " in out


def test_wavelet_auto_tries_the_mixed_file_with_several_segments(clip, packed, tmp_path, capsys):
    ref, mix = packed
    auto = pack(clip, tmp_path / "auto.mkv", preset="wavelet-auto", size=SIZE, chart=ref.atlas,
                overrides={"bpv": mix.bpv, "segment": 16})
    note = auto.sideband.codec.auto
    assert [t[0] for t in note["trials"]] == ["wavelet-pb", "wavelet-pca", "wavelet-mix"]
    assert abs(auto.bpv / mix.bpv - 1) <= 0.05
    assert main(["info", str(auto.path)]) == 0
    out = capsys.readouterr().out
    assert "wavelet-mix 65" in out
    if note["chose"] == "wavelet-mix":
        assert "mixed: 0 " in out
