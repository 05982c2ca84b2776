"""Stretch-minimizing interior parametrization by iterative reweighting (Yoshizawa, Belyaev & Seidel 2004).

Start from Floater's map; after each solve, divide every weight w_ij by the stretch of the
neighbour j raised to a power, so neighbours of undersampled vertices pull less and the
undersampled regions open up. The weights stay positive, so with the convex square boundary
every solve is a bijective (Tutte) map: no triangle can flip. The iterate with the lowest mean
L2 stretch is kept.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .floater import solve_fixed_boundary
from .stretch import face_stretch, mean_l2_stretch


def vertex_stretch(uv: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) per-vertex L2 stretch: sqrt of the surface-area-weighted mean of l2^2 over its faces.

    Normalized by the whole map's scale so that 1 means as stretched as the average.
    """
    l2, _, area3 = face_stretch(uv, verts, faces)
    l2 = np.where(np.isfinite(l2), l2, np.nanmax(np.where(np.isfinite(l2), l2, np.nan)))
    n = len(verts)
    num = np.bincount(faces.ravel(), np.repeat(area3 * l2 ** 2, 3), minlength=n)
    den = np.bincount(faces.ravel(), np.repeat(area3, 3), minlength=n)
    sigma = np.sqrt(num / np.maximum(den, 1e-300))
    scale = np.sqrt((area3 * l2 ** 2).sum() / max(area3.sum(), 1e-300))
    return np.where(den > 0, sigma / scale, 1.0)


def stretch_minimize(verts: np.ndarray, faces: np.ndarray, weights: sp.csr_matrix, boundary: np.ndarray,
                     boundary_uv: np.ndarray, iterations: int = 10, power: float = 0.5,
                     patience: int = 2) -> tuple[np.ndarray, list[float]]:
    """Reweighted solves from Floater's weights with the boundary fixed.

    verts (V, D) the signal the map is judged against (D = 3: one reference frame; 3K: K frames side
    by side, see chart.param_signal), faces (F, 3), weights (V, V) positive Floater weights,
    boundary (B,) ids with boundary_uv (B, 2). At most `iterations` solves; stops early once
    `patience` solves in a row improve the best mean stretch by less than 0.5%; a solve that makes
    it worse is discarded and the next one steps from the best weights with half the power.
    Returns (best uv
    (V, 2), mean L2 stretch of every iterate, the Floater map first).
    """
    w = weights.tocsr().copy()
    uv = solve_fixed_boundary(w, boundary, boundary_uv)
    best_uv, best, best_w = uv, float(mean_l2_stretch(uv, verts, faces)), w
    history, stale = [best], 0
    for _ in range(iterations):
        sigma = vertex_stretch(best_uv, verts, faces)
        w = (best_w @ sp.diags(1.0 / np.maximum(sigma, 1e-12) ** power)).tocsr()
        uv = solve_fixed_boundary(w, boundary, boundary_uv)
        m = float(mean_l2_stretch(uv, verts, faces))
        history.append(m)
        stale = stale + 1 if not m < best * 0.995 else 0
        if np.isfinite(m) and m < best:
            best_uv, best, best_w = uv, m, w
        else:
            power *= 0.5  # overshot: step again from the best weights, half as far
        if stale >= patience:
            break
    return best_uv, history
