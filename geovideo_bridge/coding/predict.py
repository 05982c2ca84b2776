"""Frame types and affine prediction (paper section 4.4): I, P and B frames of a geometry video.

A P-frame is predicted from the previous anchor's *reconstruction* (closed loop) by a 3x4
affine map fitted by least squares; a B-frame from the average of two transformed anchors,
weighted by distance in time. Nothing refers to a B-frame, so B-frames can be dropped.

With several charts in one image (gim/atlas.py) there may be one map per chart instead
(``Regions``: the paper's "local affine predictors"): each chart's pixels are predicted by its own
map from the same chart of the reference, and a gutter pixel takes the prediction of the chart
pixel it copies, as the atlas fills gutters, so the residual's gutters copy the residual's chart
pixels and lossy coding sees smooth content there too. No prediction reads a reference's gutter.
Per reference the frame's map comes first, then each chart's: its own where that pays for its 12
coefficients (``own_map_pays``), else the frame's again (the sideband stores charts' maps as
differences from the frame's, so a repeated one costs next to nothing).

The 12 coefficients are quantized (11 bits by default) in normalized coordinates
u = (code - 32768) / 32768, so the sideband stays small and the decoder's prediction is exact.
Predictions are computed with element-wise float64 operations only (no BLAS), so every machine
reproduces them bit for bit.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..gim.gridmesh import chart_labels, nearest_chart_pixel  # (numpy only; scipy.ndimage when called)


CENTRE = 32768.0  # code units: u = (code - CENTRE) / CENTRE
MAP_BITS = 96.0  # what a chart's own map is taken to cost: 12 coefficients of 8 bits


@dataclass(frozen=True)
class FrameSpec:
    """One frame of the coding order: its display index, type ("I", "P", "B") and reference frames."""

    index: int
    kind: str
    refs: tuple[int, ...] = ()


def gop_structure(n_frames: int, gop: int = 16, bframes: int = 0) -> list[FrameSpec]:
    """Frames in coding order.

    An I-frame starts every `gop` frames; inside a GOP every (bframes + 1)-th frame is a P anchor
    predicted from the previous anchor, and the frames between two anchors are B-frames predicted
    from both. Frames after the last anchor of a GOP become P-frames (closed GOPs: every GOP
    decodes on its own). gop = 1 gives I-frames only.
    """
    gop = max(1, gop)
    out: list[FrameSpec] = []
    for start in range(0, n_frames, gop):
        end = min(start + gop, n_frames)
        out.append(FrameSpec(start, "I"))
        prev = start
        anchors = list(range(start + bframes + 1, end, bframes + 1))
        for a in anchors:
            out.append(FrameSpec(a, "P", (prev,)))
            out += [FrameSpec(b, "B", (prev, a)) for b in range(prev + 1, a)]
            prev = a
        out += [FrameSpec(t, "P", (t - 1,)) for t in range(prev + 1, end)]
    return out


def fit_affine(ref: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Least-squares 3x4 map A with cur ~ A [ref; 1], both (N, N, 3) or (M, 3) in normalized units."""
    r = ref.reshape(-1, 3)
    design = np.concatenate([r, np.ones((len(r), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, cur.reshape(-1, 3), rcond=None)
    return coef.T  # (3, 4)


def quantize_affine(a: np.ndarray, bits: int = 11, bound: float = 2.0) -> list[int]:
    """The 12 coefficients of A (3, 4) as signed integers of `bits` bits over [-bound, bound]."""
    top = (1 << (bits - 1)) - 1
    return np.clip(np.rint(a.ravel() / bound * top), -top, top).astype(int).tolist()


def dequantize_affine(q: list[int], bits: int = 11, bound: float = 2.0) -> np.ndarray:
    top = (1 << (bits - 1)) - 1
    return (np.asarray(q, dtype=np.float64) * (bound / top)).reshape(3, 4)


def to_unit(codes: np.ndarray) -> np.ndarray:
    return (codes - CENTRE) / CENTRE


def apply_affine(a: np.ndarray, ref_codes: np.ndarray) -> np.ndarray:
    """The prediction (N, N, 3) in code units of A (3, 4) applied to a reference image in code units.

    Element-wise, in a fixed order: the same bits on every machine (and in any memory layout:
    ((a0 u0 + a1 u1) + a2 u2) + a3 on u = (code - CENTRE) / CENTRE, times CENTRE, plus CENTRE,
    channel by channel). CENTRE is a power of two, so scaling by it commutes with rounding: the
    same bits come from d = code - CENTRE as ((a0 d0 + a1 d1) + a2 d2) + a3 CENTRE, plus CENTRE,
    two passes fewer over the image.
    """
    d = np.subtract(ref_codes, CENTRE, out=_scratch("d", ref_codes))
    out = np.empty_like(d)
    term = _scratch("term", d.shape[:-1])
    for i in range(3):
        o = out[..., i]
        np.multiply(d[..., 0], a[i, 0], out=o)
        for j in (1, 2):
            np.multiply(d[..., j], a[i, j], out=term)
            o += term
        o += a[i, 3] * CENTRE
        o += CENTRE
    return out


_SCRATCH = threading.local()


def _scratch(name: str, like: np.ndarray | tuple) -> np.ndarray:
    """A float64 work array shaped and laid out like ``like`` (an array, or a shape for C order),
    kept per thread and reused: large temporaries allocated anew for every frame cost page faults
    (on a decode that predicts on its worker threads, that doubled the system time)."""
    shape, strides = (like, None) if isinstance(like, tuple) else (like.shape, like.strides)
    cache = getattr(_SCRATCH, "arrays", None)
    if cache is None:
        cache = _SCRATCH.arrays = {}
    a = cache.get((name, shape, strides))
    if a is None:
        if len(cache) >= 8:
            cache.clear()
        a = cache[(name, shape, strides)] = np.empty(shape) if strides is None else np.empty_like(like, np.float64)
    return a


@dataclass(frozen=True)
class Regions:
    """Where each of K affine maps applies in an N x N image (one map per chart).

    rects:  (K, 3) int64 (row, col, side) of every chart: map k predicts pixels [row, row + side)
            x [col, col + side) from the same pixels of the reference.
    source: (N*N,) int64 flat id of the chart pixel whose prediction each pixel takes (itself on a
            chart, the nearest chart pixel in a gutter: gim/gridmesh.py's nearest_chart_pixel).
    """

    rects: np.ndarray
    source: np.ndarray

    @property
    def count(self) -> int:
        return len(self.rects)

    @cached_property
    def source_chart(self) -> np.ndarray:
        """(N*N,) int64 the chart whose map predicts each pixel: that of its source pixel."""
        size = int(round(len(self.source) ** 0.5))
        return chart_labels(size, self.rects).ravel()[self.source]


def chart_regions(size: int, rects: np.ndarray) -> Regions:
    """The regions of one map per chart of an atlas of rects (K, 3) in an N x N image."""
    rects = np.asarray(rects, dtype=np.int64).reshape(-1, 3)
    return Regions(rects=rects, source=nearest_chart_pixel(size, rects))


def apply_maps(maps: list[np.ndarray], ref_codes: np.ndarray, regions: Regions | None) -> np.ndarray:
    """The prediction (N, N, 3) in code units of a reference image (N, N, 3) by maps: one (3, 4)
    map (regions None) or one per chart of regions."""
    if regions is None:
        return apply_affine(maps[0], ref_codes)
    # every pixel at once, with the coefficients of its chart's map gathered per pixel: apply_affine's
    # operations in its order on the same numbers (the same bits as chart by chart, at a third of
    # the time for 41 charts: a few numpy calls a frame instead of seven a chart)
    d = np.subtract(ref_codes.reshape(-1, 3)[regions.source], CENTRE)
    coef = np.asarray(maps, dtype=np.float64)       # (K, 3, 4)
    chart = regions.source_chart

    def per_pixel(values: np.ndarray) -> np.ndarray:
        """(N*N,) each pixel's chart's value of values (K,) (np.take of a contiguous vector: 1.6x
        faster than indexing coef[chart, i, j])."""
        return np.take(np.ascontiguousarray(values), chart)

    out = np.empty_like(d)
    term = np.empty(len(d))
    for i in range(3):
        o = out[:, i]
        np.multiply(d[:, 0], per_pixel(coef[:, i, 0]), out=o)
        for j in (1, 2):
            np.multiply(d[:, j], per_pixel(coef[:, i, j]), out=term)
            o += term
        o += per_pixel(coef[:, i, 3] * CENTRE)
        o += CENTRE
    return out.reshape(ref_codes.shape)


def predict(spec: FrameSpec, recon: dict[int, np.ndarray], coefficients: list[list[int]], bits: int,
            regions: Regions | None = None) -> np.ndarray:
    """Prediction (N, N, 3) of a P or B frame from the reconstructed references and quantized maps:
    per reference 12 coefficients, or with regions 12 x (1 + K): the frame's map, then chart by
    chart the map that predicts it."""
    first, k = (0, 1) if regions is None else (1, regions.count)
    maps = [[dequantize_affine(q[12 * j:12 * (j + 1)], bits) for j in range(first, first + k)] for q in coefficients]
    preds = [apply_maps(m, recon[r], regions) for m, r in zip(maps, spec.refs)]
    if len(preds) == 1:
        return preds[0]
    t0, t1 = spec.refs
    w = (t1 - spec.index) / (t1 - t0)  # the nearer reference weighs more
    out, other = preds
    out *= w
    other *= 1 - w
    out += other  # w * preds[0] + (1 - w) * preds[1], in place
    return out


def own_map_pays(pixels: int, sse_frame: float, sse_own: float) -> bool:
    """Whether a chart of `pixels` pixels takes its own map: the bits its residual saves at high rate,
    half a bit per sample for each halving of the prediction error (3 samples a pixel), exceed
    MAP_BITS."""
    return sse_own > 0 and 1.5 * pixels * np.log2(max(sse_frame, 1e-300) / sse_own) > MAP_BITS \
        or sse_own == 0 < sse_frame


def choose_maps(spec: FrameSpec, recon: dict[int, np.ndarray], current: np.ndarray, bits: int,
                regions: Regions | None = None) -> list[list[int]]:
    """Quantized least-squares maps from each reference reconstruction to the current frame (codes):
    per reference one map over the whole image (12 coefficients), or with regions the frame's map
    and then, chart by chart, its own map fitted on its pixels where that pays (own_map_pays, on
    the error of the quantized maps) or else the frame's again. Fitted and judged on every other
    row and column of the image (of each chart): the same fit at a quarter of the cost."""
    cur = to_unit(current[::2, ::2])
    frame = [quantize_affine(fit_affine(to_unit(recon[r][::2, ::2]), cur), bits) for r in spec.refs]
    if regions is None:
        return frame
    out = []
    for ref, q_frame in zip(spec.refs, frame):
        maps = list(q_frame)
        for r, c, s in regions.rects.tolist():
            ref_k, cur_k = recon[ref][r:r + s:2, c:c + s:2], current[r:r + s:2, c:c + s:2]
            q_own = quantize_affine(fit_affine(to_unit(ref_k), to_unit(cur_k)), bits)
            sse = [float(((apply_affine(dequantize_affine(q, bits), ref_k) - cur_k) ** 2).sum()) for q in (q_frame, q_own)]
            maps += q_own if own_map_pays(s * s, *sse) else q_frame
        out.append(maps)
    return out
