"""Floater's mean-value parametrization of a disk with a fixed convex boundary."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def mean_value_weights(verts: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Floater's mean-value weights.

    verts: (V, 3) float64 positions; faces: (F, 3) int64.
    Returns (V, V) csr with W[i, j] = (tan(a/2) + tan(b/2)) / |v_i - v_j| for each edge ij, where a
    and b are the angles at v_i of the two faces beside the edge. Always positive.
    """
    rows, cols, vals = [], [], []
    scale = np.ptp(verts, axis=0).max() or 1.0
    tiny = 1e-12 * scale
    for k in range(3):
        i, j, l = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        a, b = verts[j] - verts[i], verts[l] - verts[i]
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        half_tan = cross / np.maximum(la * lb + np.einsum("ij,ij->i", a, b), tiny * tiny)
        half_tan = np.maximum(half_tan, 1e-12)
        rows += [i, i]
        cols += [j, l]
        vals += [half_tan / np.maximum(la, tiny), half_tan / np.maximum(lb, tiny)]
    n = len(verts)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def solve_fixed_boundary(weights: sp.csr_matrix, boundary: np.ndarray, boundary_uv: np.ndarray) -> np.ndarray:
    """Each interior vertex at the weighted average of its neighbours, the boundary held fixed.

    weights: (V, V) csr of positive edge weights (row i: the weights of i's neighbours).
    boundary: (B,) vertex ids; boundary_uv: (B, 2) their positions.
    Returns uv (V, 2) float64.
    """
    n = weights.shape[0]
    is_b = np.zeros(n, dtype=bool)
    is_b[boundary] = True
    interior = np.flatnonzero(~is_b)
    uv = np.zeros((n, 2))
    uv[boundary] = boundary_uv
    if len(interior) == 0:
        return uv
    w = weights.tocsr()
    lap = sp.diags(np.asarray(w.sum(axis=1)).ravel()) - w
    lap_ii = lap[interior][:, interior].tocsc()
    rhs = -(lap[interior][:, boundary] @ boundary_uv)
    uv[interior] = spla.splu(lap_ii).solve(np.asarray(rhs))
    return uv


def circle_boundary(verts: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Positions (B, 2) on the unit circle for the boundary loop (B,), spaced by 3D edge length."""
    seg = np.linalg.norm(verts[np.roll(loop, -1)] - verts[loop], axis=1)
    total = seg.sum()
    t = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / (total if total > 0 else 1.0)
    return np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], axis=1)
