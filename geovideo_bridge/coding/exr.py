"""OpenEXR frame codec: each float (N, N, 3) geometry image becomes one self-contained block.

The image (model units or code units, float64 or any real dtype) is stored as a single-part
scanline OpenEXR file with three channels X, Y, Z of ``pixel_type`` "float" (32-bit) or "half"
(16-bit: 11 significant bits, relative error up to 2^-11, largest finite value 65504 so 16-bit
code units near the top of the range do not fit), compressed with ``compression``:

    "zip" (default), "zips", "piz", "rle", "none": lossless, the decoded values are exactly
        image.astype(float32 or float16);
    "pxr24": lossless for half, lossy for float (rounded to 24 bits: 15 stored mantissa bits,
        relative error about 2^-16).

Block layout (integers little-endian)::

    b"GEXR"  magic
    u32      CRC-32 of the rest
    ...      an OpenEXR file

The CRC keeps damaged blocks away from the OpenEXR library, which reports errors of its own on
stdout/stderr (and decodes uncompressed data with flipped bits silently). The decoder then checks
the header (one scanline part, data window N x N from 0, channels X, Y, Z of one float type, full
resolution) before reading pixels; any malformed block raises GvbError. Decoded images are
float64.
"""
from __future__ import annotations

import io
import os
import sys
import threading
from contextlib import contextmanager, redirect_stdout

import numpy as np

from ..errors import GvbError
from .codec import FrameCodec
from .framing import frame_block, unframe_block
from .options import merge_options

MAGIC = b"GEXR"

# code units (0..65535) are stored times 2^-16, in [0, 1): exact in float32 and within half's
# range (65504 is its largest finite value), with half's 11-bit relative precision
SCALE = 2.0 ** -16

DEFAULT_OPTIONS = {"pixel_type": "float", "compression": "zip"}
PIXEL_TYPES = {"float": np.float32, "half": np.float16}
COMPRESSIONS = ("zip", "zips", "piz", "pxr24", "rle", "none")
CHANNELS = ("X", "Y", "Z")


def _compression(name: str):
    import OpenEXR

    return {"zip": OpenEXR.ZIP_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
            "piz": OpenEXR.PIZ_COMPRESSION, "pxr24": OpenEXR.PXR24_COMPRESSION,
            "rle": OpenEXR.RLE_COMPRESSION, "none": OpenEXR.NO_COMPRESSION}[name]


def _options(options: dict | None, path) -> dict:
    opts = merge_options("exr", DEFAULT_OPTIONS, options, path)
    if opts["pixel_type"] not in PIXEL_TYPES:
        raise GvbError(f"option pixel_type = {opts['pixel_type']!r} is not one of "
                       f"{', '.join(PIXEL_TYPES)}", path)
    if opts["compression"] not in COMPRESSIONS:
        raise GvbError(f"option compression = {opts['compression']!r} is not one of "
                       f"{', '.join(COMPRESSIONS)}", path)
    return opts


def encode_frame(image: np.ndarray, options: dict | None = None, path=None) -> bytes:
    """One block for a real (N, N, 3) image. ``options``: ``pixel_type`` ("float" or "half"),
    ``compression`` ("zip", "zips", "piz", "pxr24", "rle", "none")."""
    import OpenEXR

    opts = _options(options, path)
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] != image.shape[1] or image.shape[0] < 1 \
            or image.dtype.kind not in "fiu":
        raise GvbError(f"image is {image.dtype} {image.shape}, expected real (N, N, 3)", path)
    if not np.isfinite(image).all():
        raise GvbError("image has NaN or infinite values", path)
    dtype = PIXEL_TYPES[opts["pixel_type"]]
    with np.errstate(over="ignore"):
        stored = image.astype(dtype)
    if not np.isfinite(stored).all():
        raise GvbError(f"image values exceed the {opts['pixel_type']} range "
                       f"(largest finite value {float(np.finfo(dtype).max):g})", path)
    channels = {name: np.ascontiguousarray(stored[..., k]) for k, name in enumerate(CHANNELS)}
    header = {"compression": _compression(opts["compression"]), "type": OpenEXR.scanlineimage}
    out = io.BytesIO()
    try:
        OpenEXR.File(header, channels).write(out)
    except Exception as err:  # the binding raises assorted types
        raise GvbError(f"OpenEXR encoding failed: {err}", path) from None
    data = out.getvalue()
    return frame_block(MAGIC, data)


_SILENCE = threading.Lock()


@contextmanager
def _library_silenced():
    """OpenEXR reports damaged data itself before it raises: its C core on file descriptor 2, the
    binding on sys.stdout. We report problems as one GvbError line, so both go to the null device
    while one decode runs (serialized: the descriptors belong to the whole process)."""
    with _SILENCE:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        saved = os.dup(1), os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            os.dup2(null, 2)
            with redirect_stdout(io.StringIO()):
                yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in (*saved, null):
                os.close(fd)


def _check_header(header: dict, size: int, path) -> None:
    import OpenEXR

    if header.get("type") not in (None, OpenEXR.scanlineimage):
        raise GvbError("EXR block is not a scanline image", path)
    window = header.get("dataWindow")
    try:
        (x0, y0), (x1, y1) = (tuple(int(v) for v in corner) for corner in window)
    except (TypeError, ValueError):
        raise GvbError("EXR block has no valid data window", path) from None
    if (x0, y0, x1 - x0 + 1, y1 - y0 + 1) != (0, 0, size, size):
        raise GvbError(f"EXR image is {x1 - x0 + 1}x{y1 - y0 + 1} at ({x0}, {y0}), "
                       f"expected {size}x{size} at (0, 0)", path)
    try:
        names = sorted(getattr(c, "name", None) for c in header.get("channels", ()))
    except (UnicodeDecodeError, TypeError):  # a damaged name, or one missing among others
        raise GvbError("EXR block has damaged channel names", path) from None
    if names != list(CHANNELS):
        raise GvbError(f"EXR channels are {names}, expected {list(CHANNELS)}", path)
    for c in header["channels"]:
        if (getattr(c, "xSampling", 1), getattr(c, "ySampling", 1)) != (1, 1):
            raise GvbError(f"EXR channel {c.name} is subsampled", path)


def decode_frame(data: bytes, size: int, path=None) -> np.ndarray:
    """The float64 (size, size, 3) image of one block. Any malformed block raises GvbError."""
    import OpenEXR

    payload = unframe_block(data, MAGIC, "EXR", path)
    try:
        with _library_silenced():
            head = OpenEXR.File(io.BytesIO(payload), header_only=True)
        if len(head.parts) != 1:
            raise GvbError(f"EXR block has {len(head.parts)} parts, expected 1", path)
        header = head.header()
    except GvbError:
        raise
    except Exception as err:  # the binding raises assorted types for damaged data
        raise GvbError(f"not a readable EXR block ({_reason(err)})", path) from None
    _check_header(header, size, path)
    try:
        with _library_silenced():
            channels = OpenEXR.File(io.BytesIO(payload), separate_channels=True).channels()
        planes = [np.asarray(channels[name].pixels) for name in CHANNELS]
    except Exception:  # the binding raises a vague error after its (silenced) report of the cause
        raise GvbError("EXR pixel data is damaged", path) from None
    kinds = {p.dtype for p in planes}
    if len(kinds) != 1 or kinds.pop() not in (np.dtype(np.float16), np.dtype(np.float32)):
        raise GvbError(f"EXR channels are {[str(p.dtype) for p in planes]}, expected one float type", path)
    if any(p.shape != (size, size) for p in planes):
        raise GvbError(f"EXR channels are {[p.shape for p in planes]}, expected ({size}, {size})", path)
    return np.stack(planes, axis=-1).astype(np.float64)


def _reason(err: Exception) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 120 else text[:117] + "..."


class Exr(FrameCodec):
    """OpenEXR blocks of code units times SCALE (a power of two: exact)."""

    name = "exr"
    codec_id = "V_GVB/EXR"
    lossless = True
    depth = 16
    quality = None  # no rate knob: the size follows from pixel_type and compression

    def encode(self, payload: np.ndarray, is_residual: bool, options: dict,
               reconstruct: bool = True) -> tuple[bytes, np.ndarray | None]:
        data = encode_frame(payload * SCALE, options)
        return data, self.decode(data, payload.shape[0], is_residual) if reconstruct else None

    def decode(self, data: bytes, size: int, is_residual: bool, path=None) -> np.ndarray:
        return decode_frame(data, size, path) / SCALE


CODEC = Exr()
