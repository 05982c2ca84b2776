"""VP9 (libvpx) geometry-video codec, profile 3: 12 bits per sample 4:4:4, lossy or lossless.

Same scheme as the HEVC codec (``x265.py``, whose 12-bit base class this one shares): each uint16
(size, size, 3) frame in 16-bit code units is rescaled to 12 bits (``depth.to_12bit``) and its
three channels are fed as the three planes of ``yuv444p12le`` (no colour conversion). The
stream is checked to be VP9 Profile 3 (the profile of 10/12-bit 4:4:4), which browsers decode.

``lossless`` means exact after the 12-bit rounding; libvpx's ``-lossless 1`` was exact in inter
frames too (sizes 65, 129, 257), so lossless keeps libvpx's own inter prediction; the pack
checks it by decoding anyway. Lossy: ``-crf N -b:v 0`` (constant quality).

Fixed settings: 4 threads with row multithreading and no tile columns (so the bytes depend on
neither the machine nor its core count), the "good" deadline.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..ffmpeg import encode_stream, keyframe_args
from .codec import Quality
from .depth import PIX_FMT, TwelveBitCodec, to_12bit
from .options import crf_options

THREADS = 4

# keyint None = libvpx's own choice (a keyframe every 128 frames at most).
DEFAULT_OPTIONS = {"lossless": False, "crf": 30, "cpu-used": 4, "keyint": None}


def _codec_args(opts: dict) -> list[str]:
    args = ["-c:v", "libvpx-vp9", "-profile:v", "3", "-deadline", "good", "-cpu-used", str(opts["cpu-used"]),
            "-threads", str(THREADS), "-row-mt", "1", "-tile-columns", "0", "-b:v", "0"]
    args += ["-lossless", "1"] if opts["lossless"] else ["-crf", str(opts["crf"])]
    return args + keyframe_args(opts["keyint"])


class Vp9(TwelveBitCodec):
    """VP9 Profile 3 (12-bit 4:4:4) by libvpx."""

    name = "vp9"
    codec_id = "V_VP9"
    # libvpx's crf, 0..63, lower = more bytes; an integer (a real number is rounded)
    quality = Quality(option="crf", low=0, high=63, better="low", integer=True)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) code units, streamed one at a time) into a
        video-only Matroska file at ``out_path``: VP9 Profile 3, 12-bit 4:4:4, planes = channels,
        samples rounded to 12 bits.

        ``options``: ``lossless`` (false; true = exact after the 12-bit rounding), ``crf`` (0..63,
        default 30; rounded to an integer), ``cpu-used`` (0..8, default 4; higher = faster),
        ``keyint`` (libvpx's default if left out).
        """
        opts = crf_options("vp9", DEFAULT_OPTIONS, options, out_path, all_intra_lossless=False)
        encode_stream(_codec_args(opts), frames, size, fps, out_path, PIX_FMT, to_12bit,
                      {"codec": "vp9", "profiles": ("Profile 3",)})


CODEC = Vp9()
