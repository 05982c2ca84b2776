"""The layout of a 4:2:0-only encoder (SVT-AV1, VVenC): three full-resolution channels tiled in
the luma plane of one picture, 10 bits a sample.

A 4:2:0 picture has one full-resolution plane, so the three (N, N) channels cannot be its three
planes as in the 4:4:4 codecs. Instead X, Y, Z are stacked top to bottom in the luma plane of a
``side`` x ``3 side`` picture (width x height), ``side`` = N rounded up to a multiple of 8 (4:2:0
needs even sides; a multiple of 8 also puts the tile borders on block borders); each tile's
extra rows and columns repeat its last row and column (cheap to code), and both chroma planes
(side / 2 x 3 side / 2) hold the neutral 512. The decoder keeps the luma plane only.

Samples are 16-bit code units rescaled to 10 bits (``depth.to_10bit``; round trip within 32 code
units). These codecs are lossy only: exact 10-bit samples would keep less than the 12-bit
lossless presets do, and a quick try of SVT-AV1's ``lossless=1`` did not decode exactly.
"""
from __future__ import annotations

import numpy as np

from .codec import StreamCodec
from .depth import from_10bit, to_10bit

PIX_FMT = "yuv420p10le"
NEUTRAL = 512    # mid-grey chroma at 10 bits
ALIGN = 8


def tile_side(size: int) -> int:
    """The side of one tile for size x size images: size rounded up to a multiple of 8."""
    return -(-size // ALIGN) * ALIGN


def to_picture(frame: np.ndarray) -> np.ndarray:
    """uint16 (N, N, 3) code units -> the planar yuv420p10le picture, uint16 (luma 3 s x s, then
    two chroma planes 3 s / 2 x s / 2, flattened), s = tile_side(N)."""
    size = frame.shape[0]
    side = tile_side(size)
    pad = side - size
    luma = np.pad(to_10bit(frame), ((0, pad), (0, pad), (0, 0)), mode="edge").transpose(2, 0, 1)
    chroma = np.full(2 * (3 * side // 2) * (side // 2), NEUTRAL, dtype=np.uint16)
    return np.concatenate([luma.reshape(-1), chroma])


def from_luma(luma: np.ndarray, size: int | None = None) -> np.ndarray:
    """The decoded luma plane, uint16 (3 s, s) 10-bit samples -> uint16 (N, N, 3) code units;
    size: N (None: s)."""
    side = luma.shape[1]
    size = side if size is None else size
    return from_10bit(luma.reshape(3, side, side)[:, :size, :size].transpose(1, 2, 0))


class TiledCodec(StreamCodec):
    """A 10-bit 4:2:0 stream codec with the channels tiled in its luma plane."""

    pix_fmt = PIX_FMT
    depth = 10
    lossless = False

    def picture(self, size: int) -> tuple[int, int]:
        side = tile_side(size)
        return side, 3 * side

    def from_samples(self, samples: np.ndarray, size: int | None = None) -> np.ndarray:
        return from_luma(samples, size)
