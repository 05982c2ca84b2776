"""The wavelet coder's transform: a non-expansive 2D dyadic DWT by lifting, pure numpy.

    plan = Plan(wavelet, size, levels)        # wavelet: a name in LIFTING
    ll, flats = plan.forward(x)               # x (C, N, N) -> LL (C, n, n), flats[k] (nsyms[k],)
    x = plan.inverse(ll, flats)               # back to (C, N, N)
    a = plan.inverse(ll, flats[1:], finest=1) # the level-1 approximation (C, n1, n1), finest bands unused
    y = coarse_samples(a, wavelet, 1)         # ~ x[:, ::2, ::2]: the synthesis with zero finest bands

Mallat's 2D DWT, level by level, with a biorthogonal wavelet given by its lifting factorization
(LIFTING: ``bior4.4`` = CDF 9/7, ``bior2.2`` = LeGall 5/3, scaled and signed like PyWavelets'
filters of those names) and *whole-sample symmetric* boundary extension, which for these
odd-length symmetric filters is non-expansive: a length-n signal gives ceil(n/2) lowpass and
floor(n/2) highpass coefficients. For N = 2^k + 1 that is exactly 2^(k-1) + 1 and 2^(k-1), with
no wrap-around seam (unlike periodic extension) and no extra coefficients (unlike an expansive
symmetric extension). Level k = 0 is the finest; a level's bands LH (vertically low,
horizontally high), HL, HH are kept as one flat vector, each band (C, rows, cols) in C order.
"""
from __future__ import annotations

import math
import threading
from functools import lru_cache

import numpy as np

_S2 = math.sqrt(2.0)
_K97 = 1.230174104914001
# name: (lifting steps as (predict, update) pairs, lowpass scale, highpass scale)
LIFTING = {
    "bior4.4": (((-1.586134342059924, -0.052980118572961), (0.882911075530934, 0.443506852043971)),
                _S2 / _K97, -_K97 / _S2),
    "bior2.2": (((-0.5, 0.25),), _S2, -1.0 / _S2),
}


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


# What Plan._gains computes (21 ms at 257, 0.6 s at 1025, on every coder and decoder start) for the
# default levels of the sizes 2^k + 1 (tests/test_wavelet.py checks each entry against it): each
# level's (LH, HL, HH) gains, the same at every size, and the LL band's gain by (wavelet, size, levels).
LEVEL_GAINS = {
    "bior4.4": ((1.0227, 1.0227, 1.08251), (0.996815, 0.996815, 0.935506), (1.09379, 1.09379, 1.08083),
                (1.13799, 1.13799, 1.15588), (1.15116, 1.15116, 1.17905), (1.15463, 1.15463, 1.18522),
                (1.15551, 1.15551, 1.18679)),
    "bior2.2": ((1.07812, 1.07812, 2.06641), (0.633789, 0.633789, 0.849854), (0.532776, 0.532776, 0.628799),
                (0.508152, 0.508152, 0.578729), (0.502035, 0.502035, 0.566536), (0.500509, 0.500509, 0.563508),
                (0.500127, 0.500127, 0.562752)),
}
KNOWN_GAINS = {
    ("bior4.4", 17, 1): (0.966198,), ("bior4.4", 33, 2): (1.06214,), ("bior4.4", 65, 3): (1.1069,),
    ("bior4.4", 129, 4): (1.12037,), ("bior4.4", 257, 5): (1.12393,), ("bior4.4", 513, 6): (1.12483,),
    ("bior4.4", 1025, 7): (1.12506,),
    ("bior2.2", 17, 1): (0.5625,), ("bior2.2", 33, 2): (0.472656,), ("bior2.2", 65, 3): (0.451416,),
    ("bior2.2", 129, 4): (0.446182,), ("bior2.2", 257, 5): (0.444879,), ("bior2.2", 513, 6): (0.444553,),
    ("bior2.2", 1025, 7): (0.444472,),
}


class Plan:
    """The subband layout of an N x N image over `levels` levels, its forward and inverse
    transform, and the energy of each band's synthesis basis function.

    lengths[k]: side of the level-k input (lengths[0] = N, lengths[levels] = the LL side);
    shapes[k]: (rows, cols) of level k's LH, HL, HH; offsets[k]: their starts in level k's flat
    vector (then its end); nsyms[k]: that vector's length (C = 3 channels)."""

    def __init__(self, wavelet: str, size: int, levels: int):
        self.wavelet, self.size, self.levels = wavelet, size, levels
        self.lengths = [size]
        for _ in range(levels):
            self.lengths.append((self.lengths[-1] + 1) // 2)
        self.ll_shape = (self.lengths[-1], self.lengths[-1])
        self.shapes = []
        for n in self.lengths[:-1]:
            lo, hi = (n + 1) // 2, n // 2
            self.shapes.append(((lo, hi), (hi, lo), (hi, hi)))
        self.offsets = [np.cumsum([0] + [3 * r * c for r, c in sh]).tolist() for sh in self.shapes]
        self.nsyms = [off[-1] for off in self.offsets]
        known = KNOWN_GAINS.get((wavelet, size, levels))
        self.gain_ll, self.gains = (known[0], list(LEVEL_GAINS[wavelet][:levels])) if known else self._gains()

    def bands(self, k: int, flat: np.ndarray):
        """Views (LH, HL, HH), each (..., 3, rows, cols), of level k's flat vector (..., nsyms[k])
        (a stack of them: one per leading index)."""
        off, lead = self.offsets[k], flat.shape[:-1]
        return tuple(flat[..., off[o]:off[o + 1]].reshape(lead + (3, r, c)) for o, (r, c) in enumerate(self.shapes[k]))

    def forward(self, x: np.ndarray, dtype=None):
        """x (C, N, N), any layout -> (LL (C, n, n), [flat vector of level k for k = 0 (finest) ..]),
        in dtype (default x's)."""
        flats = []
        a = x
        if self.levels == 0:
            return np.array(x, dtype=dtype), flats
        for k in range(self.levels):
            a, *bands = forward_level(a, self.wavelet, dtype)
            flat = np.empty(self.nsyms[k], dtype=a.dtype)
            for view, band in zip(self.bands(k, flat), bands):
                view[...] = band
            flats.append(flat)
        return a, flats

    def inverse(self, ll: np.ndarray, details, out: np.ndarray | None = None, finest: int = 0) -> np.ndarray:
        """details[k] = (LH, HL, HH) arrays or a flat vector, for k = finest .. levels - 1 (so
        details[k - finest]); the approximation at level `finest` (C, lengths[finest] a side; the
        image (C, N, N) for 0) is written into out (any layout and dtype) if given. A stack of
        images (B, C, ...) with flat vectors (B, nsyms[k]) gives each image's own values: the
        operations are elementwise along the stack."""
        a = ll
        if self.levels == finest:
            if out is None:
                return a
            out[...] = a
            return out
        for k in range(self.levels - 1, finest - 1, -1):
            d = details[k - finest]
            if isinstance(d, np.ndarray):
                d = self.bands(k, d)
            a = inverse_level(a, *d, self.wavelet, out=out if k == finest else None, reuse=k > finest)
        return a

    def _gains(self) -> tuple[float, list[tuple[float, float, float]]]:
        """Energy of each band's synthesis basis function (an impulse at the band centre): the
        LL band's, and per level (LH, HL, HH)'s; rounded to 6 digits, the same on every platform."""
        zero_ll = np.zeros((1,) + self.ll_shape)
        zero_d = [tuple(np.zeros((1, r, c)) for r, c in sh) for sh in self.shapes]

        def energy(ll, details) -> float:
            e = float(np.sum(self.inverse(ll, details) ** 2))
            return float(f"{e:.6g}")

        ll = zero_ll.copy()
        ll[0, ll.shape[1] // 2, ll.shape[2] // 2] = 1.0
        gain_ll = energy(ll, zero_d)
        gains = []
        for k in range(self.levels):
            row = []
            for o in range(3):
                d = [list(t) for t in zero_d]
                b = np.zeros_like(d[k][o])
                b[0, b.shape[1] // 2, b.shape[2] // 2] = 1.0
                d[k][o] = b
                row.append(energy(zero_ll, [tuple(t) for t in d]))
            gains.append(tuple(row))
        return gain_ll, gains


@lru_cache(maxsize=16)
def level_taps(wavelet: str, levels: int) -> np.ndarray:
    """Symmetric taps h (2r + 1,) float64 with x[::2^L] = h * a (along one axis, whole-sample
    symmetric extension of a) for the synthesis x of a level-L approximation a whose L finer
    levels of detail are zero: the synthesis scaling function at integers (3 taps at L = 1 for
    CDF 9/7, 5 beyond; one for LeGall 5/3, whose synthesis interpolates linearly), computed from
    the lifting itself on an impulse."""
    steps, ks, kd = LIFTING[wavelet]
    n = 8 * 2 + 1                                    # an impulse at 8 of 17 samples: no boundary in reach
    a = np.zeros((1, n, 1))
    a[0, n // 2, 0] = 1.0
    pad = len(steps)
    for _ in range(levels):                          # the vertical pass of inverse_level, zero highpass
        ns = a.shape[1]
        es, ed = _extension(2 * ns - 1, pad)
        s, d = a[:, es] * (1.0 / ks), np.zeros((1, ed.size, 1))
        _lift_extended(s, d, steps, axis=-2)
        a = np.empty((1, 2 * ns - 1, 1))
        a[:, 0::2], a[:, 1::2] = s[:, pad:pad + ns], d[:, pad:pad + ns - 1]
    h = a[0, ::1 << levels, 0]
    keep = np.flatnonzero(np.abs(h) > 1e-12 * np.abs(h).max())
    r = max(n // 2 - keep[0], keep[-1] - n // 2)
    return h[n // 2 - r:n // 2 + r + 1].copy()


def coarse_samples(a: np.ndarray, wavelet: str, levels: int, out: np.ndarray | None = None) -> np.ndarray:
    """Every 2^L-th row and column (C, n, n) of the synthesis of the level-L approximation a
    (C, n, n), any layout, whose L finer levels of detail are zero (level_taps, rows then
    columns, whole-sample symmetric at the ends, in a's dtype; written into out if given): a
    level of detail without its finest bands."""
    h = level_taps(wavelet, levels).astype(a.dtype)
    r = len(h) // 2
    if r == 0:
        return np.multiply(a, h[0] * h[0], out=out)   # both axes
    if r == 1:                                       # the 3 taps of level 1: on a mirror-extended copy
        for axis in (-2, -1):
            n = a.shape[axis]
            shape = list(a.shape)
            shape[axis] += 2
            ext = scratch(f"c{axis}", tuple(shape), a.dtype)
            ext[_along(axis, 1, n + 1)] = a
            ext[_along(axis, 0, 1)] = a[_along(axis, 1, 2)]                 # a[-1] = a[1]
            ext[_along(axis, n + 1, n + 2)] = a[_along(axis, n - 2, n - 1)]  # a[n] = a[n - 2]
            acc = np.multiply(a, h[1], out=scratch(f"a{axis}", a.shape, a.dtype))
            tmp = scratch("t", a.shape, a.dtype)
            acc += np.multiply(ext[_along(axis, None, n)], h[2], out=tmp)     # a[i - 1], then a[i + 1]
            acc += np.multiply(ext[_along(axis, 2, None)], h[2], out=tmp)
            a = acc
        if out is None:
            return a.copy()
        out[...] = a
        return out
    tmp = scratch("t", a.shape, a.dtype)             # the products, in work arrays (no fresh pages a call)
    for axis in (-2, -1):
        acc = np.multiply(a, h[r], out=scratch(f"a{axis}", a.shape, a.dtype))
        n = a.shape[axis]
        for k in range(1, r + 1):
            for dst, src in ((_along(axis, k, None), _along(axis, None, n - k)),          # a[i - k]
                             (_along(axis, None, n - k), _along(axis, k, None)),          # a[i + k]
                             (_along(axis, None, k), _along(axis, k, 0, -1)),             # a[k - i], mirrored
                             (_along(axis, n - k, None), _along(axis, n - 2, n - 2 - k, -1))):  # past the end
                part = a[src]
                acc[dst] += np.multiply(part, h[r + k], out=tmp[_along(axis, None, part.shape[axis])])
        a = acc
    if out is None:
        return a.copy()
    out[...] = a
    return out


def forward_level(x: np.ndarray, wavelet: str, dtype=None):
    """One 2D level of x (C, n, n), any layout: (LL, LH, HL, HH) of dtype (default x's), shapes
    (C, ceil(n/2), ceil(n/2)), (C, ceil, floor), (C, floor, ceil), (C, floor, floor)."""
    steps, ks, kd = LIFTING[wavelet]
    lo, hi = _lift_forward(x, steps, ks, kd, dtype=dtype)                   # vertical
    # horizontal: the lo and the hi rows in one pass, on one transposed copy (C, m, n) whose rows
    # are contiguous (faster than strided views); column by column, the same operations as alone
    n_lo = lo.shape[-2]
    t = np.empty(lo.shape[:-2] + (lo.shape[-1], n_lo + hi.shape[-2]), dtype=lo.dtype)
    t[..., :n_lo] = lo.swapaxes(-1, -2)
    t[..., n_lo:] = hi.swapaxes(-1, -2)
    s, d = _lift_forward(t, steps, ks, kd)
    return (np.ascontiguousarray(s[..., :n_lo].swapaxes(-1, -2)), d[..., :n_lo].swapaxes(-1, -2),
            s[..., n_lo:].swapaxes(-1, -2), d[..., n_lo:].swapaxes(-1, -2))


def inverse_level(ll, lh, hl, hh, wavelet: str, out: np.ndarray | None = None, reuse: bool = False) -> np.ndarray:
    """Inverse of forward_level: (C, n, n), written into out (any layout and dtype) if given, else
    into a new array or (reuse) this thread's work array of that shape (scratch), valid until
    the next call that uses it.

    Both passes lift bands extended by mirrored samples (_extension) beyond their ends, so that
    each lifting step is three numpy calls on whole arrays with no boundary cases; the samples
    inside are bit for bit those of lifting with mirrored neighbours at the ends."""
    steps, ks, kd = LIFTING[wavelet]
    pad = len(steps)
    dt = np.result_type(ll, lh, hl, hh)
    lead, (n_lo, c_lo), n_hi, c_hi = ll.shape[:-2], ll.shape[-2:], hl.shape[-2], lh.shape[-1]
    n, m = n_lo + n_hi, c_lo + c_hi
    # horizontal: the rows of (LL | LH) and of (HL | HH) in one pass, stacked (lo rows, then hi rows)
    es, ed = _runs(m, pad)
    s = scratch("hs", lead + (n, c_lo + 2 * pad), dt)
    d = scratch("hd", lead + (n, c_hi + 2 * pad), dt)
    for band, ext, buf, rows in ((ll, es, s, slice(None, n_lo)), (hl, es, s, slice(n_lo, None)),
                                 (lh, ed, d, slice(None, n_lo)), (hh, ed, d, slice(n_lo, None))):
        _extend(band, ext, buf[..., rows, :], -1)
    s *= 1.0 / ks
    d *= 1.0 / kd
    _lift_extended(s, d, steps, axis=-1)
    s, d = s[..., pad:pad + c_lo], d[..., pad:pad + c_hi]
    # vertical: the lo rows and the hi rows of that result, extended and interleaved column-wise
    es, ed = _runs(n, pad)
    vs = scratch("vs", lead + (n_lo + 2 * pad, m), dt)
    vd = scratch("vd", lead + (n_hi + 2 * pad, m), dt)
    for half, ext, v in ((slice(None, n_lo), es, vs), (slice(n_lo, None), ed, vd)):
        _extend(s[..., half, :], ext, v[..., 0::2], -2)
        _extend(d[..., half, :], ext, v[..., 1::2], -2)
    vs *= 1.0 / ks
    vd *= 1.0 / kd
    _lift_extended(vs, vd, steps, axis=-2)
    x = out if out is not None else scratch("x", lead + (n, m), dt) if reuse else np.empty(lead + (n, m), dtype=dt)
    x[..., 0::2, :] = vs[..., pad:pad + n_lo, :]
    x[..., 1::2, :] = vd[..., pad:pad + n_hi, :]
    return x


def _extend(band: np.ndarray, runs, out: np.ndarray, axis: int) -> None:
    """out = band extended along axis (-1 or -2) as runs (_runs) says: a few slice copies."""
    tail = () if axis == -1 else (slice(None),)
    for dst, src in runs:
        out[(Ellipsis, dst) + tail] = band[(Ellipsis, src) + tail]


_SCRATCH = threading.local()
SCRATCH_BYTES = 1 << 22                 # larger work arrays are allocated per call
SCRATCH_COUNT = 96                      # work arrays kept per thread (a few sizes' worth)


def scratch(name: str, shape: tuple, dtype) -> np.ndarray:
    """This thread's work array of that name, shape and dtype (uninitialized), reused from call to
    call: numpy's fresh arrays of 0.1-1 MB cost page faults each time (the allocator hands their
    memory back), about as much as the lifting on them."""
    try:
        bufs = _SCRATCH.bufs
    except AttributeError:
        bufs = _SCRATCH.bufs = {}
    key = (name, shape, dtype)
    buf = bufs.get(key)
    if buf is None:
        buf = np.empty(shape, dtype=dtype)
        if buf.nbytes <= SCRATCH_BYTES:
            if len(bufs) >= SCRATCH_COUNT:  # another size: start over
                bufs.clear()
            bufs[key] = buf
    return buf


@lru_cache(maxsize=64)
def _extension(n: int, pad: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices into the lowpass (ceil(n/2)) and highpass (floor(n/2)) halves of a length-n signal
    for those halves extended by pad samples at each end, whole-sample symmetric (the signal's
    x[-i] = x[i], x[n - 1 + i] = x[n - 1 - i]): (ceil(n/2) + 2 pad,), (floor(n/2) + 2 pad,) intp."""
    period = max(2 * n - 2, 1)

    def mirror(k):
        k = np.abs(k) % period
        return np.where(k > n - 1, period - k, k)

    i = np.arange(-pad, (n + 1) // 2 + pad)
    j = np.arange(-pad, n // 2 + pad)
    return mirror(2 * i) // 2, (mirror(2 * j + 1) - 1) // 2


@lru_cache(maxsize=64)
def _runs(n: int, pad: int) -> tuple[tuple, tuple]:
    """_extension(n, pad) as runs of consecutive indices, for the lowpass and the highpass half:
    ((destination slice, source slice), ...), each source a step of +1 or -1."""
    def runs(ext):
        out, start = [], 0
        for k in range(1, ext.size + 1):
            if k < ext.size and (k - start == 1 and abs(ext[k] - ext[k - 1]) == 1
                                 or k - start > 1 and ext[k] - ext[k - 1] == ext[start + 1] - ext[start]):
                continue
            step = 1 if k - start == 1 else int(ext[start + 1] - ext[start])
            stop = int(ext[k - 1]) + step
            out.append((slice(start, k), slice(int(ext[start]), None if stop < 0 else stop, step)))
            start = k
        return tuple(out)

    return tuple(runs(e) for e in _extension(n, pad))


def _lift_extended(s: np.ndarray, d: np.ndarray, steps, axis: int) -> None:
    """The inverse lifting steps, in place, on halves extended by len(steps) samples at each end
    (_extension; already divided by the scales): s[i] -= cu (d[i - 1] + d[i]), then d[i] -= cp
    (s[i] + s[i + 1]), wherever both neighbours are in the arrays (the samples at the ends go
    stale, one more in each half per step, and stay outside the middle that is kept)."""
    u = min(s.shape[axis], d.shape[axis])
    p = min(d.shape[axis], s.shape[axis] - 1)
    s_up, d_lo, d_hi = s[_along(axis, 1, u)], d[_along(axis, None, u - 1)], d[_along(axis, 1, u)]
    d_pr, s_lo, s_hi = d[_along(axis, None, p)], s[_along(axis, None, p)], s[_along(axis, 1, p + 1)]
    bu, bp = scratch("bu", s_up.shape, s.dtype), scratch("bp", d_pr.shape, s.dtype)
    for cp, cu in reversed(steps):
        np.add(d_lo, d_hi, out=bu)
        bu *= cu
        s_up -= bu
        np.add(s_lo, s_hi, out=bp)
        bp *= cp
        d_pr -= bp


def _lift_forward(x: np.ndarray, steps, ks: float, kd: float, axis: int = -2,
                  dtype=None) -> tuple[np.ndarray, np.ndarray]:
    """Lifting DWT of x along axis (-2 or -1), length n >= 2, whole-sample symmetric: (s, d)
    with ceil(n/2) and floor(n/2) samples along axis, of dtype (default x's)."""
    dtype = x.dtype if dtype is None else dtype
    s = x[_along(axis, 0, None, 2)].astype(dtype)
    d = x[_along(axis, 1, None, 2)].astype(dtype)
    ns, nd = s.shape[axis], d.shape[axis]
    head, tail = _along(axis, None, -1), _along(axis, 1, None)
    s_head, s_tail, d_head, d_tail = s[head], s[tail], d[head], d[tail]
    s_first, d_first = s[_along(axis, 0, 1)], d[_along(axis, 0, 1)]
    s_last, d_last = s[_along(axis, nd, nd + 1)], d[_along(axis, nd - 1, nd)]  # s_last: odd length only
    s_up = s[_along(axis, 1, nd)]
    buf = scratch("lift", d.shape, d.dtype)   # work only, never returned
    b = buf[head]
    end = scratch("lift_end", d_first.shape, d.dtype)
    for cp, cu in steps:
        if ns > nd:                       # predict: d[i] += cp * (s[i] + s[i + 1])
            np.add(s_head, s_tail, out=buf)
            buf *= cp
            d += buf
        else:                             # even length: the last d mirrors s[-1]
            np.add(s_head, s_tail, out=b)
            b *= cp
            d_head += b
            d_last += np.multiply(2.0 * cp, s[_along(axis, nd - 1, nd)], out=end)
        if nd > 1:                        # update: s[i] += cu * (d[i - 1] + d[i])
            np.add(d_head, d_tail, out=b)
            b *= cu
            s_up += b
        s_first += np.multiply(2.0 * cu, d_first, out=end)
        if ns > nd:
            s_last += np.multiply(2.0 * cu, d_last, out=end)
    s *= ks
    d *= kd
    return s, d


def _along(axis: int, start, stop, step=None) -> tuple:
    """Index selecting start:stop:step along axis -1 or -2."""
    return (Ellipsis, slice(start, stop, step)) if axis == -1 else (Ellipsis, slice(start, stop, step), slice(None))
