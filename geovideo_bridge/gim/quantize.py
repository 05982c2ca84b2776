"""Quantization of geometry images into unsigned integer planes with one box for the sequence."""

from __future__ import annotations

import numpy as np


def sequence_bbox(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min (3,), max (3,)) over all frames of positions (T, V, 3)."""
    flat = positions.reshape(positions.shape[0], -1)  # per-column extremes first: contiguous, fast
    return flat.min(axis=0).reshape(-1, 3).min(axis=0), flat.max(axis=0).reshape(-1, 3).max(axis=0)


def _scale(lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    extent = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    return np.where(extent > 0, ((1 << bits) - 1) / np.where(extent > 0, extent, 1.0), 0.0)


def quantize(image: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> np.ndarray:
    """Geometry image (..., 3) float in model units -> uint16 codes in [0, 2^bits - 1]."""
    q = np.empty(np.shape(image), dtype=np.float64)  # channel by channel: a (3,) operand broadcast over the
    for c in range(3):                               # last axis runs 3 at a time, 3x slower
        quantize_channel(image[..., c], c, lo, hi, bits, out=q[..., c])
    return q.astype(np.uint16)


def quantize_channel(values: np.ndarray, channel: int, lo: np.ndarray, hi: np.ndarray, bits: int = 16,
                     out: np.ndarray | None = None) -> np.ndarray:
    """The codes, as float64, of one channel's coordinates values (any shape, model units), written
    into out (default: values, in place, which must then be float64); out returned. quantize is this
    channel by channel."""
    out = values if out is None else out
    np.subtract(values, np.asarray(lo, dtype=np.float64)[channel], out=out)
    out *= _scale(lo, hi, bits)[channel]
    np.rint(out, out=out)
    return np.clip(out, 0, (1 << bits) - 1, out=out)


def dequantize(codes: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> np.ndarray:
    """uint codes (..., 3) -> float64 positions in model units (the centre of each code's bin)."""
    base, inv = dequantize_terms(lo, hi, bits)
    return base + codes.astype(np.float64) * inv


def dequantize_terms(lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(base (3,), step (3,)) float64: dequantize(codes) = base + codes * step, channel by channel."""
    scale = _scale(lo, hi, bits)
    return np.asarray(lo, dtype=np.float64), np.where(scale > 0, 1.0 / np.where(scale > 0, scale, 1.0), 0.0)
