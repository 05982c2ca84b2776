"""AV1 by SVT-AV1 (libsvtav1): lossy, 10 bits, the channels tiled in a 4:2:0 luma plane.

libsvtav1 takes only 4:2:0 (8 or 10 bits), so the three channels are tiled in the luma plane of
a side x 3 side picture with neutral chroma (coding/tiled.py), at 10 bits. The stream is AV1
Main profile yuv420p10le; it decodes with the same decoders (libdav1d, libaom) as the av1 codec.
Keyframes are closed (SVT-AV1's default key-frame type), so a range decode can start at any.

Fixed settings: the speed preset (an option, default 8), 4 logical processors (``lp``), PSNR
tuning, no film grain; with them the bytes do not depend on the machine.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..ffmpeg import encode_stream
from .codec import Quality
from .options import check_int, check_rounded, merge_options
from .tiled import PIX_FMT, TiledCodec, to_picture

THREADS = 4

# keyint None = SVT-AV1's own choice (about 5 s)
DEFAULT_OPTIONS = {"crf": 35, "preset": 8, "keyint": None}


def _options(options: dict | None, path) -> dict:
    opts = merge_options("svtav1", DEFAULT_OPTIONS, options, path)
    opts["crf"] = check_rounded("crf", opts["crf"], 0, 63, path)
    opts["preset"] = check_int("preset", opts["preset"], 0, 13, path)
    if opts["keyint"] is not None:
        opts["keyint"] = check_int("keyint", opts["keyint"], 1, None, path)
    return opts


def _codec_args(opts: dict) -> list[str]:
    args = ["-c:v", "libsvtav1", "-preset", str(opts["preset"]), "-crf", str(opts["crf"]),
            "-svtav1-params", f"lp={THREADS}:tune=1:film-grain=0"]
    if opts["keyint"] is not None:
        args += ["-g", str(opts["keyint"])]
    return args


class SvtAv1(TiledCodec):
    """AV1 Main 10-bit 4:2:0 by SVT-AV1, channels tiled in luma."""

    name = "svtav1"
    codec_id = "V_AV1"
    # SVT-AV1's crf, 0..63, lower = more bytes; an integer (a real number is rounded)
    quality = Quality(option="crf", low=0, high=63, better="low", integer=True)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) code units, streamed one at a time) into a
        video-only Matroska file at ``out_path``: AV1 Main 10-bit 4:2:0, channels tiled in luma.

        ``options``: ``crf`` (0..63, default 35; rounded to an integer), ``preset`` (0..13,
        default 8; higher = faster), ``keyint`` (SVT-AV1's default if left out).
        """
        opts = _options(options, out_path)
        encode_stream(_codec_args(opts), frames, size, fps, out_path, PIX_FMT, to_picture,
                      {"codec": "av1", "profiles": ("Main",)}, picture=self.picture(size))


CODEC = SvtAv1()
