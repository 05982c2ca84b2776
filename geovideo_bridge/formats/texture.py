"""Texture images and per-vertex colours: decoding, PNG encoding and the checks the writers share."""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ..animation import Material
from ..errors import GvbError


def read_image(source: bytes | Path, path: object) -> np.ndarray:
    """Decode an image file or its bytes with Pillow into (H, W, 3 or 4) uint8, row 0 at the top.

    Grey and palette images become RGB (RGBA when they carry transparency).
    path names the file in the GvbError raised for an unreadable image.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(source) if isinstance(source, bytes) else source) as im:
                alpha = im.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in im.info
                return np.asarray(im.convert("RGBA" if alpha else "RGB"), dtype=np.uint8).copy()
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError,
            Image.DecompressionBombWarning) as e:
        text = (str(e).strip().splitlines() or [""])[0][:120]
        raise GvbError(f"cannot read texture image ({type(e).__name__}: {text})", path) from None


def check_texture(texture: np.ndarray) -> np.ndarray:
    """Return texture as a contiguous (H, W, 3 or 4) uint8 array; ValueError otherwise."""
    tex = np.asarray(texture)
    if tex.dtype != np.uint8 or tex.ndim != 3 or tex.shape[2] not in (3, 4) or 0 in tex.shape:
        raise ValueError(f"texture must be H x W x 3 or 4 uint8, got {tex.dtype} {tex.shape}")
    return np.ascontiguousarray(tex)


def check_colors(colors: np.ndarray, n_vertices: int) -> np.ndarray:
    """Return colors as (N, 3 or 4) float64 clipped to [0, 1]; ValueError for another shape."""
    col = np.asarray(colors, dtype=np.float64)
    if col.ndim != 2 or col.shape[0] != n_vertices or col.shape[1] not in (3, 4):
        raise ValueError(f"colors must be {n_vertices} x 3 or 4, got shape {col.shape}")
    return np.clip(col, 0.0, 1.0)


def png_bytes(texture: np.ndarray) -> bytes:
    """PNG file bytes of a (H, W, 3 or 4) uint8 image."""
    buf = io.BytesIO()
    Image.fromarray(check_texture(texture)).save(buf, format="PNG")
    return buf.getvalue()


@dataclass(frozen=True)
class ImageFile:
    """An encoded image file as it was read (a texture kept byte for byte)."""

    data: bytes

    @property
    def mime(self) -> str | None:
        """image/png or image/jpeg (the formats glTF carries), None for another format."""
        if self.data.startswith(b"\x89PNG\r\n\x1a\n"):
            return "image/png"
        return "image/jpeg" if self.data.startswith(b"\xff\xd8\xff") else None

    @property
    def suffix(self) -> str:
        return ".jpg" if self.mime == "image/jpeg" else ".png"


def image_file(texture: np.ndarray | ImageFile) -> ImageFile:
    """The file a writer stores for a texture: an ImageFile as it is, an image (H, W, 3 or 4)
    uint8 encoded as PNG."""
    return texture if isinstance(texture, ImageFile) else ImageFile(png_bytes(texture))


def material_image(material: Material) -> ImageFile | None:
    """The file a writer stores for a material's texture: the file it was read from when it is
    PNG or JPEG, else the decoded image as PNG; None without a texture."""
    if material.texture is None:
        return None
    image = ImageFile(material.texture_file) if material.texture_file is not None else None
    return image if image is not None and image.mime is not None else image_file(material.texture)


def colors_u8(colors: np.ndarray) -> np.ndarray:
    """(N, C) colours in [0, 1] -> (N, C) uint8, rounded."""
    return np.round(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.uint8)
