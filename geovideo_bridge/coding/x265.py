"""HEVC (libx265) geometry-video codec, 12 bits per sample, lossy or lossless.

Each frame is a uint16 array of shape (size, size, 3) holding quantized X, Y, Z in 16-bit code
units. libx265 takes at most 12 bits, so the samples are first reduced to 12 bits and the three
channels are fed as the three *planes* of ``yuv444p12le`` rawvideo (plane k = channel k): ffmpeg
does no colour conversion and x265 codes each plane as it is.

Bit depth: 16 -> 12 -> 16 bits by rescaling (coding/depth.py), round-trip error at most 8 code units.

``lossless`` means "exact after the 12-bit rounding": decode(encode(f)) == from_12bit(to_12bit(f)).
x265's ``lossless=1`` was seen to be inexact in inter frames, so lossless is always all-intra
(keyint 1, no B-frames).

Fixed settings: psy-rd off (else x265 codes planes 1 and 2 six QP steps coarser on 4:4:4 input),
a fixed number of frame threads (so the bytes do not depend on the machine), 16 x 16 CTUs below
64 pixels (this x265 aborts on inter frames of 33..48 pixels otherwise), no info SEI.
"""
from __future__ import annotations

import numbers
from collections.abc import Iterable

import numpy as np

from ..errors import GvbError
from ..ffmpeg import encode_stream
from .codec import Quality
from .depth import PIX_FMT, TwelveBitCodec, to_12bit
from .options import check_bool, check_int, check_number, merge_options

PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
           "veryslow", "placebo")

# None = not set: crf 20 unless qp is given (or lossless), x265's own keyint (250) and bframes (4).
DEFAULT_OPTIONS = {"lossless": False, "crf": None, "qp": None, "preset": "medium", "keyint": None,
                   "bframes": None}
DEFAULT_CRF = 20

# x265's output depends on its number of frame threads, which it would otherwise pick from the
# machine's core count; a fixed number keeps the files byte-identical from machine to machine.
FRAME_THREADS = 4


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


class X265(TwelveBitCodec):
    """HEVC Main 4:4:4 12 by libx265."""

    name = "x265"
    codec_id = "V_MPEGH/ISO/HEVC"
    # x265's crf, 0..51, lower = more bytes
    quality = Quality(option="crf", low=0, high=51, better="low", slope=-0.08)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) code units, streamed one at a time) into a
        video-only Matroska file at ``out_path``: HEVC Main 4:4:4 12, planes = channels, samples
        rounded to 12 bits (to_12bit).

        ``options``: ``lossless`` (false; true = exact after the 12-bit rounding, all-intra),
        ``crf`` (0..51, default 20) or ``qp`` (0..51), ``preset`` ("medium"), ``keyint`` (x265:
        250), ``bframes`` (x265: 4).
        """
        opts = _options(options, out_path)
        if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 16:
            raise GvbError(f"size = {size!r} must be an integer >= 16 (x265's smallest picture)", out_path)
        args = ["-c:v", "libx265", "-preset", opts["preset"], "-x265-params", _x265_params(opts, size)]
        encode_stream(args, frames, size, fps, out_path, PIX_FMT, to_12bit,
                      {"codec": "hevc", "profiles": ("Rext", "Main 4:4:4 12")})


CODEC = X265()
