"""External codecs: x265 and AV1 (12-bit streams), JPEG 2000 and OpenEXR (frame blocks).

Lossless claims are checked by decoding; lossy ones by monotone error/size against the rate knob;
frame decoders by feeding them damaged blocks.
"""
import struct
import zlib

import numpy as np
import pytest

from geovideo_bridge.coding import av1, exr, ffv1, j2k, x265
from geovideo_bridge.coding.codec import FrameCodec, StreamCodec
from geovideo_bridge.coding.depth import from_12bit, to_12bit
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.ffmpeg import probe


def _smooth(size, n, seed=0):
    """Moving, smooth geometry-image-like frames in 16-bit code units (uint16 (size, size, 3))."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, 3)
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    frames = []
    for t in range(n):
        a = 0.2 * t
        p = np.stack([np.cos(3 * x + a + phase[0]) * (1.2 + 0.3 * np.sin(2 * y)),
                      np.sin(3 * x + a) * (1.2 + 0.3 * np.sin(2 * y + phase[1])) + 0.1 * x * y,
                      np.cos(2 * y + phase[2]) + 0.05 * np.sin(5 * x + a)], -1)
        frames.append(np.round((p + 1.6) / 3.2 * 65535).clip(0, 65535).astype(np.uint16))
    return frames


def _hard(size, n, seed=0):
    """Smooth frames with a noisy patch and the extreme codes 0 and 65535 in every channel."""
    rng = np.random.default_rng(seed)
    frames = _smooth(size, n, seed)
    for f in frames:
        q = size // 3
        f[:q, :q] = rng.integers(0, 65536, (q, q, 3), dtype=np.uint16)
        f[0, -1] = 0
        f[-1, -1] = 65535  # the last column: where libaom's inter-frame lossless went wrong
        f[-1, 0] = 65528   # clips to 65520 with a bare >> 4 / << 4
    return frames


def _rms(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)))


def _round12(frames):
    return [from_12bit(to_12bit(f)) for f in frames]


# --- 12-bit depth ----------------------------------------------------------------------------------

def test_12bit_mapping_error_and_end_points():
    codes = np.arange(65536, dtype=np.uint16)
    c12 = to_12bit(codes)
    back = from_12bit(c12)
    assert c12.dtype == np.uint16 and back.dtype == np.uint16
    assert c12.min() == 0 and c12.max() == 4095 and np.all(np.diff(c12.astype(int)) >= 0)
    assert len(np.unique(c12)) == 4096  # every 12-bit code is used
    err = back.astype(int) - codes
    assert np.abs(err).max() <= 8
    assert abs(err.mean()) < 0.01 and 4.5 < np.sqrt(np.mean(err ** 2.0)) < 4.8
    assert back[0] == 0 and back[-1] == 65535
    np.testing.assert_array_equal(to_12bit(back), c12)  # 12-bit codes survive the trip
    all12 = np.arange(4096, dtype=np.uint16)  # so do codes quantized at 12 bits, passed up as 16
    np.testing.assert_array_equal(to_12bit(from_12bit(all12)), all12)
    assert x265.CODEC.depth == av1.CODEC.depth == 12


# --- x265 --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("size", [33, 65])
def test_x265_lossless_is_exact_after_12bit_rounding(video_codes, tmp_path, size):
    frames = _hard(size, 4, seed=size)
    out = tmp_path / "l.mkv"
    x265.CODEC.encode(iter(frames), size, 30.0, out, {"lossless": True, "preset": "ultrafast"})
    decoded = list(video_codes(x265.CODEC, out, size))
    assert len(decoded) == len(frames)
    for want, got, orig in zip(_round12(frames), decoded, frames):
        assert got.dtype == np.uint16 and got.shape == (size, size, 3) and got.flags.c_contiguous
        np.testing.assert_array_equal(got, want)
        assert np.abs(got.astype(int) - orig).max() <= 8
    assert decoded[0][-1, -1].tolist() == [65535] * 3 and decoded[0][0, -1].tolist() == [0] * 3


def test_x265_lossy_error_falls_and_size_grows_as_crf_falls(video_codes, tmp_path):
    frames = _smooth(65, 4)
    sizes, errors = [], []
    for crf in (40, 25, 10):
        out = tmp_path / f"c{crf}.mkv"
        x265.CODEC.encode(frames, 65, 30, out, {"crf": crf, "preset": "ultrafast"})
        decoded = list(video_codes(x265.CODEC, out, 65))
        assert len(decoded) == 4
        sizes.append(out.stat().st_size)
        errors.append(_rms(decoded, frames))
    assert sizes[0] < sizes[1] < sizes[2], sizes
    assert errors[0] > errors[1] > errors[2] > 0, errors


def test_x265_qp_and_options_reach_the_encoder(video_codes, tmp_path):
    frames = _smooth(33, 3)
    a, b, c = tmp_path / "a.mkv", tmp_path / "b.mkv", tmp_path / "c.mkv"
    x265.CODEC.encode(frames, 33, 30, a, {"qp": 4, "keyint": 1, "bframes": 0})
    x265.CODEC.encode(frames, 33, 30, b, {"qp": 4, "keyint": 1, "bframes": 0})
    x265.CODEC.encode(frames, 33, 30, c, {"qp": 30, "keyint": 1, "bframes": 0})
    assert a.read_bytes() == b.read_bytes()  # deterministic
    assert a.stat().st_size > c.stat().st_size
    assert _rms(list(video_codes(x265.CODEC, a, 33)), frames) < _rms(list(video_codes(x265.CODEC, c, 33)), frames)


def test_x265_is_planar_and_treats_the_three_planes_alike(video_codes, tmp_path):
    size = 33
    frame = np.zeros((size, size, 3), np.uint16)
    frame[..., 1] = _smooth(size, 1)[0][..., 1]
    out = tmp_path / "p.mkv"
    x265.CODEC.encode([frame], size, 25, out, {"lossless": True})
    (got,) = list(video_codes(x265.CODEC, out, size))
    assert not got[..., 0].any() and not got[..., 2].any()  # no colour conversion
    np.testing.assert_array_equal(got[..., 1], from_12bit(to_12bit(frame[..., 1])))
    x265.CODEC.encode([frame], size, 25, out, {"crf": 20})
    (got,) = list(video_codes(x265.CODEC, out, size))
    # lossy: a few 12-bit steps of error only (a colour matrix would mix in thousands)
    assert got[..., 0].max() <= 320 and got[..., 2].max() <= 320
    assert _rms(got[..., 0], 0) < 160 and _rms(got[..., 2], 0) < 160
    assert _rms(got[..., 1], frame[..., 1]) < 400
    # The same picture in every channel must come back about equally well in every channel
    # (x265's psy-rd would quantize planes 1 and 2 six QP steps coarser on 4:4:4 input).
    same = [np.repeat(f[..., 1:2], 3, axis=-1) for f in _smooth(65, 3)]
    x265.CODEC.encode(same, 65, 25, out, {"crf": 20})
    got = np.array(list(video_codes(x265.CODEC, out, 65)), float)
    per = [_rms(got[..., k], np.array(same)[..., k]) for k in range(3)]
    assert max(per) < 1.2 * min(per), per


def test_x265_options_and_errors(tmp_path):
    out = tmp_path / "x.mkv"
    frames = _smooth(33, 1)
    cases = [({"bogus": 1}, "unknown x265 option 'bogus'"),
             ({"crf": 20, "qp": 20}, "crf and qp exclude each other"),
             ({"lossless": True, "crf": 0}, "crf cannot be used with lossless"),
             ({"lossless": True, "keyint": 30}, "keyint must be 1"),
             ({"lossless": 1}, "lossless = 1 must be true or false"),
             ({"crf": 52}, r"crf = 52 is out of range \(0..51\)"),
             ({"qp": -1}, r"qp = -1 is out of range"),  # x265 itself crashes on negative qp
             ({"qp": 2.5}, "qp = 2.5 must be an integer"),
             ({"preset": "warp"}, "preset = 'warp' is not one of"),
             ({"bframes": 17}, "bframes = 17 is out of range")]
    for opts, message in cases:
        with pytest.raises(GvbError, match=message):
            x265.CODEC.encode(frames, 33, 30, out, opts)
    with pytest.raises(GvbError, match=r"frame 1 is float32 \(33, 33, 3\), expected uint16"):
        x265.CODEC.encode([frames[0], frames[0].astype(np.float32)], 33, 30, out, {})
    with pytest.raises(GvbError, match="no frames to encode"):
        x265.CODEC.encode([], 33, 30, out, {})
    with pytest.raises(GvbError, match="fps = 0 must be"):
        x265.CODEC.encode(frames, 33, 0, out, {})
    assert list(tmp_path.iterdir()) == []  # no output, no temporaries


def test_stream_decoders_reject_wrong_size_and_codec(video_codes, tmp_path):
    frames = _smooth(33, 2)
    hevc, aom, lossless = tmp_path / "h.mkv", tmp_path / "a.mkv", tmp_path / "f.mkv"
    x265.CODEC.encode(frames, 33, 30, hevc, {"preset": "ultrafast"})  # inter frames at 33: see SMALL_CTU_BELOW
    av1.CODEC.encode(frames, 33, 30, aom, {"cpu-used": 8})
    ffv1.CODEC.encode(frames, 33, 30, lossless, {})
    with pytest.raises(GvbError, match=r"h\.mkv: video is 33x33, expected 65x65"):
        next(video_codes(x265.CODEC, hevc, 65))
    with pytest.raises(GvbError, match=r"a\.mkv: video is 33x33, expected 65x65"):
        next(video_codes(av1.CODEC, aom, 65))
    with pytest.raises(GvbError, match="the track is V_MPEGH/ISO/HEVC, the sideband's codec writes V_AV1"):
        next(video_codes(av1.CODEC, hevc, 33))
    with pytest.raises(GvbError, match="the track is V_FFV1, the sideband's codec writes V_MPEGH/ISO/HEVC"):
        next(video_codes(x265.CODEC, lossless, 33))
    with pytest.raises(GvbError, match="video is ffv1 yuv444p16le, expected yuv444p12le"):
        next(open_gvb(lossless).track.samples(0, None, "yuv444p12le", 33))  # ffmpeg would convert it
    with pytest.raises(GvbError, match="no such file"):
        next(video_codes(x265.CODEC, tmp_path / "missing.mkv", 33))
    info = probe(hevc)
    assert (info["codec_id"], info["pix_fmt"], info["profile"]) == ("hevc", "yuv444p12le", "Rext")


# --- AV1 ---------------------------------------------------------------------------------------------

def test_av1_lossless_is_exact_after_12bit_rounding(video_codes, tmp_path):
    # 65 x 65 with several frames: libaom's inter-frame lossless was inexact here (last column).
    frames = _hard(65, 6, seed=3)
    out = tmp_path / "l.mkv"
    av1.CODEC.encode(frames, 65, 30, out, {"lossless": True, "cpu-used": 8})
    info = probe(out)
    assert (info["codec_id"], info["pix_fmt"], info["profile"]) == ("av1", "yuv444p12le", "Professional")
    decoded = list(video_codes(av1.CODEC, out, 65))
    assert len(decoded) == len(frames)
    for want, got in zip(_round12(frames), decoded):
        np.testing.assert_array_equal(got, want)


def test_av1_lossy_error_falls_and_size_grows_as_crf_falls(video_codes, tmp_path):
    frames = _smooth(65, 3, seed=1)
    sizes, errors = [], []
    for crf in (55, 35, 15):
        out = tmp_path / f"c{crf}.mkv"
        av1.CODEC.encode(frames, 65, 30, out, {"crf": crf, "cpu-used": 8, "keyint": 10})
        decoded = list(video_codes(av1.CODEC, out, 65))
        assert len(decoded) == 3
        sizes.append(out.stat().st_size)
        errors.append(_rms(decoded, frames))
    assert sizes[0] < sizes[1] < sizes[2], sizes
    assert errors[0] > errors[1] > errors[2] > 0, errors


def test_av1_is_planar(video_codes, tmp_path):
    size = 33
    frame = np.zeros((size, size, 3), np.uint16)
    frame[..., 1] = _smooth(size, 1)[0][..., 1]
    out = tmp_path / "p.mkv"
    av1.CODEC.encode([frame, frame], size, 25, out, {"crf": 20, "cpu-used": 8})
    for got in video_codes(av1.CODEC, out, size):
        # small leaks only (a colour matrix would mix in thousands of code units)
        assert got[..., 0].max() <= 320 and got[..., 2].max() <= 320
        assert _rms(got[..., 0], 0) < 160 and _rms(got[..., 2], 0) < 160
        assert _rms(got[..., 1], frame[..., 1]) < 400


def test_av1_crf_may_be_real_and_is_rounded(tmp_path):
    frames = _smooth(33, 2)
    a, b = tmp_path / "a.mkv", tmp_path / "b.mkv"
    av1.CODEC.encode(frames, 33, 30, a, {"crf": 40, "cpu-used": 8})
    av1.CODEC.encode(frames, 33, 30, b, {"crf": 39.6, "cpu-used": 8})  # as a rate search would pass it
    assert a.read_bytes() == b.read_bytes()


def test_av1_options_and_errors(tmp_path):
    out = tmp_path / "a.mkv"
    frames = _smooth(33, 1)
    for opts, message in [({"speed": 3}, "unknown av1 option 'speed'"),
                          ({"crf": 64}, r"crf = 64 is out of range \(0..63\)"),
                          ({"cpu-used": 9}, "cpu-used = 9 is out of range"),
                          ({"lossless": True, "crf": 0}, "crf cannot be used with lossless"),
                          ({"lossless": True, "keyint": 5}, "keyint must be 1"),
                          ({"keyint": 0}, "keyint = 0 is out of range")]:
        with pytest.raises(GvbError, match=message):
            av1.CODEC.encode(frames, 33, 30, out, opts)
    assert list(tmp_path.iterdir()) == []


# --- JPEG 2000 ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("size", [33, 65])
def test_j2k_lossless_is_exact_at_16_bits(size):
    rng = np.random.default_rng(size)
    images = [_hard(size, 1, seed=size)[0], rng.integers(0, 65536, (size, size, 3), dtype=np.uint16)]
    for image in images:
        block = j2k.encode_frame(image, {"compression_x1000": 1000})
        assert block[:4] == b"GJ2K" and block[8:12] == b"\xff\x4f\xff\x51"  # a bare code stream
        got = j2k.decode_frame(block, size)
        assert got.dtype == np.uint16 and got.shape == (size, size, 3)
        np.testing.assert_array_equal(got, image)
    assert j2k.encode_frame(images[0]) == j2k.encode_frame(images[0], {"compression_x1000": 1000})


def test_j2k_components_are_the_channels_in_order():
    import cv2

    image = np.zeros((33, 33, 3), np.uint16)
    image[..., 0], image[..., 1], image[..., 2] = 1000, 20000, 60000
    stream = j2k.encode_frame(image)[8:]
    raw = cv2.imdecode(np.frombuffer(stream, np.uint8), cv2.IMREAD_UNCHANGED)  # BGR order
    assert raw[0, 0].tolist() == [60000, 20000, 1000]
    np.testing.assert_array_equal(j2k.decode_frame(j2k.encode_frame(image), 33), image)


def test_j2k_lossy_error_falls_and_size_grows_with_the_option():
    image = _smooth(65, 1, seed=2)[0]
    image = image + np.random.default_rng(0).integers(0, 64, image.shape).astype(np.uint16)  # texture
    sizes, errors = [], []
    for rate in (10, 50, 200):
        block = j2k.encode_frame(image, {"compression_x1000": rate})
        sizes.append(len(block))
        errors.append(_rms(j2k.decode_frame(block, 65), image))
    assert sizes[0] < sizes[1] < sizes[2], sizes
    assert errors[0] > errors[1] > errors[2] > 0, errors
    assert sizes[0] < 0.02 * image.nbytes  # about the 1 : 100 asked for (plus headers)
    assert j2k.encode_frame(image, {"compression_x1000": 49.7}) == \
        j2k.encode_frame(image, {"compression_x1000": 50})  # a real number is rounded


def test_j2k_encode_errors():
    with pytest.raises(GvbError, match=r"image is float64 \(33, 33, 3\), expected uint16"):
        j2k.encode_frame(np.zeros((33, 33, 3)))
    with pytest.raises(GvbError, match=r"image is uint16 \(33, 32, 3\)"):
        j2k.encode_frame(np.zeros((33, 32, 3), np.uint16))
    with pytest.raises(GvbError, match="compression_x1000 = 0 is out of range"):
        j2k.encode_frame(np.zeros((33, 33, 3), np.uint16), {"compression_x1000": 0})
    with pytest.raises(GvbError, match="unknown j2k option 'quality'"):
        j2k.encode_frame(np.zeros((33, 33, 3), np.uint16), {"quality": 5})


# --- OpenEXR -----------------------------------------------------------------------------------------

def _float_image(size, scale=1.0, seed=0):
    rng = np.random.default_rng(seed)
    img = _smooth(size, 1, seed)[0] / 65535.0 * 3.2 - 1.6
    return (img + rng.normal(0, 1e-3, img.shape)) * scale  # full float64 mantissas


@pytest.mark.parametrize("compression", ["zip", "zips", "piz", "rle", "none"])
def test_exr_float_is_exact(compression):
    image = _float_image(33)
    block = exr.encode_frame(image, {"pixel_type": "float", "compression": compression})
    got = exr.decode_frame(block, 33)
    assert got.dtype == np.float64 and got.shape == (33, 33, 3)
    np.testing.assert_array_equal(got, image.astype(np.float32))


def test_exr_code_units_and_defaults():
    image = _smooth(65, 1)[0].astype(np.float64)  # code units 0..65535: integers, exact in float32
    block = exr.encode_frame(image)  # float + zip
    np.testing.assert_array_equal(exr.decode_frame(block, 65), image)
    assert block[:4] == b"GEXR" and block[8:12] == b"\x76\x2f\x31\x01"  # EXR magic after our header
    assert exr.encode_frame(image) == block  # deterministic


def test_exr_half_round_trips_to_float16_precision():
    image = _float_image(65, scale=10.0)
    for compression in ("zip", "pxr24", "piz"):
        block = exr.encode_frame(image, {"pixel_type": "half", "compression": compression})
        got = exr.decode_frame(block, 65)
        np.testing.assert_array_equal(got, image.astype(np.float16).astype(np.float64))
        rel = np.abs(got - image) / np.abs(image).clip(1e-3)
        assert 2.0 ** -14 < rel.max() <= 2.0 ** -11  # lossy against float64, but half-exact
    float_block = exr.encode_frame(image, {"pixel_type": "float", "compression": "zip"})
    assert len(block) < len(float_block)


def test_exr_pxr24_float_is_lossy_but_close():
    image = _float_image(65, scale=5.0)
    got = exr.decode_frame(exr.encode_frame(image, {"compression": "pxr24"}), 65)
    stored = image.astype(np.float32).astype(np.float64)
    assert not np.array_equal(got, stored)
    rel = np.abs(got - stored) / np.abs(stored).clip(1e-6)
    assert rel.max() < 2.0 ** -15


def test_exr_encode_errors():
    with pytest.raises(GvbError, match="exceed the half range"):
        exr.encode_frame(np.full((33, 33, 3), 65535.0), {"pixel_type": "half"})
    bad = np.zeros((33, 33, 3))
    bad[3, 4, 1] = np.nan
    with pytest.raises(GvbError, match="NaN or infinite"):
        exr.encode_frame(bad)
    with pytest.raises(GvbError, match="compression = 'b44' is not one of"):
        exr.encode_frame(np.zeros((33, 33, 3)), {"compression": "b44"})
    with pytest.raises(GvbError, match="pixel_type = 'uint' is not one of"):
        exr.encode_frame(np.zeros((33, 33, 3)), {"pixel_type": "uint"})
    with pytest.raises(GvbError, match=r"expected real \(N, N, 3\)"):
        exr.encode_frame(np.zeros((33, 33)))


# --- damaged frame blocks ----------------------------------------------------------------------------

def _damaged(block: bytes, magic: bytes, seed=0):
    """Damaged versions of ``block``: plain damage, and damage behind a valid header and CRC (so
    the codec's own checks and the library are exercised too)."""
    rng = np.random.default_rng(seed)
    payload = block[8:]
    rewrap = lambda p: magic + struct.pack("<I", zlib.crc32(p)) + p  # noqa: E731
    plain = [b"", b"G", block[:4], block[:8], block[:40], block[: len(block) // 2], block[:-1],
             rng.bytes(len(block)), b"\0" * 200, magic + rng.bytes(300)]
    flipped = bytearray(block)
    flipped[len(block) // 2] ^= 0x10
    plain.append(bytes(flipped))
    behind = [rewrap(b""), rewrap(rng.bytes(500)), rewrap(payload[:30]), rewrap(payload[: len(payload) // 2]),
              rewrap(payload[:-7]), rewrap(payload[:60] + rng.bytes(len(payload) - 60))]
    for _ in range(6):
        m = bytearray(payload)
        pos = int(rng.integers(0, min(len(m), 120)))  # the headers
        m[pos] ^= 1 << int(rng.integers(8))
        behind.append(rewrap(bytes(m)))
    return plain, behind


@pytest.mark.parametrize("codec,block", [
    (j2k, lambda: j2k.encode_frame(_smooth(33, 1)[0], {"compression_x1000": 200})),
    (exr, lambda: exr.encode_frame(_float_image(33), {"compression": "zip"})),
    (exr, lambda: exr.encode_frame(_float_image(33), {"pixel_type": "half", "compression": "piz"})),
])
def test_damaged_blocks_raise_gvberror(codec, block, capfd):
    block = block()
    magic = block[:4]
    plain, behind = _damaged(block, magic)
    for data in plain:
        with pytest.raises(GvbError) as info:
            codec.decode_frame(data, 33, path="clip.mkv")
        assert str(info.value).startswith("clip.mkv: ") and "\n" not in str(info.value)
    capfd.readouterr()
    assert codec.decode_frame(block, 33).shape == (33, 33, 3)  # the undamaged block still decodes
    with pytest.raises(GvbError, match="expected 65x65"):
        codec.decode_frame(block, 65)
    for data in behind:  # valid CRC: the codec and the library must refuse or give an image
        try:
            got = codec.decode_frame(data, 33)
        except GvbError as err:
            assert "\n" not in str(err)
        else:
            assert got.shape == (33, 33, 3)
    with pytest.raises(GvbError, match="not bytes"):
        codec.decode_frame(12345, 33)


def test_quality_knobs_describe_real_options():
    for mod in (x265, av1, j2k):
        q = mod.CODEC.quality
        assert q.option in mod.DEFAULT_OPTIONS and q.low < q.high and q.better in ("low", "high")
    assert exr.CODEC.quality is None
    assert (x265.CODEC.quality.high, av1.CODEC.quality.high, j2k.CODEC.quality.better) == (51, 63, "high")
    for mod in (x265, av1):
        assert isinstance(mod.CODEC, StreamCodec) and mod.CODEC.depth == 12 and mod.CODEC.lossless
    assert isinstance(j2k.CODEC, FrameCodec) and j2k.CODEC.codec_id == "V_GVB/J2K"
    assert isinstance(exr.CODEC, FrameCodec) and exr.CODEC.codec_id == "V_GVB/EXR"
    assert j2k.CODEC.quality.log and j2k.CODEC.quality.integer and av1.CODEC.quality.integer
    assert not x265.CODEC.quality.integer  # x265's crf is a real number
