"""AV1 (libaom) geometry-video codec, 12 bits per sample 4:4:4, lossy or lossless.

Same scheme as the HEVC codec (``x265.py``, whose 12-bit base class this one shares): each uint16
(size, size, 3) frame in 16-bit code units is rescaled to 12 bits (``depth.to_12bit``) and its
three channels are fed as the three planes of ``yuv444p12le`` (no colour conversion); decoding
gives the 12-bit samples back in 16-bit code units (``depth.from_12bit``, round-trip error at most
8 code units). The encoded stream is checked to really be AV1 Professional profile (the one that
allows 12-bit 4:4:4), yuv444p12le, size x size.

``lossless`` means exact after the 12-bit rounding. libaom's ``lossless=1`` was seen to be
inexact in inter frames at the sizes used here (65, 129 and 257, all 2^k + 1: a few samples of the
last column in some frames, the same with libdav1d and libaom decoding; 33 and 64 were exact, and
so were all-intra and lag-in-frames 0, i.e. no alt-ref frames), so lossless is always all-intra
(keyint 1).
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..ffmpeg import encode_stream, keyframe_args
from .codec import Quality
from .depth import PIX_FMT, TwelveBitCodec, to_12bit
from .options import crf_options

# libaom's output depends on its thread count (1 thread gave other bytes than 2, 4 or 8), which
# ffmpeg would otherwise pick from the machine's core count: a fixed count keeps files identical.
THREADS = 4

# keyint None = libaom's own choice.
DEFAULT_OPTIONS = {"lossless": False, "crf": 30, "cpu-used": 6, "keyint": None}


def _codec_args(opts: dict) -> list[str]:
    args = ["-c:v", "libaom-av1", "-threads", str(THREADS), "-cpu-used", str(opts["cpu-used"]), "-b:v", "0"]
    if opts["lossless"]:
        # all-intra needs no look-ahead; libaom's default lag buffer ran out of memory on long 257 inputs
        args += ["-crf", "0", "-aom-params", "lossless=1", "-lag-in-frames", "0"]
    else:
        args += ["-crf", str(opts["crf"])]
    return args + keyframe_args(opts["keyint"])


class Av1(TwelveBitCodec):
    """AV1 Professional 12-bit 4:4:4 by libaom."""

    name = "av1"
    codec_id = "V_AV1"
    # libaom's crf, 0..63, lower = more bytes; an integer (a real number is rounded)
    quality = Quality(option="crf", low=0, high=63, better="low", integer=True)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) code units, streamed one at a time) into a
        video-only Matroska file at ``out_path``: AV1 Professional 12-bit 4:4:4, planes = channels,
        samples rounded to 12 bits.

        ``options``: ``lossless`` (false; true = exact after the 12-bit rounding, all-intra),
        ``crf`` (0..63, default 30; rounded to an integer), ``cpu-used`` (0..8, default 6; higher =
        faster), ``keyint`` (libaom's default if left out).
        """
        opts = crf_options("av1", DEFAULT_OPTIONS, options, out_path, all_intra_lossless=True)
        encode_stream(_codec_args(opts), frames, size, fps, out_path, PIX_FMT, to_12bit,
                      {"codec": "av1", "profiles": ("Professional",)})


CODEC = Av1()
