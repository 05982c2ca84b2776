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
    return map_stretch(ParamTerms.of(uv, faces), verts, linf=True)


class ParamTerms:
    """What face_stretch needs of the parametrization alone (uv (V, 2), faces (F, 3)), computed
    once for a chart that many frames are measured on: the faces, their signed parametric areas
    (F,), the differences of the corners' t and s coordinates ((F, 1) each, in face_stretch's
    order), 1 / (2 area) (F, 1) and the faces without area (F,)."""

    def __init__(self, faces, area2, dt, ds, inv, flat):
        self.faces, self.area2, self.dt, self.ds, self.inv, self.flat = faces, area2, dt, ds, inv, flat
        self.corners = tuple(np.ascontiguousarray(faces[:, k]) for k in range(3))  # (F,) each, for take

    @classmethod
    def of(cls, uv: np.ndarray, faces: np.ndarray) -> "ParamTerms":
        p = uv[faces]  # (F, 3, 2)
        s, t = p[..., 0], p[..., 1]
        area2 = signed_areas(uv, faces)
        dt = tuple((t[:, i] - t[:, j])[:, None] for i, j in ((1, 2), (2, 0), (0, 1)))
        ds = tuple((s[:, i] - s[:, j])[:, None] for i, j in ((2, 1), (0, 2), (1, 0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = (1.0 / (2 * area2))[:, None]
        return cls(faces, area2, dt, ds, inv, ~(area2 > 0))


def map_stretch(terms: ParamTerms, verts: np.ndarray, linf: bool = False):
    """face_stretch's (l2, linf, area3d) for the parametrization of terms (ParamTerms.of) and
    verts (V, D) or (T, V, D); linf is None unless asked for. The corners are gathered one by one
    into contiguous (..., F, D) arrays and worked on in place (the same operations in the same
    order as on strided views of a (..., F, 3, D) gather, so the same bits, a third less time)."""
    q0, q1, q2 = (verts.take(c, axis=-2) for c in terms.corners)  # (..., F, D) each
    dt, ds, inv = terms.dt, terms.ds, terms.inv
    with np.errstate(divide="ignore", invalid="ignore"):
        ss = q0 * dt[0]
        ss += q1 * dt[1]
        ss += q2 * dt[2]
        ss *= inv
        st = q0 * ds[0]
        st += q1 * ds[1]
        st += q2 * ds[2]
        st *= inv
        a = np.einsum("...i,...i->...", ss, ss)
        c = np.einsum("...i,...i->...", st, st)
        l2 = a + c
        l2 /= 2
        np.sqrt(l2, out=l2)
        big = None
        if linf:
            b = np.einsum("...i,...i->...", ss, st)
            big = np.sqrt(np.maximum((a + c + np.sqrt((a - c) ** 2 + 4 * b * b)) / 2, 0))
            big[..., terms.flat] = np.inf
    l2[..., terms.flat] = np.inf
    q1 -= q0
    q2 -= q0
    return l2, big, triangle_areas(q1, q2)


def triangle_areas(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """(...,) areas of the triangles spanned by edge vectors e1, e2 (..., D): the cross product for
    D = 3, else Lagrange's identity 0.5 sqrt(|e1|^2 |e2|^2 - (e1.e2)^2)."""
    if e1.shape[-1] == 3:
        return 0.5 * np.sqrt(np.add.reduce(np.square(cross3(e1, e2)), axis=-1))
    dot = np.einsum("...i,...i->...", e1, e2)
    gram = np.einsum("...i,...i->...", e1, e1) * np.einsum("...i,...i->...", e2, e2) - dot * dot
    return 0.5 * np.sqrt(np.maximum(gram, 0))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (..., 3) arrays: np.cross's operations in its order (the same bits), without its
    axis moves and copies."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    tmp = np.empty(out.shape[:-1], dtype=out.dtype)
    for o, (x, y, z, w) in enumerate(((a1, b2, a2, b1), (a2, b0, a0, b2), (a0, b1, a1, b0))):
        np.multiply(x, y, out=out[..., o])
        out[..., o] -= np.multiply(z, w, out=tmp)
    return out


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
