"""The codecs of the bundled ffmpeg's other encoders: VP9 profile 3 (12-bit 4:4:4, lossless and
lossy), SVT-AV1 and VVenC (10-bit, the channels tiled in a 4:2:0 luma plane).

Each preset packs and unpacks the sphere at 65; lossless is checked exactly, lossy within a sane
error; a range decode equals the full decode; two packs give the same bytes; a damaged file gives
one GvbError.
"""
from dataclasses import replace

import numpy as np
import pytest

from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.depth import from_10bit, round_to_depth, to_10bit
from geovideo_bridge.coding.tiled import from_luma, tile_side, to_picture
from geovideo_bridge.container.mkv import write_mkv
from geovideo_bridge.container.sideband import ARRAYS_MIME, ARRAYS_NAME, encode_sideband
from geovideo_bridge.errors import GvbError
from geovideo_bridge.ffmpeg import probe
from geovideo_bridge.pipeline.pack import pack
from geovideo_bridge.pipeline.unpack import decode_codes, read_header, unpack
from geovideo_bridge.presets import load_preset, preset_names
from geovideo_bridge.samples import deforming_sphere

SIZE = 65
PRESETS = ("vp9-lossless", "vp9-crf", "svtav1-crf", "vvc-crf")
# what each stream is, as PyAV probes it
STREAMS = {"vp9": ("vp9", "yuv444p12le", (65, 65), "Profile 3"),
           "svtav1": ("av1", "yuv420p10le", (72, 216), "Main"),
           "vvc": ("vvc", "yuv420p10le", (72, 216), "Main 10")}


@pytest.fixture(scope="module")
def sphere():
    """(the deforming sphere, 12 frames, its chart at 65)."""
    anim = deforming_sphere(frames=12, subdivisions=3)
    return anim, build_chart(anim, chart_grid(SIZE), ChartOptions(), max_grid=SIZE - 1)


@pytest.fixture(scope="module")
def packs(sphere, tmp_path_factory):
    """preset -> (first pack, second pack, a pack with a keyframe every 4 frames)."""
    anim, chart = sphere
    folder = tmp_path_factory.mktemp("new")
    out = {}
    for name in PRESETS:
        preset = load_preset(name)
        codec = preset["codec"]
        variant = folder / f"{name}-k4.toml"
        options = "\n".join(f"{k} = {v!r}".replace("True", "true") for k, v in preset[codec].items())
        variant.write_text(f'codec = "{codec}"\nlossless = {str(preset["lossless"]).lower()}\nbits = 16\n'
                           f"[{codec}]\n{options}\nkeyint = 4\n")
        out[name] = tuple(pack(anim, folder / f"{name}-{k}.mkv", preset=p, size=SIZE, chart=chart).path
                          for k, p in (("a", name), ("b", name), ("k4", str(variant))))
    return out


def test_presets_are_listed_with_a_description():
    for name in PRESETS:
        assert name in preset_names()
        assert load_preset(name)["description"]


@pytest.mark.parametrize("name", PRESETS)
def test_stream_is_the_codec_it_claims(packs, name):
    codec = get_codec(load_preset(name)["codec"])
    info = probe(packs[name][0])
    assert (info["codec_id"], info["pix_fmt"], (info["width"], info["height"]), info["profile"]) == \
        STREAMS[codec.name]
    assert codec.picture(SIZE) == STREAMS[codec.name][2]


@pytest.fixture(scope="module")
def exact(sphere, tmp_path_factory):
    """display index -> the exact 16-bit codes (FFV1 lossless, the same chart)."""
    anim, chart = sphere
    path = pack(anim, tmp_path_factory.mktemp("ffv1") / "ffv1.mkv", size=SIZE, chart=chart).path
    return dict(decode_codes(path, read_header(path)))


@pytest.mark.parametrize("name", PRESETS)
def test_pack_unpack_exact_or_close(sphere, packs, exact, name):
    anim, _ = sphere
    path = packs[name][0]
    side = read_header(path)
    codec = get_codec(side.codec.name)
    decoded = dict(decode_codes(path, side))
    assert sorted(decoded) == list(range(anim.n_frames))
    if side.codec.lossless:  # exact after the 12-bit rounding
        assert all(np.array_equal(decoded[t], codec.round_to_depth(exact[t])) for t in decoded)
    else:  # 65535 code units span the bounding box: the worst frame's RMS within 1% of it
        rms = max(np.sqrt(np.mean((decoded[t] - exact[t]) ** 2)) for t in decoded)
        assert 30 < rms < 655
    meshes = unpack(path)
    assert meshes.positions.shape[0] == anim.n_frames and np.isfinite(meshes.positions).all()


@pytest.mark.parametrize("name", PRESETS)
def test_range_decode_equals_full_decode(packs, name):
    for path in (packs[name][0], packs[name][2]):
        side = read_header(path)
        full = dict(decode_codes(path, side))
        for wanted in ([5, 6, 7, 8, 9, 10], [1, 2], [11]):
            part = dict(decode_codes(path, side, wanted))
            assert sorted(part) == wanted
            assert all(np.array_equal(part[t], full[t]) for t in wanted)
        assert np.array_equal(unpack(path, frames="5:11").positions, unpack(path).positions[5:11])


@pytest.mark.parametrize("name", PRESETS)
def test_two_packs_are_byte_identical(packs, name):
    first, second, _ = packs[name]
    assert first.read_bytes() == second.read_bytes()


@pytest.mark.parametrize("name", PRESETS)
def test_truncated_file_gives_one_error(tmp_path, packs, name):
    data = packs[name][0].read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[:int(len(data) * 0.6)])
    for call in (lambda: unpack(cut), lambda: unpack(cut, frames="8:12")):
        with pytest.raises(GvbError) as err:
            call()
        assert str(err.value).startswith(str(cut)) and "\n" not in str(err.value)


@pytest.mark.parametrize("name, other, message", [
    ("svtav1-crf", "av1", r"the video track is 72x216, the sideband says 12 frames of 65x65 \(damaged file\)"),
    ("vvc-crf", "x265", "the track is V_MPEGI/ISO/VVC, the sideband's codec writes V_MPEGH/ISO/HEVC"),
    ("vp9-crf", "svtav1", "the track is V_VP9, the sideband's codec writes V_AV1"),
])
def test_track_the_sideband_does_not_describe_is_refused(tmp_path, packs, name, other, message):
    side = read_header(packs[name][0])
    header, arrays = encode_sideband(replace(side, codec=replace(side.codec, name=other)))
    out = tmp_path / "other.mkv"
    write_mkv(packs[name][0], header, out, ((ARRAYS_NAME, ARRAYS_MIME, arrays),))
    with pytest.raises(GvbError, match=message):
        unpack(out)


# --- the 10-bit depth and the tiled layout ---------------------------------------------------------

def test_10bit_mapping():
    codes = np.arange(65536, dtype=np.uint16)
    error = from_10bit(to_10bit(codes)).astype(int) - codes
    assert np.abs(error).max() == 32 and abs(error.mean()) < 1e-9
    assert from_10bit(to_10bit(codes))[[0, -1]].tolist() == [0, 65535]
    c10 = np.arange(1024, dtype=np.uint16)
    assert np.array_equal(to_10bit(from_10bit(c10)), c10)
    assert np.array_equal(round_to_depth(codes, 10), from_10bit(to_10bit(codes)))


@pytest.mark.parametrize("size", [16, 17, 64, 65, 257])
def test_tiling_round_trip(size):
    rng = np.random.default_rng(size)
    frame = rng.integers(0, 65536, (size, size, 3), dtype=np.uint16)
    side = tile_side(size)
    assert side % 8 == 0 and side - 8 < size <= side
    picture = to_picture(frame)
    assert picture.dtype == np.uint16 and picture.size == 3 * side * side * 3 // 2
    luma, chroma = picture[:3 * side * side].reshape(3 * side, side), picture[3 * side * side:]
    assert (chroma == 512).all()
    assert np.array_equal(from_luma(luma, size), from_10bit(to_10bit(frame)))
    assert np.array_equal(luma[side - 1, :size], to_10bit(frame[-1, :, 0]))  # X's last row repeated down
    assert np.array_equal(luma[side:side + size, 0], to_10bit(frame[:, 0, 1]))  # Y starts a tile below


@pytest.mark.parametrize("name, options, message", [
    ("vp9", {"crf": 70}, r"option crf = 70 is out of range \(0\.\.63\)"),
    ("vp9", {"lossless": True, "crf": 10}, "option crf cannot be used with lossless"),
    ("vp9", {"speed": 1}, "unknown vp9 option 'speed'"),
    ("svtav1", {"preset": 14}, r"option preset = 14 is out of range \(0\.\.13\)"),
    ("svtav1", {"lossless": True}, "unknown svtav1 option 'lossless'"),
    ("vvc", {"qp": -1}, r"option qp = -1 is out of range"),
    ("vvc", {"preset": "slowest"}, "option preset = 'slowest' is not one of"),
])
def test_bad_options_are_one_line_errors(tmp_path, name, options, message):
    frames = [np.zeros((SIZE, SIZE, 3), np.uint16)]
    with pytest.raises(GvbError, match=message):
        get_codec(name).encode(frames, SIZE, 25.0, tmp_path / "x.mkv", options)
    assert not (tmp_path / "x.mkv").exists()
