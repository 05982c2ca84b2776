"""Levels of detail: every 2^L-th row and column of a geometry image (paper section 4.2; the
wavelet coder's own approximation of them from its coarse bands, coding/wavelet.py).

Cut-nodes sit on multiples of 2^L for every level the chart was made for, and seam mates
keep their distance to the cut-nodes, so the decimated boundary still pairs up: seams stay
closed at every level. Everything here works from the sideband alone (image side, cut-node
pixels, seam groups).
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from .gridmesh import atlas_grid_mesh, grid_mesh


def level_size(size: int, level: int) -> int:
    """Image side at level L: (N - 1) / 2^L + 1 (257 -> 129 -> 65 ...)."""
    return (size - 1) // (1 << level) + 1


def max_level(size: int, cut_pixels: Iterable[int]) -> int:
    """The coarsest level whose grid holds every cut-node pixel (flat ids in the N x N image) and
    is at least 5 pixels a side (a 3 x 3 grid cannot close a cut surface)."""
    r, c = np.divmod(np.fromiter(cut_pixels, dtype=np.int64), size)
    level = 0
    while (size - 1) % (2 << level) == 0 and (size - 1) // (2 << level) >= 4:
        step = 2 << level
        if np.any(r % step) or np.any(c % step):
            break
        level += 1
    return level


def on_level_grid(pixels, size: int, level: int) -> np.ndarray:
    """The flat pixel ids (K,) of the N x N image that lie on the level-L grid (rows and columns
    multiples of 2^L), in order, still as ids in the N x N image."""
    pixels = np.asarray(pixels, dtype=np.int64)
    r, c = np.divmod(pixels, size)
    return pixels[(r % (1 << level) == 0) & (c % (1 << level) == 0)]


def level_pixels(pixels, size: int, level: int) -> np.ndarray:
    """Flat pixel ids (K,) of the N x N image -> the flat ids in the level-L image (n x n) of
    those on its grid (on_level_grid), in order; the others are left out."""
    r, c = np.divmod(on_level_grid(pixels, size, level), size)
    return (r >> level) * level_size(size, level) + (c >> level)


def level_groups(groups, size: int, level: int) -> list[list[int]]:
    """Seam groups (flat ids in the N x N image) at level L: each group's members on the level's
    grid, as ids in its n x n image, where at least two are (the seam mates of a grid pixel are
    grid pixels, so a group lies on the grid or off it as a whole)."""
    return level_groups_in(groups, size, level, level_pixels)


def level_groups_in(groups, size: int, level: int, ids=on_level_grid) -> list[list[int]]:
    """level_groups with the members given by ``ids`` (default: as ids of the N x N image, for
    reading the level straight from full-size samples)."""
    if level == 0:
        return [list(g) for g in groups]
    if not groups:
        return []
    members = np.concatenate([np.asarray(g, dtype=np.int64) for g in groups])   # all groups at once
    label = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    r, c = np.divmod(members, size)
    on = (r % (1 << level) == 0) & (c % (1 << level) == 0)
    kept, label = ids(members[on], size, level), label[on]       # all on the grid: ids keeps them all, in order
    runs = np.split(kept, np.flatnonzero(np.diff(label)) + 1)
    return [g.tolist() for g in runs if len(g) >= 2]


def decimate(image: np.ndarray, level: int) -> np.ndarray:
    """(N, N, C) -> (N', N', C): every 2^L-th row and column."""
    step = 1 << level
    return image[::step, ::step]


def level_cost(size: int, seam_groups, level: int, rects: np.ndarray | None = None) -> dict:
    """What decoding one frame at `level` gives and costs, from the header alone.

    {"level", "size", "vertices", "triangles", "mesh_bytes", "image_bytes"}: the welded output
    mesh; the memory of one decoded frame's float64 positions (M, 3); and of the float64 geometry
    image (N, N, 3) the decoder holds while reading it (at full size: every codec but the wavelet
    coder decodes every pixel before the level's are taken, so a level costs at most that). seam_groups: the sideband's (flat pixel ids); rects: (K, 3) its charts (row, col,
    side), None for one chart filling the image.
    """
    mesh = (grid_mesh(size, seam_groups, step=1 << level) if rects is None
            else atlas_grid_mesh(size, rects, seam_groups, step=1 << level))
    n = level_size(size, level)
    return {"level": level, "size": n, "vertices": int(len(mesh.vertex_pixels)), "triangles": int(len(mesh.faces)),
            "mesh_bytes": int(len(mesh.vertex_pixels) * 3 * 8), "image_bytes": int(size * size * 3 * 8)}
