"""The input's own connectivity, read back from geometry images.

Every original vertex has a place in the image (its chart coordinates; a vertex on the cut has
several, all sampling the same point once the seams are closed). Packing stores the faces and
those places compactly; unpacking reads each vertex from the decoded image by interpolating on
the grid's own triangles, so the result has the input's vertices and faces, in its order.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from ..chart.chart import Chart, side_scale
from ..errors import GvbError

ATTACHMENT = "gvb-connectivity.bin"
MIME = "application/octet-stream"
MAGIC = b"GVBC"
VERSION = 1
_HEADER = struct.Struct("<4sBxxxIIH")  # magic, version, vertices, faces, image side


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


def encode(faces: np.ndarray, places: np.ndarray, size: int) -> bytes:
    """Faces (F, 3) and places (V, 2) in pixels as bytes: places on a 16-bit grid over the image
    (1/255 pixel at 257), faces as int32 vertex deltas; both zlib-compressed."""
    q = np.rint(places / (size - 1) * 65535).clip(0, 65535).astype("<u2")
    f = np.asarray(faces, dtype=np.int64)
    deltas = np.diff(np.concatenate([[0], f.ravel()])).astype("<i4")
    body = zlib.compress(q.tobytes(), 9), zlib.compress(deltas.tobytes(), 9)
    head = _HEADER.pack(MAGIC, VERSION, len(places), len(f), size)
    return head + struct.pack("<II", *map(len, body)) + body[0] + body[1]


def decode(data: bytes, size: int, path) -> tuple[np.ndarray, np.ndarray]:
    """(faces (F, 3) int64, places (V, 2) float64 pixels) from encode's bytes; GvbError if damaged."""
    try:
        magic, version, nv, nf, side = _HEADER.unpack_from(data)
        if magic != MAGIC:
            raise ValueError("bad magic")
        if version > VERSION:
            raise GvbError(f"{ATTACHMENT} is version {version}; this gvb reads version {VERSION}", path)
        if side != size:
            raise ValueError(f"made for {side}x{side} images, the track is {size}x{size}")
        n_q, n_f = struct.unpack_from("<II", data, _HEADER.size)
        at = _HEADER.size + 8
        q = np.frombuffer(_inflate(data[at:at + n_q], 4 * nv), dtype="<u2").reshape(nv, 2)
        deltas = np.frombuffer(_inflate(data[at + n_q:at + n_q + n_f], 12 * nf), dtype="<i4")
    except (struct.error, ValueError, zlib.error) as err:
        raise GvbError(f"damaged {ATTACHMENT} attachment ({err})", path) from None
    faces = np.cumsum(deltas.astype(np.int64)).reshape(nf, 3)
    if nf and (faces.min() < 0 or faces.max() >= nv):
        raise GvbError(f"damaged {ATTACHMENT} attachment (a face index is out of range)", path)
    return faces, q.astype(np.float64) / 65535 * (size - 1)


def _inflate(data: bytes, expected: int) -> bytes:
    """zlib-decompress at most `expected` bytes; ValueError unless exactly that many come out."""
    d = zlib.decompressobj()
    out = d.decompress(data, expected)
    if len(out) != expected or d.unconsumed_tail or not d.eof:
        raise ValueError(f"expected {expected} bytes")
    return out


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
