"""Image sequences through OpenImageIO: 16-bit PNG and TIFF, half and float EXR (`gvb frames`,
`gvb mux`). RGB = the X, Y, Z channels; 16-bit files hold code units, EXR files floats."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import GvbError

# --format -> (file suffix, OpenImageIO pixel type)
IMAGE_FORMATS = {"png16": (".png", "uint16"), "tiff16": (".tif", "uint16"),
                 "exr-half": (".exr", "half"), "exr-float": (".exr", "float")}
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".exr")


def _oiio(path=None):
    try:
        import OpenImageIO
    except ImportError:
        raise GvbError("image sequences need OpenImageIO: pip install OpenImageIO", path) from None
    return OpenImageIO


def frame_name(index: int, fmt: str) -> str:
    """frame_00000.png ...: zero-padded, as image-sequence tools (ffmpeg's frame_%05d.png) expect."""
    return f"frame_{index:05d}{IMAGE_FORMATS[fmt][0]}"


def write_image(path: Path, pixels: np.ndarray, fmt: str) -> None:
    """Write (H, W, 3) pixels: uint16 code units (png16, tiff16) or floats (exr-half, exr-float,
    zip-compressed), through OpenImageIO; GvbError naming path on failure."""
    oiio = _oiio(path)
    kind = IMAGE_FORMATS[fmt][1]
    data = np.ascontiguousarray(pixels, dtype=np.uint16 if kind == "uint16" else np.float32)
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], 3, kind)
    spec.channelnames = ("R", "G", "B")
    if kind != "uint16":
        spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec) or not out.write_image(data) or not out.close():
        raise GvbError(f"cannot write the image ({oiio.geterror() or (out and out.geterror())})", path)


def read_image(path: Path) -> tuple[np.ndarray, str]:
    """(pixels (H, W, C) in the file's own type: uint16, uint8, float16 or float32; the type's name)
    of an image file, through OpenImageIO; GvbError naming path for what it cannot read."""
    oiio = _oiio(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise GvbError(f"not a readable image ({oiio.geterror().splitlines()[0] if oiio.geterror() else '?'})", path)
    try:
        kind = str(inp.spec().format)
        pixels = inp.read_image(kind)
        if pixels is None:
            raise GvbError(f"cannot read the image ({inp.geterror()})", path)
    finally:
        inp.close()
    pixels = np.asarray(pixels)
    return (pixels if pixels.ndim == 3 else pixels[..., None]), kind
