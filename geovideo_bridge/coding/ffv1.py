"""FFV1 (lossless) geometry-video codec.

Each frame is a uint16 array of shape (size, size, 3) holding quantized X, Y, Z. The three
channels are fed as the three *planes* of ``yuv444p16le`` rawvideo (plane k = channel k), so
ffmpeg does no colour conversion, and FFV1 stores them exactly.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Iterator

import numpy as np

from ..errors import GvbError
from ..atomic import AtomicOutput
from .ffmpeg import planar_bytes, read_ffmpeg, run_ffmpeg

CODEC = {"name": "ffv1", "pix_fmt": "yuv444p16le", "bits": 16, "lossless": True}

DEFAULT_OPTIONS = {"level": 3, "slices": 4, "context": 1}
BITEXACT = ["-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1",
            "-map_chapters", "-1"]


def _options(options: dict | None, out_path) -> dict:
    opts = dict(DEFAULT_OPTIONS)
    for key, value in (options or {}).items():
        if key not in DEFAULT_OPTIONS:
            raise GvbError(f"unknown ffv1 option {key!r} (known: {', '.join(DEFAULT_OPTIONS)})", out_path)
        if isinstance(value, bool) or not isinstance(value, int):
            raise GvbError(f"ffv1 option {key} = {value!r} must be an integer", out_path)
        opts[key] = value
    return opts


def encode(frames: Iterable[np.ndarray], size: int, fps: float, out_path, options: dict | None = None) -> None:
    """Encode ``frames`` (iterable of uint16 (size, size, 3) arrays, streamed one at a time) into a
    video-only Matroska file at ``out_path``, all-intra FFV1, byte-identical for identical input.

    ``options``: ``level`` (default 3), ``slices`` (4), ``context`` (1).
    """
    opts = _options(options, out_path)
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise GvbError(f"fps = {fps!r} must be a finite number > 0", out_path)
    count = [0]
    with AtomicOutput(out_path) as tmp:
        run_ffmpeg(["-f", "rawvideo", "-pix_fmt", CODEC["pix_fmt"], "-s", f"{size}x{size}",
                    "-framerate", repr(float(fps)), "-i", "pipe:0",
                    "-map", "0:v:0", "-c:v", "ffv1", "-level", str(opts["level"]),
                    "-slices", str(opts["slices"]), "-context", str(opts["context"]), "-g", "1",
                    "-pix_fmt", CODEC["pix_fmt"], *BITEXACT, "-f", "matroska", tmp],
                   planar_bytes(frames, size, out_path, count), path=out_path)
        if count[0] == 0:
            raise GvbError("no frames to encode", out_path)


def decode(path, size: int) -> Iterator[np.ndarray]:
    """Yield the frames of ``path`` one at a time as uint16 arrays of shape (size, size, 3).

    Raises GvbError if the video track is not size x size (checked before decoding starts).
    """
    from ..container.mkv import video_stream_info

    info = video_stream_info(path)
    if (info["width"], info["height"]) != (size, size):
        raise GvbError(f"video is {info['width']}x{info['height']}, expected {size}x{size}", path)
    nbytes = 3 * size * size * 2
    for buf in read_ffmpeg(["-i", str(path), "-map", "0:v:0", "-f", "rawvideo",
                            "-pix_fmt", CODEC["pix_fmt"], "pipe:1"], nbytes, path=path):
        planes = np.frombuffer(buf, dtype="<u2").reshape(3, size, size)
        yield np.ascontiguousarray(planes.transpose(1, 2, 0), dtype=np.uint16)
