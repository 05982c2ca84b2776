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
    lo, scale = np.asarray(lo, dtype=np.float64), _scale(lo, hi, bits)  # last axis runs 3 at a time, 3x slower
    for c in range(3):
        np.subtract(image[..., c], lo[c], out=q[..., c])
        q[..., c] *= scale[c]
    np.rint(q, out=q)
    np.clip(q, 0, (1 << bits) - 1, out=q)
    return q.astype(np.uint16)


def quantize_channel(values: np.ndarray, channel: int, lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> np.ndarray:
    """quantize's codes of one channel, in place: values (any shape, float64, that channel's
    coordinates in model units) become the codes as float64 (quantize(image)[..., channel] to the
    bit: the same operations), returned."""
    lo_c, scale = np.asarray(lo, dtype=np.float64)[channel], _scale(lo, hi, bits)[channel]
    values -= lo_c
    values *= scale
    np.rint(values, out=values)
    return np.clip(values, 0, (1 << bits) - 1, out=values)


def dequantize(codes: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> np.ndarray:
    """uint codes (..., 3) -> float64 positions in model units (the centre of each code's bin)."""
    base, inv = dequantize_terms(lo, hi, bits)
    return base + codes.astype(np.float64) * inv


def dequantize_terms(lo: np.ndarray, hi: np.ndarray, bits: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(base (3,), step (3,)) float64: dequantize(codes) = base + codes * step, channel by channel."""
    scale = _scale(lo, hi, bits)
    return np.asarray(lo, dtype=np.float64), np.where(scale > 0, 1.0 / np.where(scale > 0, scale, 1.0), 0.0)
