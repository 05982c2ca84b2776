"""A packed file as the pipeline sees it: one parse gives the sideband, the attachments and the
track, a ``BlockTrack`` (our own blocks, CodecID ``V_GVB/...``) or a ``VideoTrack`` (a stream
ffmpeg decodes), chosen once from the file's CodecID. Writing is the mirror: one call writes a
coded track (blocks, or a video-only Matroska file) with the sideband and attachments."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from ..errors import GvbError
from .blocktrack import BLOCK_CODEC_PREFIX, BlockTrack, MatroskaFile, guard, write_block_mkv
from .mkv import SIDEBAND_MIME, SIDEBAND_NAME, write_mkv
from .sideband import ARRAYS_MIME, ARRAYS_NAME, parse_header
from .video import VideoTrack


@dataclass(frozen=True)
class GvbFile:
    """A parsed file: ``track``, ``attachments`` (file name -> bytes, the first of a name) and the
    sideband attachment's bytes (None when the file has none)."""

    path: Path
    track: BlockTrack | VideoTrack
    attachments: dict[str, bytes]
    sideband_data: bytes | None

    def sideband_parts(self) -> tuple[bytes, bytes | None]:
        """(the sideband's JSON header, its arrays attachment or None: version 1 has none), not
        yet checked (see sideband.decode_sideband); GvbError for a file without a header."""
        if self.sideband_data is None:
            raise GvbError(f"no {SIDEBAND_NAME} attachment: not a geovideo-bridge file", self.path)
        return self.sideband_data, self.attachments.get(ARRAYS_NAME)


def _parsed(path) -> tuple[MatroskaFile, list]:
    """(the parsed file, its attachments as (name, MIME type, bytes)), the file closed again."""
    with guard(path):
        f = MatroskaFile(path)
        try:
            return f, f.attachments()
        finally:
            f.close()


def open_gvb(path) -> GvbFile:
    """Parse the head of the Matroska file ``path`` once (GvbError, one line naming it, for what is
    not one): its track, its attachments and the sideband among them (by name, else by MIME type)."""
    f, files = _parsed(path)
    data = next((d for n, m, d in files if n == SIDEBAND_NAME), None)
    if data is None:
        data = next((d for n, m, d in files if m == SIDEBAND_MIME), None)
    attachments: dict[str, bytes] = {}
    for name, _, payload in files:
        if name is not None and payload is not None:
            attachments.setdefault(name, payload)
    track = BlockTrack(f) if f.codec_id.startswith(BLOCK_CODEC_PREFIX) else \
        VideoTrack(path, f.codec_id, f.image_size, f.fps, f.image_height)
    return GvbFile(path=Path(path), track=track, attachments=attachments, sideband_data=data)


def read_sideband(path) -> dict:
    """The parsed JSON header of ``path``'s sideband (not checked; version 2 keeps its arrays apart)."""
    return parse_header(open_gvb(path).sideband_parts()[0], path)


def check_track(track: BlockTrack | VideoTrack, codec_id: str, size: int, frames: int, path,
                picture: tuple[int, int] | None = None) -> None:
    """GvbError unless the track is the one a (validated) sideband describes: its codec's CodecID,
    size x size pixels (a video track: ``picture``, its codec's (width, height) for that size, if
    given), and for a block track one block per frame."""
    if track.codec_id != codec_id:
        raise GvbError(f"the track is {track.codec_id}, the sideband's codec writes {codec_id} (damaged file)",
                       path)
    if isinstance(track, BlockTrack):
        info = track.info()
        if (info["width"], info["frames"]) != (size, frames):
            raise GvbError(f"the track holds {info['frames']} {codec_id} blocks of {info['width']}x{info['width']}, "
                           f"the sideband says {frames} {codec_id} frames of {size}x{size} (damaged file)", path)
        return
    width, height = picture or (size, size)
    if (track.size, track.height) != (width, height):
        raise GvbError(f"the video track is {track.size}x{track.height}, the sideband says {frames} frames of "
                       f"{width}x{height} (damaged file)", path)


def write_gvb(out_path, track: Iterable[bytes] | os.PathLike | str, sideband: tuple[bytes, bytes],
              attachments: tuple = (), *, codec_id: str, size: int, fps: float, keyframes: Sequence[bool]) -> None:
    """Write a packed file at ``out_path`` (atomically): the coded ``track`` (one block per stored
    frame, with its ``codec_id`` and ``keyframes`` flags; or a video-only Matroska file, remuxed)
    with the ``sideband`` (JSON header, arrays: sideband.encode_sideband) attached first, as
    gvb-sideband.json and gvb-sideband.bin, and each ``attachments`` entry (file name, MIME type,
    bytes) after them."""
    header, arrays = sideband
    attachments = ((ARRAYS_NAME, ARRAYS_MIME, arrays), *attachments)
    if isinstance(track, (str, os.PathLike)):
        write_mkv(track, header, out_path, attachments)
    else:
        write_block_mkv(out_path, track, codec_id, size, fps, header, keyframes=keyframes,
                        attachments=attachments)


def copy_with_sideband(source, out_path, sideband: tuple[bytes, bytes]) -> None:
    """Write ``out_path`` (atomically) as the block-track file ``source`` with another ``sideband``
    (JSON header, arrays: sideband.encode_sideband): the same blocks, keyframes and attachments."""
    f, files = _parsed(source)
    if not f.codec_id.startswith(BLOCK_CODEC_PREFIX):
        raise GvbError("only a block track's sideband can be replaced", source)
    track = BlockTrack(f)
    info = track.info()
    keys = set(track.keyframes())
    rest = tuple((n, m, d) for n, m, d in files if n not in (SIDEBAND_NAME, ARRAYS_NAME))
    write_gvb(out_path, track.blocks(), sideband, rest, codec_id=track.codec_id, size=track.size,
              fps=track.fps, keyframes=[k in keys for k in range(info["frames"])])
