"""EBML (RFC 8794), the binary format under Matroska: element IDs of the EBML header, variable-length
integers, elements to write and to read back (untrusted: every problem is a ``Bad``)."""

from __future__ import annotations

import struct
import zlib
from typing import Iterator

EBML = 0x1A45DFA3
EBML_VERSION, EBML_READ_VERSION = 0x4286, 0x42F7
EBML_MAX_ID_LENGTH, EBML_MAX_SIZE_LENGTH = 0x42F2, 0x42F3
DOC_TYPE, DOC_TYPE_VERSION, DOC_TYPE_READ_VERSION = 0x4282, 0x4287, 0x4285
VOID, CRC32 = 0xEC, 0xBF
MAX_TEXT = 4096                    # longest string element read (DocType, CodecID, names...)


# --- writing ----------------------------------------------------------------------------------

def id_bytes(eid: int) -> bytes:
    return eid.to_bytes((eid.bit_length() + 7) // 8, "big")


def vsize(n: int) -> bytes:
    """Shortest EBML size field for n (the all-ones value of a length is reserved for 'unknown')."""
    for length in range(1, 9):
        if n < (1 << (7 * length)) - 1:
            return ((1 << (7 * length)) | n).to_bytes(length, "big")
    raise ValueError("element too large for EBML")


def vsize8(n: int) -> bytes:
    """8-byte size field: for sizes patched in place after the content is written."""
    return ((1 << 56) | n).to_bytes(8, "big")


def el(eid: int, payload: bytes) -> bytes:
    return id_bytes(eid) + vsize(len(payload)) + payload


def uint_el(eid: int, value: int, width: int | None = None) -> bytes:
    width = width or max(1, (value.bit_length() + 7) // 8)
    return el(eid, value.to_bytes(width, "big"))


def float_el(eid: int, value: float) -> bytes:
    return el(eid, struct.pack(">d", value))


def str_el(eid: int, text: str) -> bytes:
    return el(eid, text.encode("utf-8"))


def crc_el(data: bytes) -> bytes:
    return el(CRC32, struct.pack("<I", zlib.crc32(data)))


def master(eid: int, *parts: bytes) -> bytes:
    """A level-1 master element whose first child is the CRC-32 of the other children."""
    body = b"".join(parts)
    return el(eid, crc_el(body) + body)


# --- reading ----------------------------------------------------------------------------------

class Bad(Exception):
    """A malformed file; turned into GvbError(message, path) at the public functions."""


def open_input(path):
    """The one place the container opens files to read them (our reader and PyAV's range decode;
    tests wrap it to count the bytes read)."""
    return open(path, "rb")


def vint(b, i: int, end: int, maxlen: int, what: str) -> tuple[int, int]:
    """(raw value with the length marker, length) of the EBML variable-length integer at b[i]."""
    if i >= end:
        raise Bad(f"truncated {what}")
    first = b[i]
    if first == 0:
        raise Bad(f"invalid {what} (a zero byte where an EBML number starts)")
    length = 9 - first.bit_length()
    if length > maxlen:
        raise Bad(f"invalid {what} (longer than {maxlen} bytes)")
    if i + length > end:
        raise Bad(f"truncated {what}")
    return int.from_bytes(b[i:i + length], "big"), length


def id_size(b, i: int, end: int, where: str) -> tuple[int, int, int]:
    """(id, size, header length) of the element header at b[i] (a known size)."""
    eid, n = vint(b, i, end, 4, f"element ID in {where}")
    raw, m = vint(b, i + n, end, 8, f"element size in {where}")
    size = raw & ((1 << (7 * m)) - 1)
    if size == (1 << (7 * m)) - 1:
        raise Bad(f"element 0x{eid:X} in {where} has an unknown size (not supported)")
    return eid, size, n + m


def element_header(b, i: int, end: int, where: str) -> tuple[int, int, int]:
    """(id, size, header length) of the element at b[i]; its data must fit before ``end``."""
    eid, size, hl = id_size(b, i, end, where)
    if i + hl + size > end:
        raise Bad(f"element 0x{eid:X} in {where} extends past the end of its parent "
                   f"({size} bytes; truncated or damaged)")
    return eid, size, hl


def children(data: bytes, where: str) -> Iterator[tuple[int, bytes]]:
    """(id, payload) of each child of a master element's payload; checks a leading CRC-32."""
    i, end, first = 0, len(data), True
    while i < end:
        eid, size, hl = element_header(data, i, end, where)
        payload = data[i + hl:i + hl + size]
        if eid == CRC32:
            if not first:
                raise Bad(f"misplaced CRC-32 in {where}")
            if size != 4:
                raise Bad(f"bad CRC-32 element in {where}")
            if zlib.crc32(data[i + hl + size:]) != struct.unpack("<I", payload)[0]:
                raise Bad(f"checksum mismatch in {where} (damaged file)")
        elif eid != VOID:
            yield eid, payload
        first = False
        i += hl + size


def as_uint(p: bytes, what: str) -> int:
    if len(p) > 8:
        raise Bad(f"bad {what} (an integer of {len(p)} bytes)")
    return int.from_bytes(p, "big")


def as_float(p: bytes, what: str) -> float:
    if len(p) == 0:
        return 0.0
    if len(p) not in (4, 8):
        raise Bad(f"bad {what} (a float of {len(p)} bytes)")
    return struct.unpack(">f" if len(p) == 4 else ">d", p)[0]


def as_text(p: bytes, what: str) -> str:
    if len(p) > MAX_TEXT:
        raise Bad(f"bad {what} (a string of {len(p)} bytes)")
    try:
        return p.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise Bad(f"bad {what} (not UTF-8)") from None
