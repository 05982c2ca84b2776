"""Geometric stretch of a map from the parameter domain to the surface (Sander et al. 2001)."""

from __future__ import annotations

import numpy as np


def signed_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) signed parametric area of each face, positive when counter-clockwise in (u, v)."""
    p = uv[faces]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / 2


def face_stretch(uv: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-face stretch of the piecewise-linear map uv -> verts.

    uv: (V, 2) parameter positions; verts: (V, D) or (T, V, D) surface positions (D = 3, or 3K for K
    frames' positions side by side); faces: (F, 3).
    Returns (l2, linf, area3d), each (F,) or (T, F): the root-mean-square and the largest singular
    value of the Jacobian (undersampling), and the face's surface area in R^D. Faces with no
    parametric area get infinite stretch.
    """
    p = uv[faces]  # (F, 3, 2)
    s, t = p[..., 0], p[..., 1]
    area2 = signed_areas(uv, faces)
    q = verts[..., faces, :]  # (..., F, 3, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / (2 * area2)
        ss = (q[..., 0, :] * (t[:, 1] - t[:, 2])[:, None] + q[..., 1, :] * (t[:, 2] - t[:, 0])[:, None]
              + q[..., 2, :] * (t[:, 0] - t[:, 1])[:, None]) * inv[:, None]
        st = (q[..., 0, :] * (s[:, 2] - s[:, 1])[:, None] + q[..., 1, :] * (s[:, 0] - s[:, 2])[:, None]
              + q[..., 2, :] * (s[:, 1] - s[:, 0])[:, None]) * inv[:, None]
        a = np.einsum("...i,...i->...", ss, ss)
        b = np.einsum("...i,...i->...", ss, st)
        c = np.einsum("...i,...i->...", st, st)
        l2 = np.sqrt((a + c) / 2)
        linf = np.sqrt(np.maximum((a + c + np.sqrt((a - c) ** 2 + 4 * b * b)) / 2, 0))
    flat = ~(area2 > 0)
    l2 = np.where(flat, np.inf, l2)
    linf = np.where(flat, np.inf, linf)
    return l2, linf, triangle_areas(q[..., 1, :] - q[..., 0, :], q[..., 2, :] - q[..., 0, :])


def triangle_areas(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """(...,) areas of the triangles spanned by edge vectors e1, e2 (..., D): the cross product for
    D = 3, else Lagrange's identity 0.5 sqrt(|e1|^2 |e2|^2 - (e1.e2)^2)."""
    if e1.shape[-1] == 3:
        return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=-1)
    dot = np.einsum("...i,...i->...", e1, e2)
    gram = np.einsum("...i,...i->...", e1, e1) * np.einsum("...i,...i->...", e2, e2) - dot * dot
    return 0.5 * np.sqrt(np.maximum(gram, 0))


def mean_l2_stretch(uv: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted L2 stretch of the whole map, 1.0 for an isometry up to scale.

    verts (V, 3) gives a float; (T, V, 3) gives (T,) one value per frame.
    L2(M) = sqrt(sum l2^2 A3 / sum A3) * sqrt(sum A2 / sum A3)  (Sander et al. 2001, eq. 2 normalized).
    """
    l2, _, area3 = face_stretch(uv, verts, faces)
    return normalized_l2(l2, area3, np.abs(signed_areas(uv, faces)))


def normalized_l2(l2: np.ndarray, area3: np.ndarray, area2: np.ndarray) -> np.ndarray:
    """The normalized mean L2 stretch from per-face l2 (..., F), surface areas (..., F), parametric areas (F,)."""
    a3 = area3.sum(axis=-1)
    with np.errstate(invalid="ignore"):
        return np.sqrt((l2 ** 2 * area3).sum(axis=-1) / a3) * np.sqrt(area2.sum() / a3)
