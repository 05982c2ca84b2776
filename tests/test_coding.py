"""FFV1 geometry-video codec: exact round trips, planar (no colour conversion), registry."""
import numpy as np
import pytest

from geovideo_bridge.coding import CODECS, ffv1, get_codec
from geovideo_bridge.coding.codec import FrameCodec, StreamCodec
from geovideo_bridge.errors import GvbError


def _frames(size, n, seed=0):
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 65536, (size, size, 3), dtype=np.uint16) for _ in range(n)]
    frames[0][0, 0] = 0
    frames[0][-1, -1] = 65535
    frames[-1][size // 2] = 65535  # a whole row of extremes, all channels
    return frames


@pytest.mark.parametrize("size", [65, 33])
def test_ffv1_round_trip_is_bit_exact(video_codes, tmp_path, size):
    frames = _frames(size, 5, seed=size)
    out = tmp_path / "v.mkv"
    ffv1.CODEC.encode(iter(frames), size, 30.0, out, {})  # a generator-like iterable: streamed
    decoded = list(video_codes(ffv1.CODEC, out, size))
    assert len(decoded) == len(frames)
    for a, b in zip(frames, decoded):
        assert b.dtype == np.uint16 and b.shape == (size, size, 3)
        np.testing.assert_array_equal(a, b)
    assert decoded[0].min() == 0 and decoded[0].max() == 65535


def test_ffv1_is_planar_without_colour_conversion(video_codes, tmp_path):
    size = 33
    frame = np.zeros((size, size, 3), np.uint16)
    frame[..., 1] = np.arange(size * size, dtype=np.uint16).reshape(size, size) * 60
    out = tmp_path / "p.mkv"
    ffv1.CODEC.encode([frame], size, 25, out, {"slices": 1})
    (got,) = list(video_codes(ffv1.CODEC, out, size))
    assert not got[..., 0].any() and not got[..., 2].any()
    np.testing.assert_array_equal(got[..., 1], frame[..., 1])


def test_ffv1_options_and_determinism(video_codes, tmp_path):
    frames = _frames(33, 3)
    a, b, c = tmp_path / "a.mkv", tmp_path / "b.mkv", tmp_path / "c.mkv"
    ffv1.CODEC.encode(frames, 33, 30, a, {"slices": 4, "context": 1, "level": 3})
    ffv1.CODEC.encode(frames, 33, 30, b, None)
    ffv1.CODEC.encode(frames, 33, 30, c, {"context": 0})
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()  # the option reached the encoder
    for got, want in zip(video_codes(ffv1.CODEC, c, 33), frames):
        np.testing.assert_array_equal(got, want)


def test_ffv1_errors(video_codes, tmp_path):
    out = tmp_path / "x.mkv"
    with pytest.raises(GvbError, match="unknown ffv1 option 'bogus'"):
        ffv1.CODEC.encode(_frames(33, 1), 33, 30, out, {"bogus": 1})
    with pytest.raises(GvbError, match=r"frame 1 is .*expected uint16 \(33, 33, 3\)"):
        ffv1.CODEC.encode([np.zeros((33, 33, 3), np.uint16), np.zeros((33, 33, 3), np.float32)], 33, 30, out, {})
    with pytest.raises(GvbError, match=r"fps = -1 must be a finite number > 0"):
        ffv1.CODEC.encode(_frames(33, 1), 33, -1, out, {})
    with pytest.raises(GvbError, match="no frames to encode"):
        ffv1.CODEC.encode([], 33, 30, out, {})
    with pytest.raises(GvbError, match="ffmpeg failed: Unsupported number 7 of slices"):
        ffv1.CODEC.encode(_frames(33, 1), 33, 30, out, {"slices": 7})  # not a valid slice count
    assert list(tmp_path.iterdir()) == []  # no output, no temporaries left behind
    ffv1.CODEC.encode(_frames(33, 2), 33, 30, out, {})
    with pytest.raises(GvbError, match=r"x\.mkv: video is 33x33, expected 65x65"):
        next(video_codes(ffv1.CODEC, out, 65))


def test_ffv1_decode_is_lazy_and_closable(video_codes, tmp_path):
    out = tmp_path / "v.mkv"
    frames = _frames(33, 4)
    ffv1.CODEC.encode(frames, 33, 30, out, {})
    gen = video_codes(ffv1.CODEC, out, 33)
    np.testing.assert_array_equal(next(gen), frames[0])
    gen.close()  # kills ffmpeg without error


def test_get_codec():
    assert get_codec("ffv1") is ffv1.CODEC
    c = ffv1.CODEC
    assert (c.name, c.codec_id, c.pix_fmt, c.depth, c.lossless, c.quality) == \
        ("ffv1", "V_FFV1", "yuv444p16le", 16, True, None)
    with pytest.raises(GvbError, match=r"unknown codec 'h264' \(known: av1, exr, external, ffv1, j2k, svtav1, vp9, vvc, wavelet, x265\)"):
        get_codec("h264")
    for name in CODECS:  # every registered codec is one instance of one interface
        codec = get_codec(name)
        assert codec.name == name and isinstance(codec, (FrameCodec, StreamCodec))


@pytest.mark.parametrize("name", ["wavelet", "j2k", "exr"])
@pytest.mark.parametrize("is_residual", [False, True])
def test_frame_codecs_reconstruct_what_they_decode(name, is_residual):
    """encode gives the reconstruction decode gives back, for images and signed residuals (each
    codec's own rules: J2K's residual offset, EXR's scale, the wavelet's own reconstruction)."""
    codec = get_codec(name)
    rng = np.random.default_rng(1)
    payload = np.rint(rng.normal(0, 300, (33, 33, 3)) if is_residual else rng.uniform(0, 65535, (33, 33, 3)))
    data, recon = codec.encode(payload, is_residual, {})
    decoded = codec.decode(data, 33, is_residual)
    assert decoded.dtype == np.float64 and np.array_equal(decoded, recon)
    if codec.lossless:
        np.testing.assert_array_equal(recon, payload)
    else:
        assert 0 < np.abs(recon - payload).max() < 300


def test_gvb_ffmpeg_env(tmp_path, monkeypatch):
    from geovideo_bridge.ffmpeg import ffmpeg_exe
    monkeypatch.setenv("GVB_FFMPEG", str(tmp_path / "no-ffmpeg"))
    assert ffmpeg_exe() == str(tmp_path / "no-ffmpeg")
    with pytest.raises(GvbError, match="cannot run ffmpeg"):
        ffv1.CODEC.encode(_frames(33, 1), 33, 30, tmp_path / "x.mkv", {})
