"""HEVC (libx265) geometry-video codec, 12 bits per sample, lossy or lossless.

Each frame is a uint16 array of shape (size, size, 3) holding quantized X, Y, Z in 16-bit code
units. libx265 takes at most 12 bits, so the samples are first reduced to 12 bits and the three
channels are fed as the three *planes* of ``yuv444p12le`` rawvideo (plane k = channel k): ffmpeg
does no colour conversion and x265 codes each plane as it is.

Bit depth: 16 -> 12 -> 16 bits by rescaling, not by a bare shift::

    code12 = round(code16 * 4095 / 65535)      (to_12bit)
    code16 = round(code12 * 65535 / 4095)      (from_12bit)

The round trip has a maximum error of 8 code units (half a 12-bit step), a mean error of 0 and an
RMS error of 4.64, and keeps 0 and 65535 exact. (A plain ``(c + 8) >> 4`` then ``<< 4`` has the
same RMS error but is biased by +0.5 and is off by up to 15 at the top, where 65528..65535 all
clip to 4095 -> 65520; ``c >> 4`` then ``(c << 4) + 8`` loses both end points.)

``lossless`` means "exact after the 12-bit rounding": decode(encode(f)) == from_12bit(to_12bit(f)).
x265's ``lossless=1`` was seen to be inexact in inter frames, so lossless is always all-intra
(keyint 1, no B-frames). Codes quantized at 12 bits survive exactly when passed up as
``from_12bit(codes12)``: ``to_12bit(from_12bit(c)) == c`` for every c in 0..4095.

Fixed settings: psy-rd off (else x265 codes planes 1 and 2 six QP steps coarser on 4:4:4 input),
a fixed number of frame threads (so the bytes do not depend on the machine), 16 x 16 CTUs below
64 pixels (this x265 aborts on inter frames of 33..48 pixels otherwise), no info SEI.

The helpers here (``to_12bit``, ``from_12bit``, ``encode_stream``, ``decode_stream``) are shared
with the AV1 codec (``av1.py``), which works at the same 12-bit depth.
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from ..atomic import AtomicOutput
from ..errors import GvbError
from .ffmpeg import planar_bytes, read_ffmpeg, run_ffmpeg

PIX_FMT = "yuv444p12le"
BITS = 12

CODEC = {"name": "x265", "kind": "stream", "pix_fmt": PIX_FMT, "bits": BITS, "lossless": True}

# The rate knob a size search may bisect: x265's crf, 0..51, lower = more bytes.
QUALITY = {"option": "crf", "low": 0, "high": 51, "better": "low"}

PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
           "veryslow", "placebo")

# None = not set: crf 20 unless qp is given (or lossless), x265's own keyint (250) and bframes (4).
DEFAULT_OPTIONS = {"lossless": False, "crf": None, "qp": None, "preset": "medium", "keyint": None,
                   "bframes": None}
DEFAULT_CRF = 20

# x265's output depends on its number of frame threads, which it would otherwise pick from the
# machine's core count; a fixed number keeps the files byte-identical from machine to machine.
FRAME_THREADS = 4

BITEXACT = ["-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1",
            "-map_chapters", "-1"]

_MAX16 = 65535
_MAX12 = (1 << BITS) - 1


def depth_shift() -> int:
    """How many bits the codec drops from the 16-bit code units: 16 - CODEC["bits"] = 4.

    The reduction rescales rather than shifts (see the module docstring); its round-trip error is
    at most ``1 << (depth_shift() - 1)`` = 8 code units.
    """
    return 16 - BITS


def to_12bit(codes16: np.ndarray) -> np.ndarray:
    """16-bit code units (any unsigned integer array) -> 12-bit codes round(c * 4095 / 65535), uint16."""
    c = np.asarray(codes16).astype(np.uint32)
    return ((c * _MAX12 + _MAX16 // 2) // _MAX16).astype(np.uint16)


def from_12bit(codes12: np.ndarray) -> np.ndarray:
    """12-bit codes -> 16-bit code units round(c * 65535 / 4095), uint16 (values > 4095 clip)."""
    c = np.minimum(np.asarray(codes12).astype(np.uint32), _MAX12)
    return ((c * _MAX16 + _MAX12 // 2) // _MAX12).astype(np.uint16)


# --- options -----------------------------------------------------------------------------------

def round_to_depth(codes16: np.ndarray) -> np.ndarray:
    """What a lossless 12-bit encode gives back for 16-bit codes: from_12bit(to_12bit(codes))."""
    return from_12bit(to_12bit(codes16)).astype(codes16.dtype)


def check_bool(name: str, value, path) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise GvbError(f"option {name} = {value!r} must be true or false", path)
    return bool(value)


def check_int(name: str, value, lo: int, hi: int | None, path) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise GvbError(f"option {name} = {value!r} must be an integer", path)
    if value < lo or (hi is not None and value > hi):
        span = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise GvbError(f"option {name} = {value!r} is out of range ({span})", path)
    return int(value)


def check_number(name: str, value, lo: float, hi: float, path) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
            or not math.isfinite(value):
        raise GvbError(f"option {name} = {value!r} must be a number", path)
    if not lo <= value <= hi:
        raise GvbError(f"option {name} = {value!r} is out of range ({lo}..{hi})", path)
    return float(value)


def check_rounded(name: str, value, lo: int, hi: int, path) -> int:
    """An integer option that may come as a real number (a rate search bisects in floats):
    rounded to the nearest integer, then range-checked."""
    value = check_number(name, value, lo, hi, path)
    return int(math.floor(value + 0.5))


def merge_options(codec: str, defaults: dict, options: dict | None, path) -> dict:
    """``defaults`` updated with ``options``; GvbError for a name not in ``defaults``."""
    if options is not None and not isinstance(options, dict):
        raise GvbError(f"{codec} options must be a table, not {type(options).__name__}", path)
    opts = dict(defaults)
    for key, value in (options or {}).items():
        if key not in defaults:
            raise GvbError(f"unknown {codec} option {key!r} (known: {', '.join(defaults)})", path)
        opts[key] = value
    return opts


def _options(options: dict | None, path) -> dict:
    opts = merge_options("x265", DEFAULT_OPTIONS, options, path)
    opts["lossless"] = check_bool("lossless", opts["lossless"], path)
    if opts["preset"] not in PRESETS:
        raise GvbError(f"option preset = {opts['preset']!r} is not one of {', '.join(PRESETS)}", path)
    if opts["crf"] is not None and opts["qp"] is not None:
        raise GvbError("options crf and qp exclude each other", path)
    if opts["lossless"]:
        for key in ("crf", "qp"):
            if opts[key] is not None:
                raise GvbError(f"option {key} cannot be used with lossless", path)
        if opts["keyint"] not in (None, 1):
            raise GvbError("lossless x265 is all-intra: keyint must be 1 (or left out)", path)
        if opts["bframes"] not in (None, 0):
            raise GvbError("lossless x265 is all-intra: bframes must be 0 (or left out)", path)
        opts["keyint"], opts["bframes"] = 1, 0
    if opts["crf"] is not None:
        opts["crf"] = check_number("crf", opts["crf"], 0, 51, path)
    if opts["qp"] is not None:
        opts["qp"] = check_int("qp", opts["qp"], 0, 51, path)
    if not opts["lossless"] and opts["crf"] is None and opts["qp"] is None:
        opts["crf"] = float(DEFAULT_CRF)
    if opts["keyint"] is not None:
        opts["keyint"] = check_int("keyint", opts["keyint"], 1, None, path)
    if opts["bframes"] is not None:
        opts["bframes"] = check_int("bframes", opts["bframes"], 0, 16, path)
    return opts


# Below this size the CTU is 16 x 16 instead of 64 x 64: this x265 (4.3, in imageio-ffmpeg's
# static ffmpeg 9) corrupts its heap and aborts on 12-bit 4:4:4 frames of 33..48 pixels with
# inter frames, with 64 or 32 CTUs; with 16 every size from 16 up was fine.
SMALL_CTU_BELOW = 64


def _x265_params(opts: dict, size: int) -> str:
    # psy-rd: on 4:4:4 input x265 then quantizes planes 1 and 2 with QP + 6 ("halving the quality"
    # of chroma), which would give Y and Z about 1.5x the error of X; geometry wants all three alike.
    params = ["log-level=error", "info=0", f"frame-threads={FRAME_THREADS}", "psy-rd=0", "psy-rdoq=0"]
    if opts["lossless"]:
        params.append("lossless=1")
    elif opts["qp"] is not None:
        params.append(f"qp={opts['qp']}")
    else:
        params.append(f"crf={opts['crf']:g}")
    if size < SMALL_CTU_BELOW:
        params.append("ctu=16")
    if opts["keyint"] is not None:
        params.append(f"keyint={opts['keyint']}")
        if opts["keyint"] == 1:
            params.append("min-keyint=1")
    if opts["bframes"] is not None:
        params.append(f"bframes={opts['bframes']}")
    return ":".join(params)


# --- shared 12-bit stream machinery --------------------------------------------------------------

def probe(path) -> dict:
    """video_stream_info(path) plus ``"codec_id"`` (the canonical codec name, e.g. "av1" whichever
    decoder PyAV picked, or None) and ``"profile"`` (the codec profile name, or None)."""
    import av

    from ..container.mkv import video_stream_info

    info = video_stream_info(path)
    try:
        with av.open(str(path), "r") as container:
            cc = container.streams.video[0].codec_context
            info["codec_id"], info["profile"] = cc.codec.canonical_name, cc.profile
    except (av.error.FFmpegError, OSError, ValueError, IndexError, AttributeError):
        info["codec_id"] = info["profile"] = None
    return info


def encode_stream(codec_args: Sequence[str], frames: Iterable[np.ndarray], size: int, fps: float,
                  out_path, expect: dict) -> None:
    """Run ffmpeg on the 12-bit planar frames with ``codec_args`` (``-c:v ...`` and its options) into
    a video-only Matroska at ``out_path`` (atomically), then check with PyAV that the stream is what
    ``expect`` says: ``{"codec": name, "profiles": (allowed profile names)}``, yuv444p12le, size."""
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 2:
        raise GvbError(f"size = {size!r} must be an integer >= 2", out_path)
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise GvbError(f"fps = {fps!r} must be a finite number > 0", out_path)
    count = [0]
    with AtomicOutput(out_path) as tmp:
        run_ffmpeg(["-f", "rawvideo", "-pix_fmt", PIX_FMT, "-s", f"{size}x{size}",
                    "-framerate", repr(float(fps)), "-i", "pipe:0", "-map", "0:v:0",
                    *codec_args, "-pix_fmt", PIX_FMT, *BITEXACT, "-f", "matroska", tmp],
                   planar_bytes(frames, size, out_path, count, convert=to_12bit), path=out_path)
        if count[0] == 0:
            raise GvbError("no frames to encode", out_path)
        info = probe(tmp)
        got = (info["codec_id"], info["pix_fmt"], info["width"], info["height"])
        if got != (expect["codec"], PIX_FMT, size, size) or info["profile"] not in expect["profiles"]:
            raise GvbError(f"encoder wrote {info['codec_id']} {info['pix_fmt']} "
                           f"{info['width']}x{info['height']} profile {info['profile']}, "
                           f"expected {expect['codec']} {PIX_FMT} {size}x{size}", out_path)


def decode_stream(path, size: int, codec: str) -> Iterator[np.ndarray]:
    """Yield the frames of ``path`` (a ``codec`` yuv444p12le track) as uint16 (size, size, 3) arrays
    in 16-bit code units (from_12bit). GvbError before decoding if the track is another codec, pixel
    format or size (ffmpeg would otherwise convert silently)."""
    info = probe(path)
    if (info["width"], info["height"]) != (size, size):
        raise GvbError(f"video is {info['width']}x{info['height']}, expected {size}x{size}", path)
    if info["codec_id"] != codec or info["pix_fmt"] != PIX_FMT:
        raise GvbError(f"video is {info['codec_id']} {info['pix_fmt']}, expected {codec} {PIX_FMT}", path)
    nbytes = 3 * size * size * 2
    for buf in read_ffmpeg(["-i", str(path), "-map", "0:v:0", "-f", "rawvideo",
                            "-pix_fmt", PIX_FMT, "pipe:1"], nbytes, path=path):
        planes = np.frombuffer(buf, dtype="<u2").reshape(3, size, size)
        yield np.ascontiguousarray(from_12bit(planes.transpose(1, 2, 0)))


# --- the codec -----------------------------------------------------------------------------------

def encode(frames: Iterable[np.ndarray], size: int, fps: float, out_path, options: dict | None = None) -> None:
    """Encode ``frames`` (iterable of uint16 (size, size, 3) arrays in 16-bit code units, streamed
    one at a time) into a video-only Matroska file at ``out_path``: HEVC Main 4:4:4 12, planes =
    channels, samples rounded to 12 bits (to_12bit).

    ``options``: ``lossless`` (false; true = exact after the 12-bit rounding, all-intra),
    ``crf`` (0..51, default 20) or ``qp`` (0..51), ``preset`` ("medium"), ``keyint`` (x265: 250),
    ``bframes`` (x265: 4).
    """
    opts = _options(options, out_path)
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 16:
        raise GvbError(f"size = {size!r} must be an integer >= 16 (x265's smallest picture)", out_path)
    args = ["-c:v", "libx265", "-preset", opts["preset"], "-x265-params", _x265_params(opts, size)]
    encode_stream(args, frames, size, fps, out_path,
                  {"codec": "hevc", "profiles": ("Rext", "Main 4:4:4 12")})


def decode(path, size: int) -> Iterator[np.ndarray]:
    """Yield the frames of ``path`` one at a time as uint16 (size, size, 3) arrays in 16-bit code
    units (each sample from_12bit of the decoded 12-bit sample).

    Raises GvbError if the video track is not a size x size HEVC yuv444p12le track (checked before
    decoding starts).
    """
    return decode_stream(path, size, "hevc")
