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
      Attachments       AttachedFile gvb-sideband.json, application/json, fixed FileUID
      Cluster ...       Timestamp + one SimpleBlock per frame; size and CRC patched on close
      Cues              one CuePoint per keyframe: CueTime, CueTrack, CueClusterPosition,
                        CueRelativePosition

Frame ``i`` has the timestamp ``round(i * 1000 / fps)`` ms, so frame indices are recovered from
timestamps (hence 0.001 <= fps <= 1000: distinct millisecond timestamps). A reader seeks with the
Cues: the last CuePoint at or before the wanted frame gives a Cluster; from there it skips whole
Clusters by their headers (reading just their Timestamp) up to the one that holds the frame.

Reading treats the file as untrusted: every problem raises GvbError naming the file; no read is
larger than what the file holds; checksums are verified for every element that is used.
"""

from __future__ import annotations

import bisect
import math
import os
import struct
import zlib
from array import array
from typing import Iterable, Iterator

from ..atomic import AtomicOutput
from ..errors import GvbError
from .mkv import SIDEBAND_MIME, SIDEBAND_NAME, parse_sideband, sideband_bytes

# --- element IDs (Matroska / EBML, RFC 8794 and RFC 9559) -------------------------------------
EBML = 0x1A45DFA3
EBML_VERSION, EBML_READ_VERSION = 0x4286, 0x42F7
EBML_MAX_ID_LENGTH, EBML_MAX_SIZE_LENGTH = 0x42F2, 0x42F3
DOC_TYPE, DOC_TYPE_VERSION, DOC_TYPE_READ_VERSION = 0x4282, 0x4287, 0x4285
VOID, CRC32 = 0xEC, 0xBF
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
MAX_SIZE = 1 << 20                 # image side; far above anything sane, far below uint overflow
KEYFRAME_CLUSTER_MS = 250          # a keyframe starts a new Cluster after >= 0.25 s of blocks: a GOP
                                   # of 16 at 30 fps reads alone, all-intra tracks pay ~0.1 % in headers
MAX_CLUSTER_MS = 5000              # and every Cluster is shorter than 5 s (int16 relative times)
MAX_CLUSTER_BYTES = 16 << 20       # bounds the memory a reader needs per Cluster (one block may exceed it)
MAX_TEXT = 4096                    # longest string element read (DocType, CodecID, names...)
_PEEK = 64                         # bytes read at a Cluster's start to find its Timestamp


# =============================================================================================
# EBML encoding
# =============================================================================================

def _id_bytes(eid: int) -> bytes:
    return eid.to_bytes((eid.bit_length() + 7) // 8, "big")


def _size(n: int) -> bytes:
    """Shortest EBML size field for n (the all-ones value of a length is reserved for 'unknown')."""
    for length in range(1, 9):
        if n < (1 << (7 * length)) - 1:
            return ((1 << (7 * length)) | n).to_bytes(length, "big")
    raise ValueError("element too large for EBML")


def _size8(n: int) -> bytes:
    """8-byte size field: for sizes patched in place after the content is written."""
    return ((1 << 56) | n).to_bytes(8, "big")


def _el(eid: int, payload: bytes) -> bytes:
    return _id_bytes(eid) + _size(len(payload)) + payload


def _uint_el(eid: int, value: int, width: int | None = None) -> bytes:
    width = width or max(1, (value.bit_length() + 7) // 8)
    return _el(eid, value.to_bytes(width, "big"))


def _float_el(eid: int, value: float) -> bytes:
    return _el(eid, struct.pack(">d", value))


def _str_el(eid: int, text: str) -> bytes:
    return _el(eid, text.encode("utf-8"))


def _crc_el(data: bytes) -> bytes:
    return _el(CRC32, struct.pack("<I", zlib.crc32(data)))


def _master(eid: int, *children: bytes) -> bytes:
    """A level-1 master element whose first child is the CRC-32 of the other children."""
    body = b"".join(children)
    return _el(eid, _crc_el(body) + body)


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
    seeks = [_el(SEEK, _el(SEEK_ID, _id_bytes(eid)) + _uint_el(SEEK_POSITION, pos, 8))
             for eid, pos in positions.items()]
    return _master(SEEK_HEAD, *seeks)


def _info(duration_ms: float) -> bytes:
    return _master(INFO, _uint_el(TIMESTAMP_SCALE, TIMESTAMP_SCALE_NS), _str_el(MUXING_APP, APP),
                   _str_el(WRITING_APP, APP), _float_el(DURATION, duration_ms))


def _tracks(codec_id: str, size: int, fps: float) -> bytes:
    video = _el(VIDEO, _uint_el(PIXEL_WIDTH, size) + _uint_el(PIXEL_HEIGHT, size))
    entry = _el(TRACK_ENTRY, b"".join([
        _uint_el(TRACK_NUMBER, TRACK_NUM), _uint_el(TRACK_UID, TRACK_UID_VALUE),
        _uint_el(TRACK_TYPE, 1), _uint_el(FLAG_LACING, 0), _str_el(CODEC_ID, codec_id),
        _uint_el(DEFAULT_DURATION, round(1e9 / fps)), video]))
    return _master(TRACKS, entry)


def _tags(fps: float) -> bytes:
    targets = _el(TARGETS, _uint_el(TARGET_TYPE_VALUE, 50) + _uint_el(TAG_TRACK_UID, TRACK_UID_VALUE))
    simple = _el(SIMPLE_TAG, _str_el(TAG_NAME, FPS_TAG) + _str_el(TAG_STRING, repr(fps)))
    return _master(TAGS, _el(TAG, targets + simple))


def _attachments(data: bytes, extra: tuple = ()) -> bytes:
    """The sideband, then each extra (name, mime, bytes) file, with distinct fixed UIDs."""
    files = [(SIDEBAND_NAME, SIDEBAND_MIME, data), *extra]
    return _master(ATTACHMENTS, *(_el(ATTACHED_FILE, b"".join([
        _str_el(FILE_NAME, name), _str_el(FILE_MIME_TYPE, mime),
        _el(FILE_DATA, payload), _uint_el(FILE_UID, FILE_UID_VALUE + k)]))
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
        f.write(_id_bytes(CLUSTER) + _size8(0) + _el(CRC32, b"\0\0\0\0"))
        self.data = self.pos + 4 + 8
        self.ts, self.bytes, self.blocks, self.crc = ts, 0, 0, 0
        self.open = True
        self._write(_uint_el(TIMESTAMP, ts))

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
        self._write(_id_bytes(SIMPLE_BLOCK) + _size(len(head) + len(payload)) + head)
        self._write(payload)
        self.blocks += 1

    def close(self) -> None:
        if not self.open:
            return
        f, end = self.f, self.f.tell()
        f.seek(self.pos + 4)
        f.write(_size8(end - self.data))
        f.seek(self.data + 2)  # CRC-32 element: ID 0xBF, size 0x84, then 4 bytes
        f.write(struct.pack("<I", self.crc))
        f.seek(end)
        self.open = False

    def cues(self) -> bytes:
        points = []
        for t, c, r in zip(self.cue_time, self.cue_cluster, self.cue_rel):
            pos = _uint_el(CUE_TRACK, TRACK_NUM) + _uint_el(CUE_CLUSTER_POSITION, c) \
                + _uint_el(CUE_RELATIVE_POSITION, r)
            points.append(_el(CUE_POINT, _uint_el(CUE_TIME, t) + _el(CUE_TRACK_POSITIONS, pos)))
        return _master(CUES, *points)


def write_block_mkv(out_path, blocks: Iterable[bytes], codec_id: str, size: int, fps: float,
                    sideband: dict, keyframes: Iterable[bool] | None = None,
                    attachments: tuple = ()) -> None:
    """Write ``blocks`` (one opaque block per frame, in order) as the one video track of a
    Matroska file ``out_path``, with ``sideband`` attached as ``gvb-sideband.json`` and each
    ``attachments`` entry (file name, MIME type, bytes) after it.

    ``codec_id`` is the Matroska CodecID (e.g. ``"V_GVB/WAVELET"``), ``size`` the image side
    (PixelWidth = PixelHeight), ``fps`` the frame rate (0.001 to 1000). ``keyframes`` gives one
    flag per block (default: all keyframes); the first block must be a keyframe. The blocks are
    streamed to disk; the output is byte-identical for identical input and appears atomically:
    on any error (including one raised by the ``blocks`` iterator, which propagates unchanged)
    no output and no temporary file is left.
    """
    codec_id, size, fps = _check_args(codec_id, size, fps)
    side = sideband_bytes(sideband)
    out = AtomicOutput(out_path)
    with out as tmp:
        try:
            with open(tmp, "wb") as f:
                _write(f, blocks, keyframes, codec_id, size, fps, side, out_path, attachments)
        except OSError as err:
            raise GvbError(f"cannot write: {err.strerror or err}", out_path) from None


_END = object()


def _write(f, blocks, keyframes, codec_id, size, fps, side, out_path, attachments=()) -> None:
    f.write(_el(EBML, b"".join([
        _uint_el(EBML_VERSION, 1), _uint_el(EBML_READ_VERSION, 1), _uint_el(EBML_MAX_ID_LENGTH, 4),
        _uint_el(EBML_MAX_SIZE_LENGTH, 8), _str_el(DOC_TYPE, "matroska"),
        _uint_el(DOC_TYPE_VERSION, 4), _uint_el(DOC_TYPE_READ_VERSION, 2)])))
    seg_pos = f.tell()
    f.write(_id_bytes(SEGMENT) + _size8(0))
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
    f.write(_size8(end - seg_data))
    f.seek(head_pos)
    f.write(_seek_head(positions | {CUES: cues_pos}))
    f.seek(seg_data + positions[INFO])
    f.write(_info(n * 1000.0 / fps))  # same length as the placeholder: Duration is always 8 bytes
    f.seek(end)


# =============================================================================================
# Reading (untrusted input)
# =============================================================================================

_SAFETY_NET = True  # _guard also maps stray ValueError/IndexError/... to GvbError (never expected)


class _Bad(Exception):
    """A malformed file; turned into GvbError(message, path) at the public functions."""


def _open_input(path):
    """The one place the reader opens files (tests wrap it to count the bytes read)."""
    return open(path, "rb")


def _vint(b, i: int, end: int, maxlen: int, what: str) -> tuple[int, int]:
    """(raw value with the length marker, length) of the EBML variable-length integer at b[i]."""
    if i >= end:
        raise _Bad(f"truncated {what}")
    first = b[i]
    if first == 0:
        raise _Bad(f"invalid {what} (a zero byte where an EBML number starts)")
    length = 9 - first.bit_length()
    if length > maxlen:
        raise _Bad(f"invalid {what} (longer than {maxlen} bytes)")
    if i + length > end:
        raise _Bad(f"truncated {what}")
    return int.from_bytes(b[i:i + length], "big"), length


def _id_size(b, i: int, end: int, where: str) -> tuple[int, int, int]:
    """(id, size, header length) of the element header at b[i] (a known size)."""
    eid, n = _vint(b, i, end, 4, f"element ID in {where}")
    raw, m = _vint(b, i + n, end, 8, f"element size in {where}")
    size = raw & ((1 << (7 * m)) - 1)
    if size == (1 << (7 * m)) - 1:
        raise _Bad(f"element 0x{eid:X} in {where} has an unknown size (not supported)")
    return eid, size, n + m


def _header(b, i: int, end: int, where: str) -> tuple[int, int, int]:
    """(id, size, header length) of the element at b[i]; its data must fit before ``end``."""
    eid, size, hl = _id_size(b, i, end, where)
    if i + hl + size > end:
        raise _Bad(f"element 0x{eid:X} in {where} extends past the end of its parent "
                   f"({size} bytes; truncated or damaged)")
    return eid, size, hl


def _children(data: bytes, where: str) -> Iterator[tuple[int, bytes]]:
    """(id, payload) of each child of a master element's payload; checks a leading CRC-32."""
    i, end, first = 0, len(data), True
    while i < end:
        eid, size, hl = _header(data, i, end, where)
        payload = data[i + hl:i + hl + size]
        if eid == CRC32:
            if not first:
                raise _Bad(f"misplaced CRC-32 in {where}")
            if size != 4:
                raise _Bad(f"bad CRC-32 element in {where}")
            if zlib.crc32(data[i + hl + size:]) != struct.unpack("<I", payload)[0]:
                raise _Bad(f"checksum mismatch in {where} (damaged file)")
        elif eid != VOID:
            yield eid, payload
        first = False
        i += hl + size


def _uint(p: bytes, what: str) -> int:
    if len(p) > 8:
        raise _Bad(f"bad {what} (an integer of {len(p)} bytes)")
    return int.from_bytes(p, "big")


def _float(p: bytes, what: str) -> float:
    if len(p) == 0:
        return 0.0
    if len(p) not in (4, 8):
        raise _Bad(f"bad {what} (a float of {len(p)} bytes)")
    return struct.unpack(">f" if len(p) == 4 else ">d", p)[0]


def _text(p: bytes, what: str) -> str:
    if len(p) > MAX_TEXT:
        raise _Bad(f"bad {what} (a string of {len(p)} bytes)")
    try:
        return p.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise _Bad(f"bad {what} (not UTF-8)") from None


def _fps_ok(fps: float, what: str) -> float:
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise _Bad(f"{what} gives an unsupported frame rate ({fps!r} fps)")
    return fps


class _Reader:
    """An open file: EBML header, Segment bounds, Info, Tracks and Tags parsed; Cues on demand."""

    def __init__(self, path):
        self.path = path
        if not os.path.exists(path):
            raise GvbError("no such file", path)
        if not os.path.isfile(path):
            raise GvbError("not a file", path)
        try:
            self.f = _open_input(path)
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

    # --- low level ---
    def read(self, pos: int, n: int) -> bytes:
        if pos < 0 or n < 0 or pos + n > self.size:
            raise _Bad("truncated file")
        self.f.seek(pos)
        data = self.f.read(n)
        if len(data) != n:
            raise _Bad("truncated file (it changed while being read?)")
        return data

    def header(self, pos: int, end: int, where: str) -> tuple[int, int, int]:
        """(id, size, header length) of the element at file offset pos, inside [.., end)."""
        head = self.read(pos, min(12, end - pos)) if pos < end else b""
        eid, size, hl = _id_size(head, 0, len(head), where)
        if pos + hl + size > end:
            parent = "the file" if end == self.size else "its parent"
            raise _Bad(f"element 0x{eid:X} in {where} at offset {pos} extends past the end of "
                       f"{parent} ({size} bytes; truncated or damaged)")
        return eid, size, hl

    def level1(self, pos: int) -> tuple[int, int, int]:
        """(id, data start, end) of the Segment child at file offset pos."""
        eid, size, hl = self.header(pos, self.seg_end, "Segment")
        if eid not in LEVEL1:
            raise _Bad(f"unexpected element 0x{eid:X} at offset {pos} (damaged file)")
        return eid, pos + hl, pos + hl + size

    def element(self, seg_pos: int, want: int) -> bytes:
        """Payload of the level-1 element ``want`` at Segment position seg_pos."""
        eid, start, end = self.level1(self.seg_data + seg_pos)
        if eid != want:
            raise _Bad(f"no {LEVEL1_NAMES[want]} where the SeekHead says (damaged file)")
        return self.read(start, end - start)

    # --- structure ---
    def _parse_head(self) -> None:
        if self.size == 0:
            raise _Bad("empty file")
        eid, size, hl = self.header(0, self.size, "file")
        if eid != EBML:
            raise _Bad("not a Matroska file (no EBML header)")
        doctype, read_version, doc_read_version = None, 1, 1
        for cid, p in _children(self.read(hl, size), "EBML header"):
            if cid == DOC_TYPE:
                doctype = _text(p, "DocType")
            elif cid == EBML_READ_VERSION:
                read_version = _uint(p, "EBMLReadVersion")
            elif cid == DOC_TYPE_READ_VERSION:
                doc_read_version = _uint(p, "DocTypeReadVersion")
        if doctype is None:
            raise _Bad("not a Matroska file (no DocType in the EBML header)")
        if doctype != "matroska":
            raise _Bad(f"not a Matroska file (DocType {doctype[:40]!r})")
        if read_version != 1 or not 1 <= doc_read_version <= 4:
            raise _Bad(f"unsupported EBML/Matroska version ({read_version}/{doc_read_version})")
        pos = hl + size
        eid, size, hl = self.header(pos, self.size, "file") if pos < self.size else (None, 0, 0)
        if eid != SEGMENT:
            raise _Bad("no Matroska Segment after the EBML header")
        self.seg_data, self.seg_end = pos + hl, pos + hl + size
        if self.seg_end != self.size:
            raise _Bad(f"unexpected data after the Segment ({self.size - self.seg_end} bytes)")

        found: dict[int, int] = {}   # level-1 id -> Segment position, up to the first Cluster
        pos = self.seg_data
        while True:
            if pos >= self.seg_end:
                raise _Bad("no Cluster (no blocks)")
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
            raise _Bad("no Info or no Tracks before the first Cluster: not a geovideo-bridge block file")
        self._parse_info(self.element(found[INFO], INFO))
        self._parse_tracks(self.element(found[TRACKS], TRACKS))
        fps = None
        if TAGS in self.where:
            fps = self._parse_tags(self.element(self.where[TAGS], TAGS))
        if fps is None:
            if not self.default_duration:
                raise _Bad("the frame rate is unknown (no GVB_FPS tag, no DefaultDuration)")
            fps = _fps_ok(1e9 / self.default_duration, "DefaultDuration")
        self.fps = fps

    def _parse_seek_head(self, data: bytes) -> None:
        for cid, p in _children(data, "SeekHead"):
            if cid != SEEK:
                continue
            sid = spos = None
            for k, q in _children(p, "Seek"):
                if k == SEEK_ID:
                    sid = _uint(q, "SeekID")
                elif k == SEEK_POSITION:
                    spos = _uint(q, "SeekPosition")
            if sid in LEVEL1_NAMES and spos is not None:
                if self.seg_data + spos >= self.seg_end:
                    raise _Bad("SeekHead points past the end of the Segment (damaged file)")
                self.seek.setdefault(sid, spos)

    def _parse_info(self, data: bytes) -> None:
        scale, self.duration = TIMESTAMP_SCALE_NS, None
        for cid, p in _children(data, "Info"):
            if cid == TIMESTAMP_SCALE:
                scale = _uint(p, "TimestampScale")
            elif cid == DURATION:
                self.duration = _float(p, "Duration")
                if not (math.isfinite(self.duration) and self.duration >= 0):
                    raise _Bad("bad Duration")
        if scale != TIMESTAMP_SCALE_NS:
            raise _Bad(f"unsupported TimestampScale {scale} (expected {TIMESTAMP_SCALE_NS})")

    def _parse_tracks(self, data: bytes) -> None:
        entries = [p for cid, p in _children(data, "Tracks") if cid == TRACK_ENTRY]
        if len(entries) != 1:
            raise _Bad(f"expected one track, found {len(entries)}")
        number = track_type = codec = width = height = None
        self.track_uid = self.default_duration = None
        for cid, p in _children(entries[0], "TrackEntry"):
            if cid == TRACK_NUMBER:
                number = _uint(p, "TrackNumber")
            elif cid == TRACK_UID:
                self.track_uid = _uint(p, "TrackUID")
            elif cid == TRACK_TYPE:
                track_type = _uint(p, "TrackType")
            elif cid == CODEC_ID:
                codec = _text(p, "CodecID")
            elif cid == DEFAULT_DURATION:
                self.default_duration = _uint(p, "DefaultDuration")
            elif cid == CONTENT_ENCODINGS:
                raise _Bad("the track uses ContentEncodings (compression/encryption): not supported")
            elif cid == VIDEO:
                for k, q in _children(p, "Video"):
                    if k == PIXEL_WIDTH:
                        width = _uint(q, "PixelWidth")
                    elif k == PIXEL_HEIGHT:
                        height = _uint(q, "PixelHeight")
        if not number:
            raise _Bad("the track has no TrackNumber")
        if track_type != 1:
            raise _Bad(f"the track is not a video track (TrackType {track_type})")
        if not codec:
            raise _Bad("the track has no CodecID")
        if not width or width != height or width > MAX_SIZE:
            raise _Bad(f"the track is not a square image of a supported size ({width} x {height})")
        self.track_number, self.codec_id, self.image_size = number, codec, width

    def _parse_tags(self, data: bytes) -> float | None:
        for cid, p in _children(data, "Tags"):
            if cid != TAG:
                continue
            for k, q in _children(p, "Tag"):
                if k != SIMPLE_TAG:
                    continue
                name = value = None
                for j, r in _children(q, "SimpleTag"):
                    if j == TAG_NAME:
                        name = _text(r, "TagName")
                    elif j == TAG_STRING:
                        value = _text(r, "TagString")
                if name == FPS_TAG and value is not None:
                    try:
                        fps = float(value)
                    except ValueError:
                        raise _Bad(f"bad {FPS_TAG} tag {value[:40]!r}") from None
                    return _fps_ok(fps, f"the {FPS_TAG} tag")
        return None

    # --- timestamps and Cues ---
    def index(self, ts: int) -> int:
        """Frame index of a block timestamp (ms); it must fall exactly on a frame."""
        i = round(ts * self.fps / 1000.0)
        if i < 0 or _ts(i, self.fps) != ts:
            raise _Bad(f"a block timestamp ({ts} ms) is not on a frame at {self.fps!r} fps (damaged file)")
        return i

    def cues(self) -> tuple[list[int], list[int]]:
        """(times, Cluster file offsets) of the CuePoints for the track, sorted; empty without Cues."""
        if self._cues is None:
            times: list[int] = []
            offsets: list[int] = []
            if CUES in self.where:
                for cid, p in _children(self.element(self.where[CUES], CUES), "Cues"):
                    if cid != CUE_POINT:
                        continue
                    t = cluster = None
                    for k, q in _children(p, "CuePoint"):
                        if k == CUE_TIME:
                            t = _uint(q, "CueTime")
                        elif k == CUE_TRACK_POSITIONS:
                            track = c = None
                            for j, r in _children(q, "CueTrackPositions"):
                                if j == CUE_TRACK:
                                    track = _uint(r, "CueTrack")
                                elif j == CUE_CLUSTER_POSITION:
                                    c = _uint(r, "CueClusterPosition")
                            if track == self.track_number and c is not None:
                                cluster = c
                    if t is None or cluster is None:
                        continue
                    offset = self.seg_data + cluster
                    if offset < self.first_cluster or offset >= self.seg_end:
                        raise _Bad("a CuePoint points outside the Clusters (damaged file)")
                    if times and (t < times[-1] or offset < offsets[-1]):
                        raise _Bad("CuePoints out of order (damaged file)")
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
                raise _Bad(f"no Cluster at offset {pos} where the Cues point (damaged file)")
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
                eid, size, hl = _header(head, i, len(head), "Cluster")
                if eid == TIMESTAMP:
                    return _uint(head[i + hl:i + hl + size], "Timestamp")
                if eid not in (CRC32, VOID):
                    return None
                i += hl + size
        except _Bad:
            return None
        return None

    def blocks(self, start: int, end: int) -> Iterator[tuple[int, bytes, bool]]:
        """(timestamp, payload, keyframe) of each SimpleBlock of the Cluster (checksum verified first)."""
        items = list(_children(self.read(start, end - start), f"Cluster at offset {start}"))
        cluster_ts = None
        for cid, p in items:
            if cid == TIMESTAMP:
                if cluster_ts is not None:
                    raise _Bad(f"two Timestamps in the Cluster at offset {start}")
                cluster_ts = _uint(p, "Cluster Timestamp")
            elif cid == SIMPLE_BLOCK:
                if cluster_ts is None:
                    raise _Bad(f"a block before the Cluster Timestamp at offset {start}")
                raw, n = _vint(p, 0, len(p), 8, "block track number")
                track = raw & ((1 << (7 * n)) - 1)
                if track != self.track_number:
                    raise _Bad(f"a block for track {track}, not the video track {self.track_number}")
                if len(p) < n + 3:
                    raise _Bad(f"truncated block header in the Cluster at offset {start}")
                rel, flags = struct.unpack_from(">hB", p, n)
                if flags & 0x06:
                    raise _Bad("laced blocks are not supported")
                ts = cluster_ts + rel
                if ts < 0:
                    raise _Bad(f"a negative block timestamp in the Cluster at offset {start}")
                yield ts, p[n + 3:], bool(flags & 0x80)
            elif cid == BLOCK_GROUP:
                raise _Bad("BlockGroups are not supported (only SimpleBlocks)")
            elif cid not in (POSITION, PREV_SIZE, SILENT_TRACKS):
                raise _Bad(f"unexpected element 0x{cid:X} in the Cluster at offset {start}")

    def expected_blocks(self) -> int | None:
        return None if self.duration is None else round(self.duration * self.fps / 1000.0)


def _guard(path):
    """Context turning _Bad (and read errors) into GvbError naming ``path``."""
    class _G:
        def __enter__(self):
            return self

        def __exit__(self, tp, err, tb):
            if tp is None or not issubclass(tp, Exception) or issubclass(tp, GvbError):
                return False
            if issubclass(tp, _Bad):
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
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"start must be a non-negative int, not {start!r}")
    if stop is not None and (isinstance(stop, bool) or not isinstance(stop, int) or stop < 0):
        raise ValueError(f"stop must be None or a non-negative int, not {stop!r}")
    return _read_blocks(path, start, stop)


def _read_blocks(path, start: int, stop: int | None) -> Iterator[tuple[int, bytes]]:
    with _guard(path):
        r = _Reader(path)
    try:
        with _guard(path):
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
                        raise _Bad(f"block {start} is not where the Cues say (damaged file)")
                    if expected is not None and i != expected:
                        raise _Bad(f"blocks missing or out of order at frame {expected} (damaged file)")
                    expected = last = i
                    expected += 1
                    if stop is not None and i >= stop:
                        return
                    if i >= start:
                        yield i, payload
            want = r.expected_blocks()   # all Clusters up to the Segment's end were read
            if want is not None and last + 1 != want:
                raise _Bad(f"the file has {last + 1} blocks, its Duration says {want} (damaged file)")
    finally:
        r.close()


def block_track_info(path) -> dict:
    """``{"codec_id", "size", "n_blocks", "fps", "keyframes"}`` of a file written by
    :func:`write_block_mkv`; ``keyframes`` lists the frame indices of the CuePoints. Reads the
    header, the Cues and the last Cluster only."""
    with _guard(path):
        r = _Reader(path)
        try:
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
                    raise _Bad(f"blocks missing or out of order at frame {expected} (damaged file)")
                expected = i + 1
                n = i + 1
            want = r.expected_blocks()
            if want is not None and n != want:
                raise _Bad(f"the file has {n} blocks, its Duration says {want} (damaged file)")
            if keyframes and keyframes[-1] >= n:
                raise _Bad("a CuePoint points past the last block (damaged file)")
            return {"codec_id": r.codec_id, "size": r.image_size, "n_blocks": n, "fps": r.fps,
                    "keyframes": keyframes}
        finally:
            r.close()


def read_block_sideband(path) -> dict:
    """The parsed JSON sideband of a block file, read from its Attachments element directly
    (the same result as mkv.read_sideband, without ffmpeg)."""
    with _guard(path):
        r = _Reader(path)
        try:
            if ATTACHMENTS not in r.where:
                raise _Bad(f"no {SIDEBAND_NAME} attachment: not a geovideo-bridge file")
            files = []
            for cid, p in _children(r.element(r.where[ATTACHMENTS], ATTACHMENTS), "Attachments"):
                if cid == ATTACHED_FILE:
                    name = mime = data = None
                    for k, q in _children(p, "AttachedFile"):
                        if k == FILE_NAME:
                            name = _text(q, "FileName")
                        elif k == FILE_MIME_TYPE:
                            mime = _text(q, "FileMimeType")
                        elif k == FILE_DATA:
                            data = q
                    files.append((name, mime, data))
        finally:
            r.close()
        data = next((d for n, m, d in files if n == SIDEBAND_NAME), None)
        if data is None:
            data = next((d for n, m, d in files if m == SIDEBAND_MIME), None)
        if data is None:
            raise _Bad(f"no {SIDEBAND_NAME} attachment: not a geovideo-bridge file")
    return parse_sideband(data, path)
