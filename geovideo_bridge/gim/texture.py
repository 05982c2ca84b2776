"""One texture for all frames: attributes that do not change over time, resampled once into the
geometry image's parametrization (paper section 1: every frame shares one parametrization).

- texture: an input image mapped by per-corner texture coordinates is resampled so that texel
  (u, v) of the new image shows the surface point at chart coordinates (u, v); the unpacked
  grid mesh's own UVs (column, row) / (N - 1) then address it in every frame.
- colours: per-vertex colours are sampled on the image grid like positions are (S @ colours),
  so pixel (i, j) of the colour image belongs to pixel (i, j) of every geometry image.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..chart.chart import Chart
from .sampling import rasterize

TEXTURE_ATTACHMENT = "gvb-texture.png"
COLORS_ATTACHMENT = "gvb-colors.png"
MIME = "image/png"


def parent_faces(chart: Chart, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each chart triangle, the original face it lies in and its corners' weights there.

    Corners of chart triangles are original vertices or points on original edges (corners of
    the square, split chords); the union of their supports is the original face's vertices.
    Returns (parent (Fc,) int64 into faces, weights (Fc, 3, 3): weights[f, i, j] is the weight of
    faces[parent[f], j] in corner i of chart triangle f).
    """
    lift = chart.lift.tocsr()
    n_c = len(chart.faces)
    incidence = sp.csr_matrix((np.ones(3 * n_c), (np.repeat(np.arange(n_c), 3), chart.faces.ravel())),
                              shape=(n_c, lift.shape[0]))
    support = (incidence @ lift).tocsr()
    support.eliminate_zeros()
    counts = np.diff(support.indptr)
    if (counts != 3).any():
        raise ValueError(f"{int((counts != 3).sum())} chart triangles do not lie in one original face")
    support.sort_indices()
    keys = support.indices.reshape(n_c, 3).astype(np.int64)
    sorted_faces = np.sort(faces, axis=1).astype(np.int64)
    v = int(faces.max()) + 1
    code = lambda t: (t[:, 0] * v + t[:, 1]) * v + t[:, 2]  # noqa: E731
    face_codes = code(sorted_faces)
    order = np.argsort(face_codes)
    at = np.searchsorted(face_codes[order], code(keys))
    at = np.minimum(at, len(order) - 1)
    parent = order[at]
    if (face_codes[parent] != code(keys)).any():
        raise ValueError("a chart triangle's vertices are not one original face")
    rows = chart.faces[:, :, None].repeat(3, axis=2)  # (Fc, 3 corners, 3 parent vertices)
    cols = faces[parent][:, None, :].repeat(3, axis=1)
    weights = np.asarray(lift[rows.ravel(), cols.ravel()]).reshape(n_c, 3, 3)
    return parent, weights


def texel_grid(chart: Chart, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Chart triangle and barycentric weights of every texel centre of an R x R image, row 0 at
    the top (v = 1): (tri (R, R), bary (R, R, 3))."""
    uv = chart.uv / chart.grid * resolution - 0.5  # texel centres land on integer lattice points
    tri, bary = rasterize(uv, chart.faces, resolution)
    return tri.reshape(resolution, resolution)[::-1], bary.reshape(resolution, resolution, 3)[::-1]


def resample_texture(chart: Chart, faces: np.ndarray, uv: np.ndarray, faces_uv: np.ndarray,
                     textures: list, resolution: int, face_texture: np.ndarray | None = None) -> np.ndarray:
    """The input textures (H, W, C) uint8 each, addressed by uv (U, 2) through faces_uv (F, 3), as
    an (R, R, C) uint8 image over the chart's square (bilinear; clamped at the image's edges, and
    repeating for coordinates outside [0, 1], as tiled textures expect); see paint for several."""
    parent, weights = parent_faces(chart, faces)
    tri, bary = texel_grid(chart, resolution)
    w = np.einsum("rci,rcij->rcj", bary, weights[tri])  # (R, R, 3) over the parent's corners
    corner_uv = uv[faces_uv[parent[tri]]]  # (R, R, 3, 2)
    return paint(textures, face_texture, np.einsum("rcj,rcjk->rck", w, corner_uv), parent[tri])


def paint(textures: list, face_texture: np.ndarray | None, st: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Texels (R, R, C) uint8 at st (R, R, 2), each texel read from its face's texture: textures[0]
    for every face when face_texture is None, else textures[face_texture[face]] (face (R, R) the
    input face of each texel). With several, C is the most channels any has (RGB gets alpha 255)
    and a material without a texture (None) paints white."""
    if face_texture is None:
        return remap_texture(textures[0], st)
    channels = max((t.shape[2] for t in textures if t is not None), default=3)
    out = np.full(st.shape[:2] + (channels,), 255, np.uint8)
    which = face_texture[face]
    for k, tex in enumerate(textures):
        mine = which == k
        if tex is not None and mine.any():
            out[mine, :tex.shape[2]] = remap_texture(tex, st)[mine]
    return out


def remap_texture(texture: np.ndarray, st: np.ndarray) -> np.ndarray:
    """The input texture (H, W, C) uint8 read at st (R, R, 2), its (s, t) coordinates of every
    texel (row 0 at the top): (R, R, C) uint8, bilinear, repeating outside [0, 1]."""
    import cv2

    resolution = st.shape[0]
    st = np.where((st < 0) | (st > 1), np.mod(st, 1.0), st)
    h, wid = texture.shape[:2]
    map_x = (st[..., 0] * wid - 0.5).astype(np.float32)
    map_y = ((1 - st[..., 1]) * h - 0.5).astype(np.float32)
    out = cv2.remap(np.ascontiguousarray(texture), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(resolution, resolution, -1).squeeze(-1) if texture.ndim == 2 else out


def resample_atlas_texture(atlas, labels: np.ndarray, faces: np.ndarray, uv: np.ndarray, faces_uv: np.ndarray,
                           textures: list, resolution: int, face_texture: np.ndarray | None = None) -> np.ndarray:
    """resample_texture for an atlas (gim/atlas.py): each chart's faces (its own list, or those
    labelled k, labels (F,)) into the chart's rectangle of the R x R texel space, so that the grid
    mesh's UVs (column, row) / (N - 1) of the whole image address it; texels between charts copy the
    nearest chart texel. One chart filling the image gives resample_texture's image. Several textures
    (face_texture (F,) each face's): each texel is read from its own face's (paint)."""
    from scipy import ndimage

    if len(atlas.charts) == 1:
        return resample_texture(atlas.charts[0].chart, faces, uv, faces_uv, textures, resolution, face_texture)
    r, n = resolution, atlas.size
    st = np.full((r, r, 2), np.nan)  # row 0 at v = 0 here; flipped at the end
    face = np.zeros((r, r), np.int64)
    for k, c in enumerate(atlas.charts):
        mine = np.flatnonzero(labels == k) if c.faces is None else c.faces
        parent, weights = parent_faces(c.chart, np.searchsorted(c.vertices, faces[mine]))
        x0, y0 = (int(np.ceil(o / (n - 1) * r - 0.5)) for o in (c.col, c.row))
        x1, y1 = (int(np.floor((o + c.side - 1) / (n - 1) * r - 0.5)) for o in (c.col, c.row))
        m = min(x1 - x0, y1 - y0, r - 1 - x0, r - 1 - y0) + 1
        if m < 1:
            continue
        scale = (c.side - 1) / c.chart.grid
        texel_uv = (c.chart.uv * scale + [c.col, c.row]) / (n - 1) * r - 0.5 - [x0, y0]
        tri, bary = rasterize(texel_uv, c.chart.faces, m)
        w = np.einsum("pi,pij->pj", bary, weights[tri])
        corner_uv = uv[faces_uv[mine[parent[tri]]]]  # (m*m, 3, 2)
        st[y0:y0 + m, x0:x0 + m] = np.einsum("pj,pjk->pk", w, corner_uv).reshape(m, m, 2)
        face[y0:y0 + m, x0:x0 + m] = mine[parent[tri]].reshape(m, m)
    empty = np.isnan(st[..., 0])
    if empty.any():
        _, (ri, ci) = ndimage.distance_transform_edt(empty, return_indices=True)
        st, face = st[ri, ci], face[ri, ci]
    return paint(textures, face_texture, st[::-1], face[::-1])


def colors_image(sampling: sp.csr_matrix, colors: np.ndarray, size: int) -> np.ndarray:
    """Per-vertex colours (V, C) in [0, 1] on the image grid: (N, N, C) uint8."""
    return np.rint(np.clip(sampling @ colors, 0, 1) * 255).astype(np.uint8).reshape(size, size, -1)
