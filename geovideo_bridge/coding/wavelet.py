"""The built-in wavelet image coder: one geometry-video frame in, one self-contained block out.

A *frame codec* (``CODEC``, at the end, wraps it for the sequence coder): the pipeline calls it once per frame and does the
prediction (I/P frames) and the rate control itself.

    encode_frame(image, step, options) -> bytes
    encode_frame_with_reconstruction(image, step, options) -> (bytes, recon)
    decode_frame(data, size, path=None) -> recon
    step_for_bits(image, target_bytes, options) -> step

``image`` is float (N, N, 3) in code units (I-frame codes 0..65535, or residuals around 0);
``recon`` is float64 (N, N, 3); ``decode_frame(encode_frame(...))`` is bit for bit the encoder's
own ``recon`` (same machine and numpy). ``step`` may also come as ``options["step"]``, and
``encode_frame(image, options)`` works too; ``CODEC.quality`` names ``step`` as the rate knob.

Method (the paper codes geometry images with long biorthogonal wavelets, section 4.4):

* Transform: 2D dyadic DWT (Mallat) with a biorthogonal wavelet of PyWavelets, default
  ``bior4.4`` (CDF 9/7), with *whole-sample symmetric* boundary extension, which for these
  odd-length symmetric filters is non-expansive: a length-n signal gives ceil(n/2) lowpass and
  floor(n/2) highpass coefficients. For N = 2^k + 1 that is exactly 2^(k-1) + 1 and 2^(k-1),
  with no wrap-around seam (unlike ``periodization``) and no extra coefficients (unlike pywt's
  expansive ``symmetric``/``reflect``). ``bior4.4`` and ``bior2.2`` run through their lifting
  factorizations in numpy (forward 1.7x faster than pywt's, inverse as fast; equal to
  ``pywt.dwt(mode="reflect")``, cropped, to 1e-11 relative); the other wavelets run through
  ``pywt.dwtn``/``idwtn`` with the mirrored coefficients cropped/restored. Default levels: the coarsest (LL) band is 8..16
  samples (5 levels and 9 x 9 at N = 257). The transform runs in float32 when step >= 2 (its
  rounding error, ~0.03 code units rms, is then < 1% of the quantization error), else float64.
* Quantizer: dead-zone uniform, reconstruction at (|q| + 0.05) step. Each band's step is
  ``step`` (that of the finest LH band) times sqrt(g_ref / g_band), g = energy of the band's
  synthesis basis function, so that every band adds the same error per coefficient; the LL
  band is rounded with its own (scaled) step and coded by planar DPCM. The zero bin is
  |c| < 0.6 step, wider (up to 1.0 step) where the parent's neighbourhood is quiet
  (QUIET_DEADZONE): such a lone coefficient costs many bits and, in a P-frame residual, is
  mostly the previous frame's coding noise.
* Entropy coding (constriction's ANS coder with ``Categorical`` models; one vectorized call per
  context class and level, no per-symbol Python loop): coefficients are coded level by level,
  coarse to fine, along zero trees. Each coefficient of a level that has children carries a
  flag "all descendants are zero"; the children of flagged coefficients are not coded at all
  (which keeps the symbol count, hence the time, low at usual rates). The context class of a
  coefficient is its parent's magnitude plus the mean magnitude of the parent's 3x3
  neighbourhood, on a log scale (14 classes; classes with few symbols merge into the one
  below). Each class has a zero + geometric magnitude model (P(0), mean |q| of the nonzeros,
  P(flag) for |q| = 0, 1, >= 2), fitted per frame and sent as 1-byte parameters. Magnitudes
  >= 16 are coded as an Exp-Golomb-like bucket symbol plus raw mantissa bits, so any value up
  to 2^31 - 1 is codable (no escape needed); signs are raw bits.

Block format (little-endian):

    offset  size  field
    0       4     magic b"GVW1"
    4       1     version (1)
    5       1     wavelet id (index into WAVELETS)
    6       1     levels
    7       1     flags (0; reserved)
    8       2     size N (uint16)
    10      4     step (float32; the finest band's quantization step)
    14      var   P = number of model-parameter bytes (LEB128)
    ..      var   W = number of ANS words (LEB128)
    ..      P     model parameters, 1 byte each, in decoding order: per group (the LL band, then
                  each level that has coefficients to code, coarse to fine) the alphabet size,
                  then per context class P(0), mean |q| and the zero-tree flag probabilities
    ..      4W    ANS words (uint32)
    ..      ...   raw bits, MSB first: per group, the signs of its nonzero values, then the
                  mantissa bits of its magnitudes >= 16; zero-padded to a byte
    end-4   4     CRC-32 of everything before it
"""
from __future__ import annotations

import math
import struct
import zlib
from functools import lru_cache

import numpy as np

from ..errors import GvbError
from .codec import FrameCodec, Quality

MAGIC = b"GVW1"
VERSION = 1
# Wavelet ids are positions in this tuple: append only, never reorder.
WAVELETS = ("bior4.4", "bior2.2", "bior2.4", "bior2.6", "bior2.8", "bior6.8",
            "rbio2.2", "rbio2.4", "rbio2.6", "rbio2.8", "rbio4.4", "rbio6.8")
DEFAULT_STEP = 16.0                   # about 84 dB PSNR on 16-bit I-frame codes
DEFAULT_OPTIONS = {"step": DEFAULT_STEP, "wavelet": "bior4.4", "levels": None, "deadzone": 0.6,
                   "adaptive_deadzone": True}

MIN_SIZE, MAX_SIZE = 2, 4097          # image side; 4097 = 2^12 + 1
MIN_STEP, MAX_STEP = 1e-6, 1e12
MAX_MAG = (1 << 31) - 1               # largest codable quantized magnitude
RECON_BIAS = 0.05                     # reconstruction point (|q| + RECON_BIAS) * step
SMALL = 16                            # magnitudes below SMALL are coded exactly; above, bucket + mantissa
N_BUCKETS = 27                        # buckets [16*2^k, 32*2^k), k < 27: up to 2^31 - 1
MAX_ALPHABET = SMALL + N_BUCKETS
# Context classes: 9 * (parent magnitude + mean magnitude of the parent's 3x3 neighbourhood).
CLASS_EDGES9 = np.array([1, 9, 18, 36, 72, 144, 288, 576, 1152, 2304, 4608, 9216, 18000], dtype=np.int64)
N_CLASSES = len(CLASS_EDGES9) + 1
MIN_CLASS_COUNT = 384                 # classes with fewer symbols merge into the class below
LOGIT_SCALE = 12.0                    # probability parameters: uint8 = round(12 * logit(p)) + 128
MU_SCALE = 16.0                       # mean magnitude of nonzeros: uint8 = round(16 * log2(mu))
_HEADER = struct.Struct("<4sBBBBHf")
# The transform runs in float32 (about twice as fast) when its rounding error (~0.03 code units
# rms on 16-bit codes) is negligible beside the quantization error (~0.25 step rms): step >= 2.
FLOAT32_MIN_STEP = 2.0
# Context-adaptive dead zone (encoder only): a coefficient whose parent neighbourhood is quiet
# (context class 0, 1, ...) is expensive to code and gets a wider zero bin; the rest get the
# "deadzone" option (0.6). Worth 0.5-0.65 dB at equal bytes over I + 11 P frame groups of real
# animations (P-frame residuals carry the previous frame's coding noise), 0.1 dB on I-frames.
QUIET_DEADZONE = (1.0, 0.9, 0.8, 0.7, 0.65)


def _work_dtype(step32: float):
    return np.float32 if step32 >= FLOAT32_MIN_STEP else np.float64


def _fail(problem: str, data_len: int | None = None, path=None):
    where = "wavelet block" if data_len is None else f"wavelet block ({data_len} bytes)"
    return GvbError(f"{where}: {problem}", path)


# ---------------------------------------------------------------------------------------------
# Transform: non-expansive whole-sample symmetric DWT
# ---------------------------------------------------------------------------------------------

_S2 = math.sqrt(2.0)
_K97 = 1.230174104914001
# (lifting steps as (predict, update) pairs, lowpass scale, highpass scale), scaled and signed to
# equal pywt's filters of the same name exactly (up to the rounding of pywt's coefficients).
_LIFTING = {
    "bior4.4": (((-1.586134342059924, -0.052980118572961), (0.882911075530934, 0.443506852043971)),
                _S2 / _K97, -_K97 / _S2),
    "bior2.2": (((-0.5, 0.25),), _S2, -1.0 / _S2),
}


def _sl(axis: int, start, stop):
    """Index selecting start:stop along axis -1 or -2."""
    return (Ellipsis, slice(start, stop)) if axis == -1 else (Ellipsis, slice(start, stop), slice(None))


def _lift_fwd(x: np.ndarray, steps, ks: float, kd: float, axis: int = -2, dtype=None) -> tuple[np.ndarray, np.ndarray]:
    """Lifting DWT of x along axis (-2 or -1), length >= 2, whole-sample symmetric: (s, d),
    of dtype (default x's)."""
    dtype = x.dtype if dtype is None else dtype
    s = x[(Ellipsis, slice(0, None, 2)) if axis == -1 else (Ellipsis, slice(0, None, 2), slice(None))].astype(dtype)
    d = x[(Ellipsis, slice(1, None, 2)) if axis == -1 else (Ellipsis, slice(1, None, 2), slice(None))].astype(dtype)
    ns, nd = s.shape[axis], d.shape[axis]
    head, tail = _sl(axis, None, -1), _sl(axis, 1, None)
    buf = np.empty_like(d)
    for cp, cu in steps:
        if ns > nd:                       # predict: d[i] += cp * (s[i] + s[i + 1])
            np.add(s[head], s[tail], out=buf)
            buf *= cp
            d += buf
        else:                             # even length: the last d mirrors s[-1]
            b = buf[head]
            np.add(s[head], s[tail], out=b)
            b *= cp
            d[head] += b
            d[_sl(axis, nd - 1, nd)] += (2.0 * cp) * s[_sl(axis, nd - 1, nd)]
        if nd > 1:                        # update: s[i] += cu * (d[i - 1] + d[i])
            b = buf[head]
            np.add(d[head], d[tail], out=b)
            b *= cu
            s[_sl(axis, 1, nd)] += b
        s[_sl(axis, 0, 1)] += (2.0 * cu) * d[_sl(axis, 0, 1)]
        if ns > nd:
            s[_sl(axis, nd, nd + 1)] += (2.0 * cu) * d[_sl(axis, nd - 1, nd)]
    s *= ks
    d *= kd
    return s, d


def _lift_inv(s: np.ndarray, d: np.ndarray, steps, ks: float, kd: float, axis: int = -2,
              out: np.ndarray | None = None) -> np.ndarray:
    """Inverse of _lift_fwd: (s, d) -> x with ns + nd samples along axis (written into out if
    given, any layout and dtype)."""
    s = s * (1.0 / ks)
    d = d * (1.0 / kd)
    ns, nd = s.shape[axis], d.shape[axis]
    head, tail = _sl(axis, None, -1), _sl(axis, 1, None)
    buf = np.empty_like(d)
    for cp, cu in reversed(steps):
        if nd > 1:
            b = buf[head]
            np.add(d[head], d[tail], out=b)
            b *= cu
            s[_sl(axis, 1, nd)] -= b
        s[_sl(axis, 0, 1)] -= (2.0 * cu) * d[_sl(axis, 0, 1)]
        if ns > nd:
            s[_sl(axis, nd, nd + 1)] -= (2.0 * cu) * d[_sl(axis, nd - 1, nd)]
        if ns > nd:
            np.add(s[head], s[tail], out=buf)
            buf *= cp
            d -= buf
        else:
            b = buf[head]
            np.add(s[head], s[tail], out=b)
            b *= cp
            d[head] -= b
            d[_sl(axis, nd - 1, nd)] -= (2.0 * cp) * s[_sl(axis, nd - 1, nd)]
    shape = list(s.shape)
    shape[axis] = ns + nd
    x = np.empty(shape, dtype=s.dtype) if out is None else out
    if axis == -1:
        x[..., 0::2] = s
        x[..., 1::2] = d
    else:
        x[..., 0::2, :] = s
        x[..., 1::2, :] = d
    return x


def _mirror(c: np.ndarray, n: int) -> np.ndarray:
    """Whole-sample symmetric reflection of sample positions c into [0, n - 1]."""
    if n == 1:
        return np.zeros_like(c)
    p = 2 * (n - 1)
    c = np.mod(c, p)
    return np.where(c > n - 1, p - c, c)


@lru_cache(maxsize=None)
def _pywt_axis(wname: str, n: int):
    """How pywt's mode="reflect" DWT of length n maps onto the non-expansive symmetric one:
    (a0, d0, lo_map, hi_map, r0): crop offsets of the unique lowpass/highpass coefficients,
    the index maps that rebuild pywt's full coefficient arrays from them, and the crop offset
    of pywt's inverse. None if this wavelet does not have that structure at this length."""
    import pywt

    nl, nh = (n + 1) // 2, n // 2
    x = np.random.default_rng(12345).standard_normal(n)
    ca, cd = pywt.dwt(x, wname, mode="reflect")
    idx = np.arange(len(ca))
    found = []
    for coeffs, count, parity in ((ca, nl, 0), (cd, nh, 1)):
        for off in range(len(coeffs) - count + 1):
            m = (_mirror(2 * (idx - off) + parity, n) - parity) // 2
            if np.allclose(coeffs, coeffs[off:off + count][m], rtol=1e-9, atol=1e-9):
                found.append((off, m))
                break
        else:
            return None
    (a0, lo_map), (d0, hi_map) = found
    y = pywt.idwt(ca, cd, wname, mode="reflect")
    for r0 in range(len(y) - n + 1):
        if np.allclose(y[r0:r0 + n], x, rtol=1e-7, atol=1e-7):
            return a0, d0, lo_map, hi_map, r0
    return None


def _fwd_level(x: np.ndarray, wname: str, dtype=None):
    """One 2D level of x (C, n, n), any layout: (LL, LH, HL, HH) of dtype (default x's); LH is
    vertically low, horizontally high."""
    if wname in _LIFTING:
        steps, ks, kd = _LIFTING[wname]
        lo, hi = _lift_fwd(x, steps, ks, kd, dtype=dtype)                     # vertical
        ll, lh = _lift_fwd(lo.swapaxes(-1, -2), steps, ks, kd)              # horizontal
        hl, hh = _lift_fwd(hi.swapaxes(-1, -2), steps, ks, kd)
        return (np.ascontiguousarray(ll.swapaxes(-1, -2)), lh.swapaxes(-1, -2),
                hl.swapaxes(-1, -2), hh.swapaxes(-1, -2))
    import pywt

    if dtype is not None:
        x = np.ascontiguousarray(x, dtype=dtype)
    n = x.shape[-1]
    a0, d0, _, _, _ = _pywt_axis(wname, n)
    nl, nh = (n + 1) // 2, n // 2
    bands = pywt.dwtn(x, wname, mode="reflect", axes=(-2, -1))
    sl = {"a": slice(a0, a0 + nl), "d": slice(d0, d0 + nh)}
    out = {k: np.ascontiguousarray(v[:, sl[k[0]], sl[k[1]]]) for k, v in bands.items()}
    return out["aa"], out["ad"], out["da"], out["dd"]


def _inv_level(ll, lh, hl, hh, wname: str, n: int, out: np.ndarray | None = None) -> np.ndarray:
    """Inverse of _fwd_level: (C, n, n), written into out (any layout and dtype) if given."""
    if wname in _LIFTING:
        steps, ks, kd = _LIFTING[wname]
        lo = _lift_inv(ll, lh, steps, ks, kd, axis=-1)                      # horizontal
        hi = _lift_inv(hl, hh, steps, ks, kd, axis=-1)
        return _lift_inv(lo, hi, steps, ks, kd, out=out)                    # vertical
    import pywt

    _, _, lo_map, hi_map, r0 = _pywt_axis(wname, n)
    maps = {"a": lo_map, "d": hi_map}
    full = {}
    for key, band in (("aa", ll), ("ad", lh), ("da", hl), ("dd", hh)):
        full[key] = np.take(np.take(band, maps[key[0]], axis=-2), maps[key[1]], axis=-1)
    y = pywt.idwtn(full, wname, mode="reflect", axes=(-2, -1))[:, r0:r0 + n, r0:r0 + n]
    if out is None:
        return y
    out[...] = y
    return out


def _check_wavelet(wname: str, path=None) -> None:
    if wname not in WAVELETS:
        raise GvbError(f"wavelet option {wname!r} is not supported (choose one of: {', '.join(WAVELETS)})", path)


def max_levels(size: int) -> int:
    """The most levels for an N x N image: every transformed length stays >= 5."""
    levels, n = 0, size
    while n >= 5:
        levels += 1
        n = (n + 1) // 2
    return levels


def default_levels(size: int) -> int:
    """Levels that leave a coarsest (LL) band of 8..16 samples (fewer for tiny images)."""
    levels, n = 0, size
    while n > 16:
        levels += 1
        n = (n + 1) // 2
    return min(levels, max_levels(size))


def _children_axis(n_child: int, n_parent: int) -> np.ndarray:
    """(n_parent, width) child indices of each parent along one axis (-1 = none): child i has
    parent min(i // 2, n_parent - 1)."""
    parent = np.minimum(np.arange(n_child) // 2, n_parent - 1)
    counts = np.bincount(parent, minlength=n_parent)
    table = np.full((n_parent, max(int(counts.max()), 1)), -1, dtype=np.int64)
    for p in range(n_parent):
        kids = np.flatnonzero(parent == p)
        table[p, :kids.size] = kids
    return table


class _Plan:
    """Everything that depends only on (wavelet, size, levels). Level k = 0 is the finest.

    A level's coefficients are handled as one flat vector: its bands LH, HL, HH one after the
    other, each (3, rows, cols) in C order."""

    def __init__(self, wname: str, size: int, levels: int):
        self.wavelet, self.size, self.levels = wname, size, levels
        self.lengths = [size]
        for _ in range(levels):
            self.lengths.append((self.lengths[-1] + 1) // 2)
        if wname not in _LIFTING:
            for n in self.lengths[:-1]:
                if _pywt_axis(wname, n) is None:
                    raise GvbError(f"wavelet {wname} has no non-expansive symmetric form at length {n}")
        self.ll_shape = (self.lengths[-1], self.lengths[-1])
        self.shapes = []                       # shapes[k] = ((rows, cols) of LH, HL, HH)
        for n in self.lengths[:-1]:
            lo, hi = (n + 1) // 2, n // 2
            self.shapes.append(((lo, hi), (hi, lo), (hi, hi)))
        self.offsets = [np.cumsum([0] + [3 * r * c for r, c in sh]).tolist() for sh in self.shapes]
        self.nsyms = [off[-1] for off in self.offsets]
        # zero trees: children[k] (k >= 1) = (nsyms[k], width) flat indices into level k - 1 of
        # the children of each coefficient of level k (-1 = none); nchild[k] their number
        self.children, self.nchild = [None] * levels, [None] * levels
        self.parent_of = [None] * levels       # parent_of[k]: index in level k + 1 of each parent
        for k in range(1, levels):
            tables = []
            for o in range(3):
                (pr, pc), (r, c) = self.shapes[k][o], self.shapes[k - 1][o]
                tr, tc = _children_axis(r, pr), _children_axis(c, pc)
                t = tr[:, None, :, None] * c + tc[None, :, None, :]
                t = np.where((tr[:, None, :, None] >= 0) & (tc[None, :, None, :] >= 0), t, -1)
                t = t.reshape(pr * pc, -1)
                for ch in range(3):
                    tables.append(np.where(t >= 0, t + self.offsets[k - 1][o] + ch * r * c, -1))
            width = max(t.shape[1] for t in tables)
            width = 4 if width <= 4 else 8          # so that a row of bools is one uint32/uint64
            table = np.full((self.nsyms[k], width), -1, dtype=np.int32)
            row = 0
            for t in tables:
                table[row:row + t.shape[0], :t.shape[1]] = t
                row += t.shape[0]
            self.children[k] = table
            self.nchild[k] = np.count_nonzero(table >= 0, axis=1)
            parent_of = np.empty(self.nsyms[k - 1], dtype=np.int32)
            rows, cols = np.nonzero(table >= 0)
            parent_of[table[rows, cols]] = rows
            self.parent_of[k - 1] = parent_of
        self._gains()
        self.scale_vec = []                    # per-coefficient step scale of each level
        for k in range(levels):
            self.scale_vec.append(np.concatenate([np.full(3 * r * c, self.scales[k][o])
                                                  for o, (r, c) in enumerate(self.shapes[k])]))
        self.inv_scale_vec = {dt: [(1.0 / v).astype(dt) for v in self.scale_vec] for dt in (np.float32, np.float64)}

    def _gains(self) -> None:
        """Energy of each band's synthesis basis function (impulse at the band centre)."""
        zero_ll = np.zeros((1,) + self.ll_shape)
        zero_d = [tuple(np.zeros((1, r, c)) for r, c in sh) for sh in self.shapes]

        def energy(ll, details) -> float:
            e = float(np.sum(self.inverse(ll, details) ** 2))
            return float(f"{e:.6g}")      # rounded: the same on every platform

        ll = zero_ll.copy()
        ll[0, ll.shape[1] // 2, ll.shape[2] // 2] = 1.0
        self.gain_ll = energy(ll, zero_d)
        self.gains = []
        for k in range(self.levels):
            row = []
            for o in range(3):
                d = [list(t) for t in zero_d]
                b = np.zeros_like(d[k][o])
                b[0, b.shape[1] // 2, b.shape[2] // 2] = 1.0
                d[k][o] = b
                row.append(energy(zero_ll, [tuple(t) for t in d]))
            self.gains.append(tuple(row))
        ref = self.gains[0][0] if self.levels else self.gain_ll
        self.ll_scale = math.sqrt(ref / self.gain_ll)
        self.scales = [tuple(math.sqrt(ref / g) for g in row) for row in self.gains]

    def bands(self, k: int, flat: np.ndarray):
        """Views (LH, HL, HH) of level k's flat vector."""
        off = self.offsets[k]
        return tuple(flat[off[o]:off[o + 1]].reshape(3, r, c) for o, (r, c) in enumerate(self.shapes[k]))

    def forward(self, x: np.ndarray, dtype=None):
        """x (C, N, N), any layout -> (LL, [flat vector of level k for k = 0 (finest) ..]), in
        dtype (default x's)."""
        flats = []
        a = x
        if self.levels == 0:
            return np.array(x, dtype=dtype), flats
        for k in range(self.levels):
            a, *bands = _fwd_level(a, self.wavelet, dtype)
            flat = np.empty(self.nsyms[k], dtype=a.dtype)
            for view, band in zip(self.bands(k, flat), bands):
                view[...] = band
            flats.append(flat)
        return a, flats

    def inverse(self, ll: np.ndarray, details, out: np.ndarray | None = None) -> np.ndarray:
        """details[k] = (LH, HL, HH) arrays or a flat vector; the image (C, N, N) is written
        into out (any layout and dtype) if given."""
        a = ll
        if self.levels == 0:
            if out is None:
                return a
            out[...] = a
            return out
        for k in range(self.levels - 1, -1, -1):
            d = details[k]
            if isinstance(d, np.ndarray):
                d = self.bands(k, d)
            a = _inv_level(a, *d, self.wavelet, self.lengths[k], out=out if k == 0 else None)
        return a


@lru_cache(maxsize=32)
def _plan(wname: str, size: int, levels: int) -> _Plan:
    return _Plan(wname, size, levels)


# ---------------------------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------------------------

def _logit_code(p: float) -> int:
    p = min(max(p, 1e-12), 1 - 1e-12)
    return int(min(255, max(1, round(LOGIT_SCALE * math.log(p / (1 - p))) + 128)))


def _logit_value(code: int) -> float:
    return 1.0 / (1.0 + math.exp(-(code - 128) / LOGIT_SCALE))


def _mu_code(mu: float) -> int:
    return int(min(255, max(0, round(MU_SCALE * math.log2(max(mu, 1.0))))))


def _alphabet(maxmag: int) -> int:
    """Number of magnitude symbols needed for magnitudes 0..maxmag."""
    if maxmag < SMALL:
        return maxmag + 1
    return SMALL + (maxmag.bit_length() - 5) + 1


@lru_cache(maxsize=4096)
def _model(alphabet: int, p0c: int, muc: int, tcodes: tuple | None):
    """Categorical model over magnitude symbols 0..alphabet-1 (times the zero-tree flag if
    tcodes = (t0, t1, t2) codes: symbol = 2 * magnitude symbol + flag)."""
    import constriction

    p0 = _logit_value(p0c) if alphabet > 1 else 1.0
    mu = 2.0 ** (muc / MU_SCALE)
    theta = min(max(1.0 - 1.0 / mu, 1e-9), 1.0 - 1e-9)
    s = np.arange(alphabet, dtype=np.float64)
    pm = np.empty(alphabet)
    pm[0] = p0
    small = s[1:min(alphabet, SMALL)]
    pm[1:min(alphabet, SMALL)] = (1 - p0) * (1 - theta) * theta ** (small - 1)
    if alphabet > SMALL:
        a = 16.0 * 2.0 ** (s[SMALL:] - SMALL)
        # P(a <= m < 2a) for the geometric part, computed without underflow trouble
        lt = math.log(theta)
        pm[SMALL:] = (1 - p0) * np.exp((a - 1) * lt) * -np.expm1(a * lt)
    if tcodes is not None:
        t = np.array([_logit_value(c) for c in tcodes])
        tk = t[np.minimum(np.arange(alphabet), 2)]
        joint = np.empty(2 * alphabet)
        joint[0::2] = pm * (1 - tk)
        joint[1::2] = pm * tk
        pm = joint
    return constriction.stream.model.Categorical(pm, perfect=False)


def _split_mag(m: np.ndarray):
    """Magnitudes -> (symbols, mantissa values, mantissa bit counts) for the bucketed ones."""
    big = m >= SMALL
    sym = m.copy()
    if not big.any():
        return sym, None, None
    mb = m[big]
    nb = np.frexp(mb.astype(np.float64))[1].astype(np.int64) - 5      # bucket k
    sym[big] = SMALL + nb
    return sym, mb - (np.int64(16) << nb), nb + 4


# ---------------------------------------------------------------------------------------------
# Bits
# ---------------------------------------------------------------------------------------------

def _value_bits(values: np.ndarray, nbits: np.ndarray) -> np.ndarray:
    """MSB-first bits of each value in nbits[i] bits, concatenated (uint8 0/1)."""
    width = int(nbits.max())
    shifts = np.arange(width - 1, -1, -1)
    bits = (values[:, None] >> shifts[None, :]) & 1
    keep = shifts[None, :] < nbits[:, None]
    return bits[keep].astype(np.uint8)


class _BitReader:
    def __init__(self, raw: bytes, data_len: int, path):
        self.bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8))
        self.pos = 0
        self.data_len, self.path = data_len, path

    def take(self, n: int) -> np.ndarray:
        if self.pos + n > self.bits.size:
            raise _fail("corrupted (raw bit section too short)", self.data_len, self.path)
        out = self.bits[self.pos:self.pos + n]
        self.pos += n
        return out

    def finish(self) -> None:
        """The section must end within the last byte, padded with zeros."""
        if self.bits.size // 8 != (self.pos + 7) // 8 or self.bits[self.pos:].any():
            raise _fail("corrupted (raw bit section has extra data)", self.data_len, self.path)

    def values(self, nbits: np.ndarray) -> np.ndarray:
        total = int(nbits.sum())
        bits = self.take(total).astype(np.int64)
        width = int(nbits.max())
        ends = np.cumsum(nbits)
        starts = ends - nbits
        j = np.arange(width)
        idx = starts[:, None] + j[None, :]
        valid = j[None, :] < nbits[:, None]
        b = np.where(valid, bits[np.minimum(idx, total - 1)], 0)
        weights = np.where(valid, (nbits[:, None] - 1 - j[None, :]), 0)
        return np.sum(b << weights, axis=1)


def _leb128(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _read_leb128(data: bytes, pos: int, end: int, data_len: int, path) -> tuple[int, int]:
    value = shift = 0
    for _ in range(5):
        if pos >= end:
            raise _fail("truncated header", data_len, path)
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, pos
    raise _fail("corrupted header (bad length field)", data_len, path)


# ---------------------------------------------------------------------------------------------
# Zero-tree traversal shared by encoder and decoder
# ---------------------------------------------------------------------------------------------

_CLASS_LUT = np.searchsorted(CLASS_EDGES9, np.arange(CLASS_EDGES9[-1] + 1), side="right").astype(np.uint8)
_MAG_CAP = 1023                       # magnitudes beyond this do not change the class


def _classes(plan: _Plan, k: int, mags: np.ndarray) -> np.ndarray:
    """Context class of every coefficient of level k as a parent: from 9 * (its magnitude +
    the mean magnitude of its 3x3 neighbourhood, edges replicated), integers only."""
    out = np.empty(plan.nsyms[k], dtype=np.uint8)
    capped = np.minimum(mags, _MAG_CAP).astype(np.int32)
    for o, band in enumerate(plan.bands(k, capped)):
        _, r, c = band.shape
        p = np.empty((3, r + 2, c + 2), dtype=np.int32)
        p[:, 1:-1, 1:-1] = band
        p[:, 0, 1:-1] = band[:, 0]
        p[:, -1, 1:-1] = band[:, -1]
        p[:, :, 0] = p[:, :, 1]
        p[:, :, -1] = p[:, :, -2]
        rows = p[:, :-2] + p[:, 1:-1]
        rows += p[:, 2:]
        box = rows[:, :, :-2] + rows[:, :, 1:-1]
        box += rows[:, :, 2:]
        box += 9 * band
        np.minimum(box, CLASS_EDGES9[-1], out=box)
        out[plan.offsets[k][o]:plan.offsets[k][o + 1]] = _CLASS_LUT[box].ravel()
    return out


def _any_child(plan: _Plan, k: int, child_flags: np.ndarray) -> np.ndarray:
    """For each coefficient of level k: is the flag set for any of its children (level k - 1)?"""
    table = plan.children[k]
    rows = np.append(child_flags, False)[table]          # -1 picks the appended False
    return rows.view(np.uint32 if table.shape[1] == 4 else np.uint64).ravel() != 0


def _merge_classes(counts: np.ndarray) -> np.ndarray:
    """Remap table: from the top class down, classes are folded into the next class below until
    at least MIN_CLASS_COUNT symbols are gathered; class 0 always stays."""
    remap = np.zeros(len(counts), dtype=np.intp)
    pending, acc = [], 0
    for c in range(len(counts) - 1, -1, -1):
        pending.append(c)
        acc += int(counts[c])
        if acc >= MIN_CLASS_COUNT or c == 0:
            remap[pending] = c
            pending, acc = [], 0
    return remap


def _children_in_order(plan: _Plan, k: int, parents: np.ndarray, parent_cls: np.ndarray):
    """Level k - 1's coefficients to code: the children of `parents` (level k), grouped by
    (merged) parent class. Returns (flat positions in coding order, symbols per group)."""
    nchild = plan.nchild[k][parents]
    counts = np.bincount(parent_cls, weights=nchild, minlength=N_CLASSES)
    merged = _merge_classes(counts).astype(np.uint8)[parent_cls]
    order = np.argsort(merged, kind="stable")          # radix sort on uint8
    table = plan.children[k][parents[order]]
    positions = table[table >= 0]
    sizes = np.bincount(merged, weights=nchild, minlength=N_CLASSES).astype(np.int64)
    return positions, [int(x) for x in sizes if x > 0]


def _traverse(plan: _Plan, visit, dense, classes=None) -> None:
    """Walk the levels coarse to fine along the zero trees. visit(k, positions, groups) codes
    level k's coefficients at `positions` (in that order; `groups` = symbols per model) and
    returns their "all descendants zero" flags (None at level 0), in that order;
    dense[k] must then hold the level's magnitudes (zero where not coded); classes[k], if
    given, their context classes (else computed from dense[k])."""
    parents = parent_cls_all = None  # set at the end of each level for the next, finer one
    for k in range(plan.levels - 1, -1, -1):
        if k == plan.levels - 1:
            positions = np.arange(plan.nsyms[k])
            groups = [plan.nsyms[k]]
        else:
            if parents.size == 0:
                return
            positions, groups = _children_in_order(plan, k + 1, parents, parent_cls_all[parents])
        flags = visit(k, positions, groups)
        if k > 0:
            parents = positions[flags == 0]
            if parents.size:
                parent_cls_all = classes[k] if classes is not None else _classes(plan, k, dense[k])


# ---------------------------------------------------------------------------------------------
# Encoder
# ---------------------------------------------------------------------------------------------

def _options(options: dict | None, path=None) -> dict:
    if options is not None and not isinstance(options, dict):
        raise GvbError(f"wavelet options must be a table, not {type(options).__name__}", path)
    opts = dict(DEFAULT_OPTIONS)
    for key, value in (options or {}).items():
        if key not in DEFAULT_OPTIONS:
            raise GvbError(f"unknown wavelet option {key!r} (known: {', '.join(DEFAULT_OPTIONS)})", path)
        opts[key] = value
    if not isinstance(opts["wavelet"], str):
        raise GvbError(f"wavelet option wavelet = {opts['wavelet']!r} must be a name", path)
    _check_wavelet(opts["wavelet"], path)
    lv = opts["levels"]
    if lv is not None and (isinstance(lv, bool) or not isinstance(lv, (int, np.integer))):
        raise GvbError(f"wavelet option levels = {lv!r} must be an integer", path)
    dz = opts["deadzone"]
    if isinstance(dz, bool) or not isinstance(dz, (int, float)) or not 0.5 <= dz <= 1.0:
        raise GvbError(f"wavelet option deadzone = {dz!r} must be a number in [0.5, 1]", path)
    if not isinstance(opts["adaptive_deadzone"], bool):
        raise GvbError(f"wavelet option adaptive_deadzone = {opts['adaptive_deadzone']!r} must be true or false",
                       path)
    return opts


def _check_image(image, path=None) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] != img.shape[1]:
        raise GvbError(f"wavelet frame is {img.shape}, expected (N, N, 3)", path)
    if not MIN_SIZE <= img.shape[0] <= MAX_SIZE:
        raise GvbError(f"wavelet frame size {img.shape[0]} is outside {MIN_SIZE}..{MAX_SIZE}", path)
    if img.dtype.kind not in "fiu":
        raise GvbError(f"wavelet frame has dtype {img.dtype}, expected numbers", path)
    img = img.astype(np.float64, copy=False)
    if not np.isfinite(img).all():
        raise GvbError("wavelet frame has NaN or infinite values", path)
    return img


class _Writer:
    """The streams while coding, each in decoding order: parameter bytes, ANS operations
    (symbols, model) and raw bits."""

    def __init__(self):
        self.params = bytearray()
        self.ops = []
        self.bits = []

    def group(self, mags: np.ndarray, neg: np.ndarray, flags: np.ndarray | None, groups: list[int]) -> None:
        """Code one group of coefficients: magnitudes, signs (neg, for all of them) and
        zero-tree flags, split into consecutive runs of `groups` symbols with a model each."""
        maxmag = int(mags.max())
        alphabet = _alphabet(maxmag)
        self.params.append(alphabet)
        sym, mant, mbits = _split_mag(mags)
        ng = len(groups)
        starts = np.cumsum([0] + groups[:-1])
        n = np.asarray(groups, dtype=np.float64)
        cat = np.minimum(mags, 2)
        key = np.repeat(np.arange(ng) * 6, groups) + 2 * cat
        if flags is not None:
            key += flags
        hist = np.bincount(key, minlength=6 * ng).reshape(ng, 3, 2)      # [group, min(|q|, 2), flag]
        zeros = hist[:, 0, :].sum(axis=1)
        nz = n - zeros
        sums = np.add.reduceat(mags.astype(np.float64), starts)
        tot, ones = hist.sum(axis=2).T, hist[:, :, 1].T
        if flags is not None:
            sym = 2 * sym + flags
        sym = sym.astype(np.int32)
        for g, start in enumerate(starts):
            p0c = muc = 0
            if alphabet >= 2:
                p0c = _logit_code((zeros[g] + 0.5) / (n[g] + 1.0))
                self.params.append(p0c)
            if alphabet >= 3:
                muc = _mu_code(sums[g] / nz[g] if nz[g] else 1.0)
                self.params.append(muc)
            tcodes = None
            if flags is not None:
                sent = [_logit_code((ones[t][g] + 0.5) / (tot[t][g] + 1.0)) for t in range(min(alphabet, 3))]
                self.params.extend(sent)
                tcodes = tuple(sent + [128] * (3 - len(sent)))
            elif alphabet == 1:
                continue                  # all zero: nothing to code
            self.ops.append((sym[start:start + groups[g]], _model(alphabet, p0c, muc, tcodes)))
        self.bits.append(neg[mags > 0].astype(np.uint8))
        if mant is not None:
            self.bits.append(_value_bits(mant, mbits))

    def finish(self, head: bytes) -> bytes:
        import constriction

        coder = constriction.stream.stack.AnsCoder()
        for syms, model in reversed(self.ops):
            coder.encode_reverse(syms, model)
        words = coder.get_compressed().astype("<u4").tobytes()
        raw = np.packbits(np.concatenate(self.bits)).tobytes() if self.bits else b""
        body = b"".join([head, _leb128(len(self.params)), _leb128(len(words) // 4), bytes(self.params),
                         words, raw])
        return body + struct.pack("<I", zlib.crc32(body))


def _ll_dpcm(qa: np.ndarray) -> np.ndarray:
    return np.diff(np.diff(qa, axis=1, prepend=0), axis=2, prepend=0)


def _ll_undpcm(d: np.ndarray) -> np.ndarray:
    return np.cumsum(np.cumsum(d, axis=2), axis=1)


def encode_frame_with_reconstruction(image: np.ndarray, step: float | dict | None = None,
                                     options: dict | None = None) -> tuple[bytes, np.ndarray]:
    """Encode one frame like encode_frame; also return the decoder's reconstruction (float64
    (N, N, 3), bit-identical to decode_frame of the returned bytes) for closed-loop prediction."""
    data, parts = _encode(image, step, options)
    return data, _reconstruct(*parts)


def encode_frame(image: np.ndarray, step: float | dict | None = None, options: dict | None = None) -> bytes:
    """Encode one (N, N, 3) frame (float code units: I-frame codes or residuals) into one
    self-contained block.

    step: the quantization step of the finest band (larger = fewer bytes); if omitted, options
    ["step"] (default 16). ``encode_frame(image, options)`` also works (the options table in
    second place, as the sequence coder calls frame codecs). Options: ``step``, ``wavelet``
    (default "bior4.4"; see WAVELETS), ``levels`` (default: a coarsest band of 8..16 samples),
    ``deadzone`` (zero-bin half-width in steps, default 0.6)."""
    return _encode(image, step, options)[0]


def _encode(image, step, options):
    if isinstance(step, dict) and options is None:
        step, options = None, step
    opts = _options(options)
    if step is None:
        step = opts["step"]
    img = _check_image(image)
    if isinstance(step, bool) or not isinstance(step, (int, float, np.floating, np.integer)):
        raise GvbError(f"wavelet step {step!r} must be a number")
    step = float(step)
    step32 = float(np.float32(step)) if math.isfinite(step) and abs(step) < 1e30 else float("nan")
    if not (math.isfinite(step32) and MIN_STEP <= step32 <= MAX_STEP):
        raise GvbError(f"wavelet step {step!r} must be a finite number in [{MIN_STEP:g}, {MAX_STEP:g}]")
    size = img.shape[0]
    levels = default_levels(size) if opts["levels"] is None else int(opts["levels"])
    if not 0 <= levels <= max_levels(size):
        raise GvbError(f"wavelet option levels = {levels} is outside 0..{max_levels(size)} for size {size}")
    wname = opts["wavelet"]
    plan = _plan(wname, size, levels)
    rnd = 1.0 - float(opts["deadzone"])

    ll, flats = plan.forward(np.ascontiguousarray(img.transpose(2, 0, 1), dtype=_work_dtype(step32)))
    ll_step = step32 * plan.ll_scale
    biggest = float(np.abs(ll).max()) / ll_step * 4 + 2     # bounds the DPCM residuals
    inv = plan.inv_scale_vec[_work_dtype(step32)]
    mags, negs, classes = [None] * levels, [None] * levels, [None] * levels
    for k in range(levels - 1, -1, -1):             # coarse to fine: the dead zone depends on the parent
        u = np.abs(flats[k])
        u *= inv[k]
        u *= 1.0 / step32
        biggest = max(biggest, float(u.max()) + 1)
        if biggest > MAX_MAG:
            raise GvbError(f"wavelet step {step!r} is too small for this frame (values reach {biggest:.3g} steps)")
        if k < levels - 1:
            classes[k + 1] = _classes(plan, k + 1, mags[k + 1])
        if k < levels - 1 and opts["adaptive_deadzone"]:
            offset = np.full(N_CLASSES, rnd, dtype=u.dtype)
            for c, dz in enumerate(QUIET_DEADZONE):
                offset[c] = min(rnd, 1.0 - dz)
            u += offset[classes[k + 1][plan.parent_of[k]]]
        else:
            u += rnd
        mags[k] = u.astype(np.int32)              # truncation = floor, u >= 0
        negs[k] = flats[k] < 0
    qa = np.rint(ll * (1.0 / ll_step)).astype(np.int64)

    w = _Writer()
    res = _ll_dpcm(qa).ravel()
    w.group(np.abs(res), res < 0, None, [res.size])
    # desc[k]: coefficient of level k has a nonzero descendant
    desc = [None] * levels
    for k in range(1, levels):
        below = mags[k - 1] > 0 if k == 1 else (mags[k - 1] > 0) | desc[k - 1]
        desc[k] = _any_child(plan, k, below)

    def visit(k, positions, groups):
        m = mags[k][positions]
        flags = None if k == 0 else (~desc[k][positions]).astype(np.int64)
        w.group(m, negs[k][positions], flags, groups)
        return flags

    _traverse(plan, visit, mags, classes)
    head = _HEADER.pack(MAGIC, VERSION, WAVELETS.index(wname), levels, 0, size, step32)
    return w.finish(head), (plan, step32, qa, mags, negs)


def _values(mags: np.ndarray, neg: np.ndarray, dtype) -> np.ndarray:
    """Dequantized values in units of the band's step: sign * (|q| + RECON_BIAS), 0 for q = 0.
    Elementwise, so the encoder's and the decoder's (differently gathered) arrays agree bit for
    bit; neg must be False where |q| = 0 (else -0.0)."""
    v = mags.astype(dtype)
    t = np.minimum(v, 1)
    t *= RECON_BIAS
    v += t
    sign = neg.astype(dtype)
    sign *= -2
    sign += 1
    v *= sign
    return v


def _scale_bands(plan: _Plan, k: int, flat: np.ndarray, step32: float) -> np.ndarray:
    """Multiply each band of level k's flat vector by its step, in place."""
    off = plan.offsets[k]
    for o in range(3):
        flat[off[o]:off[o + 1]] *= step32 * plan.scales[k][o]
    return flat


def _reconstruct(plan: _Plan, step32: float, qa: np.ndarray, mags, negs) -> np.ndarray:
    """The reconstruction from dense magnitudes and signs (encoder side)."""
    dt = _work_dtype(step32)
    flats = []
    for k in range(plan.levels):
        pos = np.flatnonzero(mags[k])
        flat = np.zeros(plan.nsyms[k], dtype=dt)
        flat[pos] = _values(mags[k][pos], negs[k][pos], dt)
        flats.append(_scale_bands(plan, k, flat, step32))
    return _synthesize(plan, step32, qa, flats)


def _synthesize(plan: _Plan, step32: float, qa: np.ndarray, flats) -> np.ndarray:
    """The float64 (N, N, 3) image: the last inverse step writes straight into its layout."""
    ll = (qa.astype(np.float64) * (step32 * plan.ll_scale)).astype(_work_dtype(step32))
    image = np.empty((plan.size, plan.size, 3), dtype=np.float64)
    plan.inverse(ll, flats, out=image.transpose(2, 0, 1))
    return image


# ---------------------------------------------------------------------------------------------
# Decoder
# ---------------------------------------------------------------------------------------------

def decode_frame(data: bytes, size: int, path=None) -> np.ndarray:
    """Decode one block into a float64 (size, size, 3) frame.

    Raises GvbError (naming ``path``) for a block that is empty, truncated, corrupted, not a
    wavelet block, or for another frame size; allocates only what ``size`` implies."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not MIN_SIZE <= size <= MAX_SIZE:
        raise GvbError(f"wavelet frame size {size!r} must be an integer in {MIN_SIZE}..{MAX_SIZE}", path)
    size = int(size)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise GvbError(f"wavelet block is {type(data).__name__}, expected bytes", path)
    data = bytes(data)
    n = len(data)
    if n == 0:
        raise _fail("empty", n, path)
    if data[:4] != MAGIC[:min(4, n)]:
        raise _fail(f"not a wavelet block (starts with {data[:4]!r}, expected {MAGIC!r})", n, path)
    if n < _HEADER.size + 2 + 4:
        raise _fail(f"truncated (shorter than the {_HEADER.size + 6}-byte minimum)", n, path)
    if zlib.crc32(data[:-4]) != struct.unpack_from("<I", data, n - 4)[0]:
        raise _fail("corrupted or truncated (checksum mismatch)", n, path)
    _, version, wid, levels, flags, hsize, step32 = _HEADER.unpack_from(data, 0)
    if version != VERSION:
        raise _fail(f"version {version} is not supported (expected {VERSION})", n, path)
    if hsize != size:
        raise _fail(f"is for {hsize}x{hsize} frames, expected {size}x{size}", n, path)
    if wid >= len(WAVELETS):
        raise _fail(f"unknown wavelet id {wid}", n, path)
    if levels > max_levels(size):
        raise _fail(f"{levels} levels is more than a {size}x{size} frame allows ({max_levels(size)})", n, path)
    if flags != 0:
        raise _fail(f"unknown flags {flags:#x}", n, path)
    if not (math.isfinite(step32) and MIN_STEP <= step32 <= MAX_STEP):
        raise _fail(f"bad step {step32!r}", n, path)
    try:
        return _decode_body(data, n, size, levels, WAVELETS[wid], float(step32), path)
    except GvbError:
        raise
    except (ValueError, IndexError, OverflowError, TypeError, RuntimeError) as err:
        # constriction rejects impossible ANS data with ValueError; whatever else corrupted
        # data might trigger is still a damaged block, not a crash
        raise _fail(f"corrupted ({err})", n, path) from None


class _Reader:
    """The streams of a block, consumed in decoding order."""

    def __init__(self, data: bytes, n: int, path):
        import constriction

        self.n, self.path = n, path
        end = n - 4
        pos = _HEADER.size
        plen, pos = _read_leb128(data, pos, end, n, path)
        nwords, pos = _read_leb128(data, pos, end, n, path)
        if pos + plen + 4 * nwords > end:
            raise _fail("corrupted (section lengths exceed the block)", n, path)
        self.params = data[pos:pos + plen]
        self.pcur = 0
        pos += plen
        words = np.frombuffer(data, dtype="<u4", count=nwords, offset=pos).astype(np.uint32)
        self.coder = constriction.stream.stack.AnsCoder(words)
        pos += 4 * nwords
        self.bits = _BitReader(data[pos:end], n, path)

    def param(self) -> int:
        if self.pcur >= len(self.params):
            raise _fail("corrupted (model parameters run out)", self.n, self.path)
        v = self.params[self.pcur]
        self.pcur += 1
        return v

    def group(self, groups: list[int], with_flags: bool):
        """The inverse of _Writer.group: (magnitudes, neg, flags or None)."""
        alphabet = self.param()
        if not 1 <= alphabet <= MAX_ALPHABET:
            raise _fail(f"corrupted (alphabet of {alphabet} symbols)", self.n, self.path)
        syms = []
        for count in groups:
            p0c = self.param() if alphabet >= 2 else 0
            muc = self.param() if alphabet >= 3 else 0
            tcodes = None
            if with_flags:
                sent = [self.param() for _ in range(min(alphabet, 3))]
                tcodes = tuple(sent + [128] * (3 - len(sent)))
            elif alphabet == 1:
                syms.append(np.zeros(count, dtype=np.int32))
                continue
            syms.append(self.coder.decode(_model(alphabet, p0c, muc, tcodes), count))
        s = np.concatenate(syms) if len(syms) > 1 else syms[0]     # int32
        flags = None
        if with_flags:
            flags = s & 1
            s >>= 1
        nz = s > 0
        neg = np.zeros(s.size, dtype=bool)
        neg[nz] = self.bits.take(int(np.count_nonzero(nz))).astype(bool)
        big = s >= SMALL
        if big.any():
            nb = s[big].astype(np.int64) - SMALL
            s[big] = (np.int64(16) << nb) + self.bits.values(nb + 4)     # < 2^31 for nb <= 26
        return s, neg, flags

    def finish(self) -> None:
        if not self.coder.is_empty():
            raise _fail("corrupted (entropy-coded data left over)", self.n, self.path)
        if self.pcur != len(self.params):
            raise _fail("corrupted (unused model parameters)", self.n, self.path)
        self.bits.finish()


def _decode_body(data: bytes, n: int, size: int, levels: int, wname: str, step32: float, path) -> np.ndarray:
    plan = _plan(wname, size, levels)
    r = _Reader(data, n, path)
    count = 3 * plan.ll_shape[0] * plan.ll_shape[1]
    m, neg, _ = r.group([count], False)
    qa = _ll_undpcm(np.where(neg, -m, m).reshape((3,) + plan.ll_shape))
    dense = [np.zeros(plan.nsyms[k], dtype=np.int32) for k in range(levels)]
    flats = [np.zeros(plan.nsyms[k], dtype=_work_dtype(step32)) for k in range(levels)]

    dt = _work_dtype(step32)

    def visit(k, positions, groups):
        m, neg, flags = r.group(groups, k > 0)
        if k > 0:
            dense[k][positions] = m
        flats[k][positions] = _values(m, neg, dt)
        return flags

    _traverse(plan, visit, dense)
    r.finish()
    for k in range(levels):
        _scale_bands(plan, k, flats[k], step32)
    return _synthesize(plan, step32, qa, flats)


# ---------------------------------------------------------------------------------------------
# Convenience
# ---------------------------------------------------------------------------------------------

def step_for_bits(image: np.ndarray, target_bytes: float, options: dict | None = None) -> float:
    """The smallest step (best quality) whose block is at most target_bytes, by bisection on
    log(step) (12 iterations) between 2^-4 and 2^20; the largest step if none fits."""
    if not (isinstance(target_bytes, (int, float)) and target_bytes > 0):
        raise GvbError(f"target_bytes {target_bytes!r} must be a number > 0")
    lo, hi = math.log(2.0 ** -4), math.log(2.0 ** 20)
    if len(encode_frame(image, math.exp(hi), options)) > target_bytes:
        return math.exp(hi)
    if len(encode_frame(image, math.exp(lo), options)) <= target_bytes:
        return math.exp(lo)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if len(encode_frame(image, math.exp(mid), options)) <= target_bytes:
            hi = mid
        else:
            lo = mid
    return float(np.float32(math.exp(hi)))


class Wavelet(FrameCodec):
    """The built-in wavelet coder: it returns its own reconstruction (no second decode)."""

    name = "wavelet"
    codec_id = "V_GVB/WAVELET"
    lossless = False
    depth = 16
    # the finest band's quantization step, larger = fewer bytes, bisected on a log scale
    quality = Quality(option="step", low=2.0 ** -4, high=2.0 ** 16, better="low", log=True)

    def encode(self, payload: np.ndarray, is_residual: bool, options: dict) -> tuple[bytes, np.ndarray]:
        return encode_frame_with_reconstruction(payload, options=options)

    def decode(self, data: bytes, size: int, is_residual: bool, path=None) -> np.ndarray:
        return decode_frame(data, size, path)


CODEC = Wavelet()
