"""Frame types and affine prediction (paper section 4.4): I, P and B frames of a geometry video.

A P-frame is predicted from the previous anchor's *reconstruction* (closed loop) by a 3x4
affine map fitted by least squares; a B-frame from the average of two transformed anchors,
weighted by distance in time. Nothing refers to a B-frame, so B-frames can be dropped. The
12 coefficients are quantized (11 bits by default) in normalized coordinates
u = (code - 32768) / 32768, so the sideband stays small and the decoder's prediction is exact.
Predictions are computed with element-wise float64 operations only (no BLAS), so every machine
reproduces them bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CENTRE = 32768.0  # code units: u = (code - CENTRE) / CENTRE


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

    Element-wise, in a fixed order: the same bits on every machine.
    """
    u = np.array(np.moveaxis(ref_codes, -1, 0), dtype=np.float64, order="C")    # (3, N, N): planes, a copy
    u -= CENTRE
    u /= CENTRE                                                                  # to_unit, in place
    out = np.empty(ref_codes.shape, dtype=np.float64)
    acc, term = np.empty_like(u[0]), np.empty_like(u[0])
    for i in range(3):  # ((a0 u0 + a1 u1) + a2 u2) + a3, then back to code units
        np.multiply(a[i, 0], u[0], out=acc)
        acc += np.multiply(a[i, 1], u[1], out=term)
        acc += np.multiply(a[i, 2], u[2], out=term)
        acc += a[i, 3]
        acc *= CENTRE
        acc += CENTRE
        out[..., i] = acc
    return out


def predict(spec: FrameSpec, recon: dict[int, np.ndarray], coefficients: list[list[int]], bits: int) -> np.ndarray:
    """Prediction (N, N, 3) of a P or B frame from the reconstructed references and quantized maps."""
    maps = [dequantize_affine(q, bits) for q in coefficients]
    preds = [apply_affine(m, recon[r]) for m, r in zip(maps, spec.refs)]
    if len(preds) == 1:
        return preds[0]
    t0, t1 = spec.refs
    w = (t1 - spec.index) / (t1 - t0)  # the nearer reference weighs more
    return w * preds[0] + (1 - w) * preds[1]


def choose_maps(spec: FrameSpec, recon: dict[int, np.ndarray], current: np.ndarray, bits: int) -> list[list[int]]:
    """Quantized least-squares maps from each reference reconstruction to the current frame (codes)."""
    cur = to_unit(current[::2, ::2])  # every other row and column: the same fit at a quarter of the cost
    return [quantize_affine(fit_affine(to_unit(recon[r][::2, ::2]), cur), bits) for r in spec.refs]
