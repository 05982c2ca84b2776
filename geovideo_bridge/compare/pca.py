"""The careful PCA baseline: principal components coded the way an engineer would ship them.

The sequence (T, V, 3) is a matrix M of V*cs rows (the mesh side) by ct*T columns (the time side),
in one of two layouts:

- "shapes" (Alexa & Mueller 2000): rows (vertex, axis), columns frames (cs = 3, ct = 1); the mean
  shape is removed; each basis is a shape (V, 3), each coefficient track a (T,) vector.
- "trajectories" (Váša & Skala's coddyac 2007): rows vertices, columns (axis, frame) (cs = 1,
  ct = 3); the mean trajectory is removed; each basis is a trajectory (3, T), each vertex has one
  coefficient per component (V,), so a rigid part costs 4 components instead of 12.

M - mean = sum_i a_i b_i^T with a_i = s_i u_i (the mesh side, scaled by its singular value) and
b_i = w_i (the time side, unit norm). Every a_i is quantized with one step q (the error spreads
evenly over the components, as reverse water-filling would), b_i with q / s_i (the same error per
element once scaled). The mesh side is predicted over the mesh in integer code units (breadth-first
layers from one root per connected component; multi-parallelogram prediction from decoded vertices
of earlier layers, else the mean of the decoded neighbours); the time side is delta-coded over time
(first or second order, chosen per component). Every stream of residuals goes through constriction's
ANS coder with a static zero + two-sided geometric model (two float32 parameters per stream). The
faces are stored once (delta-coded int32 byte planes, lzma), and counted.

Stream: header (magic b"PCA2", layout, T, V, F, k, roots R, step q float64), faces, the mean, then
per component its chunk (time step float32, delta order, root codes int32, mesh stream, time stream).
The search (``search``) tries a grid of steps and both layouts and keeps, per target rate, the
(layout, q, k) with the least squared error that fits; the bytes of every component are known from
the same encoding, so the chosen stream's size is exact.
"""

from __future__ import annotations

import lzma
import struct
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..coding.symbols import U32, ByteReader, best_order, decode_symbols, encode_symbols, time_codes, time_residuals

LAYOUTS = ("shapes", "trajectories")
HEADER = struct.Struct("<4sBIIIIId")  # magic, layout, T, V, F, k, roots, q
COMP = struct.Struct("<fB")  # time step, delta order


# ---------------------------------------------------------------- connectivity

def encode_faces(faces: np.ndarray) -> bytes:
    """(F, 3) faces: the flattened indices delta-coded, zigzagged, as 4 byte planes, lzma; length-prefixed."""
    d = np.diff(np.asarray(faces, np.int64).ravel(), prepend=0)
    z = ((d << 1) ^ (d >> 63)).astype(np.uint32)
    planes = np.stack([(z >> s) & 255 for s in (24, 16, 8, 0)]).astype(np.uint8)
    data = lzma.compress(planes.tobytes(), preset=9)
    return U32.pack(len(data)) + data


def decode_faces(reader: ByteReader, n_faces: int) -> np.ndarray:
    planes = np.frombuffer(lzma.decompress(reader.take(U32.unpack(reader.take(4))[0])), np.uint8)
    z = planes.reshape(4, 3 * n_faces).astype(np.int64)
    z = (z[0] << 24) | (z[1] << 16) | (z[2] << 8) | z[3]
    return np.cumsum((z >> 1) ^ -(z & 1)).reshape(n_faces, 3)


@dataclass(frozen=True)
class MeshPredictor:
    """Prediction of per-vertex integer codes from decoded vertices of earlier breadth-first layers.

    layers: vertex indices per layer (layer 0: one root per connected component, predicted as 0);
    weights (V, V) int64 CSR and den (V,) >= 1: pred = floor((weights @ codes + den // 2) / den),
    the multi-parallelogram sum b + c - d over the vertex's usable parallelograms, else the sum of
    its neighbours in earlier layers.
    """

    layers: list[np.ndarray]
    weights: sp.csr_matrix
    den: np.ndarray

    @property
    def roots(self) -> np.ndarray:
        return self.layers[0]

    def predict(self, codes: np.ndarray, rows=slice(None)) -> np.ndarray:
        den = self.den[rows][:, None]
        return np.floor_divide(self.weights[rows] @ codes + den // 2, den)

    def residuals(self, codes: np.ndarray) -> np.ndarray:
        """(V, C) codes -> (V, C) residuals (exact: every prediction reads only earlier layers)."""
        return codes - self.predict(codes)

    @cached_property
    def _layer_rows(self) -> list[tuple[np.ndarray, sp.csr_matrix]]:
        return [(rows, self.weights[rows]) for rows in self.layers]

    def codes(self, residuals: np.ndarray) -> np.ndarray:
        """The inverse of residuals, layer by layer."""
        out = np.zeros_like(residuals)
        for rows, w in self._layer_rows:
            den = self.den[rows][:, None]
            out[rows] = residuals[rows] + np.floor_divide(w @ out + den // 2, den)
        return out


def mesh_predictor(faces: np.ndarray, n: int) -> MeshPredictor:
    """The predictor of a mesh with faces (F, 3) over n vertices (unreferenced vertices are roots)."""
    faces = np.asarray(faces, np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    adj = sp.csr_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
    adj.data[:] = 1
    _, label = connected_components(adj, directed=False)
    roots = np.unique(label, return_index=True)[1]
    layer = np.full(n, -1)
    layer[roots] = 0
    layers, frontier = [roots], roots
    while True:
        nb = np.unique(adj[frontier].indices)
        frontier = nb[layer[nb] < 0]
        if not frontier.size:
            break
        layer[frontier] = len(layers)
        layers.append(frontier)
    # parallelograms: corner v of a face, opposite edge (b, c), the other face's corner d across it
    v = faces.ravel()
    b, c = np.roll(faces, -1, axis=1).ravel(), np.roll(faces, -2, axis=1).ravel()
    key = np.minimum(b, c) * n + np.maximum(b, c)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    _, inv, cnt = np.unique(ks, return_inverse=True, return_counts=True)
    pair = np.flatnonzero((ks[:-1] == ks[1:]) & (cnt[inv[:-1]] == 2))  # manifold edges only
    i, j = order[pair], order[pair + 1]
    rows, cols, data, count = [], [], [], np.zeros(n, np.int64)
    for p, q in ((i, j), (j, i)):
        vv, bb, cc, dd = v[p], b[p], c[p], v[q]
        ok = (layer[bb] < layer[vv]) & (layer[cc] < layer[vv]) & (layer[dd] < layer[vv]) & (dd != vv)
        count += np.bincount(vv[ok], minlength=n)
        for col, w in ((bb, 1), (cc, 1), (dd, -1)):
            rows.append(vv[ok])
            cols.append(col[ok])
            data.append(np.full(ok.sum(), w, np.int64))
    r, k = adj.nonzero()
    use = (layer[k] < layer[r]) & (count[r] == 0)
    rows.append(r[use])
    cols.append(k[use])
    data.append(np.ones(use.sum(), np.int64))
    den = np.maximum(1, np.where(count > 0, count, np.bincount(r[use], minlength=n)))
    weights = sp.csr_matrix((np.concatenate(data).astype(np.int64), (np.concatenate(rows), np.concatenate(cols))),
                            shape=(n, n))
    weights.sum_duplicates()
    return MeshPredictor(layers, weights, den.astype(np.int64))


# ---------------------------------------------------------------- the transform

def _shape(layout: int) -> tuple[int, int]:
    """(cs, ct): values per vertex on the mesh side, rows per frame on the time side."""
    return (3, 1) if layout == 0 else (1, 3)


@dataclass(frozen=True)
class Factors:
    """M - mean = a @ b: mean (V*cs, 1) for shapes or (1, ct*T) for trajectories; a (V*cs, r) scaled by
    the singular values s (r,); b (r, ct*T) orthonormal rows."""

    layout: int
    mean: np.ndarray
    a: np.ndarray
    b: np.ndarray
    s: np.ndarray


def matrix(positions: np.ndarray, layout: int) -> np.ndarray:
    """(T, V, 3) -> (V*cs, ct*T)."""
    t, v, _ = positions.shape
    cs, _ = _shape(layout)
    return np.asarray(positions, np.float64).transpose(1, 2, 0).reshape(v * cs, -1)


def unmatrix(m: np.ndarray, n_vertices: int) -> np.ndarray:
    """The inverse of matrix: (V*cs, ct*T) -> (T, V, 3)."""
    return m.reshape(n_vertices, 3, -1).transpose(2, 0, 1)


def factor(positions: np.ndarray, layout: int) -> Factors:
    m = matrix(positions, layout)
    mean = m.mean(axis=1 - layout, keepdims=True)
    u, s, vt = np.linalg.svd(m - mean, full_matrices=False)
    return Factors(layout, mean, u * s, vt, s)


@dataclass
class Encoded:
    """One (layout, q) encoding of every component up to k_max: the pieces and their figures.

    prefix: header-less bytes of the faces and the mean; chunks: one per component; errors:
    squared error (model units^2, summed over T*V*3) of each quantized component, mean_error the
    mean's; tail: the squared error left by dropping components i.. (tail[i] = sum s_j^2, j >= i).
    """

    layout: int
    q: float
    prefix: bytes
    chunks: list[bytes]
    mean_error: float
    errors: np.ndarray
    tail: np.ndarray


def _mean_step(q: float, layout: int, t: int, v: int) -> float:
    """The mean is a component whose other side is all ones (norm sqrt(T) or sqrt(V))."""
    return q / np.sqrt(t if layout == 0 else v)


def encode_components(f: Factors, faces: bytes, pred: MeshPredictor, t: int, q: float,
                      budget: float = np.inf) -> Encoded:
    """Quantize and code the mean and components in order (after faces, encode_faces' bytes), until
    the bytes pass budget or a component's mesh side quantizes to zero."""
    v = len(pred.den)
    cs, ct = _shape(f.layout)
    mstep = _mean_step(q, f.layout, t, v)
    mcodes = np.rint(f.mean / mstep).astype(np.int64)
    if f.layout == 0:
        mres = pred.residuals(mcodes.reshape(v, cs))
        mean_bytes = mres[pred.roots].astype("<i4").tobytes() + encode_symbols(np.delete(mres, pred.roots, 0))
    else:
        order = best_order(mcodes.reshape(ct, t))
        mean_bytes = bytes([order]) + encode_symbols(time_residuals(mcodes.reshape(ct, t), order))
    mean_error = float(((mcodes * mstep - f.mean) ** 2).sum() * (t if f.layout == 0 else v))
    prefix = faces + mean_bytes
    size, chunks, errors = len(prefix) + HEADER.size, [], []
    batch = 16
    for first in range(0, len(f.s), batch):
        last = min(len(f.s), first + batch)
        codes = np.rint(f.a[:, first:last] / q).astype(np.int64)  # (V*cs, n)
        res = pred.residuals(codes.reshape(v, -1)).reshape(v, cs, -1)
        for i in range(first, last):
            if f.s[i] <= 0:
                break
            if not codes[:, i - first].any():
                break  # the mesh side quantizes to nothing: so do (almost) all the smaller components
            step = np.float32(q / f.s[i])
            bcodes = np.rint(f.b[i] / float(step)).astype(np.int64).reshape(ct, t)
            order = best_order(bcodes)
            r = res[:, :, i - first]
            chunk = (COMP.pack(step, order) + r[pred.roots].astype("<i4").tobytes()
                     + encode_symbols(np.delete(r, pred.roots, 0)) + encode_symbols(time_residuals(bcodes, order)))
            a_hat, b_hat = codes[:, i - first] * q, bcodes.ravel() * float(step)
            errors.append(f.s[i] ** 2 + (a_hat @ a_hat) * (b_hat @ b_hat)
                          - 2 * (f.a[:, i] @ a_hat) * (f.b[i] @ b_hat))
            chunks.append(chunk)
            size += len(chunk)
            if size > budget:
                break
        else:
            continue
        break
    s2 = f.s ** 2
    tail = np.r_[np.cumsum(s2[::-1])[::-1], 0.0]
    return Encoded(f.layout, q, prefix, chunks, mean_error, np.array(errors), tail)


def assemble(enc: Encoded, t: int, v: int, n_faces: int, n_roots: int, k: int) -> bytes:
    """The stream of the first k components of enc."""
    return (HEADER.pack(b"PCA2", enc.layout, t, v, n_faces, k, n_roots, enc.q) + enc.prefix
            + b"".join(enc.chunks[:k]))


def sizes(enc: Encoded) -> np.ndarray:
    """(len(chunks) + 1,) bytes of the stream with 0, 1, ... components."""
    return HEADER.size + len(enc.prefix) + np.r_[0, np.cumsum([len(c) for c in enc.chunks])]


def squared_errors(enc: Encoded) -> np.ndarray:
    """(len(chunks) + 1,) estimated squared error with 0, 1, ... components (quantization errors of
    the kept ones, independent, plus the energy of the dropped ones)."""
    n = len(enc.chunks)
    return enc.mean_error + np.r_[0, np.cumsum(enc.errors)] + enc.tail[:n + 1]


# ---------------------------------------------------------------- decoding

@dataclass(frozen=True)
class PcaStream:
    """A decoded careful-PCA stream: frame t of (mean + a @ b), (V, 3)."""

    layout: int
    faces: np.ndarray  # (F, 3) int64
    mean: np.ndarray
    a: np.ndarray  # (V*cs, k)
    b: np.ndarray  # (k, ct*T)
    n_frames: int

    @property
    def k(self) -> int:
        return self.a.shape[1]

    def frame(self, t: int) -> np.ndarray:
        v = len(self.a) // _shape(self.layout)[0]
        cols = np.arange(t, self.b.shape[1], self.n_frames)  # frame t's column of each axis
        m = (self.mean if self.layout == 0 else self.mean[:, cols]) + self.a @ self.b[:, cols]
        return m.reshape(v, 3)


def decode(data: bytes) -> PcaStream:
    reader = ByteReader(data)
    magic, layout, t, v, n_faces, k, n_roots, q = HEADER.unpack(reader.take(HEADER.size))
    if magic != b"PCA2" or layout > 1:
        raise ValueError("not a careful-PCA stream")
    cs, ct = _shape(layout)
    faces = decode_faces(reader, n_faces)
    pred = mesh_predictor(faces, v)
    if len(pred.roots) != n_roots:
        raise ValueError("corrupted PCA stream (roots)")
    others = np.setdiff1d(np.arange(v), pred.roots)

    def mesh_residuals(res: np.ndarray) -> None:
        res[pred.roots] = np.frombuffer(reader.take(4 * n_roots * cs), "<i4").reshape(n_roots, cs)
        res[others] = decode_symbols(reader, len(others) * cs).reshape(-1, cs)

    mstep = _mean_step(q, layout, t, v)
    if layout == 0:
        mres = np.zeros((v, cs), np.int64)
        mesh_residuals(mres)
        mean = (pred.codes(mres) * mstep).reshape(-1, 1)
    else:
        order = reader.take(1)[0]
        mean = (time_codes(decode_symbols(reader, ct * t).reshape(ct, t), order) * mstep).reshape(1, -1)
    res = np.zeros((v, cs, k), np.int64)
    b = np.empty((k, ct * t))
    for i in range(k):
        step, order = COMP.unpack(reader.take(COMP.size))
        r = np.zeros((v, cs), np.int64)
        mesh_residuals(r)
        res[:, :, i] = r
        b[i] = time_codes(decode_symbols(reader, ct * t).reshape(ct, t), order).ravel() * float(step)
    a = pred.codes(res.reshape(v, cs * k)).reshape(v * cs, k) * q
    return PcaStream(layout, faces, mean, a, b, t)


# ---------------------------------------------------------------- the search

STEPS = 2.0 ** -np.arange(4.0, 23.0)  # q as a fraction of the bounding-box diagonal, refined by half octaves


@dataclass(frozen=True)
class Choice:
    layout: int
    q: float
    k: int
    bytes: int
    mse: float  # estimated, model units^2 per coordinate


def search(positions: np.ndarray, faces: np.ndarray, targets: list[float],
           layouts: tuple[int, ...] = (0, 1), steps: np.ndarray = STEPS) -> list[tuple[Choice, bytes]]:
    """Per target bpv, the (layout, q, k) stream with the least estimated squared error within the
    target (the smallest stream of all where none fits), and its bytes. Every layout is tried at
    every step of steps (times the diagonal), then each target's best at half a step either side."""
    t, v = positions.shape[:2]
    faces = np.asarray(faces, np.int64)
    pred = mesh_predictor(faces, v)
    diag = float(np.linalg.norm(np.ptp(positions.reshape(-1, 3), axis=0))) or 1.0
    budgets = [b * v * t / 8 for b in targets]
    factors = {layout: factor(positions, layout) for layout in layouts}
    face_bytes = encode_faces(faces)
    tried: dict[tuple[int, float], Encoded] = {}
    best: list[tuple[Choice, Encoded] | None] = [None] * len(targets)
    smallest: list[tuple[Choice, Encoded]] = []

    def attempt(layout: int, q: float) -> None:
        if (layout, q) in tried:
            return
        enc = tried[layout, q] = encode_components(factors[layout], face_bytes, pred, t, q, max(budgets))
        n, e = sizes(enc), squared_errors(enc) / (3 * v * t)
        if not smallest or n[0] < smallest[0][0].bytes:
            smallest[:] = [(Choice(layout, q, 0, int(n[0]), e[0]), enc)]
        for j, budget in enumerate(budgets):
            fits = np.flatnonzero(n <= budget)
            if fits.size:
                k = int(fits[np.argmin(e[fits])])
                if best[j] is None or e[k] < best[j][0].mse:
                    best[j] = (Choice(layout, q, k, int(n[k]), e[k]), enc)

    for layout in layouts:
        for q in steps * diag:
            attempt(layout, float(q))
    for found in list(best):
        if found:
            for q in (found[0].q * 2 ** -0.5, found[0].q * 2 ** 0.5):
                attempt(found[0].layout, q)
    out = []
    for found in best:
        choice, enc = found or smallest[0]
        out.append((choice, assemble(enc, t, v, len(faces), len(pred.roots), choice.k)))
    return out
