"""The image side that fits an input: enough grid samples per surface vertex, no more.

Calibrated with benchmarks/auto_size.py (ffv1-lossless, worst-frame remeshing PSNR): each doubling
of the side adds 8-9 dB on every input tried, so no size is "as good as the next"; the rule instead
picks the smallest side that reaches about 64 dB worst frame: 5 grid samples per welded vertex
(pcow, 2903 vertices: 64.9 dB at 129; horse, 8431: 63.5 dB at 129, 72.2 at 257), and never less
than 129 (the 130-vertex RiggedFigure reaches only 55.4 dB at 65 but 64.4 at 129).
"""

from __future__ import annotations

SIZES = (129, 257, 513)  # 2^k + 1: every level of detail halves it exactly
SAMPLES_PER_VERTEX = 5.0
PART_SAMPLES = 33 ** 2  # the least image area one part should get (a later multi-chart atlas)


def choose_size(n_vertices: int, n_parts: int = 1) -> tuple[int, str]:
    """(N, reason): the smallest N in SIZES with N^2 >= 5 x n_vertices and >= 33^2 x n_parts, at most 513.

    n_vertices: welded surface vertices; n_parts: connected parts. The reason is one line for the log.
    """
    need = max(SAMPLES_PER_VERTEX * n_vertices, PART_SAMPLES * n_parts)
    size = next((s for s in SIZES if s * s >= need), SIZES[-1])
    why = f"{size}x{size} for {n_vertices} welded vertices (about {SAMPLES_PER_VERTEX:g} samples each"
    if PART_SAMPLES * n_parts > SAMPLES_PER_VERTEX * n_vertices:
        why = f"{size}x{size} for {n_parts} part{'s' if n_parts != 1 else ''} (at least 33x33 samples each"
    if size * size < need:
        why += f"; {size} is the largest chosen"
    return size, why + ")"
