"""FFV1 (lossless) geometry-video codec.

Each frame is a uint16 array of shape (size, size, 3) holding quantized X, Y, Z. The three
channels are fed as the three *planes* of ``yuv444p16le`` rawvideo (plane k = channel k), so
ffmpeg does no colour conversion, and FFV1 stores them exactly.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..errors import GvbError
from ..ffmpeg import encode_stream
from .codec import StreamCodec

DEFAULT_OPTIONS = {"level": 3, "slices": 4, "context": 1}


def _options(options: dict | None, out_path) -> dict:
    opts = dict(DEFAULT_OPTIONS)
    for key, value in (options or {}).items():
        if key not in DEFAULT_OPTIONS:
            raise GvbError(f"unknown ffv1 option {key!r} (known: {', '.join(DEFAULT_OPTIONS)})", out_path)
        if isinstance(value, bool) or not isinstance(value, int):
            raise GvbError(f"ffv1 option {key} = {value!r} must be an integer", out_path)
        opts[key] = value
    return opts


class Ffv1(StreamCodec):
    """FFV1 all-intra, 16 bits, lossless."""

    name = "ffv1"
    codec_id = "V_FFV1"
    pix_fmt = "yuv444p16le"
    depth = 16
    lossless = True

    def sample_codes(self) -> np.ndarray:
        return np.arange(1 << 16, dtype=np.uint16)  # the samples are the codes

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path,
               options: dict | None = None) -> None:
        """Encode ``frames`` (uint16 (size, size, 3) arrays, streamed one at a time) into a
        video-only Matroska file at ``out_path``, all-intra FFV1, byte-identical for identical input.

        ``options``: ``level`` (default 3), ``slices`` (4), ``context`` (1).
        """
        opts = _options(options, out_path)
        args = ["-c:v", "ffv1", "-level", str(opts["level"]), "-slices", str(opts["slices"]),
                "-context", str(opts["context"]), "-g", "1"]
        encode_stream(args, frames, size, fps, out_path, self.pix_fmt)


CODEC = Ffv1()
