"""H.266/VVC by VVenC (libvvenc): lossy, 10 bits, the channels tiled in a 4:2:0 luma plane.

libvvenc takes only yuv420p10le, so the three channels are tiled in the luma plane of a side x
3 side picture with neutral chroma (coding/tiled.py). The stream is VVC Main 10; ffmpeg's own
VVC decoder (in the bundled binary and in PyAV) decodes it.

Fixed settings: closed GOPs whose IDR keyframe comes first in display order too (VVenC's
``idr_no_radl``; its default CRA and IDR keyframes have leading pictures shown before them), so
a range decode can start at any keyframe; no perceptual QP adaptation (geometry is measured by
its error, not by the eye); no worker threads (VVenC's ``Threads=0``): with threads, this
ffmpeg's libvvenc wrapper sometimes ended its flush after the first frame and wrote an empty
file with exit status 0 (2 of 3 runs of 48 frames at 257); without them the encode is
synchronous, complete and byte-identical run to run.

The track file is an MP4, remuxed into the packed Matroska file like the others: VVenC's GOP of
16 reorders frames 4 levels deep, and a Matroska file (which stores presentation times only)
remuxed by ffmpeg got its timestamps clamped to its guessed decoding times (frames 1..8 all at
8); MP4 keeps the decoding times, so the remux keeps every frame's time.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..errors import GvbError
from ..ffmpeg import encode_stream
from .codec import Quality
from .options import check_int, check_rounded, merge_options
from .tiled import PIX_FMT, TiledCodec, to_picture

PRESETS = ("faster", "fast", "medium", "slow", "slower")

# keyint None = VVenC's own intra period (about a second)
DEFAULT_OPTIONS = {"qp": 28, "preset": "fast", "keyint": None}


def _options(options: dict | None, path) -> dict:
    opts = merge_options("vvc", DEFAULT_OPTIONS, options, path)
    opts["qp"] = check_rounded("qp", opts["qp"], 0, 63, path)
    if opts["preset"] not in PRESETS:
        raise GvbError(f"option preset = {opts['preset']!r} is not one of {', '.join(PRESETS)}", path)
    if opts["keyint"] is not None:
        opts["keyint"] = check_int("keyint", opts["keyint"], 1, None, path)
    return opts


def _codec_args(opts: dict) -> list[str]:
    params = ["DecodingRefreshType=idr_no_radl", "Threads=0"]
    if opts["keyint"] is not None:
        params.append(f"IntraPeriod={opts['keyint']}")
    return ["-c:v", "libvvenc", "-preset", opts["preset"], "-qp", str(opts["qp"]), "-qpa", "0",
            "-vvenc-params", ":".join(params)]


class Vvc(TiledCodec):
    """VVC Main 10 4:2:0 by VVenC, channels tiled in luma."""

    name = "vvc"
    codec_id = "V_MPEGI/ISO/VVC"
    # VVenC's qp, 0..63, lower = more bytes; an integer (a real number is rounded)
    quality = Quality(option="qp", low=0, high=63, better="low", integer=True)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) code units, streamed one at a time) into a
        video-only MP4 file at ``out_path``: VVC Main 10 4:2:0, channels tiled in luma.

        ``options``: ``qp`` (0..63, default 28; rounded to an integer), ``preset`` ("fast"; one
        of faster, fast, medium, slow, slower), ``keyint`` (VVenC's intra period if left out).
        """
        opts = _options(options, out_path)
        encode_stream(_codec_args(opts), frames, size, fps, out_path, PIX_FMT, to_picture,
                      # PyAV reads no profile from the MP4 (it does from the packed Matroska file)
                      {"codec": "vvc", "profiles": ("Main 10", None)}, picture=self.picture(size), muxer="mp4")


CODEC = Vvc()
