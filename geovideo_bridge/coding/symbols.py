"""Integer streams for the coders that are not images: residuals entropy coded with one static
model a stream, delta coding over time, and a byte reader. Used by the temporal transform
(coding/temporal.py: coefficients over time) and the careful PCA baseline (compare/pca.py).

A stream (``encode_symbols``) is a flag byte: 0 all zero; 1 constriction's ANS coder with a zero +
two-sided geometric model (P(0) and the mean |x| of the nonzeros as float32, with the range);
2 lzma of int32 for ranges wider than MAX_ALPHABET.
"""

from __future__ import annotations

import lzma
import struct

import numpy as np

STREAM = struct.Struct("<iiffI")  # lo, hi, P(0), mean |x| of the nonzeros, ANS words
U32 = struct.Struct("<I")
MAX_ALPHABET = 1 << 20  # wider residual ranges are stored as lzma'd int32 instead


def _model(lo: int, hi: int, p0: float, mu: float):
    """constriction Categorical over lo..hi: P(0) = p0, P(x) = (1 - p0)/2 (1 - th) th^(|x| - 1)."""
    import constriction

    x = np.abs(np.arange(lo, hi + 1, dtype=np.float64))
    th = min(max(1.0 - 1.0 / max(float(mu), 1.0), 1e-9), 1.0 - 1e-9)
    pm = np.where(x == 0, p0, 0.5 * (1.0 - p0) * (1.0 - th) * np.exp((x - 1) * np.log(th)))
    return constriction.stream.model.Categorical(np.maximum(pm, 1e-12), perfect=False)


def encode_symbols(x: np.ndarray) -> bytes:
    """Integer residuals (any shape) as one stream: b"\\0" if all zero, else a flag byte, then an
    ANS stream with its model's parameters (flag 1) or lzma of int32 for very wide ranges (flag 2)."""
    import constriction

    x = np.asarray(x, np.int64).ravel()
    if not x.any():
        return b"\0"
    lo, hi = int(x.min()), int(x.max())
    if hi - lo >= MAX_ALPHABET:
        data = lzma.compress(x.astype("<i4").tobytes(), preset=9)
        return b"\2" + U32.pack(len(data)) + data
    nz = x != 0
    p0, mu = np.float32(1.0 - nz.mean()), np.float32(np.abs(x[nz]).mean())
    coder = constriction.stream.stack.AnsCoder()
    coder.encode_reverse((x - lo).astype(np.int32), _model(lo, hi, float(p0), float(mu)))
    words = coder.get_compressed().astype("<u4")
    return b"\1" + STREAM.pack(lo, hi, p0, mu, len(words)) + words.tobytes()


def decode_symbols(reader: "ByteReader", n: int) -> np.ndarray:
    """(n,) int64 from an encode_symbols stream; ValueError for a damaged one."""
    import constriction

    flag = reader.take(1)
    if flag == b"\0":
        return np.zeros(n, np.int64)
    if flag == b"\2":
        out = np.frombuffer(lzma.decompress(reader.take(U32.unpack(reader.take(4))[0])), "<i4").astype(np.int64)
        if len(out) != n:
            raise ValueError("corrupted stream (length)")
        return out
    if flag != b"\1":
        raise ValueError("corrupted stream (flag)")
    lo, hi, p0, mu, nwords = STREAM.unpack(reader.take(STREAM.size))
    if not (lo <= hi and hi - lo < MAX_ALPHABET and 0 <= p0 <= 1 and np.isfinite(mu)):
        raise ValueError("corrupted stream (model)")
    words = np.frombuffer(reader.take(4 * nwords), "<u4").astype(np.uint32)
    coder = constriction.stream.stack.AnsCoder(words)
    return coder.decode(_model(lo, hi, p0, mu), n).astype(np.int64) + lo


class ByteReader:
    """Reads a byte string front to back; ValueError when it runs out."""

    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise ValueError("truncated stream")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def chunk(self) -> bytes:
        """A block written as a u32 length, then the bytes."""
        return self.take(struct.unpack("<I", self.take(4))[0])


def chunk(data: bytes) -> bytes:
    """data as ByteReader.chunk reads it: a u32 length, then the bytes."""
    return U32.pack(len(data)) + data


def time_residuals(codes: np.ndarray, order: int) -> np.ndarray:
    """(C, T) codes -> residuals over the last axis of order 0 (the codes), 1 (c[t] - c[t-1]) or
    2 (c[t] - 2 c[t-1] + c[t-2])."""
    out = codes
    for _ in range(order):
        out = np.diff(out, axis=-1, prepend=0)
    return out


def time_codes(res: np.ndarray, order: int) -> np.ndarray:
    """The inverse of time_residuals."""
    out = res
    for _ in range(order):
        out = np.cumsum(out, axis=-1)
    return out


def best_order(codes: np.ndarray, orders: tuple[int, ...] = (1, 2)) -> int:
    """The delta order of orders with the smaller sum of absolute residuals."""
    return min(orders, key=lambda o: np.abs(time_residuals(codes, o)).sum())
