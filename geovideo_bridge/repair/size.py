"""The image side that fits an input: enough grid samples per surface vertex, no more."""

from __future__ import annotations

SIZES = (65, 129, 257, 513)  # 2^k + 1: every level of detail halves it exactly
SAMPLES_PER_VERTEX = 6.0  # calibrated in benchmarks/auto_size.py (see its table)


def choose_size(n_vertices: int, n_parts: int = 1) -> tuple[int, str]:
    """(N, reason): the smallest N in SIZES with N^2 >= SAMPLES_PER_VERTEX x n_vertices, capped at 513.

    n_vertices: welded surface vertices; n_parts: connected parts, each of which needs at least a
    65 x 65 share of the image to stay a closed surface at every level (so N^2 >= 65^2 x n_parts).
    The reason is one line for the log.
    """
    need = max(SAMPLES_PER_VERTEX * n_vertices, 65 ** 2 * n_parts)
    size = next((s for s in SIZES if s * s >= need), SIZES[-1])
    why = (f"{size}x{size}: {n_vertices} welded vertices x {SAMPLES_PER_VERTEX:g} samples each"
           + (f", {n_parts} parts" if n_parts > 1 else ""))
    if size * size < need:
        why += f" (wants {need:.0f} samples; {SIZES[-1]} is the largest chosen)"
    return size, why
