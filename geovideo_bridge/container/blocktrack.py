"""Matroska files for codecs ffmpeg does not know: one video track of opaque per-frame blocks.

The built-in wavelet coder (and per-frame JPEG 2000 / EXR blocks made by libraries) produce one
``bytes`` block per frame. ffmpeg cannot mux those, so this module writes (and reads) the Matroska
file itself, with a handful of EBML primitives (no ebmlite needed).

Layout of a file written by :func:`write_block_mkv` (every level-1 element of the Segment starts
with a CRC-32 child, as mkvmerge and ffmpeg write them)::

    EBML header         DocType "matroska", DocTypeVersion 4, DocTypeReadVersion 2
    Segment             size patched at the end (8-byte size field)
      SeekHead          Info, Tracks, Tags, Attachments, Cues (rewritten at the end, same length)
      Info              TimestampScale 1e6 (1 ms), MuxingApp/WritingApp, Duration (rewritten at the end)
      Tracks            one TrackEntry: TrackNumber 1, fixed TrackUID, TrackType 1 (video),
                        FlagLacing 0, CodecID, DefaultDuration (ns), Video PixelWidth/PixelHeight
      Tags              GVB_FPS = repr(fps) for the track (the exact frame rate; DefaultDuration
                        is rounded to whole nanoseconds)
      Attachments       AttachedFile gvb-sideband.json (application/json), then the others (the
                        sideband arrays gvb-sideband.bin, textures, ...), each with a fixed FileUID
      Cluster ...       Timestamp + one SimpleBlock per frame; size and CRC patched on close
      Cues              one CuePoint per keyframe: CueTime, CueTrack, CueClusterPosition,
                        CueRelativePosition

Frame ``i`` has the timestamp ``round(i * 1000 / fps)`` ms, so frame indices are recovered from
timestamps (hence 0.001 <= fps <= 1000: distinct millisecond timestamps). A reader seeks with the
Cues: the last CuePoint at or before the wanted frame gives a Cluster; from there it skips whole
Clusters by their headers (reading just their Timestamp) up to the one that holds the frame.

Reading treats the file as untrusted: every problem raises GvbError naming the file; no read is
larger than what the file holds; checksums are verified for every element that is used. The
reader (``MatroskaFile``) parses the head of the files ffmpeg writes (FFV1, HEVC, AV1 tracks) as
well, so every packed file is parsed by it, once (container/track.py).
"""

from __future__ import annotations

import bisect
import math
import os
import struct
import zlib
from array import array
from contextlib import contextmanager
from typing import Iterable, Iterator

from ..atomic import AtomicOutput
from ..errors import GvbError
from . import ebml
from .ebml import (CRC32, DOC_TYPE, DOC_TYPE_READ_VERSION, DOC_TYPE_VERSION, EBML, EBML_MAX_ID_LENGTH,
                   EBML_MAX_SIZE_LENGTH, EBML_READ_VERSION, EBML_VERSION, VOID, Bad, as_float, as_text, as_uint,
                   children, el, element_header, float_el, id_bytes, id_size, master, str_el, uint_el,
                   vint, vsize, vsize8)
from .mkv import SIDEBAND_MIME, SIDEBAND_NAME

# --- Matroska element IDs (RFC 9559) ------------------------------------------------------------
SEGMENT = 0x18538067
SEEK_HEAD, SEEK, SEEK_ID, SEEK_POSITION = 0x114D9B74, 0x4DBB, 0x53AB, 0x53AC
INFO, TIMESTAMP_SCALE, DURATION, MUXING_APP, WRITING_APP = 0x1549A966, 0x2AD7B1, 0x4489, 0x4D80, 0x5741
TRACKS, TRACK_ENTRY, TRACK_NUMBER, TRACK_UID, TRACK_TYPE = 0x1654AE6B, 0xAE, 0xD7, 0x73C5, 0x83
FLAG_LACING, CODEC_ID, DEFAULT_DURATION, CONTENT_ENCODINGS = 0x9C, 0x86, 0x23E383, 0x6D80
VIDEO, PIXEL_WIDTH, PIXEL_HEIGHT = 0xE0, 0xB0, 0xBA
CLUSTER, TIMESTAMP, SIMPLE_BLOCK, BLOCK_GROUP = 0x1F43B675, 0xE7, 0xA3, 0xA0
POSITION, PREV_SIZE, SILENT_TRACKS = 0xA7, 0xAB, 0x5854
CUES, CUE_POINT, CUE_TIME, CUE_TRACK_POSITIONS = 0x1C53BB6B, 0xBB, 0xB3, 0xB7
CUE_TRACK, CUE_CLUSTER_POSITION, CUE_RELATIVE_POSITION = 0xF7, 0xF1, 0xF0
ATTACHMENTS, ATTACHED_FILE = 0x1941A469, 0x61A7
FILE_NAME, FILE_MIME_TYPE, FILE_DATA, FILE_UID = 0x466E, 0x4660, 0x465C, 0x46AE
TAGS, TAG, TARGETS, TARGET_TYPE_VALUE, TAG_TRACK_UID = 0x1254C367, 0x7373, 0x63C0, 0x68CA, 0x63C5
SIMPLE_TAG, TAG_NAME, TAG_STRING = 0x67C8, 0x45A3, 0x4487
CHAPTERS = 0x1043A770

LEVEL1 = {SEEK_HEAD, INFO, TRACKS, TAGS, ATTACHMENTS, CUES, CHAPTERS, CLUSTER, VOID}
LEVEL1_NAMES = {SEEK_HEAD: "SeekHead", INFO: "Info", TRACKS: "Tracks", TAGS: "Tags",
                ATTACHMENTS: "Attachments", CUES: "Cues", CHAPTERS: "Chapters", CLUSTER: "Cluster"}

# --- fixed values ---------------------------------------------------------------------------
APP = "geovideo-bridge"
TRACK_NUM = 1
TRACK_UID_VALUE = 0x4756_4201      # "GVB" 0x01: fixed, so identical input gives identical bytes
FILE_UID_VALUE = 0x4756_4202
FPS_TAG = "GVB_FPS"
TIMESTAMP_SCALE_NS = 1_000_000     # 1 ms
MIN_FPS, MAX_FPS = 1e-3, 1000.0
BLOCK_CODEC_PREFIX = "V_GVB/"       # the CodecIDs of our block tracks
MAX_SIZE = 1 << 20                 # image side; far above anything sane, far below uint overflow
KEYFRAME_CLUSTER_MS = 250          # a keyframe starts a new Cluster after >= 0.25 s of blocks: a GOP
                                   # of 16 at 30 fps reads alone, all-intra tracks pay ~0.1 % in headers
MAX_CLUSTER_MS = 5000              # and every Cluster is shorter than 5 s (int16 relative times)
MAX_CLUSTER_BYTES = 16 << 20       # bounds the memory a reader needs per Cluster (one block may exceed it)
_PEEK = 64                         # bytes read at a Cluster's start to find its Timestamp


# =============================================================================================
# Writing
# =============================================================================================

def _check_args(codec_id, size, fps) -> tuple[str, int, float]:
    if not isinstance(codec_id, str) or not codec_id.startswith("V_") or len(codec_id) > 64 \
            or not all(0x21 <= ord(c) <= 0x7E for c in codec_id):
        raise GvbError(f"bad Matroska CodecID {codec_id!r}: printable ASCII starting with 'V_', "
                       f"at most 64 characters")
    if isinstance(size, bool) or not isinstance(size, int) or not 1 <= size <= MAX_SIZE:
        raise GvbError(f"bad image size {size!r}: an integer from 1 to {MAX_SIZE}")
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise GvbError(f"bad frame rate {fps!r}") from None
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise GvbError(f"bad frame rate {fps!r}: from {MIN_FPS} to {MAX_FPS:g} frames per second "
                       f"(timestamps are whole milliseconds)")
    return codec_id, size, fps


def _ts(index: int, fps: float) -> int:
    """Timestamp (ms) of frame ``index``; strictly increasing in index for fps <= 1000."""
    return round(index * 1000.0 / fps)


def _seek_head(positions: dict[int, int]) -> bytes:
    """SeekHead of fixed length (8-byte SeekPosition), so it can be rewritten in place."""
    seeks = [el(SEEK, el(SEEK_ID, id_bytes(eid)) + uint_el(SEEK_POSITION, pos, 8))
             for eid, pos in positions.items()]
    return master(SEEK_HEAD, *seeks)


def _info(duration_ms: float) -> bytes:
    return master(INFO, uint_el(TIMESTAMP_SCALE, TIMESTAMP_SCALE_NS), str_el(MUXING_APP, APP),
                   str_el(WRITING_APP, APP), float_el(DURATION, duration_ms))


def _tracks(codec_id: str, size: int, fps: float) -> bytes:
    video = el(VIDEO, uint_el(PIXEL_WIDTH, size) + uint_el(PIXEL_HEIGHT, size))
    entry = el(TRACK_ENTRY, b"".join([
        uint_el(TRACK_NUMBER, TRACK_NUM), uint_el(TRACK_UID, TRACK_UID_VALUE),
        uint_el(TRACK_TYPE, 1), uint_el(FLAG_LACING, 0), str_el(CODEC_ID, codec_id),
        uint_el(DEFAULT_DURATION, round(1e9 / fps)), video]))
    return master(TRACKS, entry)


def _tags(fps: float) -> bytes:
    targets = el(TARGETS, uint_el(TARGET_TYPE_VALUE, 50) + uint_el(TAG_TRACK_UID, TRACK_UID_VALUE))
    simple = el(SIMPLE_TAG, str_el(TAG_NAME, FPS_TAG) + str_el(TAG_STRING, repr(fps)))
    return master(TAGS, el(TAG, targets + simple))


def _attachments(data: bytes, extra: tuple = ()) -> bytes:
    """The sideband, then each extra (name, mime, bytes) file, with distinct fixed UIDs."""
    files = [(SIDEBAND_NAME, SIDEBAND_MIME, data), *extra]
    return master(ATTACHMENTS, *(el(ATTACHED_FILE, b"".join([
        str_el(FILE_NAME, name), str_el(FILE_MIME_TYPE, mime),
        el(FILE_DATA, payload), uint_el(FILE_UID, FILE_UID_VALUE + k)]))
        for k, (name, mime, payload) in enumerate(files)))


class _ClusterWriter:
    """Writes Clusters to a seekable file; each one's size and CRC-32 are patched when it closes."""

    def __init__(self, f, seg_data: int):
        self.f, self.seg_data = f, seg_data
        self.open = False
        self.blocks = 0
        self.cue_time = array("Q")   # per keyframe: time, Cluster position, relative block position
        self.cue_cluster = array("Q")
        self.cue_rel = array("Q")

    def start(self, ts: int) -> None:
        f = self.f
        self.pos = f.tell()
        f.write(id_bytes(CLUSTER) + vsize8(0) + el(CRC32, b"\0\0\0\0"))
        self.data = self.pos + 4 + 8
        self.ts, self.bytes, self.blocks, self.crc = ts, 0, 0, 0
        self.open = True
        self._write(uint_el(TIMESTAMP, ts))

    def _write(self, data) -> None:
        self.f.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.bytes += len(data)

    def block(self, ts: int, key: bool, payload) -> None:
        if self.open and self.blocks:
            span = ts - self.ts
            if (key and span >= KEYFRAME_CLUSTER_MS) or span >= MAX_CLUSTER_MS \
                    or self.bytes + len(payload) > MAX_CLUSTER_BYTES:
                self.close()
        if not self.open:
            self.start(ts)
        head = bytes([0x80 | TRACK_NUM]) + struct.pack(">hB", ts - self.ts, 0x80 if key else 0)
        if key:
            self.cue_time.append(ts)
            self.cue_cluster.append(self.pos - self.seg_data)
            self.cue_rel.append(self.f.tell() - self.data)
        self._write(id_bytes(SIMPLE_BLOCK) + vsize(len(head) + len(payload)) + head)
        self._write(payload)
        self.blocks += 1

    def close(self) -> None:
        if not self.open:
            return
        f, end = self.f, self.f.tell()
        f.seek(self.pos + 4)
        f.write(vsize8(end - self.data))
        f.seek(self.data + 2)  # CRC-32 element: ID 0xBF, size 0x84, then 4 bytes
        f.write(struct.pack("<I", self.crc))
        f.seek(end)
        self.open = False

    def cues(self) -> bytes:
        points = []
        for t, c, r in zip(self.cue_time, self.cue_cluster, self.cue_rel):
            pos = uint_el(CUE_TRACK, TRACK_NUM) + uint_el(CUE_CLUSTER_POSITION, c) \
                + uint_el(CUE_RELATIVE_POSITION, r)
            points.append(el(CUE_POINT, uint_el(CUE_TIME, t) + el(CUE_TRACK_POSITIONS, pos)))
        return master(CUES, *points)


def write_block_mkv(out_path, blocks: Iterable[bytes], codec_id: str, size: int, fps: float,
                    sideband: bytes, keyframes: Iterable[bool] | None = None,
                    attachments: tuple = ()) -> None:
    """Write ``blocks`` (one opaque block per frame, in order) as the one video track of a
    Matroska file ``out_path``, with ``sideband`` (the JSON header's bytes) attached as
    ``gvb-sideband.json`` and each ``attachments`` entry (file name, MIME type, bytes) after it.

    ``codec_id`` is the Matroska CodecID (e.g. ``"V_GVB/WAVELET"``), ``size`` the image side
    (PixelWidth = PixelHeight), ``fps`` the frame rate (0.001 to 1000). ``keyframes`` gives one
    flag per block (default: all keyframes); the first block must be a keyframe. The blocks are
    streamed to disk; the output is byte-identical for identical input and appears atomically:
    on any error (including one raised by the ``blocks`` iterator, which propagates unchanged)
    no output and no temporary file is left.
    """
    codec_id, size, fps = _check_args(codec_id, size, fps)
    if not isinstance(sideband, bytes):
        raise TypeError(f"sideband is {type(sideband).__name__}, not bytes")
    out = AtomicOutput(out_path)
    with out as tmp:
        try:
            with open(tmp, "wb") as f:
                _write(f, blocks, keyframes, codec_id, size, fps, sideband, out_path, attachments)
        except OSError as err:
            raise GvbError(f"cannot write: {err.strerror or err}", out_path) from None


_END = object()


def _write(f, blocks, keyframes, codec_id, size, fps, side, out_path, attachments=()) -> None:
    f.write(el(EBML, b"".join([
        uint_el(EBML_VERSION, 1), uint_el(EBML_READ_VERSION, 1), uint_el(EBML_MAX_ID_LENGTH, 4),
        uint_el(EBML_MAX_SIZE_LENGTH, 8), str_el(DOC_TYPE, "matroska"),
        uint_el(DOC_TYPE_VERSION, 4), uint_el(DOC_TYPE_READ_VERSION, 2)])))
    seg_pos = f.tell()
    f.write(id_bytes(SEGMENT) + vsize8(0))
    seg_data = f.tell()
    head_pos = seg_data
    level1 = [(INFO, _info(0.0)), (TRACKS, _tracks(codec_id, size, fps)), (TAGS, _tags(fps)),
              (ATTACHMENTS, _attachments(side, tuple(attachments)))]
    positions = {}
    pos = len(_seek_head({eid: 0 for eid, _ in level1} | {CUES: 0}))
    for eid, data in level1:
        positions[eid] = pos
        pos += len(data)
    f.write(_seek_head(positions | {CUES: 0}))
    for _, data in level1:
        f.write(data)

    clusters = _ClusterWriter(f, seg_data)
    flags = iter(keyframes) if keyframes is not None else None
    n = 0
    for block in blocks:
        if not isinstance(block, (bytes, bytearray, memoryview)):
            raise TypeError(f"block {n} is {type(block).__name__}, not bytes")
        if isinstance(block, memoryview) and (block.format != "B" or not block.c_contiguous):
            block = block.tobytes()  # len() must count bytes
        if flags is None:
            key = True
        else:
            key = next(flags, _END)
            if key is _END:
                raise GvbError(f"fewer keyframe flags than blocks ({n})", out_path)
            key = bool(key)
        if n == 0 and not key:
            raise GvbError("the first block must be a keyframe", out_path)
        clusters.block(_ts(n, fps), key, block)
        n += 1
    if n == 0:
        raise GvbError("no blocks to write", out_path)
    if flags is not None and next(flags, _END) is not _END:
        raise GvbError(f"more keyframe flags than blocks ({n})", out_path)
    clusters.close()

    cues_pos = f.tell() - seg_data
    f.write(clusters.cues())
    end = f.tell()
    f.seek(seg_pos + 4)
    f.write(vsize8(end - seg_data))
    f.seek(head_pos)
    f.write(_seek_head(positions | {CUES: cues_pos}))
    f.seek(seg_data + positions[INFO])
    f.write(_info(n * 1000.0 / fps))  # same length as the placeholder: Duration is always 8 bytes
    f.seek(end)


# =============================================================================================
# Reading (untrusted input)
# =============================================================================================

_SAFETY_NET = True  # guard also maps stray ValueError/IndexError/... to GvbError (never expected)


def _fps_ok(fps: float, what: str) -> float:
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise Bad(f"{what} gives an unsupported frame rate ({fps!r} fps)")
    return fps


class MatroskaFile:
    """A Matroska file (ours or ffmpeg's) opened and its head parsed: EBML header, Segment bounds,
    Info, Tracks (one video track: ``codec_id``, ``image_size``), Tags (``fps``); the Cues and
    the Attachments on demand. ``close`` the file when done; ``opened`` opens it again after."""

    def __init__(self, path):
        self.path = path
        if not os.path.exists(path):
            raise GvbError("no such file", path)
        if not os.path.isfile(path):
            raise GvbError("not a file", path)
        try:
            self.f = ebml.open_input(path)
        except OSError as err:
            raise GvbError(f"cannot read: {err.strerror or err}", path) from None
        try:
            self.size = os.fstat(self.f.fileno()).st_size
            self._cues = None
            self._parse_head()
        except BaseException:
            self.f.close()
            raise

    def close(self) -> None:
        self.f.close()

    @contextmanager
    def opened(self) -> Iterator[MatroskaFile]:
        """The file open for reading inside the block: as it is, or opened again (the same file)."""
        if not self.f.closed:
            yield self
            return
        self.f = ebml.open_input(self.path)
        try:
            if os.fstat(self.f.fileno()).st_size != self.size:
                raise Bad("the file changed while being read")
            yield self
        finally:
            self.f.close()

    def attachments(self) -> list[tuple[str | None, str | None, bytes | None]]:
        """(file name, MIME type, data) of each AttachedFile, in file order; [] without Attachments."""
        if ATTACHMENTS not in self.where:
            return []
        files = []
        for cid, p in children(self.element(self.where[ATTACHMENTS], ATTACHMENTS), "Attachments"):
            if cid == ATTACHED_FILE:
                name = mime = data = None
                for k, q in children(p, "AttachedFile"):
                    if k == FILE_NAME:
                        name = as_text(q, "FileName")
                    elif k == FILE_MIME_TYPE:
                        mime = as_text(q, "FileMimeType")
                    elif k == FILE_DATA:
                        data = q
                files.append((name, mime, data))
        return files

    # --- low level ---
    def read(self, pos: int, n: int) -> bytes:
        if pos < 0 or n < 0 or pos + n > self.size:
            raise Bad("truncated file")
        self.f.seek(pos)
        data = self.f.read(n)
        if len(data) != n:
            raise Bad("truncated file (it changed while being read?)")
        return data

    def header(self, pos: int, end: int, where: str) -> tuple[int, int, int]:
        """(id, size, header length) of the element at file offset pos, inside [.., end)."""
        head = self.read(pos, min(12, end - pos)) if pos < end else b""
        eid, size, hl = id_size(head, 0, len(head), where)
        if pos + hl + size > end:
            parent = "the file" if end == self.size else "its parent"
            raise Bad(f"element 0x{eid:X} in {where} at offset {pos} extends past the end of "
                       f"{parent} ({size} bytes; truncated or damaged)")
        return eid, size, hl

    def level1(self, pos: int) -> tuple[int, int, int]:
        """(id, data start, end) of the Segment child at file offset pos."""
        eid, size, hl = self.header(pos, self.seg_end, "Segment")
        if eid not in LEVEL1:
            raise Bad(f"unexpected element 0x{eid:X} at offset {pos} (damaged file)")
        return eid, pos + hl, pos + hl + size

    def element(self, seg_pos: int, want: int) -> bytes:
        """Payload of the level-1 element ``want`` at Segment position seg_pos."""
        eid, start, end = self.level1(self.seg_data + seg_pos)
        if eid != want:
            raise Bad(f"no {LEVEL1_NAMES[want]} where the SeekHead says (damaged file)")
        return self.read(start, end - start)

    # --- structure ---
    def _parse_head(self) -> None:
        if self.size == 0:
            raise Bad("empty file")
        if self.read(0, min(4, self.size)) != id_bytes(EBML):
            raise Bad("not a Matroska file (no EBML header)")
        eid, size, hl = self.header(0, self.size, "file")
        if eid != EBML:
            raise Bad("not a Matroska file (no EBML header)")
        doctype, read_version, doc_read_version = None, 1, 1
        for cid, p in children(self.read(hl, size), "EBML header"):
            if cid == DOC_TYPE:
                doctype = as_text(p, "DocType")
            elif cid == EBML_READ_VERSION:
                read_version = as_uint(p, "EBMLReadVersion")
            elif cid == DOC_TYPE_READ_VERSION:
                doc_read_version = as_uint(p, "DocTypeReadVersion")
        if doctype is None:
            raise Bad("not a Matroska file (no DocType in the EBML header)")
        if doctype != "matroska":
            raise Bad(f"not a Matroska file (DocType {doctype[:40]!r})")
        if read_version != 1 or not 1 <= doc_read_version <= 4:
            raise Bad(f"unsupported EBML/Matroska version ({read_version}/{doc_read_version})")
        pos = hl + size
        eid, size, hl = self.header(pos, self.size, "file") if pos < self.size else (None, 0, 0)
        if eid != SEGMENT:
            raise Bad("no Matroska Segment after the EBML header")
        self.seg_data, self.seg_end = pos + hl, pos + hl + size
        if self.seg_end != self.size:
            raise Bad(f"unexpected data after the Segment ({self.size - self.seg_end} bytes)")

        found: dict[int, int] = {}   # level-1 id -> Segment position, up to the first Cluster
        pos = self.seg_data
        while True:
            if pos >= self.seg_end:
                raise Bad("no Cluster (no blocks)")
            eid, start, end = self.level1(pos)
            if eid == CLUSTER:
                self.first_cluster = pos
                break
            if eid != VOID:
                found.setdefault(eid, pos - self.seg_data)
            pos = end
        self.seek: dict[int, int] = {}
        if SEEK_HEAD in found:
            self._parse_seek_head(self.element(found[SEEK_HEAD], SEEK_HEAD))
        self.where = {**self.seek, **found}
        if INFO not in found or TRACKS not in found:
            raise Bad("no Info or no Tracks before the first Cluster: not a geovideo-bridge file")
        self._parse_info(self.element(found[INFO], INFO))
        self._parse_tracks(self.element(found[TRACKS], TRACKS))
        fps = None
        if TAGS in self.where:
            fps = self._parse_tags(self.element(self.where[TAGS], TAGS))
        if fps is None:
            if not self.default_duration:
                raise Bad("the frame rate is unknown (no GVB_FPS tag, no DefaultDuration)")
            fps = _fps_ok(1e9 / self.default_duration, "DefaultDuration")
        self.fps = fps

    def _parse_seek_head(self, data: bytes) -> None:
        for cid, p in children(data, "SeekHead"):
            if cid != SEEK:
                continue
            sid = spos = None
            for k, q in children(p, "Seek"):
                if k == SEEK_ID:
                    sid = as_uint(q, "SeekID")
                elif k == SEEK_POSITION:
                    spos = as_uint(q, "SeekPosition")
            if sid in LEVEL1_NAMES and spos is not None:
                if self.seg_data + spos >= self.seg_end:
                    raise Bad("SeekHead points past the end of the Segment (damaged file)")
                self.seek.setdefault(sid, spos)

    def _parse_info(self, data: bytes) -> None:
        scale, self.duration = TIMESTAMP_SCALE_NS, None
        for cid, p in children(data, "Info"):
            if cid == TIMESTAMP_SCALE:
                scale = as_uint(p, "TimestampScale")
            elif cid == DURATION:
                self.duration = as_float(p, "Duration")
                if not (math.isfinite(self.duration) and self.duration >= 0):
                    raise Bad("bad Duration")
        if scale != TIMESTAMP_SCALE_NS:
            raise Bad(f"unsupported TimestampScale {scale} (expected {TIMESTAMP_SCALE_NS})")

    def _parse_tracks(self, data: bytes) -> None:
        entries = [p for cid, p in children(data, "Tracks") if cid == TRACK_ENTRY]
        if len(entries) != 1:
            raise Bad(f"expected one track, found {len(entries)}")
        number = track_type = codec = width = height = None
        self.track_uid = self.default_duration = None
        for cid, p in children(entries[0], "TrackEntry"):
            if cid == TRACK_NUMBER:
                number = as_uint(p, "TrackNumber")
            elif cid == TRACK_UID:
                self.track_uid = as_uint(p, "TrackUID")
            elif cid == TRACK_TYPE:
                track_type = as_uint(p, "TrackType")
            elif cid == CODEC_ID:
                codec = as_text(p, "CodecID")
            elif cid == DEFAULT_DURATION:
                self.default_duration = as_uint(p, "DefaultDuration")
            elif cid == CONTENT_ENCODINGS:
                raise Bad("the track uses ContentEncodings (compression/encryption): not supported")
            elif cid == VIDEO:
                for k, q in children(p, "Video"):
                    if k == PIXEL_WIDTH:
                        width = as_uint(q, "PixelWidth")
                    elif k == PIXEL_HEIGHT:
                        height = as_uint(q, "PixelHeight")
        if not number:
            raise Bad("the track has no TrackNumber")
        if track_type != 1:
            raise Bad(f"the track is not a video track (TrackType {track_type})")
        if not codec:
            raise Bad("the track has no CodecID")
        # a video track may hold a codec's own non-square layout (coding/tiled.py); blocks are square
        if not width or not height or max(width, height) > MAX_SIZE or \
                (codec.startswith(BLOCK_CODEC_PREFIX) and width != height):
            raise Bad(f"the track is not a square image of a supported size ({width} x {height})")
        self.track_number, self.codec_id, self.image_size, self.image_height = number, codec, width, height

    def _parse_tags(self, data: bytes) -> float | None:
        for cid, p in children(data, "Tags"):
            if cid != TAG:
                continue
            for k, q in children(p, "Tag"):
                if k != SIMPLE_TAG:
                    continue
                name = value = None
                for j, r in children(q, "SimpleTag"):
                    if j == TAG_NAME:
                        name = as_text(r, "TagName")
                    elif j == TAG_STRING:
                        value = as_text(r, "TagString")
                if name == FPS_TAG and value is not None:
                    try:
                        fps = float(value)
                    except ValueError:
                        raise Bad(f"bad {FPS_TAG} tag {value[:40]!r}") from None
                    return _fps_ok(fps, f"the {FPS_TAG} tag")
        return None

    # --- timestamps and Cues ---
    def index(self, ts: int) -> int:
        """Frame index of a block timestamp (ms); it must fall exactly on a frame."""
        i = round(ts * self.fps / 1000.0)
        if i < 0 or _ts(i, self.fps) != ts:
            raise Bad(f"a block timestamp ({ts} ms) is not on a frame at {self.fps!r} fps (damaged file)")
        return i

    def cues(self) -> tuple[list[int], list[int]]:
        """(times, Cluster file offsets) of the CuePoints for the track, sorted; empty without Cues."""
        if self._cues is None:
            times: list[int] = []
            offsets: list[int] = []
            if CUES in self.where:
                for cid, p in children(self.element(self.where[CUES], CUES), "Cues"):
                    if cid != CUE_POINT:
                        continue
                    t = cluster = None
                    for k, q in children(p, "CuePoint"):
                        if k == CUE_TIME:
                            t = as_uint(q, "CueTime")
                        elif k == CUE_TRACK_POSITIONS:
                            track = c = None
                            for j, r in children(q, "CueTrackPositions"):
                                if j == CUE_TRACK:
                                    track = as_uint(r, "CueTrack")
                                elif j == CUE_CLUSTER_POSITION:
                                    c = as_uint(r, "CueClusterPosition")
                            if track == self.track_number and c is not None:
                                cluster = c
                    if t is None or cluster is None:
                        continue
                    offset = self.seg_data + cluster
                    if offset < self.first_cluster or offset >= self.seg_end:
                        raise Bad("a CuePoint points outside the Clusters (damaged file)")
                    if times and (t < times[-1] or offset < offsets[-1]):
                        raise Bad("CuePoints out of order (damaged file)")
                    times.append(t)
                    offsets.append(offset)
            self._cues = (times, offsets)
        return self._cues

    def keyframe_cluster(self, ts: int) -> int:
        """File offset of the Cluster of the last CuePoint at or before ts (or the first Cluster)."""
        times, offsets = self.cues()
        k = bisect.bisect_right(times, ts) - 1
        return offsets[k] if k >= 0 else self.first_cluster

    # --- Clusters ---
    def clusters(self, pos: int) -> Iterator[tuple[int, int, int]]:
        """(offset, data start, end) of each Cluster from file offset pos to the Segment's end."""
        first = True
        while pos < self.seg_end:
            eid, start, end = self.level1(pos)
            if first and eid != CLUSTER:
                raise Bad(f"no Cluster at offset {pos} where the Cues point (damaged file)")
            first = False
            if eid == CLUSTER:
                yield pos, start, end
            pos = end

    def peek_timestamp(self, start: int, end: int) -> int | None:
        """The Cluster's Timestamp from its first bytes (unverified: only a hint), or None."""
        head = self.read(start, min(_PEEK, end - start))
        i = 0
        try:
            while i < len(head):
                eid, size, hl = element_header(head, i, len(head), "Cluster")
                if eid == TIMESTAMP:
                    return as_uint(head[i + hl:i + hl + size], "Timestamp")
                if eid not in (CRC32, VOID):
                    return None
                i += hl + size
        except Bad:
            return None
        return None

    def blocks(self, start: int, end: int) -> Iterator[tuple[int, bytes, bool]]:
        """(timestamp, payload, keyframe) of each SimpleBlock of the Cluster (checksum verified first)."""
        items = list(children(self.read(start, end - start), f"Cluster at offset {start}"))
        cluster_ts = None
        for cid, p in items:
            if cid == TIMESTAMP:
                if cluster_ts is not None:
                    raise Bad(f"two Timestamps in the Cluster at offset {start}")
                cluster_ts = as_uint(p, "Cluster Timestamp")
            elif cid == SIMPLE_BLOCK:
                if cluster_ts is None:
                    raise Bad(f"a block before the Cluster Timestamp at offset {start}")
                raw, n = vint(p, 0, len(p), 8, "block track number")
                track = raw & ((1 << (7 * n)) - 1)
                if track != self.track_number:
                    raise Bad(f"a block for track {track}, not the video track {self.track_number}")
                if len(p) < n + 3:
                    raise Bad(f"truncated block header in the Cluster at offset {start}")
                rel, flags = struct.unpack_from(">hB", p, n)
                if flags & 0x06:
                    raise Bad("laced blocks are not supported")
                ts = cluster_ts + rel
                if ts < 0:
                    raise Bad(f"a negative block timestamp in the Cluster at offset {start}")
                yield ts, p[n + 3:], bool(flags & 0x80)
            elif cid == BLOCK_GROUP:
                raise Bad("BlockGroups are not supported (only SimpleBlocks)")
            elif cid not in (POSITION, PREV_SIZE, SILENT_TRACKS):
                raise Bad(f"unexpected element 0x{cid:X} in the Cluster at offset {start}")

    def expected_blocks(self) -> int | None:
        return None if self.duration is None else round(self.duration * self.fps / 1000.0)


def guard(path):
    """Context turning Bad (and read errors) into GvbError naming ``path``."""
    class _G:
        def __enter__(self):
            return self

        def __exit__(self, tp, err, tb):
            if tp is None or not issubclass(tp, Exception) or issubclass(tp, GvbError):
                return False
            if issubclass(tp, Bad):
                raise GvbError(str(err), path) from None
            if issubclass(tp, OSError):
                raise GvbError(f"cannot read: {err.strerror or err}", path) from None
            if _SAFETY_NET and issubclass(tp, (ValueError, IndexError, struct.error, OverflowError, MemoryError)):
                # defence in depth: the parser checks everything it reads, so this is not expected
                raise GvbError(f"malformed Matroska file ({tp.__name__})", path) from None
            return False
    return _G()


def read_blocks(path, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, bytes]]:
    """``(frame index, block bytes)`` for the blocks ``start`` <= index < ``stop`` of a file written
    by :func:`write_block_mkv`, in stored order. Uses the Cues to jump near ``start``, so a short
    range anywhere reads little of the file. Checksums are verified for every Cluster read; a
    damaged or malformed file raises GvbError (when iterated; the file is opened lazily)."""
    _check_span(start, stop)
    return _read_blocks(path, start, stop)


def _check_span(start, stop) -> None:
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"start must be a non-negative int, not {start!r}")
    if stop is not None and (isinstance(stop, bool) or not isinstance(stop, int) or stop < 0):
        raise ValueError(f"stop must be None or a non-negative int, not {stop!r}")


def _read_blocks(path, start: int, stop: int | None) -> Iterator[tuple[int, bytes]]:
    with guard(path):
        r = MatroskaFile(path)
    try:
        yield from _blocks(r, start, stop)
    finally:
        r.close()


def _blocks(r: MatroskaFile, start: int, stop: int | None) -> Iterator[tuple[int, bytes]]:
    with guard(r.path), r.opened():
        if stop is not None and stop <= start:
            return
        if start == 0:
            pos, expected = r.first_cluster, 0
        else:
            t = _ts(start, r.fps)
            pos, expected = r.keyframe_cluster(t), None
            for cpos, cstart, cend in r.clusters(pos):   # skip whole Clusters by their headers
                if cpos == pos:
                    continue
                ts = r.peek_timestamp(cstart, cend)
                if ts is None or ts > t:
                    break
                pos = cpos
            if pos == r.first_cluster:
                expected = 0
        last = -1
        for _, cstart, cend in r.clusters(pos):
            for ts, payload, _key in r.blocks(cstart, cend):
                i = r.index(ts)
                if expected is None and i > start:
                    raise Bad(f"block {start} is not where the Cues say (damaged file)")
                if expected is not None and i != expected:
                    raise Bad(f"blocks missing or out of order at frame {expected} (damaged file)")
                expected = last = i
                expected += 1
                if stop is not None and i >= stop:
                    return
                if i >= start:
                    yield i, payload
        want = r.expected_blocks()   # all Clusters up to the Segment's end were read
        if want is not None and last + 1 != want:
            raise Bad(f"the file has {last + 1} blocks, its Duration says {want} (damaged file)")


def block_track_info(path) -> dict:
    """``{"codec_id", "size", "n_blocks", "fps", "keyframes"}`` of a file written by
    :func:`write_block_mkv`; ``keyframes`` lists the frame indices of the CuePoints. Reads the
    header, the Cues and the last Cluster only."""
    with guard(path):
        r = MatroskaFile(path)
    try:
        return _track_info(r)
    finally:
        r.close()


def _track_info(r: MatroskaFile) -> dict:
    with guard(r.path), r.opened():
        times, offsets = r.cues()
        keyframes = [r.index(t) for t in times]
        last = None
        for c in r.clusters(offsets[-1] if offsets else r.first_cluster):
            last = c
        n = 0
        expected = None
        for ts, _payload, _key in r.blocks(last[1], last[2]):
            i = r.index(ts)
            if expected is not None and i != expected:
                raise Bad(f"blocks missing or out of order at frame {expected} (damaged file)")
            expected = i + 1
            n = i + 1
        want = r.expected_blocks()
        if want is not None and n != want:
            raise Bad(f"the file has {n} blocks, its Duration says {want} (damaged file)")
        if keyframes and keyframes[-1] >= n:
            raise Bad("a CuePoint points past the last block (damaged file)")
        return {"codec_id": r.codec_id, "size": r.image_size, "n_blocks": n, "fps": r.fps, "keyframes": keyframes}


class BlockTrack:
    """The block track of a parsed file (its one video track of opaque per-frame blocks): blocks
    read through the Cues, the file opened again for each read."""

    def __init__(self, file: MatroskaFile):
        self.file = file
        self.codec_id, self.size, self.fps = file.codec_id, file.image_size, file.fps
        self._read: dict | None = None  # _track_info's, read once

    def _track(self) -> dict:
        if self._read is None:
            self._read = _track_info(self.file)
        return self._read

    def blocks(self, first: int = 0, stop: int | None = None) -> Iterator[bytes]:
        """The blocks of stored frames first <= k < stop (None: to the end), in stored order."""
        _check_span(first, stop)
        return (payload for _, payload in _blocks(self.file, first, stop))

    def keyframes(self) -> list[int]:
        """The stored indices of the keyframes (the Cues' points)."""
        return list(self._track()["keyframes"])

    def info(self) -> dict:
        """``{"codec", "width", "height", "frames", "pix_fmt", "fps"}`` (as for a video track;
        pix_fmt None), from the Cues and the last Cluster, read once."""
        t = self._track()
        return {"codec": t["codec_id"], "width": t["size"], "height": t["size"], "frames": t["n_blocks"],
                "pix_fmt": None, "fps": t["fps"]}
