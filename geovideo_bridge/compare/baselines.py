"""Baseline codecs that `gvb compare` measures geometry videos against, on the original connectivity.

- PCA coded with care (compare/pca.py: trajectory or shape PCA, one step for all scaled bases,
  mesh prediction, delta coding over time, ANS; layout, step and k searched per target rate).
- PCA as in the paper's section 5.4 (Alexa & Mueller 2000), "pca 16-bit, no entropy coding": k
  principal components of the frames as given, every array at 16 bits and deflated, no prediction.
- Draco per frame (DracoPy), counting every frame's file, or the connectivity only once.
- Raw float32 positions.

Every run serializes real bytes, decodes from them, and times both directions over all T frames
(time.perf_counter). Decoded meshes are kept only for the evaluation frames.
"""

from __future__ import annotations

import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np

from ..animation import Animation
from ..errors import GvbError
from . import pca

NAIVE_PCA = "pca 16-bit, no entropy coding"
QMAX = 65535  # 16-bit uniform quantization: code = round((x - lo) / step), step = (hi - lo) / QMAX
DRACO_LEVEL = 7  # draco_encoder's default level (DracoPy's own default, 1, gave 16-37 % larger files on pcow)
PCA_HEADER = struct.Struct("<4sIIII")  # magic, T, V, F, k
RAW_HEADER = struct.Struct("<4sIII")  # magic, T, V, F
U32 = struct.Struct("<I")


@dataclass
class BaselineRun:
    """One baseline at one setting: its size, its decoded evaluation frames and its speed."""

    name: str  # "pca", NAIVE_PCA, "draco", "draco (connectivity once)", "raw float32"
    params: dict  # e.g. {"k": 12} or {"qbits": 11}
    bytes: int  # everything its decoder needs for all T frames
    bpv: float  # bytes * 8 / (V * T)
    meshes: list[tuple[np.ndarray, np.ndarray]]  # (vertices (V', 3) float64, faces (F', 3) int64) per eval frame
    encode_s: float  # wall seconds to encode all T frames
    decode_s: float  # wall seconds to decode all T frames


# ---------------------------------------------------------------- serialization helpers

def _chunk(payload: bytes) -> bytes:
    """A length-prefixed block: u32 length, then the bytes."""
    return U32.pack(len(payload)) + payload


def _faces_chunk(faces: np.ndarray) -> bytes:
    """(F, 3) faces as little-endian int32, zlib level 9, length-prefixed."""
    return _chunk(zlib.compress(np.asarray(faces, "<i4").tobytes(), 9))


def _read_faces(reader: pca.ByteReader, n_faces: int) -> np.ndarray:
    """(F, 3) int64 faces from a _faces_chunk."""
    return np.frombuffer(zlib.decompress(reader.chunk()), "<i4").reshape(n_faces, 3).astype(np.int64)


def _range32(values: np.ndarray) -> tuple[np.float32, np.float32]:
    """(lo, hi) as float32, rounded outwards so that lo <= min(values) and hi >= max(values)."""
    lo, hi = np.float32(values.min()), np.float32(values.max())
    if lo > values.min():
        lo = np.nextafter(lo, np.float32(-np.inf))
    if hi < values.max():
        hi = np.nextafter(hi, np.float32(np.inf))
    return lo, hi


def _step(lo: np.float32, hi: np.float32) -> float:
    """Quantization step of the range [lo, hi] at 16 bits (0 for an empty range)."""
    return (float(hi) - float(lo)) / QMAX


def _quantize(values: np.ndarray) -> bytes:
    """Float32 range (lo, hi) then zlib of the 16-bit codes, high bytes before low bytes."""
    lo, hi = _range32(values)
    step = _step(lo, hi)
    codes = np.zeros(values.shape, np.uint16) if step == 0 else \
        np.clip(np.rint((values - float(lo)) / step), 0, QMAX).astype(np.uint16)
    planes = np.stack([codes >> 8, codes & 0xFF]).astype(np.uint8)
    return np.array([lo, hi], "<f4").tobytes() + _chunk(zlib.compress(planes.tobytes(), 9))


def _dequantize(reader: pca.ByteReader, n: int) -> tuple[np.ndarray, float]:
    """(values (n,) float64, step) from a _quantize block of n values."""
    lo, hi = np.frombuffer(reader.take(8), "<f4")
    planes = np.frombuffer(zlib.decompress(reader.chunk()), np.uint8).reshape(2, n).astype(np.uint16)
    step = _step(lo, hi)
    return float(lo) + ((planes[0] << 8) | planes[1]) * step, step


# ---------------------------------------------------------------- PCA

@dataclass(frozen=True)
class PcaCode:
    """A decoded PCA stream: frame t is mean + coeffs[t] @ bases, reshaped to (V, 3).

    faces (F, 3) int64; mean (3V,); coeffs (T, k); bases (k, 3V), all dequantized float64.
    mean_step, coeff_steps (k,) and basis_steps (k,) are the 16-bit quantization steps (model units
    for the mean, per component for coefficients and bases).
    """

    faces: np.ndarray
    mean: np.ndarray
    coeffs: np.ndarray
    bases: np.ndarray
    mean_step: float
    coeff_steps: np.ndarray
    basis_steps: np.ndarray

    @property
    def k(self) -> int:
        return int(self.coeffs.shape[1])

    def frame(self, t: int) -> np.ndarray:
        """(V, 3) float64 positions of frame t."""
        return (self.mean + self.coeffs[t] @ self.bases).reshape(-1, 3)


def pca_factor(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal components of the (T, 3V) frame matrix with its mean frame removed.

    positions (T, V, 3) -> mean (3V,), coeffs (T, r) = U S, bases (r, 3V) orthonormal rows,
    r = min(T, 3V), components in order of decreasing singular value.
    """
    frames = np.asarray(positions, np.float64).reshape(len(positions), -1)
    mean = frames.mean(axis=0)
    u, s, vt = np.linalg.svd(frames - mean, full_matrices=False)
    return mean, u * s, vt


def _pca_parts(positions: np.ndarray, faces: np.ndarray, k_max: int) -> tuple[bytes, list[bytes]]:
    """(faces and mean blocks, one block per component for the first k_max components)."""
    mean, coeffs, bases = pca_factor(positions)
    comps = [_quantize(coeffs[:, i]) + _quantize(bases[i]) for i in range(min(k_max, len(bases)))]
    return _faces_chunk(faces) + _quantize(mean), comps


def _pca_join(positions: np.ndarray, faces: np.ndarray, prefix: bytes, comps: list[bytes]) -> bytes:
    t, v = positions.shape[:2]
    return PCA_HEADER.pack(b"PCA1", t, v, len(faces), len(comps)) + prefix + b"".join(comps)


def pca_encode(positions: np.ndarray, faces: np.ndarray, k: int) -> bytes:
    """The PCA stream of positions (T, V, 3) with faces (F, 3) and k >= 1 components (capped at min(T, 3V)).

    Layout: header (magic, T, V, F, k as u32), faces (int32, zlib), mean, then per component its
    T coefficients and its 3V basis values. Each array is quantized to 16 bits over its own
    float32 range [lo, hi] and zlib-compressed (high bytes before low bytes).
    """
    prefix, comps = _pca_parts(positions, faces, k)
    return _pca_join(positions, faces, prefix, comps)


def pca_encode_bpv(positions: np.ndarray, faces: np.ndarray, bpv: float) -> bytes:
    """The PCA stream with the most components whose size stays within bpv (bits per vertex per frame).

    One factorization serves every k; if even k = 1 exceeds the budget, the k = 1 stream is returned.
    """
    t, v = positions.shape[:2]
    prefix, comps = _pca_parts(positions, faces, min(t, 3 * v))
    sizes = PCA_HEADER.size + len(prefix) + np.cumsum([len(c) for c in comps])
    k = max(1, int(np.searchsorted(sizes, bpv * v * t / 8, side="right")))
    return _pca_join(positions, faces, prefix, comps[:k])


def pca_decode(data: bytes) -> PcaCode:
    """Parse and dequantize a pca_encode stream."""
    reader = pca.ByteReader(data)
    magic, t, v, f, k = PCA_HEADER.unpack(reader.take(PCA_HEADER.size))
    if magic != b"PCA1":
        raise ValueError("not a PCA baseline stream")
    faces = _read_faces(reader, f)
    mean, mean_step = _dequantize(reader, 3 * v)
    coeffs, bases = np.empty((t, k)), np.empty((k, 3 * v))
    coeff_steps, basis_steps = np.empty(k), np.empty(k)
    for i in range(k):
        coeffs[:, i], coeff_steps[i] = _dequantize(reader, t)
        bases[i], basis_steps[i] = _dequantize(reader, 3 * v)
    return PcaCode(faces, mean, coeffs, bases, mean_step, coeff_steps, basis_steps)


# ---------------------------------------------------------------- raw float32

def raw_encode(positions: np.ndarray, faces: np.ndarray) -> bytes:
    """Header (magic, T, V, F as u32), faces (int32, zlib), then every position as float32 (12 bytes/vertex/frame)."""
    t, v = positions.shape[:2]
    return (RAW_HEADER.pack(b"RAW1", t, v, len(faces)) + _faces_chunk(faces)
            + np.asarray(positions, "<f4").tobytes())


def raw_decode(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(positions (T, V, 3) float64 holding float32 values, faces (F, 3) int64) from a raw_encode stream."""
    reader = pca.ByteReader(data)
    magic, t, v, f = RAW_HEADER.unpack(reader.take(RAW_HEADER.size))
    if magic != b"RAW1":
        raise ValueError("not a raw baseline stream")
    faces = _read_faces(reader, f)
    positions = np.frombuffer(reader.take(12 * t * v), "<f4").reshape(t, v, 3).astype(np.float64)
    return positions, faces


# ---------------------------------------------------------------- Draco

def _draco_encode(vertices: np.ndarray, faces: np.ndarray, qbits: int, **quantization) -> bytes:
    import DracoPy

    return DracoPy.encode(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32),
                          quantization_bits=qbits, compression_level=DRACO_LEVEL, **quantization)


def _draco_flat(vertices: np.ndarray, faces: np.ndarray, qbits: int) -> int:
    """Size of a Draco file of the mesh in which every position quantizes to the same code.

    The quantization cube is a million times the mesh's extent, so the positions stay distinct
    floats (no triangle is degenerate) but their codes and prediction residuals are all zero.
    """
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    return len(_draco_encode(vertices, faces, qbits, quantization_range=1e6 * extent,
                             quantization_origin=np.asarray(vertices, np.float64).min(axis=0)))


def draco_connectivity_bytes(vertices: np.ndarray, faces: np.ndarray, qbits: int) -> int:
    """Estimated bytes that the connectivity takes in a Draco file of this mesh (V, 3) / (F, 3).

    Method: the mesh is encoded with positions that cost next to nothing (_draco_flat), and the
    same is done for a single triangle; the difference is the part of the file that grows with
    the connectivity. The single triangle's size (file and attribute headers, entropy tables,
    its own trivial connectivity; 69 bytes with DracoPy 2.2) stays counted in every frame.
    """
    one = _draco_flat(np.eye(3), np.array([[0, 1, 2]]), qbits)
    return max(0, _draco_flat(vertices, faces, qbits) - one)


def _draco_decode(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    import DracoPy

    mesh = DracoPy.decode(data)
    return np.asarray(mesh.points, np.float64), np.asarray(mesh.faces, np.int64).reshape(-1, 3)


# ---------------------------------------------------------------- runs

def _check_frames(anim: Animation, eval_frames: list[int]) -> None:
    bad = [t for t in eval_frames if not 0 <= t < anim.n_frames]
    if bad:
        raise GvbError(f"evaluation frame {bad[0]} is outside 0..{anim.n_frames - 1}", anim.source)


def _bpv(n_bytes: int, anim: Animation) -> float:
    return n_bytes * 8 / (anim.n_vertices * anim.n_frames)


def _decoded_runs(anim: Animation, name: str, streams, decode, eval_frames: list[int]) -> list[BaselineRun]:
    """One run per (params, bytes, encode seconds) of streams, each decoded from its bytes alone
    (every frame, timed; the evaluation frames kept)."""
    wanted, runs = set(eval_frames), []
    for params, data, encode_s in streams:
        start = time.perf_counter()
        code = decode(bytes(data))
        frames = {}
        for t in range(anim.n_frames):
            frame = code.frame(t)
            if t in wanted:
                frames[t] = frame
        decode_s = time.perf_counter() - start
        runs.append(BaselineRun(name, {"k": code.k, **params}, len(data), _bpv(len(data), anim),
                                [(frames[t], code.faces) for t in eval_frames], encode_s, decode_s))
    return runs


def pca_runs(anim: Animation, bpvs: list[float], eval_frames: list[int]) -> list[BaselineRun]:
    """The naive PCA (NAIVE_PCA), one run per target bpv, with the most components that fit it (at least one)."""
    _check_frames(anim, eval_frames)

    def streams():
        for target in bpvs:
            start = time.perf_counter()
            data = pca_encode_bpv(anim.positions, anim.faces, target)
            yield {"target_bpv": target}, data, time.perf_counter() - start

    return _decoded_runs(anim, NAIVE_PCA, streams(), pca_decode, eval_frames)


def careful_pca_runs(anim: Animation, bpvs: list[float], eval_frames: list[int]) -> list[BaselineRun]:
    """The careful PCA ("pca"), one run per target bpv: the best (layout, step, k) within the target
    (compare/pca.search). One search serves every target; its time is each run's encode time."""
    _check_frames(anim, eval_frames)
    start = time.perf_counter()
    found = pca.search(anim.positions, anim.faces, list(bpvs))
    encode_s = time.perf_counter() - start
    diag = float(np.linalg.norm(np.ptp(anim.positions.reshape(-1, 3), axis=0))) or 1.0
    conn = len(pca.encode_faces(anim.faces))
    streams = [({"layout": pca.LAYOUTS[c.layout], "step_pct": 100 * c.q / diag, "connectivity_bytes": conn,
                 "target_bpv": target}, data, encode_s) for target, (c, data) in zip(bpvs, found)]
    return _decoded_runs(anim, "pca", streams, pca.decode, eval_frames)


def draco_runs(anim: Animation, qbits: list[int], eval_frames: list[int]) -> list[BaselineRun]:
    """Two runs per position quantization: "draco" (every frame's whole file) and "draco (connectivity once)".

    The second counts frame 0's whole file and, for frames 1..T-1, each file less the estimated
    connectivity bytes of draco_connectivity_bytes (the decoded faces and vertex order are the
    same in every frame, so a decoder could reuse frame 0's). Both share the same encode, decode
    and decoded meshes; the estimate itself is not timed.
    """
    _check_frames(anim, eval_frames)
    wanted = set(eval_frames)
    runs = []
    for q in qbits:
        if not 1 <= q <= 30:
            raise GvbError(f"Draco quantization must be 1..30 bits, not {q}", anim.source)
        start = time.perf_counter()
        files = [_draco_encode(frame, anim.faces, q) for frame in anim.positions]
        encode_s = time.perf_counter() - start
        start = time.perf_counter()
        decoded = {}
        for t, data in enumerate(files):
            mesh = _draco_decode(data)
            if t in wanted:
                decoded[t] = mesh
        decode_s = time.perf_counter() - start
        meshes = [decoded[t] for t in eval_frames]
        sizes = [len(f) for f in files]
        conn = draco_connectivity_bytes(anim.positions[0], anim.faces, q)
        once = sizes[0] + sum(s - conn for s in sizes[1:])
        params = {"qbits": q, "level": DRACO_LEVEL}
        runs.append(BaselineRun("draco", params, sum(sizes), _bpv(sum(sizes), anim), meshes, encode_s, decode_s))
        runs.append(BaselineRun("draco (connectivity once)", params | {"connectivity_bytes": conn}, once,
                                _bpv(once, anim), meshes, encode_s, decode_s))
    return runs


def raw_run(anim: Animation, eval_frames: list[int]) -> BaselineRun:
    """Every position as float32 plus the faces once: exact for float32 input."""
    _check_frames(anim, eval_frames)
    start = time.perf_counter()
    data = raw_encode(anim.positions, anim.faces)
    encode_s = time.perf_counter() - start
    start = time.perf_counter()
    positions, faces = raw_decode(data)
    decode_s = time.perf_counter() - start
    return BaselineRun("raw float32", {}, len(data), _bpv(len(data), anim),
                       [(positions[t].copy(), faces) for t in eval_frames], encode_s, decode_s)
