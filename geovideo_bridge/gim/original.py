"""The input's own mesh, read back from geometry images.

Every input vertex has a place in the image (its chart coordinates; a vertex on the cut has
several, all sampling the same point once the seams are closed). Packing stores the input's
layout: the faces, each vertex's place, the per-corner texture coordinates, the vertex colours
and the material's name (or, for an input with several materials, their names and each face's
material), exactly as they came; the input's texture image (each material's) goes beside it as
its own attachment, the file it was read from byte for byte. Unpacking reads each vertex from the
decoded image, so the result has the input's vertices (same count, same order), faces, UVs,
texture and colours. Each pixel inside a chart triangle is the barycentric combination of its
corners (gim/sampling.py), so where the file stores each face's triangle in the image (CORN/CPLC/
NOTR below) the vertices are read by least squares over those pixels (vertex_reader: exact up to
quantization for a lossless image, averaging the noise of a lossy one); older files are read by
interpolating on the grid's own triangles at each vertex's place.

Attachment format (little-endian), version 2: a header (magic, version, vertices V, faces F,
image side N), then sections of (tag, dtype, flags, rows, columns, deflated length) and their
zlib stream: PLAC (V, 2) uint16 places on a 16-bit grid over the image (1/255 pixel at 257);
FACE (3F,) int32 deltas of the flattened faces; optional UV (U, 2) float32 when that is exact
(flag 1: v stored as 1 - v, glTF's convention) else float64, FUV (3F,) int32 deltas of faces_uv;
COLR (V, C) uint8 or uint16 (k / 255, k / 65535), float32 or float64, whichever holds the colours
exactly; MATL the material's name in UTF-8. Version 3 (written only for several materials) adds
MATS, the materials' names in UTF-8, each ended by a NUL (an empty name: none), and FMAT (F,)
uint8 or uint16, each face's material. Versions 1 (places and faces only) and 2 still read.
Optional in versions 2 and 3 (readers that predate them skip them and read bilinearly): CORN
(K,) int32 deltas of the corners (3 f + k) whose place in the chart triangle of face f is not its
vertex's (a vertex on a cut has a place on each side), CPLC (K, 2) uint16 those places on PLAC's
grid, NOTR (M,) int32 deltas of the faces that are no chart triangle (split by the cut, degenerate).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..animation import Animation, Material
from ..chart.chart import Chart, side_scale
from ..errors import GvbError
from .sampling import triangle_pixels

ATTACHMENT = "gvb-connectivity.bin"
SOURCE_TEXTURE = "gvb-source-texture"  # + .png or .jpg: the input's own texture file (-K: material K's)
TEXTURE_ROLE = "source_texture"  # the sideband's role of that file (_K: material K's)
MIME = "application/octet-stream"
MAGIC = b"GVBC"
VERSION = 3
_HEADER = struct.Struct("<4sBxxxIIH")  # magic, version, vertices, faces, image side
_SECTION = struct.Struct("<4scBxIII")  # tag, dtype (struct code), flags, rows, columns, deflated bytes
MAX_BOX_COVER = 32  # at most this many times N^2 + 4 F pixels in the faces' bounding boxes
_DTYPES = {b"B": "<u1", b"H": "<u2", b"i": "<i4", b"f": "<f4", b"d": "<f8"}
_CODES = {np.dtype(v): k for k, v in _DTYPES.items()}
FLIP_V = 1


@dataclass(frozen=True)
class Original:
    """The input's layout. faces (F, 3) int64; places (V, 2) float64 (column, row) pixels;
    uv (U, 2) float64 (OBJ convention) with faces_uv (F, 3) int64, or None; colors (V, C)
    float64 in [0, 1] or None; material: its name or None; with several materials, their
    names (each str or None) in materials and face_materials (F,) int64 into them; corners
    (F, 3, 2) float64 (column, row) pixels of each face's corners in its chart triangle, NaN for a
    face that is none, or None (not stored: read bilinearly)."""

    faces: np.ndarray
    places: np.ndarray
    uv: np.ndarray | None = None
    faces_uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    material: str | None = None
    materials: tuple[str | None, ...] = ()
    face_materials: np.ndarray | None = None
    corners: np.ndarray | None = None


def vertex_places(chart: Chart, n_vertices: int, size: int) -> np.ndarray:
    """(V, 2) float64 (column, row) pixel coordinates of each original vertex in an N x N image.

    Each vertex takes the first cut-mesh vertex that is a copy of it (lift row with a single 1).
    """
    lift = chart.lift.tocsr()
    nnz = np.diff(lift.indptr)
    copies = np.flatnonzero(nnz == 1)
    source = lift.indices[lift.indptr[copies]]
    first = np.full(n_vertices, -1, dtype=np.int64)
    first[source[::-1]] = copies[::-1]  # the lowest copy wins
    if (first < 0).any():
        raise ValueError(f"{int((first < 0).sum())} vertices have no copy in the chart")
    return chart.uv[first] * side_scale(chart, size)


def input_places(places: np.ndarray, vertex_map: np.ndarray) -> np.ndarray:
    """(V_in, 2) the place of every input vertex from the places (V, 2) of the vertices it was
    welded into (vertex_map (V_in,), -1 for a vertex in no face: it has no surface point and is
    placed at pixel (0, 0))."""
    vertex_map = np.asarray(vertex_map, dtype=np.int64)
    out = np.zeros((len(vertex_map), 2))
    used = vertex_map >= 0
    out[used] = places[vertex_map[used]]
    return out


def face_corner_places(welded: np.ndarray, places: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 2) float64 place of every corner of faces (F, 3) (mesh vertex ids) in the chart
    triangle on the same three vertices, NaN for a face with none. welded (K, 3), places (K, 3, 2):
    the charts' triangles (gim/atlas.py atlas_triangles)."""
    faces = np.asarray(faces, dtype=np.int64)
    out = np.full((len(faces), 3, 2), np.nan)
    if not len(welded) or not len(faces):
        return out
    n = int(max(welded.max(), faces.max())) + 1

    def keyed(tris):  # (key of the sorted triple, the sorting order, the sorted triple)
        order = np.argsort(tris, axis=1, kind="stable")
        s = np.take_along_axis(tris, order, axis=1)
        return (s[:, 0] * n + s[:, 1]) * n + s[:, 2], order, s
    k_tri, o_tri, s_tri = keyed(np.asarray(welded, dtype=np.int64))
    k_face, o_face, s_face = keyed(faces)
    by_key = np.argsort(k_tri, kind="stable")
    at = np.clip(np.searchsorted(k_tri[by_key], k_face), 0, len(k_tri) - 1)
    tri = by_key[at]
    found = (k_tri[tri] == k_face) & (s_face[:, 0] < s_face[:, 1]) & (s_face[:, 1] < s_face[:, 2])
    f, t = np.flatnonzero(found), tri[found]
    sorted_places = np.take_along_axis(places[t], o_tri[t][:, :, None], axis=1)  # corners by vertex id
    back = out[f]
    np.put_along_axis(back, o_face[f][:, :, None], sorted_places, axis=1)
    out[f] = back
    return out


def texture_role(k: int | None) -> str:
    """The sideband role of the input's texture file: of its one material (k None), of material k."""
    return TEXTURE_ROLE if k is None else f"{TEXTURE_ROLE}_{k}"


def attachments(source: Animation, places: np.ndarray, size: int, corners: np.ndarray | None = None
                ) -> tuple[list[tuple[str, str, bytes]], dict]:
    """([(name, MIME, bytes)], role -> name) storing `source`'s layout with its vertices at
    places (V, 2) and its faces' corners at corners (F, 3, 2) (face_corner_places, or None): role
    "connectivity", and "source_texture" (formats.texture.material_image's file) when it has a
    texture; with several materials, "source_texture_K" for each material K with a texture."""
    several = bool(source.materials)
    orig = Original(faces=source.faces, places=places, uv=source.uv,
                    faces_uv=source.faces_uv if source.uv is not None else None,
                    colors=source.colors, material=source.material,
                    materials=tuple(m.name for m in source.materials),
                    face_materials=source.face_materials if several else None, corners=corners)
    files, listed = [(ATTACHMENT, MIME, encode(orig, size))], {"connectivity": ATTACHMENT}
    own = source.materials if several else (Material(source.material, source.texture, source.texture_file),)
    from ..formats.texture import material_image  # PIL: pack's, not unpack's

    for k, material in enumerate(own):
        image = material_image(material)
        if image is not None:
            name = SOURCE_TEXTURE + (f"-{k}" if several else "") + image.suffix
            files.append((name, image.mime, image.data))
            listed[texture_role(k if several else None)] = name
    return files, listed


def encode(orig: Original, size: int) -> bytes:
    """The attachment's bytes (format in the module docstring)."""
    q = _grid(orig.places, size)
    sections = [_section(b"PLAC", q), _section(b"FACE", _deltas(orig.faces))]
    if orig.corners is not None:
        flat = np.isnan(orig.corners).any(axis=(1, 2))
        qc = _grid(np.nan_to_num(orig.corners), size).reshape(-1, 2)
        moved = np.flatnonzero((qc != q[np.asarray(orig.faces).ravel()]).any(axis=1) & ~np.repeat(flat, 3))
        sections += [_section(b"CORN", _deltas(moved)), _section(b"CPLC", qc[moved]),
                     _section(b"NOTR", _deltas(np.flatnonzero(flat)))]
    if orig.uv is not None:
        uv, flags = _exact_uv(np.asarray(orig.uv, dtype=np.float64))
        sections += [_section(b"UV  ", uv, flags), _section(b"FUV ", _deltas(orig.faces_uv))]
    if orig.colors is not None:
        sections.append(_section(b"COLR", _exact_colors(np.asarray(orig.colors, dtype=np.float64))))
    if orig.material is not None:
        sections.append(_section(b"MATL", np.frombuffer(orig.material.encode(), dtype="<u1")))
    if orig.materials:
        names = "".join((name or "") + "\0" for name in orig.materials).encode()
        dtype = "<u1" if len(orig.materials) <= 256 else "<u2"
        sections += [_section(b"MATS", np.frombuffer(names, dtype="<u1")),
                     _section(b"FMAT", np.asarray(orig.face_materials).astype(dtype))]
    head = _HEADER.pack(MAGIC, VERSION if orig.materials else 2, len(orig.places), len(orig.faces), size)
    return head + b"".join(sections)


def _grid(places: np.ndarray, size: int) -> np.ndarray:
    """Places (..., 2) pixels on the 16-bit grid over an N x N image, uint16."""
    return np.rint(np.asarray(places) / (size - 1) * 65535).clip(0, 65535).astype("<u2")


def decode(data: bytes, size: int, path) -> Original:
    """The layout from encode's bytes (version 1 or 2); GvbError if damaged."""
    try:
        magic, version, nv, nf, side = _HEADER.unpack_from(data)
        if magic != MAGIC:
            raise ValueError("bad magic")
        if not 1 <= version <= VERSION:
            raise GvbError(f"{ATTACHMENT} is version {version}; this gvb reads versions 1 to {VERSION}", path)
        if side != size:
            raise ValueError(f"made for {side}x{side} images, the track is {size}x{size}")
        found = _read_v1(data, nv, nf) if version == 1 else _read_sections(data, _HEADER.size)
        orig = _layout(found, nv, nf, size)
    except (struct.error, ValueError, zlib.error, UnicodeDecodeError) as err:
        raise GvbError(f"damaged {ATTACHMENT} attachment ({err})", path) from None
    return orig


def _layout(found: dict, nv: int, nf: int, size: int) -> Original:
    """Original from the decoded sections {tag: (array, flags)}; ValueError where they disagree."""
    def get(tag, shape=None):
        if tag not in found:
            return None, 0
        array, flags = found[tag]
        if shape is not None and array.shape != shape:
            raise ValueError(f"{tag.decode().strip()} is {array.shape}, expected {shape}")
        return array, flags

    q, _ = get(b"PLAC", (nv, 2))
    deltas, _ = get(b"FACE", (3 * nf,))
    if q is None or deltas is None or q.dtype != np.dtype("<u2"):
        raise ValueError("no places or faces")
    faces = _undelta(deltas, nf, nv, "face")
    uv, flags = get(b"UV  ")
    faces_uv = None
    if uv is not None:
        if uv.ndim != 2 or uv.shape[1] != 2 or uv.dtype.kind != "f":
            raise ValueError("texture coordinates must be U x 2 floats")
        uv = uv.astype(np.float64)
        if flags & FLIP_V:
            uv[:, 1] = 1.0 - uv[:, 1]
        fuv, _ = get(b"FUV ", (3 * nf,))
        if fuv is None:
            raise ValueError("texture coordinates without their faces")
        faces_uv = _undelta(fuv, nf, len(uv), "texture coordinate")
    colors, _ = get(b"COLR")
    if colors is not None:
        if colors.ndim != 2 or colors.shape[0] != nv or colors.shape[1] not in (3, 4):
            raise ValueError(f"colours are {colors.shape}, expected {nv} x 3 or 4")
        scale = {"u1": 255.0, "u2": 65535.0}.get(colors.dtype.str[1:], 1.0)
        colors = colors.astype(np.float64) / scale
        if not (np.isfinite(colors).all() and 0 <= colors.min() and colors.max() <= 1):
            raise ValueError("colours are not in [0, 1]")
    name, _ = get(b"MATL")
    if name is not None and name.dtype != np.dtype("<u1"):
        raise ValueError("the material name must be bytes")
    material = None if name is None else name.tobytes().decode("utf-8")
    materials, face_materials = _materials(get(b"MATS")[0], get(b"FMAT", (nf,))[0])
    return Original(faces=faces, places=q.astype(np.float64) / 65535 * (size - 1), uv=uv, faces_uv=faces_uv,
                    colors=colors, material=material, materials=materials, face_materials=face_materials,
                    corners=_corners(get, q, faces, size))


def _corners(get, q: np.ndarray, faces: np.ndarray, size: int) -> np.ndarray | None:
    """The faces' corner places (F, 3, 2) from the CORN, CPLC and NOTR sections, None without them."""
    moved, _ = get(b"CORN")
    if moved is None:
        return None
    at, _ = get(b"CPLC", (len(moved), 2))
    notr, _ = get(b"NOTR")
    if at is None or notr is None or notr.ndim != 1 or at.dtype != np.dtype("<u2"):
        raise ValueError("corner places without their corners or faces")
    nf = len(faces)
    corners = q[faces.ravel()].copy()
    corners[_undelta_flat(moved, 3 * nf, "corner")] = at
    out = corners.astype(np.float64).reshape(nf, 3, 2) / 65535 * (size - 1)
    out[_undelta_flat(notr, nf, "face")] = np.nan
    # vertex_reader visits every pixel of each triangle's bounding box: a chart's triangles tile it
    # (the real files: 2.5-4.6 x (N^2 + 4 F)); a damaged or hostile file must not make it visit F x N^2
    kept = out[~np.isnan(out).any(axis=(1, 2))]
    boxes = float(np.prod(np.ceil(kept.max(axis=1)) - np.floor(kept.min(axis=1)) + 1, axis=1).sum())
    if boxes > MAX_BOX_COVER * (size * size + 4 * nf):
        raise ValueError(f"its triangles cover the image {boxes / (size * size):.0f} times")
    return out


def _materials(names: np.ndarray | None, faces: np.ndarray | None) -> tuple[tuple[str | None, ...], np.ndarray | None]:
    """The MATS and FMAT sections as (names, face_materials (F,) int64); ValueError where they disagree."""
    if names is None and faces is None:
        return (), None
    if names is None or faces is None or names.dtype != np.dtype("<u1") or faces.dtype.kind != "u":
        raise ValueError("material names without their faces' materials, or the reverse")
    text = names.tobytes().decode("utf-8")
    if not text.endswith("\0"):
        raise ValueError("material names must each end in NUL")
    materials = tuple(name or None for name in text[:-1].split("\0"))
    if len(faces) and faces.max() >= len(materials):
        raise ValueError(f"a face's material is out of range ({len(materials)} materials)")
    return materials, faces.astype(np.int64)


def _section(tag: bytes, array: np.ndarray, flags: int = 0) -> bytes:
    array = np.ascontiguousarray(array)
    body = zlib.compress(array.tobytes(), 9)
    rows, cols = (array.shape[0], array.shape[1] if array.ndim == 2 else 0)
    return _SECTION.pack(tag, _CODES[array.dtype], flags, rows, cols, len(body)) + body


def _read_sections(data: bytes, at: int) -> dict:
    """{tag: (array, flags)} of the sections from byte `at` to the end."""
    found = {}
    while at < len(data):
        tag, code, flags, rows, cols, n = _SECTION.unpack_from(data, at)
        at += _SECTION.size
        if code not in _DTYPES or tag in found or at + n > len(data):
            raise ValueError(f"bad section {tag!r}")
        dtype = np.dtype(_DTYPES[code])
        shape = (rows, cols) if cols else (rows,)
        raw = _inflate(data[at:at + n], rows * max(cols, 1) * dtype.itemsize)
        found[tag] = np.frombuffer(raw, dtype=dtype).reshape(shape), flags
        at += n
    return found


def _read_v1(data: bytes, nv: int, nf: int) -> dict:
    """Version 1's two streams (places, face deltas) as sections."""
    n_q, n_f = struct.unpack_from("<II", data, _HEADER.size)
    at = _HEADER.size + 8
    q = np.frombuffer(_inflate(data[at:at + n_q], 4 * nv), dtype="<u2").reshape(nv, 2)
    deltas = np.frombuffer(_inflate(data[at + n_q:at + n_q + n_f], 12 * nf), dtype="<i4")
    return {b"PLAC": (q, 0), b"FACE": (deltas, 0)}


def _deltas(indices: np.ndarray) -> np.ndarray:
    """(F, 3) or (K,) indices -> (3F,) or (K,) int32 differences of the flattened list (small numbers deflate well)."""
    f = np.asarray(indices, dtype=np.int64).ravel()
    return np.diff(np.concatenate([[0], f])).astype("<i4")


def _undelta(deltas: np.ndarray, nf: int, n: int, what: str) -> np.ndarray:
    return _undelta_flat(deltas, n, what).reshape(nf, 3)


def _undelta_flat(deltas: np.ndarray, n: int, what: str) -> np.ndarray:
    """(K,) int64 indices in [0, n) from _deltas's (K,) int32 differences; ValueError otherwise."""
    if deltas.dtype != np.dtype("<i4") or deltas.ndim != 1:
        raise ValueError(f"{what} indices must be int32")
    out = np.cumsum(deltas.astype(np.int64))
    if len(out) and (out.min() < 0 or out.max() >= n):
        raise ValueError(f"a {what} index is out of range")
    return out


def _exact_uv(uv: np.ndarray) -> tuple[np.ndarray, int]:
    """(uv as float32 in the v convention that holds it exactly, or float64; flags)."""
    for flags in (0, FLIP_V):
        stored = np.stack([uv[:, 0], 1.0 - uv[:, 1] if flags else uv[:, 1]], axis=1).astype("<f4")
        back = stored.astype(np.float64)
        if flags:
            back[:, 1] = 1.0 - back[:, 1]
        if np.array_equal(back, uv):
            return stored, flags
    return uv.astype("<f8"), 0


def _exact_colors(colors: np.ndarray) -> np.ndarray:
    """colors (V, C) in [0, 1] in the smallest type that holds them exactly: k / 255 as uint8,
    k / 65535 as uint16, else float32 or float64."""
    for dtype, scale in (("<u1", 255.0), ("<u2", 65535.0)):
        k = np.rint(colors * scale)
        if np.array_equal(k / scale, colors):
            return k.astype(dtype)
    as32 = colors.astype("<f4")
    return as32 if np.array_equal(as32.astype(np.float64), colors) else colors.astype("<f8")


def _inflate(data: bytes, expected: int) -> bytes:
    """zlib-decompress at most `expected` bytes; ValueError unless exactly that many come out."""
    d = zlib.decompressobj()
    out = d.decompress(data, expected)
    if len(out) != expected or d.unconsumed_tail or not d.eof:
        raise ValueError(f"expected {expected} bytes")
    return out


# weight of the bilinear read in vertex_reader's least squares (a pixel at a vertex weighs 1): small
# for a lossless image (it only settles vertices no pixel sees), larger for a lossy one, where a
# vertex few pixels see would take their noise (benchmarks/gltf_samples.py --weights)
REGULARIZER = {True: 1e-3, False: 1.0}


def vertex_reader(orig: Original, size: int, level: int = 0, lossless: bool = True
                  ) -> Callable[[np.ndarray], np.ndarray]:
    """image (n, n, C) at the level's size, seams closed -> (V, C) the input's vertices, read at that level.

    With corner places (orig.corners): V = argmin ||A V - P||^2 + w ||V - B P||^2, A (pixels, V)
    the barycentric weights of the level's pixels inside each face's chart triangle, B the
    bilinear read at each vertex's place (sample), P the image, w = REGULARIZER[lossless];
    vertices at one place (welded copies) are one unknown. The normal matrix is factorized once
    here, each image costs one sparse product and solve. Without corner places: B P alone.
    """
    from scipy.sparse.linalg import splu

    step = 1 << level
    if orig.corners is None:
        places = orig.places / step
        return lambda image: sample(image, places)
    n = (size - 1) // step + 1
    ok = ~np.isnan(orig.corners).any(axis=(1, 2))
    # vertices at one place are one surface point (split vertices welded): one unknown
    spots, point = np.unique(orig.places, axis=0, return_inverse=True)
    point = point.ravel()
    faces = point[np.asarray(orig.faces, dtype=np.int64)[ok]]
    rows, cols, vals, pixels = [], [], [], []
    first = 0  # rows so far
    with np.errstate(divide="ignore", invalid="ignore"):  # a triangle of no area sees no pixel
        for tri, pix, bary in triangle_pixels(orig.corners[ok] / step, n):
            inside = np.flatnonzero(bary.min(axis=1) >= -1e-9)
            rows.append(np.repeat(np.arange(first, first + len(inside)), 3))
            first += len(inside)
            cols.append(faces[tri[inside]].ravel())
            vals.append(bary[inside].ravel())
            pixels.append(pix[inside])
    pixels = np.concatenate(pixels) if pixels else np.zeros(0, dtype=np.int64)
    a = sp.csr_matrix((np.concatenate(vals) if vals else [], (np.concatenate(rows) if rows else [],
                       np.concatenate(cols) if cols else [])), shape=(len(pixels), len(spots)))
    at = a.T.tocsr()
    weight = REGULARIZER[bool(lossless)]
    lu = splu((at @ a + weight * sp.identity(len(spots))).tocsc())
    spots = spots / step

    def read(image: np.ndarray) -> np.ndarray:
        flat = image.reshape(n * n, -1)
        return lu.solve(at @ flat[pixels] + weight * sample(image, spots))[point]
    return read


def sample(image: np.ndarray, places: np.ndarray) -> np.ndarray:
    """Values of an (N, N, C) image at (column, row) places (V, 2), interpolated linearly on the
    grid's triangles (each quad split along the diagonal from (r, c) to (r + 1, c + 1), as the
    unpacked mesh is)."""
    n = image.shape[0]
    x = np.clip(places[:, 0], 0, n - 1)
    y = np.clip(places[:, 1], 0, n - 1)
    c = np.minimum(np.floor(x).astype(np.int64), n - 2)
    r = np.minimum(np.floor(y).astype(np.int64), n - 2)
    fx, fy = (x - c)[:, None], (y - r)[:, None]
    a, b = image[r, c], image[r, c + 1]
    d, e = image[r + 1, c], image[r + 1, c + 1]
    upper = a + fx * (b - a) + fy * (e - b)  # triangle (a, b, e): fx >= fy
    lower = a + fy * (d - a) + fx * (e - d)  # triangle (a, e, d)
    return np.where(fx >= fy, upper, lower)
