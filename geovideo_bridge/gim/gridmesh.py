"""The mesh of a geometry image: grid triangulated along one fixed diagonal, seam mates welded;
for an atlas (gim/atlas.py) every chart's on its rectangle, from the sideband's layout alone
(chart_labels and the rest here need numpy only: unpack and gvb info never import the chart stage)."""

from __future__ import annotations

import itertools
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


def grid_faces(size: int, dtype=np.int64) -> np.ndarray:
    """(2 (N-1)^2, 3) triangles over flat pixel ids, every quad split along the same diagonal:
    first every quad's (a, a + 1, a + N + 1), then every quad's (a, a + N + 1, a + N), a = its
    top-left pixel, quads in row-major order.

    Counter-clockwise in (u = column, v = row), the orientation of the chart.
    """
    m = size - 1
    a = (np.arange(m, dtype=dtype)[:, None] * size + np.arange(m, dtype=dtype)).reshape(-1)
    out = np.empty((2, m * m, 3), dtype=dtype)  # written in place: no (F, 3) temporaries
    out[:, :, 0] = a
    np.add(a, 1, out=out[0, :, 1])
    np.add(a, size + 1, out=out[0, :, 2])
    out[1, :, 1] = out[0, :, 2]
    np.add(a, size, out=out[1, :, 2])
    return out.reshape(-1, 3)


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
    ids = np.int32 if size * size < 1 << 31 else np.int64  # pixel ids inside: half int64's memory traffic
    coarse = np.arange(0, size, step, dtype=ids)
    n = len(coarse)
    rep = np.arange(size * size, dtype=ids)
    grouped = np.zeros(size * size, dtype=bool)
    if groups:
        # every member's group minimum; a pixel in several groups takes its last group's, as one
        # assignment per group would
        members = np.fromiter(itertools.chain.from_iterable(groups), dtype=np.int64)
        mins = np.repeat([min(g) for g in groups], [len(g) for g in groups]).astype(ids)
        _, last = np.unique(members[::-1], return_index=True)
        last = len(members) - 1 - last
        rep[members[last]] = mins[last]
        grouped[members] = True
    tri_px = grid_faces(n, ids)
    if step != 1:
        tri_px = (coarse[:, None] * size + coarse[None, :]).ravel()[tri_px]  # coarse index -> flat pixel
    # only faces with a corner in a seam group can collapse or fold (the others are distinct grid triangles)
    corner = grouped[tri_px]
    near = np.flatnonzero(corner[:, 0] | corner[:, 1] | corner[:, 2])
    w = rep[tri_px[near]]
    ok = (w[:, 0] != w[:, 1]) & (w[:, 1] != w[:, 2]) & (w[:, 2] != w[:, 0])
    # where a cut ends at a corner of the square, welding folds the corner quad into two
    # coincident triangles of opposite orientation: drop both, the seam closes without them
    sorted_px = np.sort(w, axis=1).astype(np.int64)
    key = (sorted_px[:, 0] * (size * size) + sorted_px[:, 1]) * (size * size) + sorted_px[:, 2]
    keys, counts = np.unique(key[ok], return_counts=True)
    keep = np.ones(len(tri_px), dtype=bool)
    keep[near] = ok & ~np.isin(key, keys[counts > 1])
    tri_px = np.compress(keep, tri_px, axis=0)  # 5x a boolean index of the rows
    welded = rep[tri_px]
    used, faces = _compact(welded, size * size)
    uv_pixels, faces_uv = _compact(tri_px, size * size)
    return used, faces, uv_pixels, faces_uv


def _compact(ids: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(ids, return_inverse=True) for ids in 0..n-1 (the sorted ids used (intp), each
    id's index among them (int64, ids' shape)), from the counts of the n ids instead of a sort."""
    used = np.bincount(ids.reshape(-1), minlength=n) > 0
    rank = np.cumsum(used)
    rank -= 1
    return np.flatnonzero(used), rank.astype(np.int64, copy=False)[ids]


def chart_labels(size: int, rects: np.ndarray) -> np.ndarray:
    """(N, N) int64 chart of every pixel, -1 for gutter pixels."""
    out = np.full((size, size), -1, dtype=np.int64)
    for k, (r, c, s) in enumerate(np.asarray(rects).reshape(-1, 3)):
        out[r:r + s, c:c + s] = k
    return out


def chart_mask(size: int, rects: np.ndarray) -> np.ndarray:
    """(N, N) bool, True on chart pixels."""
    return chart_labels(size, rects) >= 0


def packing_efficiency(size: int, rects: np.ndarray) -> float:
    """Chart pixels / N^2."""
    return float(chart_mask(size, rects).sum()) / (size * size)


def nearest_chart_pixel(size: int, rects: np.ndarray) -> np.ndarray:
    """(N*N,) int64 flat id of the nearest chart pixel of every pixel (itself on a chart pixel)."""
    mask = chart_mask(size, rects)
    if mask.all():
        return np.arange(size * size, dtype=np.int64)
    from scipy import ndimage  # here: gvb info and unpack need the layout, not this (0.3 s)

    _, (ri, ci) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return (ri * size + ci).ravel().astype(np.int64)


def level_rects(rects: np.ndarray, level: int) -> np.ndarray:
    """(K, 3) (row, col, side) of every chart in the image decimated by 2^level."""
    r = np.asarray(rects, dtype=np.int64).reshape(-1, 3)
    return np.stack([r[:, 0] >> level, r[:, 1] >> level, ((r[:, 2] - 1) >> level) + 1], axis=1)


def to_image(local: np.ndarray, side: int, row: int, col: int, size: int) -> np.ndarray:
    """Flat pixel ids of a side x side chart image placed at (row, col) -> flat ids in the N x N image."""
    r, c = np.divmod(np.asarray(local, dtype=np.int64), side)
    return (r + row) * size + c + col


def atlas_grid_mesh(size: int, rects: np.ndarray, groups: list[list[int]], step: int = 1) -> GridMesh:
    """The grid mesh of every chart (gridmesh.grid_mesh on its rectangle, decimated by step, its seam
    groups welded), vertex ids running on from chart to chart; gutter pixels are not meshed.

    Works from the sideband alone: rects (K, 3) (row, col, side), groups as flat image pixel ids.
    Texture coordinates are the pixels' (column, row) / (N - 1) in the whole image.
    """
    rects = np.asarray(rects, dtype=np.int64).reshape(-1, 3)
    labels = chart_labels(size, rects).ravel()
    by_chart: list[list[list[int]]] = [[] for _ in rects]
    across = []  # groups over several charts (the links of a split part): welded after meshing
    for g in groups:
        k = labels[np.asarray(g)]
        if (k == k[0]).all():
            by_chart[k[0]].append(g)
            continue
        across.append(g)
        for c in np.unique(k):
            mine = np.asarray(g)[k == c]
            if len(mine) > 1:
                by_chart[c].append(mine.tolist())
    parts, n_vertices, n_uv = [], 0, 0
    for (r0, c0, s), chart_groups in zip(rects.tolist(), by_chart):
        local = [((np.asarray(g) // size - r0) * s + np.asarray(g) % size - c0).tolist() for g in chart_groups]
        used, faces, uv_pixels, faces_uv = grid_mesh_pixels(s, local, step)
        parts.append((to_image(used, s, r0, c0, size), faces + n_vertices, to_image(uv_pixels, s, r0, c0, size),
                      faces_uv + n_uv))
        n_vertices, n_uv = n_vertices + len(used), n_uv + len(uv_pixels)
    vertex_pixels, faces, uv_pixels, faces_uv = (np.concatenate(x) for x in zip(*parts))
    if across:
        vertex_pixels, faces = weld_groups(vertex_pixels, faces, across, size)
    r, c = np.divmod(uv_pixels, size)
    return GridMesh(vertex_pixels=vertex_pixels, faces=faces, uv=np.stack([c, r], axis=1) / (size - 1),
                    faces_uv=faces_uv)


def weld_groups(vertex_pixels: np.ndarray, faces: np.ndarray, groups: list[list[int]], size: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Merge the vertices (M,) (their pixels) of a grid mesh whose pixels share a group; faces (F, 3)
    renumbered. Returns (vertex_pixels (M',), faces)."""
    rep = np.arange(size * size)
    for g in groups:
        rep[np.asarray(g)] = min(g)
    merged, index = np.unique(rep[vertex_pixels], return_inverse=True)
    return merged, index.ravel()[faces]
