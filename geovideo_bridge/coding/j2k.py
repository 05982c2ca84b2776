"""JPEG 2000 frame codec: each uint16 (N, N, 3) geometry image becomes one self-contained block.

Encoding goes through OpenCV's JPEG 2000 writer (OpenJPEG), one 3-component 16-bit image:
OpenCV's writer applies no multi-component (colour) transform, so the components are coded
independently (the same image in all three channels costs about three times one channel), while
rate allocation is joint (at equal size the RMS error was lower than with three separate
single-channel images). The reversible 5/3 wavelet is used at every rate, so
``compression_x1000 = 1000`` is exact (checked by decoding in the tests) and lower values truncate
the embedded code stream to a target ratio of 1000 / compression_x1000 : 1 against the raw
48 bits per pixel. When the lossless code stream is already below that target it is kept whole,
so the size is flat (and exact) near 1000.

Block layout (all integers little-endian)::

    b"GJ2K"  magic
    u32      CRC-32 of the rest
    ...      a raw JPEG 2000 code stream (SOC FF4F, SIZ FF51, ...), component k = channel k

The CRC guards against silent damage (OpenJPEG decodes most bit flips without complaint). The
decoder checks the SIZ marker (N x N, 3 unsigned 16-bit components, no subsampling) before it
lets OpenJPEG allocate anything; any malformed block raises GvbError.
"""
from __future__ import annotations

import struct
import threading
from contextlib import contextmanager

import numpy as np

from ..errors import GvbError
from .codec import RESIDUAL_OFFSET, FrameCodec, Quality
from .framing import frame_block, unframe_block
from .options import check_rounded, merge_options

MAGIC = b"GJ2K"

DEFAULT_OPTIONS = {"compression_x1000": 1000}

_SIZ = struct.Struct(">HHHHIIIIIIIIH")  # SOC, SIZ, Lsiz, Rsiz, X/Ysiz, X/YOsiz, X/YTsiz, X/YTOsiz, Csiz


_QUIET = threading.Lock()
_quiet_state = {"users": 0, "level": None}  # calls inside _quiet_opencv, the log level to restore


@contextmanager
def _quiet_opencv():
    """OpenCV logs OpenJPEG's complaints (and "unknown colour space" for a bare code stream) to
    stderr; we report problems ourselves, so silence it while any call runs. OpenCV's log level
    is global and the sequence coder codes on two threads: the first call in saves the level,
    the last one out restores it."""
    import cv2

    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:
        yield
        return
    with _QUIET:
        if _quiet_state["users"] == 0:
            _quiet_state["level"] = logging.getLogLevel()
            logging.setLogLevel(logging.LOG_LEVEL_SILENT)
        _quiet_state["users"] += 1
    try:
        yield
    finally:
        with _QUIET:
            _quiet_state["users"] -= 1
            if _quiet_state["users"] == 0:
                logging.setLogLevel(_quiet_state["level"])


def _check_image(image, path) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] != image.shape[1] or image.shape[0] < 1 \
            or image.dtype.kind != "u" or image.dtype.itemsize != 2:
        raise GvbError(f"image is {image.dtype} {image.shape}, expected uint16 (N, N, 3)", path)
    return image


def _codestream(jp2: bytes, path) -> bytes:
    """The contents of the ``jp2c`` box of a JP2 file."""
    pos = 0
    while pos + 8 <= len(jp2):
        length, kind = struct.unpack_from(">I4s", jp2, pos)
        head = 8
        if length == 1:
            (length,) = struct.unpack_from(">Q", jp2, pos + 8)
            head = 16
        elif length == 0:
            length = len(jp2) - pos
        if length < head or pos + length > len(jp2):
            break
        if kind == b"jp2c":
            return jp2[pos + head:pos + length]
        pos += length
    raise GvbError("JPEG 2000 writer gave no code stream", path)


def encode_frame(image: np.ndarray, options: dict | None = None, path=None) -> bytes:
    """One block for a uint16 (N, N, 3) image. ``options``: ``compression_x1000`` (1..1000,
    default 1000 = lossless; lower = smaller, target ratio 1000 / value; rounded to an integer)."""
    import cv2

    image = _check_image(image, path)
    opts = merge_options("j2k", DEFAULT_OPTIONS, options, path)
    rate = check_rounded("compression_x1000", opts["compression_x1000"], 1, 1000, path)
    bgr = np.ascontiguousarray(image[..., ::-1])  # OpenCV writes BGR as components 2, 1, 0
    try:
        with _quiet_opencv():
            ok, buf = cv2.imencode(".jp2", bgr, [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000, rate])
    except cv2.error as err:
        raise GvbError(f"JPEG 2000 encoding failed: {str(err).strip().splitlines()[-1]}", path) from None
    if not ok:
        raise GvbError("JPEG 2000 encoding failed", path)
    stream = _codestream(buf.tobytes(), path)
    return frame_block(MAGIC, stream)


def _check_siz(stream: bytes, size: int, path) -> None:
    if len(stream) < _SIZ.size + 9:
        raise GvbError(f"JPEG 2000 block too short ({len(stream)} bytes)", path)
    soc, siz, lsiz, _rsiz, xs, ys, xo, yo, xt, yt, _xto, _yto, csiz = _SIZ.unpack_from(stream)
    if (soc, siz) != (0xFF4F, 0xFF51):
        raise GvbError("not a JPEG 2000 code stream", path)
    if (xs, ys, xo, yo) != (size, size, 0, 0):
        raise GvbError(f"JPEG 2000 image is {xs}x{ys} with origin ({xo}, {yo}), expected {size}x{size} "
                       f"with origin (0, 0)", path)
    if csiz != 3:
        raise GvbError(f"JPEG 2000 image has {csiz} components, expected 3", path)
    if lsiz != 38 + 3 * csiz or xt == 0 or yt == 0:
        raise GvbError("JPEG 2000 SIZ marker is malformed", path)
    for k in range(3):
        ssiz, dx, dy = stream[_SIZ.size + 3 * k:_SIZ.size + 3 * k + 3]
        if (ssiz, dx, dy) != (15, 1, 1):
            raise GvbError(f"JPEG 2000 component {k} is not unsigned 16-bit at full resolution", path)


def decode_frame(data: bytes, size: int, path=None) -> np.ndarray:
    """The uint16 (size, size, 3) image of one block. Any malformed block raises GvbError."""
    import cv2

    stream = unframe_block(data, MAGIC, "JPEG 2000", path)
    _check_siz(stream, size, path)
    try:
        with _quiet_opencv():
            img = cv2.imdecode(np.frombuffer(stream, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        raise GvbError(f"JPEG 2000 decoding failed: {str(err).strip().splitlines()[-1]}", path) from None
    if img is None:
        raise GvbError("JPEG 2000 decoding failed", path)
    if img.shape != (size, size, 3) or img.dtype != np.uint16:
        raise GvbError(f"JPEG 2000 block decoded to {img.dtype} {img.shape}, expected uint16 "
                       f"({size}, {size}, 3)", path)
    return np.ascontiguousarray(img[..., ::-1])


class J2k(FrameCodec):
    """JPEG 2000 blocks of uint16 images: residuals are stored + RESIDUAL_OFFSET (clipped to 16 bits)."""

    name = "j2k"
    codec_id = "V_GVB/J2K"
    lossless = True
    depth = 16
    # 1..1000, higher = more bytes, 1000 = lossless; a compression ratio (1000 / value), so bisected
    # on a log scale; an integer (a real is rounded)
    quality = Quality(option="compression_x1000", low=1, high=1000, better="high", log=True, integer=True)

    def encode(self, payload: np.ndarray, is_residual: bool, options: dict,
               reconstruct: bool = True) -> tuple[bytes, np.ndarray | None]:
        offset = RESIDUAL_OFFSET if is_residual else 0
        data = encode_frame(np.clip(payload + offset, 0, 65535).astype(np.uint16), options)
        return data, self.decode(data, payload.shape[0], is_residual) if reconstruct else None

    def decode(self, data: bytes, size: int, is_residual: bool, path=None) -> np.ndarray:
        return decode_frame(data, size, path).astype(np.float64) - (RESIDUAL_OFFSET if is_residual else 0)


CODEC = J2k()
