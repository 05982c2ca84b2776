"""A video track that ffmpeg decodes (FFV1, HEVC, AV1, VP9, VVC): all of it through the ffmpeg
binary's pipe, a range of it with PyAV.

A full decode pipes the whole track through the ffmpeg binary (as YUV4MPEG in the track's own
pixel format, whose header says what it is; a format YUV4MPEG does not carry: rawvideo, after
PyAV's probe of the file); a short range instead seeks
with the file's Cues to the codec keyframe at or before the first stored frame wanted and
decodes from there, so it reads only that part of the file. Both use libavcodec's bit-exact
decoders, so a frame comes out the same either way.
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np

from ..errors import GvbError
from ..ffmpeg import decode_stream, probe, reader_frames, subsampled, track_reader
from . import ebml


# pixel formats ffmpeg converts to another without changing a sample: the byte order, RGB packed as GBR planes
_PACKED_RGB16 = ("rgb48le", "rgb48be", "bgr48le", "bgr48be")


def reads_exactly(track_fmt: str | None, read_fmt: str) -> bool:
    """Whether a track of ``track_fmt`` decodes to ``read_fmt`` samples with every value kept:
    the same format, its big-endian twin, or 16-bit packed RGB read as gbrp16le."""
    return track_fmt == read_fmt or (read_fmt.endswith("le") and track_fmt == read_fmt[:-2] + "be") or \
        (read_fmt == "gbrp16le" and track_fmt in _PACKED_RGB16)


class VideoTrack:
    """The video track of a parsed file: CodecID, picture width (``size``) and height, frame rate
    from the container; what the decoder sees (pixel format...) from ``info``."""

    def __init__(self, path, codec_id: str, size: int, fps: float, height: int | None = None):
        self.path, self.codec_id, self.size, self.fps = path, codec_id, size, fps
        self.height = size if height is None else height
        self._info: dict | None = None

    def info(self) -> dict:
        """``{"codec", "width", "height", "frames", "pix_fmt", "fps"}`` as ffmpeg sees the track
        (frames and fps None when it does not say), probed once."""
        if self._info is None:
            self._info = {k: v for k, v in probe(self.path).items() if k not in ("codec_id", "profile")}
        return self._info

    def reader(self, pix_fmt: str, size: int, height: int | None = None):
        """An ffmpeg.Y4mReader of the whole track when it is size x height (None: size) pictures
        of ``pix_fmt`` as they are, which YUV4MPEG carries (no probe needed); else None."""
        return track_reader(self.path, size, size if height is None else height, pix_fmt, self.codec_id)

    def samples(self, first: int, stop: int | None, pix_fmt: str, size: int,
                height: int | None = None) -> Iterator[np.ndarray]:
        """uint16 samples at the codec's depth of stored frames first <= k < stop (None: to the
        end), in stored order: (height, size, 3) for planar 4:4:4 ``pix_fmt`` (plane k = channel
        k), the luma plane (height, size) for 4:2:0; height None: size. GvbError before decoding
        if the track is not size x height or (a full decode) not ``pix_fmt``, which ffmpeg would
        otherwise convert silently."""
        height = size if height is None else height
        if (size, height) != (self.size, self.height):
            raise GvbError(f"video is {self.size}x{self.height}, expected {size}x{height}", self.path)
        if first == 0 and stop is None:
            reader = self.reader(pix_fmt, size, height)
            if reader is not None:
                return reader_frames(reader, size, height)
            info = self.info()
            if not reads_exactly(info["pix_fmt"], pix_fmt):
                raise GvbError(f"video is {info['codec']} {info['pix_fmt']}, expected {pix_fmt}", self.path)
            return decode_stream(self.path, size, pix_fmt, height)
        return (x for _, x in decode_range(self.path, size, self.fps, first, stop, pix_fmt, height))


def _samples(frame, size: int, height: int) -> np.ndarray:
    """uint16 samples of a decoded planar 16/12/10-bit frame: (height, size, 3) for 4:4:4 (plane
    k = channel k), the luma plane (height, size) for 4:2:0."""
    planes = []
    for plane in frame.planes[:1] if subsampled(frame.format.name) else frame.planes:
        rows = np.frombuffer(plane, dtype="<u2").reshape(frame.height, plane.line_size // 2)
        planes.append(rows[:height, :size])
    return np.ascontiguousarray(planes[0] if len(planes) == 1 else np.stack(planes, axis=2), dtype=np.uint16)


def decode_range(path, size: int, fps: float, start: int, stop: int | None,
                 pix_fmt: str, height: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(stored index k, samples uint16 at the codec's depth, as VideoTrack.samples gives them) for
    start <= k < stop (None: to the end).

    Frame k of the track has the timestamp k / fps. Raises GvbError if a frame is not size x
    height (None: size) ``pix_fmt`` or a frame is missing.
    """
    height = size if height is None else height
    import av

    with ebml.open_input(path) as f:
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
                    # the frame's own timestamp (the container's, rounded to its time base)
                    container.seek(round(start / fps / tb), stream=stream, backward=True, any_frame=False)
                for frame in container.decode(stream):
                    if frame.pts is None:
                        raise GvbError("a video frame has no timestamp (damaged file)", path)
                    k = int(round(frame.pts * tb * fps))
                    if expected is None and k > start:
                        raise GvbError(f"cannot seek to stored frame {start} (damaged index?)", path)
                    expected = k + 1
                    if stop is not None and k >= stop:
                        return
                    if k < start:
                        continue
                    if (frame.width, frame.height) != (size, height) or not reads_exactly(frame.format.name, pix_fmt):
                        raise GvbError(f"video frame is {frame.width}x{frame.height} {frame.format.name}, "
                                       f"expected {size}x{height} {pix_fmt}", path)
                    yield k, _samples(frame if frame.format.name == pix_fmt else frame.reformat(format=pix_fmt), size,
                                      height)
            except av.error.FFmpegError as err:
                raise GvbError(f"cannot decode the video track ({err})", path) from None
            if expected is None or (stop is not None and expected < stop):
                raise GvbError(f"the track ends before stored frame {start if stop is None else stop - 1} "
                               "(truncated file)", os.fspath(path))
