"""The temporal transform: principal components over time of the geometry images, each image
coded by a frame codec (the wavelet coder at one step).

A segment of T frames x_t (N, N, 3 codes, flattened to D = 3 N^2) is coded as a mean image m and
k basis images b_j = (X - m)^T u_j / sqrt(T) (u_j the j-th eigenvector of the frames' Gram
matrix: each basis is a principal component scaled by its singular value / sqrt(T), so that its
coefficients c_tj = sqrt(T) u_tj have unit mean square and one codec step gives every basis the
same share of the error: reverse water-filling; the codec's dead zone drops what is below it).
The mean and the bases go through the frame codec (the mean as an image, the bases as signed
residual images); the coefficients are then fitted by least squares to the *decoded* mean and
bases (closed loop: they absorb part of the bases' coding error; fitted on every other row and
column, a quarter of the work), quantized with one step in code
units per sample (component j's step in c units is that over the rms of its decoded basis), and
delta-coded over time (order 0, 1 or 2 per component) into one entropy-coded stream each.

With ``align`` (after Alexa & Mueller 2000: take each frame's affine motion out before the
transform), the transform codes y_t = B_t^-1(x_t) instead, B_t the least-squares affine map (12
numbers, quantized as the P-frames' maps: coding/predict.py) with x_t ~ B_t(r), r the Procrustes
mean of the segment (the first frame, then twice the mean of the frames aligned to it); frame t
then decodes as B_t(y^_t) (benchmarks/results-temporal-align.txt).

Frame t of a segment decodes as m^ + sum_j c^_tj b^_j (float64, in fixed batches of frames, the
same operations in the encoder's reconstruction; aligned, predict.apply_affine of its map on that;
the float32 product's bits depend on the BLAS's kernel and thread count, by ~1e-3 code units).
Decoding the first segment, the mean decodes here, then the bases on this process and a child
forked at once, which then makes the batches' products ahead of this process (forked_frames).
Memory is bounded by one segment: its frames while encoding (float32, at most MEMORY_BOUND bytes
unless ``segment`` asks for longer segments), its bases while decoding.

Segment block (the block of the segment's first frame; the other frames' blocks are empty),
little-endian, framed by coding/framing.py (magic b"GVT1", CRC-32):

    u8       version (1: frames as they are; 2: aligned, with the maps)
    u16      k, the number of basis images
    u32      T, the frames of the segment
    f32 x k  coefficient step of each component (c = integer x step)
    u8 x k   delta order over time of each component's coefficients
    u8 x 12  version 2 only: delta order over time of each of the maps' 12 numbers
    chunk    the mean image's block (u32 length, bytes)
    chunk    k times: a basis image's block
    ...      k coefficient streams (coding/symbols.py), T integers each
    ...      version 2 only: 12 streams of T integers, the maps' numbers (predict.quantize_affine,
             MAP_BITS bits; row-major 3 x 4)

Lossless coding is refused: the bases and the coefficients are rounded.
"""

from __future__ import annotations

import math
import struct
import threading
import weakref
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Iterable, Iterator

import numpy as np

from ..errors import GvbError
from ..forked import AHEAD_SLOTS, can_fork, fork_ahead, fork_map, shared_zeros
from .codec import Codec, FrameCodec
from .framing import frame_block, unframe_block
from .predict import apply_affine, dequantize_affine, fit_affine, quantize_affine, to_unit
from .symbols import ByteReader, best_order, chunk, decode_symbols, encode_symbols, time_codes, time_residuals

MAGIC = b"GVT1"
VERSION = 1                   # written for segments without maps (the oldest that holds them)
ALIGNED = 2                   # segments with per-frame affine maps
MAP_BITS = 11                 # bits of each of a map's 12 numbers
HEAD = struct.Struct("<BHI")  # version, k, T
MEMORY_BOUND = 256 << 20      # bytes of float32 frames one segment may hold while encoding
CHUNK = 1 << 16               # columns of the frame matrix handled at once
BATCH = 16                    # frames reconstructed (and fitted) at once: one pass over the bases
AHEAD = 2                     # batches reconstructed ahead of the caller (on one worker thread)
DECODE_THREADS = 2            # threads decoding a segment's mean and bases where it cannot fork
TRANSFORMS = ("pca",)


@lru_cache(maxsize=1)
def _blas():
    from threadpoolctl import ThreadpoolController  # (imported here: 6 ms that other files' unpack need not wait for)

    return ThreadpoolController()


_ONE_THREAD = threading.Lock()
_one_thread = [0, None]  # [contexts open in this process, the limiter that restores the caller's threads]


@contextmanager
def one_blas_thread():
    """A context in which numpy's BLAS runs on one thread. Its sums (the Gram matrix, the
    eigenvectors, the bases, the coefficients, the frames' products) round differently on 1 and 2
    threads, so the same input gave another file from gvb pack (a thread a core) than from gvb
    batch (a Dask worker has one) or a library call; on one thread everywhere they are the same.
    It costs pack nothing: its two processes already keep the cores busy (crane wavelet-pca
    --bpv 1: 4.38 s on one thread, 4.61 s on two, medians of 3). The caller's thread count comes
    back when the last context open in the process (on any thread) closes: BLAS's count is one for
    the whole process, so contexts on several threads must not restore it one by one."""
    with _ONE_THREAD:
        if _one_thread[0] == 0:
            _one_thread[1] = _blas().limit(limits=1, user_api="blas")
        _one_thread[0] += 1
    try:
        yield
    finally:
        with _ONE_THREAD:
            _one_thread[0] -= 1
            if _one_thread[0] == 0:
                _one_thread[1].restore_original_limits()


@dataclass(frozen=True)
class TemporalPlan:
    """How the temporal transform codes: ``transform`` ("pca"); ``segment``: at most this many
    frames a segment (0: the whole sequence while it fits MEMORY_BOUND, else the longest that
    fits); ``components``: k per segment (0: every component whose rms is above ``keep`` times the
    coding noise of the mean image, so that k follows the codec's step); ``coef_step``: the
    coefficients' step in code units per sample, relative to that noise over sqrt(k) (the k
    components' rounding errors add up in every frame); ``align``: code each frame with its affine
    motion taken out (block version 2); "auto": code each segment both ways and keep the smaller
    block, the first time its frames are coded, and the way chosen then for later codings of the
    same frames (the rate search's other trials and the final pass: _CHOSEN)."""

    transform: str = "pca"
    segment: int = 0
    components: int = 0
    keep: float = 0.25
    coef_step: float = 2.0
    align: bool | str = False


def temporal_plan(table: dict | None) -> TemporalPlan | None:
    """The TemporalPlan of a preset's [temporal] table (with overrides applied); None for none;
    GvbError for an unknown transform or key, or a bad value."""
    if not table:
        return None
    known = {"transform", "segment", "components", "keep", "coef_step", "align"}
    extra = sorted(set(table) - known)
    if extra:
        raise GvbError(f"temporal option {extra[0]!r} is unknown (known: {', '.join(sorted(known))})")
    plan = TemporalPlan(**table)
    if plan.transform not in TRANSFORMS:
        raise GvbError(f"temporal transform {plan.transform!r} is unknown (known: {', '.join(TRANSFORMS)})")
    for name in ("segment", "components"):
        v = getattr(plan, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise GvbError(f"temporal option {name} = {v!r} must be a whole number >= 0 (0: chosen)")
    for name in ("keep", "coef_step"):
        v = getattr(plan, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1e6:
            raise GvbError(f"temporal option {name} = {v!r} must be a number > 0")
    if not (isinstance(plan.align, bool) or plan.align == "auto"):
        raise GvbError(f"temporal option align = {plan.align!r} must be true, false or \"auto\"")
    return plan


def segment_length(n_frames: int, size: int, segment: int = 0) -> int:
    """The longest segment allowed (what the sideband records): ``segment`` frames, or (0) the
    most whose float32 (size, size, 3) frames fit MEMORY_BOUND; at most n_frames."""
    return min(n_frames, segment or max(2, MEMORY_BOUND // (4 * 3 * size * size)))


def segment_starts(n_frames: int, size: int, segment: int = 0) -> list[int]:
    """First frame of each segment: segments of at most segment_length frames, as equal in length
    as they can be."""
    count = -(-n_frames // segment_length(n_frames, size, segment))
    return [round(i * n_frames / count) for i in range(count)]


# ---------------------------------------------------------------- the transform


def frame_matrix(codes_of: Callable[[int], np.ndarray], frames: Iterable[int]) -> np.ndarray:
    """(T, D) float32 of the frames' codes (N, N, 3) flattened (16-bit codes are exact in float32)."""
    return np.stack([np.asarray(codes_of(t), np.float32).ravel() for t in frames])


def _columns(x: np.ndarray, mean: np.ndarray) -> Iterator[tuple[slice, np.ndarray]]:
    """(columns, float32 x - mean there) over CHUNK columns at a time."""
    for c in range(0, x.shape[1], CHUNK):
        cols = slice(c, c + CHUNK)
        yield cols, x[:, cols] - mean[cols].astype(np.float32)


def subsampled(images: np.ndarray, size: int) -> np.ndarray:
    """(n, D') every other row and column of n flattened (N, N, 3) images (n, D = 3 N^2)."""
    sub = images.reshape(len(images), size, size, 3)[:, ::2, ::2]
    return sub.reshape(len(images), 3 * sub.shape[1] * sub.shape[2])  # (not -1: n may be 0, no bases)


def principal_components(x: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean (D,) float64, eigenvalues (T,) descending, eigenvectors (T, T) as columns) of the
    frames x (T, D = 3 N^2): the Gram matrix of x - mean on every other row and column of the
    images (a quarter of the work; geometry images are smooth, and the coefficients are fitted to
    the decoded bases afterwards), in float32 with float64 sums of the chunks; eigenvalues scaled
    to the whole image."""
    mean = x.mean(axis=0, dtype=np.float64)
    sub, sub_mean = subsampled(x, size), subsampled(mean[None], size)[0]
    gram = np.zeros((len(x), len(x)))
    for _, xc in _columns(sub, sub_mean):
        gram += (xc @ xc.T).astype(np.float64)
    lam, u = np.linalg.eigh(gram)
    return mean, np.maximum(lam[::-1], 0.0) * (x.shape[1] / sub.shape[1]), u[:, ::-1]


def alignment_maps(x: np.ndarray, size: int, fit: Callable = fit_affine) -> np.ndarray:
    """(T, 12) quantized affine maps B_t (predict.quantize_affine, MAP_BITS bits) with x_t ~ B_t(r)
    for frames x (T, D) codes, fitted by least squares (fit(ref, cur) -> (3, 4) in unit coordinates)
    on every other row and column; r the first frame, then twice the mean of the frames aligned to
    the last r (a Procrustes mean). A map whose quantized linear part is near singular is the identity."""
    sub = subsampled(x, size).reshape(len(x), -1, 3)
    identity = quantize_affine(np.eye(3, 4), MAP_BITS)
    ref = sub[0].astype(np.float64)
    for _ in range(3):
        ref_u = to_unit(ref)
        maps = np.array([quantize_affine(fit(ref_u, to_unit(f.astype(np.float64))), MAP_BITS) for f in sub])
        for m in maps:
            if abs(np.linalg.det(dequantize_affine(m, MAP_BITS)[:, :3])) < 1e-2:
                m[:] = identity
        ref = aligned_frames(sub.reshape(len(x), -1), maps).reshape(sub.shape).mean(axis=0, dtype=np.float64)
    return maps


def aligned_frames(x: np.ndarray, maps: np.ndarray) -> np.ndarray:
    """(T, D) float32 B_t^-1(x_t) of frames x (T, D) codes and their maps (T, 12) (alignment_maps)."""
    out = np.empty(x.shape, np.float32)
    for t, (f, q) in enumerate(zip(x, maps)):
        a = dequantize_affine(q, MAP_BITS)
        inv = np.linalg.inv(a[:, :3])
        out[t] = apply_affine(np.concatenate([inv, -inv @ a[:, 3:]], axis=1),
                              f.reshape(-1, 3).astype(np.float64)).ravel()
    return out


def basis_images(x: np.ndarray, mean: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(k, D) float64 basis images (X - mean)^T u_j / sqrt(T) of the eigenvectors u (T, k)."""
    out = np.empty((u.shape[1], x.shape[1]))
    ut = u.T.astype(np.float32)
    for cols, xc in _columns(x, mean):
        out[:, cols] = ut @ xc
    return out / math.sqrt(len(x))


def fit_coefficients(x: np.ndarray, mean: np.ndarray, bases: np.ndarray) -> np.ndarray:
    """(T, k) least-squares coefficients of the frames x (T, D) minus mean (D,) on bases (k, D)
    (the projections in float32, the k x k system in float64). The encoder fits on every other
    row and column (subsampled): on crane at 257 that gave the same PSNR as the whole images
    (69.61 dB), and the eigenvectors' own coefficients sqrt(T) u 0.09 dB less."""
    if not len(bases):
        return np.zeros((len(x), 0))
    proj = np.empty((len(bases), len(x)))
    b32, m32 = bases.astype(np.float32), mean.astype(np.float32)
    for first in range(0, len(x), BATCH):
        rows = slice(first, first + BATCH)
        proj[:, rows] = b32 @ (x[rows] - m32).T
    gram = bases @ bases.T
    return np.linalg.lstsq(gram, proj, rcond=None)[0].T


def component_count(eigenvalues: np.ndarray, n_samples: int, noise: float, keep: float, limit: int) -> int:
    """How many components have an rms per sample (sqrt(eigenvalue / (T D)) of their basis image)
    above keep x noise (code units), at most limit."""
    t = len(eigenvalues)
    rms = np.sqrt(eigenvalues / (t * n_samples))
    return int(min(limit, np.count_nonzero(rms > keep * noise)))


def quantize_coefficients(coef: np.ndarray, bases: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(integers (T, k), steps (k,) float32): coefficient j's step is ``step`` code units per
    sample over the rms of its basis, so that every component's rounding adds the same error."""
    rms = np.sqrt((bases ** 2).mean(axis=1)) if len(bases) else np.zeros(0)
    steps = (step / np.maximum(rms, 1e-12)).astype(np.float32)
    return np.rint(coef / steps.astype(np.float64)).astype(np.int64), steps


def planes_of(images: np.ndarray, size: int) -> np.ndarray:
    """(n, D) the channel planes (3, N, N) flattened of n flattened (N, N, 3) images (n, D)."""
    planes = np.ascontiguousarray(images.reshape(-1, size, size, 3).transpose(0, 3, 1, 2))
    return planes.reshape(len(images), 3 * size * size)  # (not -1: n may be 0, no bases)


@dataclass
class Segment:
    """A decoded segment: mean (D,) float64, bases (k, D) and coefficients (T, k) float32 (their
    products' rounding, ~1e-3 code units, is far below the coding error; half the memory and
    time of float64), each image as its channel planes (3, N, N) flattened (planes_of): its
    frames come out as (N, N, 3) views of planes, which the mesh reads plane by plane
    (gim/seams.py closed_vertices), as the frame codec's. Its frames are reconstructed BATCH at
    a time (one pass over the bases), always in the same batches, so a frame has the same bits
    whichever frames were asked for."""

    size: int
    mean: np.ndarray
    bases: np.ndarray
    coef: np.ndarray
    maps: np.ndarray | None = None  # (T, 12) quantized affine maps of an aligned segment

    def __post_init__(self):
        self.bases = np.ascontiguousarray(self.bases, np.float32)
        self.coef = np.ascontiguousarray(self.coef, np.float32)

    def batch(self, first: int) -> np.ndarray:
        """(n, N, N, 3) float64 codes of frames first .. first + BATCH - 1 (fewer at the end); first
        a multiple of BATCH: one float32 matrix product (n, k) x (k, D), added to the mean in float64."""
        return self.finish(first, self.product(first) if len(self.bases) else None)

    def product(self, first: int, out: np.ndarray | None = None) -> np.ndarray:
        """(n, D) float32 coefficients x bases of frames first .. first + n - 1 (batch), into out[:n]
        if given (BATCH, D) float32 (the same bits: the same matrix product)."""
        coef = self.coef[first:first + BATCH]
        return np.matmul(coef, self.bases, out=None if out is None else out[:len(coef)])

    def finish(self, first: int, product: np.ndarray | None) -> np.ndarray:
        """batch's frames from their product (self.product; None without bases)."""
        n = len(self.coef[first:first + BATCH])
        if product is not None:
            flat = np.add(product[:n], self.mean)
        else:
            flat = np.repeat(self.mean[None], n, 0)
        images = flat.reshape(n, 3, self.size, self.size).transpose(0, 2, 3, 1)
        if self.maps is not None:
            for i, q in enumerate(self.maps[first:first + BATCH]):
                images[i] = apply_affine(dequantize_affine(q, MAP_BITS), images[i])
        return images

    def frames(self, wanted: Iterable[int]) -> Iterator[tuple[int, np.ndarray]]:
        """(t, codes (N, N, 3)) of the wanted frames of the segment (sorted), batch by batch, the
        next batch reconstructed on a worker thread while the caller takes this one's frames."""
        wanted = list(wanted)
        firsts = sorted({t - t % BATCH for t in wanted})
        with one_blas_thread(), ThreadPoolExecutor(1) as pool:  # (set on this thread: the worker has it too)
            ahead = deque(pool.submit(self.batch, f) for f in firsts[:AHEAD])
            try:
                for i, first in enumerate(firsts):
                    images = ahead.popleft().result()
                    if i + AHEAD < len(firsts):
                        ahead.append(pool.submit(self.batch, firsts[i + AHEAD]))
                    for t in wanted:
                        if first <= t < first + BATCH:
                            yield t, images[t - first]
            finally:  # the caller stopped early: drop what has not started
                for job in ahead:
                    job.cancel()


# ---------------------------------------------------------------- one segment


# codes_of -> {(first, stop): principal components} of every segment analysed: the rate search codes
# the same frames at several steps, and only the coding depends on the step (the frames themselves
# are rebuilt from codes_of, so the cache holds only the small analyses)
_ANALYSED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


# codes_of -> {(first, stop): whether align = "auto" chose the aligned way}: the first coding of a
# segment (the rate search's first trial) codes it both ways, the later ones (the other trials, the
# final pass) the way whose block was smaller (at one step, the smaller way was the smaller at every
# step measured: benchmarks/results-temporal-align.txt), so auto costs about what one way costs
_CHOSEN: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def segment_analysis(codes_of: Callable[[int], np.ndarray], x: np.ndarray, first: int, stop: int, size: int,
                     align: bool = False) -> tuple:
    """(maps (T, 12) or None, mean, eigenvalues, eigenvectors) of frames x (T, D) float32, frames
    first..stop-1 of codes_of (aligned: the frames' maps and the analysis of the aligned frames);
    an earlier call's for the same codes_of, segment and align (freed with codes_of)."""
    try:
        known = _ANALYSED.setdefault(codes_of, {})
    except TypeError:  # not weakly referable: no cache
        known = {}
    if (first, stop, align) not in known:
        maps = alignment_maps(x, size) if align else None
        known[(first, stop, align)] = (maps, *principal_components(x if maps is None else aligned_frames(x, maps), size))
    return known[(first, stop, align)]


def smallest_block(x: np.ndarray, codes_of: Callable[[int], np.ndarray], first: int, stop: int, size: int,
                   codec: FrameCodec, options: dict, plan: TemporalPlan, ways: Iterable[bool]) -> tuple[bytes, "Segment"]:
    """encode_segment of frames x (T, D) float32 (frames first..stop-1 of codes_of) each way of
    ways (align False / True, segment_analysis): the one with the smaller block. BLAS on one thread
    (one_blas_thread): the analysis, the bases and the coefficients have the same bits in every process."""
    with one_blas_thread():
        return min((encode_segment(x, size, codec, options, plan, segment_analysis(codes_of, x, first, stop, size, w))
                    for w in ways), key=lambda coded: len(coded[0]))


def encode_segment(x: np.ndarray, size: int, codec: FrameCodec, options: dict, plan: TemporalPlan,
                   analysis: tuple | None = None) -> tuple[bytes, Segment]:
    """(the segment's block, its decoded Segment) for frames x (T, D) float32 codes; analysis:
    their (maps or None, mean, eigenvalues, eigenvectors) if known (segment_analysis)."""
    t, d = x.shape
    if analysis is None:
        maps = alignment_maps(x, size) if plan.align is True else None
        analysis = (maps, *principal_components(x if maps is None else aligned_frames(x, maps), size))
    maps, mean, lam, u = analysis
    if maps is not None:
        x = aligned_frames(x, maps)
    mean_block, mean_hat = codec.encode(mean.reshape(size, size, 3), False, options)
    mean_hat = mean_hat.ravel()
    noise = max(float(np.sqrt(np.mean((mean_hat - mean) ** 2))), 1e-3)
    k = plan.components or component_count(lam, d, noise, plan.keep, t - 1)
    k = min(k, t - 1 if t > 1 else 0, int(np.count_nonzero(lam > 0)))
    blocks, decoded = [], []
    for j, b in enumerate(basis_images(x, mean, u[:, :k])):
        block, b_hat = codec.encode(b.reshape(size, size, 3), True, options)
        if not np.any(b_hat) and not plan.components:
            break  # quantized to nothing: so are the weaker components
        blocks.append(block)
        decoded.append(b_hat.ravel())
    bases = np.array(decoded).reshape(len(decoded), d)
    coef_step = plan.coef_step * noise / math.sqrt(max(len(bases), 1))  # k roundings add up
    coef = fit_coefficients(subsampled(x, size), subsampled(mean_hat[None], size)[0], subsampled(bases, size))
    ints, steps = quantize_coefficients(coef, bases, coef_step)
    orders = [best_order(ints[:, j], (0, 1, 2)) for j in range(len(bases))]
    map_orders = [] if maps is None else [best_order(maps[:, i], (0, 1, 2)) for i in range(12)]
    body = (HEAD.pack(VERSION if maps is None else ALIGNED, len(bases), t) + steps.astype("<f4").tobytes()
            + bytes(orders) + bytes(map_orders) + chunk(mean_block) + b"".join(chunk(b) for b in blocks)
            + b"".join(encode_symbols(time_residuals(ints[:, j], o)) for j, o in enumerate(orders))
            + b"".join(encode_symbols(time_residuals(maps[:, i], o)) for i, o in enumerate(map_orders)))
    coef = ints * steps.astype(np.float64)
    return frame_block(MAGIC, body), Segment(size, planes_of(mean_hat[None], size)[0], planes_of(bases, size), coef, maps)


def decode_segment(data: bytes, codec: FrameCodec, size: int, frames: int, components: int,
                   path=None, level: int = 0) -> Segment:
    """The Segment of a block, which must hold ``frames`` frames and ``components`` bases (as the
    sideband says), its mean and bases decoded at a level of detail (FrameCodec.decode_level: the
    frames are then (n, n, 3), n = (size - 1) / 2^level + 1), on this process and a forked child
    (fork_map; threads where it cannot fork); GvbError naming path for a damaged one."""
    seg, image = segment_parts(data, codec, size, frames, components, path, level)
    fork_map(image, range(len(seg.bases) + 1), fallback=DECODE_THREADS)
    return seg


def segment_parts(data: bytes, codec: FrameCodec, size: int, frames: int, components: int,
                  path=None, level: int = 0) -> tuple[Segment, Callable[[int], None]]:
    """(the Segment of a block, its mean and bases in shared memory (forked.shared_zeros) still
    zero; image(j), which decodes image j into them: 0 the mean, j the basis j - 1) (decode_segment);
    GvbError naming path for a damaged block, from image(j) for a damaged image."""
    body = unframe_block(data, MAGIC, "temporal segment", path)
    try:
        r = ByteReader(body)
        version, k, t = HEAD.unpack(r.take(HEAD.size))
        if version not in (VERSION, ALIGNED):
            raise GvbError(f"temporal segment: version {version} is not supported (expected {VERSION} or {ALIGNED})",
                           path)
        if (k, t) != (components, frames):
            raise GvbError(f"temporal segment holds {k} components of {t} frames, the sideband says "
                           f"{components} of {frames} (damaged file)", path)
        steps = np.frombuffer(r.take(4 * k), "<f4").astype(np.float64)
        orders = list(r.take(k))
        map_orders = list(r.take(12)) if version == ALIGNED else []
        if any(o > 2 for o in orders + map_orders) or not np.isfinite(steps).all():
            raise ValueError("bad coefficient steps or orders")
        images = [r.chunk() for _ in range(k + 1)]  # the mean's block, then the bases'
        ints = np.empty((t, k), np.int64)
        for j, o in enumerate(orders):
            ints[:, j] = time_codes(decode_symbols(r, t), o)
        maps = np.empty((t, 12), np.int64) if map_orders else None
        for i, o in enumerate(map_orders):
            maps[:, i] = time_codes(decode_symbols(r, t), o)
        if r.pos != len(body):
            raise ValueError("trailing bytes")
    except (ValueError, OverflowError, struct.error) as err:
        raise GvbError(f"temporal segment is damaged ({err})", path) from None
    side = (size - 1) // (1 << level) + 1
    mean = shared_zeros((side * side * 3,), np.float64)
    bases = shared_zeros((k, mean.size), np.float32)

    def image(j: int) -> None:
        """Image j synthesized straight into its channel planes (3, N, N) (the same values as
        decode's, cast to the bases' float32 once)."""
        out = (mean if j == 0 else bases[j - 1]).reshape(3, side, side)
        try:
            codec.decode_into(images[j], size, j > 0, level, out, path)
        except (ValueError, OverflowError, struct.error) as err:
            raise GvbError(f"temporal segment is damaged ({err})", path) from None

    return Segment(side, mean, bases, ints * steps, maps), image


# ---------------------------------------------------------------- the sequence


@dataclass
class TemporalCoded:
    """What encode gives the sequence coder: one block per frame (a segment's block on its first
    frame, empty ones after), keyframe flags (the segments' first frames), and the sideband's
    temporal figures (segment starts, components per segment, the longest segment)."""

    blocks: list[bytes]
    keys: list[bool]
    starts: list[int]
    components: list[int]
    segment: int


def encode(codes_of: Callable[[int], np.ndarray], n_frames: int, size: int, codec: Codec, options: dict,
           plan: TemporalPlan, lossless: bool = False, progress: Callable[[int, int], None] | None = None,
           recon_out: dict[int, np.ndarray] | None = None) -> TemporalCoded:
    """Code frames codes_of(t) (N, N, 3), t = 0..T-1, segment by segment. recon_out, if given,
    receives the decoder's reconstruction of every frame. GvbError for a lossless preset or a
    codec that is not a frame codec."""
    if lossless:
        raise GvbError("the temporal transform is lossy (its bases and coefficients are rounded): use a lossless "
                       "preset such as ffv1-lossless for exact coding")
    if not isinstance(codec, FrameCodec):
        raise GvbError(f"the temporal transform codes its images with a frame codec (wavelet, j2k, exr), "
                       f"not {codec.name}")
    starts = segment_starts(n_frames, size, plan.segment)
    try:
        chosen = _CHOSEN.setdefault(codes_of, {})
    except TypeError:  # not weakly referable: every coding tries both ways
        chosen = {}
    blocks, keys, ks = [], [], []
    for a, b in zip(starts, starts[1:] + [n_frames]):
        ways = (plan.align,) if plan.align != "auto" else (chosen[a, b],) if (a, b) in chosen else (False, True)
        block, seg = smallest_block(frame_matrix(codes_of, range(a, b)), codes_of, a, b, size, codec, options, plan,
                                    ways)
        if plan.align == "auto":
            chosen[a, b] = seg.maps is not None
        blocks += [block] + [b""] * (b - a - 1)
        keys += [True] + [False] * (b - a - 1)
        ks.append(len(seg.bases))
        if recon_out is not None:
            for t, image in seg.frames(range(b - a)):
                recon_out[a + t] = image
        if progress:
            progress(b, n_frames)
    return TemporalCoded(blocks, keys, starts, ks, segment_length(n_frames, size, plan.segment))


def decode(codec: Codec, track, sideband, path, wanted: Iterable[int] | None = None, level: int = 0
           ) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) of the wanted frames (default all),
    in display order, reading only the blocks of the segments they fall in, one segment's bases
    in memory at a time; at a level of detail L, (n, n, 3) frames from the mean and bases decoded
    at that level. track: a block track (``blocks(first, stop)``)."""
    temporal, n, size = sideband.temporal, sideband.frames, sideband.image.size
    wanted = sorted(set(range(n) if wanted is None else wanted))
    starts = list(temporal.segments)
    ends = starts[1:] + [n]
    needed = [(a, b, k, [t for t in wanted if a <= t < b]) for a, b, k in zip(starts, ends, temporal.components)]
    needed = [segment for segment in needed if segment[3]]

    def block(a: int) -> bytes:
        data = next(iter(track.blocks(a, a + 1)), None)
        if data is None:
            raise GvbError(f"the track ends before frame {a} (truncated or damaged file)", path)
        return data

    def started(a: int, b: int, k: int, mine: list[int]) -> Iterator[tuple[int, np.ndarray]]:
        """A segment's wanted frames, its images decoding now: on a child forked now where it can
        (forked_frames), else on this process and a forked child (decode_segment's way)."""
        seg, image = segment_parts(block(a), codec, size, b - a, k, path, level)
        here = forked_frames(seg, image, [t - a for t in mine])
        if here is None:
            fork_map(image, range(len(seg.bases) + 1), fallback=DECODE_THREADS)
            here = seg.frames(t - a for t in mine)
        return here

    # the first segment starts now, before the caller starts threads of its own (which rule out a fork)
    head = started(*needed[0]) if needed else None

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        for i, segment in enumerate(needed):  # one segment's bases held at a time
            for t, image in head if i == 0 else started(*segment):
                yield segment[0] + t, image

    return frames()


AHEAD_BYTES = 64 << 20  # shared memory for the products made ahead (two at least)


def forked_frames(seg: Segment, image: Callable[[int], None], wanted: list[int]
                  ) -> Iterator[tuple[int, np.ndarray]] | None:
    """Segment.frames of the wanted frames (sorted) of a segment from segment_parts (its images
    not decoded yet), on this process and a child forked now (forked.fork_ahead): the mean
    decodes here first (the child then shares the codec's tables), the two share out the bases
    (the child from the fork, this process from the first frame asked for: the caller sets up
    meanwhile), then the child makes the batches' matrix products ahead of this process, which
    adds the mean (and applies the maps) and hands the frames on: the same bits as
    Segment.frames. None, with nothing decoded, where it cannot fork or for fewer than two
    batches or no bases."""
    firsts = sorted({t - t % BATCH for t in wanted})
    if len(firsts) < 2 or not len(seg.bases) or not can_fork():
        return None
    image(0)  # the mean, here before the fork: the child shares the codec's tables this builds
    shape = (BATCH, seg.bases.shape[1])
    slots = min(max(AHEAD_BYTES // (4 * shape[0] * shape[1]), 2), AHEAD_SLOTS)  # 5 at 257
    with one_blas_thread():  # the child's products: BLAS on one thread from the fork on
        ahead = fork_ahead(lambda i, out: seg.product(firsts[i], out), len(firsts), shape, np.float32, slots,
                           prepare=(lambda j: image(j + 1), len(seg.bases)))
    if ahead is None:
        return None

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        try:
            with one_blas_thread():  # and the products this process makes itself when the child is behind
                for first, product in zip(firsts, ahead):
                    images = seg.finish(first, product)
                    for t in wanted:
                        if first <= t < first + BATCH:
                            yield t, images[t - first]
        finally:
            ahead.close()

    return frames()
