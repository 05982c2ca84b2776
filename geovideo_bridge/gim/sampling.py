"""Sampling is a sparse matrix: geometry image of frame t = S @ positions[t].

The chart is fixed for the whole sequence, so the barycentric weights of every pixel are
computed once. Interior pixels take the weights of the chart triangle that contains them;
boundary pixels are sampled along the boundary polyline by arc length, and both copies of a cut
segment read the same row, so seam mates are equal by construction.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..chart.boundary import perimeter_pixels
from ..chart.chart import Chart, side_scale


def triangle_pixels(p: np.ndarray, size: int, chunk: int = 4096):
    """Every (triangle, pixel) pair of an N x N grid whose pixel lies in the triangle's bounding box.

    p: (F, 3, 2) triangle corners in pixel coordinates (column, row). Yields, chunk by chunk of
    triangles, (tri (K,) int64, pix (K,) int64 = row * N + column, bary (K, 3) float64 barycentric
    coordinates of the pixel, negative outside the triangle).
    """
    lo = np.clip(np.floor(p.min(axis=1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(p.max(axis=1)).astype(np.int64), 0, size - 1)
    for c0 in range(0, len(p), chunk):
        sl = slice(c0, c0 + chunk)
        w = hi[sl, 0] - lo[sl, 0] + 1
        h = hi[sl, 1] - lo[sl, 1] + 1
        count = w * h
        tri = np.repeat(np.arange(c0, c0 + len(count)), count)
        off = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        wr = np.repeat(w, count)
        x = lo[tri, 0] + off % wr
        y = lo[tri, 1] + off // wr
        a, b, c = p[tri, 0], p[tri, 1], p[tri, 2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        l1 = ((x - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (y - a[:, 1])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (y - a[:, 1]) - (x - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        yield tri, y * size + x, np.stack([1 - l1 - l2, l1, l2], axis=1)


def rasterize(uv: np.ndarray, faces: np.ndarray, size: int, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Triangle and barycentric weights for every pixel of an N x N grid.

    uv: (V, 2) pixel coordinates (u = column, v = row); faces: (F, 3); size: N.
    Returns (tri (N*N,) int64, bary (N*N, 3) float64). Each pixel takes the triangle it lies most
    inside (largest smallest barycentric coordinate), so pixels on shared edges are never
    empty; a pixel a hair outside every triangle gets the nearest one's clamped weights.
    """
    n_pix = size * size
    best_tri = np.full(n_pix, -1, dtype=np.int64)
    best_score = np.full(n_pix, -np.inf)
    best_bary = np.zeros((n_pix, 3))
    for tri, pix, bary in triangle_pixels(uv[faces], size, chunk):
        score = bary.min(axis=1)
        # a pixel inside a triangle of the chunk takes one of those (score >= 0): the others go before the sort
        inside = score >= 0
        covered = np.zeros(n_pix, dtype=bool)
        covered[pix[inside]] = True
        keep = np.flatnonzero(inside | ~covered[pix])
        tri, pix, score, bary = tri[keep], pix[keep], score[keep], bary[keep]
        order = np.lexsort((score, pix))  # per pixel, the best candidate comes last
        last = np.r_[pix[order][1:] != pix[order][:-1], True]
        sel = order[last]
        better = score[sel] > best_score[pix[sel]]
        sel = sel[better]
        best_tri[pix[sel]] = tri[sel]
        best_score[pix[sel]] = score[sel]
        best_bary[pix[sel]] = bary[sel]
    if (best_tri < 0).any():
        raise RuntimeError(f"{int((best_tri < 0).sum())} pixels are outside every chart triangle")
    clamped = np.clip(best_bary, 0, None)
    return best_tri, clamped / clamped.sum(axis=1, keepdims=True)


def boundary_rows(chart: Chart, n_vertices: int, size: int) -> tuple[np.ndarray, sp.csr_matrix]:
    """Pixel ids (4(N-1),) of the perimeter and their rows (4(N-1), V) over original vertices.

    Pixel k of a cut segment and pixel length - k of its mate get the same row, computed once
    on the segment with the lower index, so both decode to bit-identical positions.
    """
    side, scale = size - 1, side_scale(chart, size)
    rows, cols, vals = [], [], []
    for s, seg in enumerate(chart.segments):
        length = seg.length * scale
        k = np.arange(length)
        canon, kk = (chart.segments[seg.mate], length - k) if 0 <= seg.mate < s else (seg, k)
        t = kk / length
        j = np.clip(np.searchsorted(canon.t, t, side="right") - 1, 0, canon.n_edges - 1)
        span = canon.t[j + 1] - canon.t[j]
        lam = np.where(span > 0, (t - canon.t[j]) / np.where(span > 0, span, 1), 0.0)
        lam = np.clip(lam, 0.0, 1.0)
        r = (seg.start * scale + k) % (4 * side)
        rows += [r, r]
        cols += [canon.vertices[j], canon.vertices[j + 1]]
        vals += [1 - lam, lam]
    n_perim = 4 * side
    m = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_perim, n_vertices))
    m.eliminate_zeros()
    return perimeter_pixels(size), m


def sampling_matrix(chart: Chart, n_vertices: int, size: int) -> sp.csr_matrix:
    """S (N*N, V) at image side N: row r holds the weights of original vertices for pixel r = row * N + column."""
    n_pix = size * size
    tri, bary = rasterize(chart.uv * side_scale(chart, size), chart.faces, size)
    corners = chart.faces[tri]  # (N*N, 3) cut-mesh vertices
    b = sp.csr_matrix((bary.ravel(), (np.repeat(np.arange(n_pix), 3), corners.ravel())),
                      shape=(n_pix, chart.lift.shape[0]))
    interior = (b @ chart.lift).tocsr()
    pix, rows = boundary_rows(chart, n_vertices, size)
    keep = np.ones(n_pix)
    keep[pix] = 0
    place = sp.csr_matrix((np.ones(len(pix)), (pix, np.arange(len(pix)))), shape=(n_pix, len(pix)))
    s = (sp.diags(keep) @ interior + place @ rows).tocsr()
    s.eliminate_zeros()
    s.sort_indices()
    return s
