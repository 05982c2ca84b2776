"""The wavelet coder's entropy coding: quantized subband coefficients to a payload and back.

    trees = ZeroTrees(plan)                   # plan: a wavelet_transform.Plan
    w = Writer(); w.group(...) ...; payload = w.payload()
    r = Reader(data, start, end, path); r.group(...) ...; r.finish()

Coefficients are coded level by level, coarse to fine, along zero trees (``traverse``). Each
coefficient of a level that has children carries a flag "all descendants are zero"; the
children of flagged coefficients are not coded at all (which keeps the symbol count, hence the
time, low at usual rates). The context class of a coefficient is its parent's magnitude plus the
mean magnitude of the parent's 3x3 neighbourhood, on a log scale (14 classes; classes with few
symbols merge into the one below). Each class has a zero + geometric magnitude model (P(0), mean
|q| of the nonzeros, P(flag) for |q| = 0, 1, >= 2), fitted per frame and sent as 1-byte
parameters; the symbols go through constriction's ANS coder with ``Categorical`` models, one
vectorized call per context class and level (no per-symbol Python loop). Magnitudes >= 16 are
coded as an Exp-Golomb-like bucket symbol plus raw mantissa bits, so any value up to 2^31 - 1 is
codable (no escape needed); signs are raw bits.

Payload (what ``Writer.payload`` returns and ``Reader`` parses):

    size  field
    var   P = number of model-parameter bytes (LEB128)
    var   W = number of ANS words (LEB128)
    P     model parameters, 1 byte each, in decoding order: per group the alphabet size, then
          per context class P(0), mean |q| and the zero-tree flag probabilities
    4W    ANS words (uint32, little-endian)
    ...   raw bits, MSB first: per group, the signs of its nonzero values, then the mantissa bits
          of its magnitudes >= 16; zero-padded to a byte
"""
from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np

from ..errors import GvbError

SMALL = 16                            # magnitudes below SMALL are coded exactly; above, bucket + mantissa
N_BUCKETS = 27                        # buckets [16*2^k, 32*2^k), k < 27: up to 2^31 - 1
MAX_ALPHABET = SMALL + N_BUCKETS
# Context classes: 9 * (parent magnitude + mean magnitude of the parent's 3x3 neighbourhood).
CLASS_EDGES9 = np.array([1, 9, 18, 36, 72, 144, 288, 576, 1152, 2304, 4608, 9216, 18000], dtype=np.int64)
N_CLASSES = len(CLASS_EDGES9) + 1
MIN_CLASS_COUNT = 384                 # classes with fewer symbols merge into the class below
LOGIT_SCALE = 12.0                    # probability parameters: uint8 = round(12 * logit(p)) + 128
MU_SCALE = 16.0                       # mean magnitude of nonzeros: uint8 = round(16 * log2(mu))
_CLASS_LUT = np.searchsorted(CLASS_EDGES9, np.arange(CLASS_EDGES9[-1] + 1), side="right").astype(np.uint8)
_MAG_CAP = 1023                       # magnitudes beyond this do not change the class


def block_error(problem: str, data_len: int | None = None, path=None) -> GvbError:
    """The one-line error for a damaged wavelet block."""
    where = "wavelet block" if data_len is None else f"wavelet block ({data_len} bytes)"
    return GvbError(f"{where}: {problem}", path)


# ---------------------------------------------------------------------------------------------
# Streams
# ---------------------------------------------------------------------------------------------

class Writer:
    """The streams while coding, each in decoding order: parameter bytes, ANS operations
    (symbols, model) and raw bits."""

    def __init__(self):
        self.params = bytearray()
        self.ops = []
        self.bits = []

    def group(self, mags: np.ndarray, neg: np.ndarray, flags: np.ndarray | None, groups: list[int]) -> None:
        """Code one group of coefficients: magnitudes (int, (n,)), signs (neg, bool (n,), for all
        of them) and zero-tree flags (0/1 (n,) or None), split into consecutive runs of `groups`
        symbols with a model each."""
        maxmag = int(mags.max())
        alphabet = _alphabet(maxmag)
        self.params.append(alphabet)
        sym, mant, mbits = _split_mag(mags)
        ng = len(groups)
        starts = [0, *itertools.accumulate(groups[:-1])]
        n = np.asarray(groups, dtype=np.float64)
        cat = np.minimum(mags, 2)
        key = np.repeat(np.arange(ng) * 6, groups) + 2 * cat
        if flags is not None:
            key += flags
        hist = np.bincount(key, minlength=6 * ng).reshape(ng, 3, 2)      # [group, min(|q|, 2), flag]
        zeros = hist[:, 0, :].sum(axis=1)
        nz = n - zeros
        sums = np.add.reduceat(mags, starts, dtype=np.int64)    # exact: the same floats below as summed in float64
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

    def payload(self) -> bytes:
        """The coded streams (see the module docstring)."""
        import constriction

        coder = constriction.stream.stack.AnsCoder()
        for syms, model in reversed(self.ops):
            coder.encode_reverse(syms, model)
        words = coder.get_compressed().astype("<u4").tobytes()
        raw = np.packbits(np.concatenate(self.bits)).tobytes() if self.bits else b""
        return b"".join([_leb128(len(self.params)), _leb128(len(words) // 4), bytes(self.params), words, raw])


class Reader:
    """The streams of the payload data[start:end], consumed in decoding order; errors name a
    block of len(data) bytes and path."""

    def __init__(self, data: bytes, start: int, end: int, path):
        import constriction

        self.n, self.path = len(data), path
        plen, pos = _read_leb128(data, start, end, self.n, path)
        nwords, pos = _read_leb128(data, pos, end, self.n, path)
        if pos + plen + 4 * nwords > end:
            raise block_error("corrupted (section lengths exceed the block)", self.n, path)
        self.params = data[pos:pos + plen]
        self.pcur = 0
        pos += plen
        words = np.frombuffer(data, dtype="<u4", count=nwords, offset=pos).astype(np.uint32)
        self.coder = constriction.stream.stack.AnsCoder(words)
        pos += 4 * nwords
        self.bits = _BitReader(data[pos:end], self.n, path)

    def param(self) -> int:
        if self.pcur >= len(self.params):
            raise block_error("corrupted (model parameters run out)", self.n, self.path)
        v = self.params[self.pcur]
        self.pcur += 1
        return v

    def group(self, groups: list[int], with_flags: bool):
        """The inverse of Writer.group: (magnitudes int32 (n,), neg bool (n,), flags or None)."""
        alphabet = self.param()
        if not 1 <= alphabet <= MAX_ALPHABET:
            raise block_error(f"corrupted (alphabet of {alphabet} symbols)", self.n, self.path)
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
        """Every stream must be used up exactly."""
        if not self.coder.is_empty():
            raise block_error("corrupted (entropy-coded data left over)", self.n, self.path)
        if self.pcur != len(self.params):
            raise block_error("corrupted (unused model parameters)", self.n, self.path)
        self.bits.finish()


# ---------------------------------------------------------------------------------------------
# Zero trees and context classes, shared by encoder and decoder
# ---------------------------------------------------------------------------------------------

class ZeroTrees:
    """Parent/child links between the levels of a transform plan (level k = 0 is the finest).

    children[k] (k >= 1): (nsyms[k], 4, 8 or 16) flat indices into level k - 1 of the children of
    each coefficient of level k (-1 = none); nchild[k]: their number; parent_of[k] (k < levels
    - 1): the index in level k + 1 of each coefficient's parent. Child i of an axis has parent
    min(i // 2, n_parent - 1), band by band and channel by channel. Each level's links are built
    when first used (a decoder at a level of detail never reads the finest levels' ones; two
    threads may both build one: the same)."""

    def __init__(self, plan):
        self.levels, self.nsyms, self.offsets, self.bands = plan.levels, plan.nsyms, plan.offsets, plan.bands
        self.shapes = plan.shapes    # [k]: (rows, cols) of level k's LH, HL, HH
        self._links: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.children = _PerLevel(lambda k: self.links(k)[0])
        self.nchild = _PerLevel(lambda k: self.links(k)[1])
        self.parent_of = _PerLevel(lambda k: self.links(k + 1)[2] if k < self.levels - 1 else None)
        self._box = {}

    def links(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(children[k], nchild[k], parent_of[k - 1]) for 1 <= k < levels, built once."""
        if k not in self._links:
            shapes = self.shapes
            tables = []
            for o in range(3):
                (pr, pc), (r, c) = shapes[k][o], shapes[k - 1][o]
                tr, tc = _children_axis(r, pr), _children_axis(c, pc)
                t = tr[:, None, :, None] * c + tc[None, :, None, :]
                t = np.where((tr[:, None, :, None] >= 0) & (tc[None, :, None, :] >= 0), t, -1)
                t = t.reshape(pr * pc, -1)
                for ch in range(3):
                    tables.append(np.where(t >= 0, t + self.offsets[k - 1][o] + ch * r * c, -1))
            width = max(t.shape[1] for t in tables)
            width = 4 if width <= 4 else 8 if width <= 8 else 16    # a row of bools: one uint32/uint64
            table = np.full((self.nsyms[k], width), -1, dtype=np.int32)
            row = 0
            for t in tables:
                table[row:row + t.shape[0], :t.shape[1]] = t
                row += t.shape[0]
            parent_of = np.empty(self.nsyms[k - 1], dtype=np.int32)
            rows, cols = np.nonzero(table >= 0)
            parent_of[table[rows, cols]] = rows
            self._links[k] = table, np.count_nonzero(table >= 0, axis=1), parent_of
        return self._links[k]

    def box_tables(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """For context_classes at level k: (gather (9, R + 2, C + 2) intp, flat indices into level
        k's vector that lay its planes (band, channel) out on a common R x C grid (R, C: the
        largest band's), each plane's edges replicated one sample out; keep (nsyms[k],) intp, the
        positions in the inner (9, R, C) grid of the level's coefficients, in their order)."""
        if k not in self._box:              # computed once per level (two threads may both; the same)
            shapes = self.shapes[k]
            rr, cc = max(r for r, _ in shapes), max(c for _, c in shapes)
            gather = np.empty((9, rr + 2, cc + 2), dtype=np.intp)
            keep = np.zeros((9, rr, cc), dtype=bool)
            for o, (r, c) in enumerate(shapes):
                i = np.clip(np.arange(-1, rr + 1), 0, r - 1)[:, None]
                j = np.clip(np.arange(-1, cc + 1), 0, c - 1)[None, :]
                for ch in range(3):
                    gather[3 * o + ch] = self.offsets[k][o] + ch * r * c + i * c + j
                    keep[3 * o + ch, :r, :c] = True
            self._box[k] = gather, np.flatnonzero(keep)
        return self._box[k]


class _PerLevel:
    """trees.children[k] and the like: make(k) (ZeroTrees.links builds each level once)."""

    def __init__(self, make):
        self._make = make

    def __getitem__(self, k: int):
        return self._make(k)


def traverse(trees: ZeroTrees, visit, dense, classes=None, finest: int = 0) -> None:
    """Walk the levels coarse to fine along the zero trees. visit(k, positions, groups) codes
    level k's coefficients at `positions` (in that order; `groups` = symbols per model) and
    returns their "all descendants zero" flags (None at level 0), in that order;
    dense[k] must then hold the level's magnitudes (zero where not coded); classes[k], if
    given, their context classes (else computed from dense[k]). finest: stop after that level
    (a decoder that needs no finer one: every group of a level comes before the finer levels'
    groups in every stream, so the payload's prefix decodes alone)."""
    parents = parent_cls_all = None  # set at the end of each level for the next, finer one
    for k in range(trees.levels - 1, finest - 1, -1):
        if k == trees.levels - 1:
            positions = np.arange(trees.nsyms[k])
            groups = [trees.nsyms[k]]
        else:
            if parents.size == 0:
                return
            positions, groups = _children_in_order(trees, k + 1, parents, parent_cls_all[parents])
        flags = visit(k, positions, groups)
        if k > finest:
            parents = positions[flags == 0]
            if parents.size:
                parent_cls_all = classes[k] if classes is not None else context_classes(trees, k, dense[k])


def context_classes(trees: ZeroTrees, k: int, mags: np.ndarray) -> np.ndarray:
    """Context class (uint8 (nsyms[k],), 0..N_CLASSES - 1) of every coefficient of level k as a
    parent: from 9 * (its magnitude + the mean magnitude of its 3x3 neighbourhood, edges
    replicated), integers only; the level's nine planes (3 bands x 3 channels) in one stack."""
    gather, keep = trees.box_tables(k)
    p = np.minimum(mags, _MAG_CAP).astype(np.int32).take(gather)     # (9, R + 2, C + 2), edges replicated
    rows = p[:, :-2] + p[:, 1:-1]
    rows += p[:, 2:]
    box = rows[:, :, :-2] + rows[:, :, 1:-1]
    box += rows[:, :, 2:]
    box += 9 * p[:, 1:-1, 1:-1]
    box = box.take(keep)
    np.minimum(box, CLASS_EDGES9[-1], out=box)
    return _CLASS_LUT.take(box)


ANY_CHILD_PLANES = 20000  # from this many child flags, any_child works on the band planes


def any_child(trees: ZeroTrees, k: int, child_flags: np.ndarray) -> np.ndarray:
    """For each coefficient of level k: is the flag (bool (nsyms[k - 1],)) set for any of its
    children? bool (nsyms[k],). On a large level, band by band on the planes (pairs of rows, then
    of columns: _or_down), else through the children table."""
    if child_flags.size >= ANY_CHILD_PLANES:
        out = np.empty(trees.nsyms[k], dtype=bool)
        for o in range(3):
            (pr, pc), (r, c) = trees.shapes[k][o], trees.shapes[k - 1][o]
            child = child_flags[trees.offsets[k - 1][o]:trees.offsets[k - 1][o + 1]].reshape(3, r, c)
            out[trees.offsets[k][o]:trees.offsets[k][o + 1]] = _or_down(_or_down(child, pr, 1), pc, 2).ravel()
        return out
    table = trees.children[k]
    rows = np.append(child_flags, False)[table]          # -1 picks the appended False
    if table.shape[1] == 16:                             # up to 3 x 3 children (even sizes)
        return rows.any(axis=1)
    return rows.view(np.uint32 if table.shape[1] == 4 else np.uint64).ravel() != 0


def _or_down(a: np.ndarray, p: int, axis: int) -> np.ndarray:
    """(..., p, ...) the OR of the children of each of p parents along axis of bool a, child i
    having parent min(i // 2, p - 1) (ZeroTrees; a has 2p - 1, 2p or 2p + 1 along axis)."""
    n = a.shape[axis]

    def along(*bounds):
        return (slice(None),) * axis + (slice(*bounds),)

    out = a[along(0, 2 * p - 1, 2)].copy()               # child 2j of parent j
    out[along(0, (n - 1) // 2 if n < 2 * p else p)] |= a[along(1, min(n, 2 * p), 2)]    # child 2j + 1
    if n > 2 * p:                                         # the last parent's third child
        out[along(p - 1, p)] |= a[along(2 * p, None)].any(axis=axis, keepdims=True)
    return out


def _children_in_order(trees: ZeroTrees, k: int, parents: np.ndarray, parent_cls: np.ndarray):
    """Level k - 1's coefficients to code: the children of `parents` (level k), grouped by
    (merged) parent class. Returns (flat positions in coding order, symbols per group)."""
    nchild = trees.nchild[k][parents]
    counts = np.bincount(parent_cls, weights=nchild, minlength=N_CLASSES)
    merged = _merge_classes(counts).astype(np.uint8)[parent_cls]
    order = np.argsort(merged, kind="stable")          # radix sort on uint8
    table = trees.children[k][parents[order]]
    positions = table[table >= 0]
    sizes = np.bincount(merged, weights=nchild, minlength=N_CLASSES).astype(np.int64)
    return positions, [int(x) for x in sizes if x > 0]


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


def _children_axis(n_child: int, n_parent: int) -> np.ndarray:
    """(n_parent, width) child indices of each parent along one axis (-1 = none): child i has
    parent min(i // 2, n_parent - 1)."""
    child = np.arange(n_child)
    parent = np.minimum(child // 2, n_parent - 1)      # non-decreasing: each parent's children are a run
    counts = np.bincount(parent, minlength=n_parent)
    table = np.full((n_parent, max(int(counts.max()), 1)), -1, dtype=np.int64)
    first = np.cumsum(counts) - counts                 # each parent's first child
    table[parent, child - first[parent]] = child
    return table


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
    """Magnitudes -> (symbols, mantissa values, mantissa bit counts) for the bucketed ones; the
    symbols are m itself when none is bucketed."""
    big = m >= SMALL
    if not big.any():
        return m, None, None          # (the caller makes its symbols anew from them)
    sym = m.copy()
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
            raise block_error("corrupted (raw bit section too short)", self.data_len, self.path)
        out = self.bits[self.pos:self.pos + n]
        self.pos += n
        return out

    def values(self, nbits: np.ndarray) -> np.ndarray:
        """The inverse of _value_bits: int64 values of nbits[i] bits each."""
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

    def finish(self) -> None:
        """The section must end within the last byte, padded with zeros."""
        if self.bits.size // 8 != (self.pos + 7) // 8 or self.bits[self.pos:].any():
            raise block_error("corrupted (raw bit section has extra data)", self.data_len, self.path)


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
            raise block_error("truncated header", data_len, path)
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, pos
    raise block_error("corrupted header (bad length field)", data_len, path)
