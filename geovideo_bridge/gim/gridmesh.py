"""The mesh of a geometry image: grid triangulated along one fixed diagonal, seam mates welded."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class GridMesh:
    """Connectivity shared by every decoded frame.

    vertex_pixels: (M,) flat pixel id (row * N + column) read for each output vertex.
    faces:         (F, 3) int64 over output vertices.
    uv:            (U, 2) float64 texture coordinates in [0, 1] of the pixels the faces use.
    faces_uv:      (F, 3) int64 into uv: each face corner's own texture coordinate (the two
                   sides of a seam share a vertex but keep their own uv).
    """

    vertex_pixels: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    faces_uv: np.ndarray


def grid_faces(size: int) -> np.ndarray:
    """(2 (N-1)^2, 3) triangles over flat pixel ids, every quad split along the same diagonal.

    Counter-clockwise in (u = column, v = row), the orientation of the chart.
    """
    r, c = np.meshgrid(np.arange(size - 1), np.arange(size - 1), indexing="ij")
    a = (r * size + c).ravel()
    b, d = a + 1, a + size
    cc = d + 1
    return np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)]).astype(np.int64)


def grid_mesh(size: int, groups: Sequence[Sequence[int]], step: int = 1) -> GridMesh:
    """Triangulate the grid of an N x N image, decimated by `step`, welding every seam group.

    Faces that collapse after welding (two corners in one group) are dropped, and so are pairs
    of faces folded onto each other; pixels no face uses are left out.
    """
    used, faces, uv_pixels, faces_uv = grid_mesh_pixels(size, groups, step)
    r, c = np.divmod(uv_pixels, size)
    uv = np.stack([c, r], axis=1) / (size - 1)
    return GridMesh(vertex_pixels=used, faces=faces, uv=uv, faces_uv=faces_uv)


def grid_mesh_pixels(size: int, groups: list[list[int]], step: int = 1
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """grid_mesh's parts with texture coordinates as flat pixel ids: (vertex_pixels (M,), faces (F, 3),
    uv_pixels (U,), faces_uv (F, 3))."""
    coarse = np.arange(0, size, step)
    n = len(coarse)
    pixel_of = (coarse[:, None] * size + coarse[None, :]).ravel()  # coarse index -> flat pixel
    rep = np.arange(size * size)
    grouped = np.zeros(size * size, dtype=bool)
    for g in groups:
        rep[np.asarray(g, dtype=np.int64)] = min(g)  # a tuple index would mean one element of an N-d array
        grouped[np.asarray(g, dtype=np.int64)] = True
    tri_px = pixel_of[grid_faces(n)]
    # only faces with a corner in a seam group can collapse or fold (the others are distinct grid triangles)
    near = np.flatnonzero(grouped[tri_px].any(axis=1))
    w = rep[tri_px[near]]
    ok = (w[:, 0] != w[:, 1]) & (w[:, 1] != w[:, 2]) & (w[:, 2] != w[:, 0])
    # where a cut ends at a corner of the square, welding folds the corner quad into two
    # coincident triangles of opposite orientation: drop both, the seam closes without them
    sorted_px = np.sort(w, axis=1).astype(np.int64)
    key = (sorted_px[:, 0] * (size * size) + sorted_px[:, 1]) * (size * size) + sorted_px[:, 2]
    keys, counts = np.unique(key[ok], return_counts=True)
    keep = np.ones(len(tri_px), dtype=bool)
    keep[near] = ok & ~np.isin(key, keys[counts > 1])
    tri_px = tri_px[keep]
    welded = rep[tri_px]
    used, faces = _compact(welded, size * size)
    uv_pixels, faces_uv = _compact(tri_px, size * size)
    return (used, faces.reshape(-1, 3).astype(np.int64), uv_pixels, faces_uv.reshape(-1, 3).astype(np.int64))


def _compact(ids: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(ids, return_inverse=True) for ids in 0..n-1 (the sorted ids used, each id's
    index among them), from a mask of the n ids instead of a sort."""
    used = np.zeros(n, dtype=bool)
    used[ids.ravel()] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[ids]
