"""A grid mesh's vertices straight from a stream codec's decoded samples, by table lookup.

A sample value s (uint16, planar 4:4:4) stands for the code ``codes_of[s]`` (16-bit code units),
so every dequantized coordinate is one of 65536 values per channel: computed once in float64 with
the very operations of gim/seams.py ``closed_vertices`` (clip to the code range, times the step,
plus the base) and cast to the output dtype, a frame's vertices are two gathers (the mesh pixels'
samples, then their values). Seam mates still get the float64 mean of their members, summed in
the same order: the vertices are bit for bit closed_vertices' (cast to dtype).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .quantize import dequantize_terms
from .seams import seam_rows_of


def sample_vertices(groups, pixels: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int, codes_of: np.ndarray,
                    size: int, dtype=np.float64) -> Callable[[np.ndarray], np.ndarray]:
    """vertices(planes) -> (M, 3) ``dtype`` model units for planes uint16 (3, N * N), N = size, a
    frame's samples channel by channel: closed_vertices(groups, pixels, lo, hi, bits) of the codes
    ``codes_of[planes]`` (codes_of: uint16 (65536,), the code of each sample value). pixels (M,)
    flat ids into the N x N image. Each call returns a new array (one scratch index array is
    reused: call it from one thread at a time)."""
    pixels = np.asarray(pixels, dtype=np.intp)
    codes_of = np.asarray(codes_of)
    span = len(codes_of)
    base, inv = dequantize_terms(lo, hi, bits)
    codes = np.clip(codes_of.astype(np.float64), 0, (1 << bits) - 1)
    values = np.empty((3, span))
    for c in range(3):
        np.multiply(codes, inv[c], out=values[c])
        values[c] += base[c]                                                 # lo + code * inv, as closed_vertices
    table = values.astype(dtype).reshape(-1)                                 # channel c's value of s at c * span + s
    m = len(pixels)
    channels = np.arange(3, dtype=np.intp)
    offsets = np.tile(channels * span, m)                                    # (3 M,) channel c's part of the table
    scratch = np.empty(3 * m, dtype=np.intp)
    n_pixels = size * size
    at = (pixels[:, None] + channels * n_pixels).reshape(-1)                 # (3 M,) sample of vertex k, channel c
    if groups:
        members, label, count, seam_rows, seam_group = seam_rows_of(groups, pixels)
        member_at = members + channels[:, None] * n_pixels                   # (3, members) their samples

    def vertices(planes: np.ndarray) -> np.ndarray:
        flat = planes.reshape(-1)
        np.add(flat.take(at, mode="clip"), offsets, out=scratch)
        out = table.take(scratch, mode="clip").reshape(m, 3)
        if groups:
            for c in range(3):
                member_values = values[c].take(flat.take(member_at[c]))
                mean = np.bincount(label, member_values, len(groups)) / count
                out[seam_rows, c] = mean[seam_group]
        return out

    return vertices
