"""Random access into a stream codec's track (FFV1, HEVC, AV1) with PyAV.

A full decode pipes the whole track through the ffmpeg binary; a short range instead seeks
with the file's Cues to the codec keyframe at or before the first stored frame wanted and
decodes from there, so it reads only that part of the file. Both use libavcodec's bit-exact
decoders, so a frame comes out the same either way.
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np

from ..errors import GvbError


def open_input(path):
    """The one place this module opens files (tests wrap it to count the bytes read)."""
    return open(path, "rb")


def _samples(frame, size: int) -> np.ndarray:
    """(size, size, 3) uint16 samples of a decoded planar 16/12-bit 4:4:4 frame, plane k = channel k."""
    planes = []
    for plane in frame.planes:
        rows = np.frombuffer(plane, dtype="<u2").reshape(frame.height, plane.line_size // 2)
        planes.append(rows[:size, :size])
    return np.ascontiguousarray(np.stack(planes, axis=2), dtype=np.uint16)


def decode_range(path, size: int, fps: float, start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
    """(stored index k, samples (size, size, 3) uint16 at the codec's depth) for start <= k < stop.

    Frame k of the track has the timestamp k / fps. Raises GvbError if the track is not size x
    size 4:4:4 or a frame is missing.
    """
    import av

    with open_input(path) as f:
        try:
            # no stream probing: it would read (and decode) the start of the track, up to megabytes
            container = av.open(f, "r", options={"probesize": "4096", "analyzeduration": "0"})
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise GvbError(f"not a readable media file ({type(err).__name__})", path) from None
        with container:
            if not container.streams.video:
                raise GvbError("no video track", path)
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            tb = float(stream.time_base or 0)
            if tb <= 0:
                raise GvbError("the video track has no time base", path)
            expected = None
            try:
                if start > 0:
                    container.seek(int(start / fps / tb), stream=stream, backward=True, any_frame=False)
                for frame in container.decode(stream):
                    if frame.pts is None:
                        raise GvbError("a video frame has no timestamp (damaged file)", path)
                    k = int(round(frame.pts * tb * fps))
                    if expected is None and k > start:
                        raise GvbError(f"cannot seek to stored frame {start} (damaged index?)", path)
                    expected = k + 1
                    if k >= stop:
                        return
                    if k < start:
                        continue
                    if (frame.width, frame.height) != (size, size) or len(frame.planes) != 3:
                        raise GvbError(f"video frame is {frame.width}x{frame.height} {frame.format.name}, "
                                       f"expected {size}x{size} 4:4:4", path)
                    yield k, _samples(frame, size)
            except av.error.FFmpegError as err:
                raise GvbError(f"cannot decode the video track ({err})", path) from None
            if expected is None or expected < stop:
                raise GvbError(f"the track ends before stored frame {stop - 1} (truncated file)", os.fspath(path))
