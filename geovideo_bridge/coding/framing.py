"""Framing of a frame codec's block: a 4-byte magic and a CRC-32 before a library's payload.

The CRC matters: OpenJPEG and OpenEXR decode many damaged payloads without complaint.
"""

from __future__ import annotations

import struct
import zlib

from ..errors import GvbError

HEADER = struct.Struct("<4sI")  # magic, CRC-32 of the payload


def frame_block(magic: bytes, payload: bytes) -> bytes:
    return HEADER.pack(magic, zlib.crc32(payload)) + payload


def unframe_block(data, magic: bytes, what: str, path=None) -> bytes:
    """The payload of a framed block; GvbError naming `what` ("EXR", ...) for anything malformed."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise GvbError(f"{what} block is {type(data).__name__}, not bytes", path)
    data = bytes(data)
    if len(data) < HEADER.size:
        raise GvbError(f"{what} block too short ({len(data)} bytes)", path)
    found, crc = HEADER.unpack_from(data)
    if found != magic:
        raise GvbError(f"not {'an' if what[0] in 'AEIOU' else 'a'} {what} block (bad magic)", path)
    payload = data[HEADER.size:]
    if zlib.crc32(payload) != crc:
        raise GvbError(f"{what} block is damaged (CRC mismatch)", path)
    return payload
