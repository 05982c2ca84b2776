"""The built-in wavelet image coder: one geometry-video frame in, one self-contained block out.

A *frame codec* (``CODEC``, at the end, wraps it for the sequence coder): the pipeline calls it once per
frame and does the prediction (I/P frames) and the rate control itself (its rate search bisects
``CODEC.quality``).

    encode_frame(image, step, options) -> bytes
    encode_frame_with_reconstruction(image, step, options) -> (bytes, recon)
    decode_frame(data, size, path=None) -> recon

``image`` is float (N, N, 3) in code units (I-frame codes 0..65535, or residuals around 0);
``recon`` is float64 (N, N, 3) (a view of three channel planes); ``decode_frame(encode_frame(...))`` is bit for bit the encoder's
own ``recon`` (same machine and numpy). ``step`` may also come as ``options["step"]``, and
``encode_frame(image, options)`` works too; ``CODEC.quality`` names ``step`` as the rate knob.

Method (the paper codes geometry images with long biorthogonal wavelets, section 4.4):

* Transform (wavelet_transform): 2D dyadic DWT by lifting, default ``bior4.4`` (CDF 9/7; also
  ``bior2.2``), non-expansive with whole-sample symmetric extension. Default levels: the
  coarsest (LL) band is 8..16 samples (5 levels and 9 x 9 at N = 257). The transform runs in
  float32 when step >= 2 (its rounding error, ~0.03 code units rms, is then < 1% of the
  quantization error), else float64.
* Quantizer: dead-zone uniform, reconstruction at (|q| + 0.05) step. Each band's step is
  ``step`` (that of the finest LH band) times sqrt(g_ref / g_band), g = energy of the band's
  synthesis basis function, so that every band adds the same error per coefficient; the LL
  band is rounded with its own (scaled) step and coded by planar DPCM. The zero bin is
  |c| < 0.6 step, wider (up to 1.0 step) where the parent's neighbourhood is quiet
  (QUIET_DEADZONE): such a lone coefficient costs many bits and, in a P-frame residual, is
  mostly the previous frame's coding noise.
* Entropy coding (wavelet_entropy): zero trees coarse to fine, context-classed zero +
  geometric models fitted per frame, constriction's ANS coder, raw sign and mantissa bits.

Block format (little-endian):

    offset  size  field
    0       4     magic b"GVW1"
    4       1     version (1)
    5       1     wavelet id (index into WAVELET_IDS; only WAVELETS are supported)
    6       1     levels
    7       1     flags (0; reserved)
    8       2     size N (uint16)
    10      4     step (float32; the finest band's quantization step)
    14      var   the entropy coder's payload (wavelet_entropy): parameter and word counts
                  (LEB128), model parameters, ANS words, raw bits; groups in decoding order: the
                  LL band, then each level that has coefficients to code, coarse to fine
    end-4   4     CRC-32 of everything before it
"""
from __future__ import annotations

import math
import struct
import zlib
from contextlib import contextmanager
from functools import cached_property, lru_cache

import numpy as np

from ..errors import GvbError
from .codec import FrameCodec, Quality
from .options import merge_options
from .wavelet_entropy import N_CLASSES, Reader, Writer, ZeroTrees, any_child, block_error, context_classes, traverse
from .wavelet_transform import LIFTING, Plan, coarse_samples, default_levels, max_levels, scratch

MAGIC = b"GVW1"
VERSION = 1
# Wavelet ids are positions in this tuple: append only, never reorder. The ids past bior2.2 name
# wavelets of earlier versions (through PyWavelets) that no preset used; their blocks are refused.
WAVELET_IDS = ("bior4.4", "bior2.2", "bior2.4", "bior2.6", "bior2.8", "bior6.8",
               "rbio2.2", "rbio2.4", "rbio2.6", "rbio2.8", "rbio4.4", "rbio6.8")
WAVELETS = tuple(w for w in WAVELET_IDS if w in LIFTING)      # the supported ones
DEFAULT_STEP = 16.0                   # about 84 dB PSNR on 16-bit I-frame codes
DEFAULT_OPTIONS = {"step": DEFAULT_STEP, "wavelet": "bior4.4", "levels": None, "deadzone": 0.6,
                   "adaptive_deadzone": True}

MIN_SIZE, MAX_SIZE = 2, 4097          # image side; 4097 = 2^12 + 1
MIN_STEP, MAX_STEP = 1e-6, 1e12
MAX_MAG = (1 << 31) - 1               # largest codable quantized magnitude
RECON_BIAS = 0.05                     # reconstruction point (|q| + RECON_BIAS) * step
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


def _unsupported(wname: str) -> str:
    return f"wavelet {wname} is not supported (supported: {', '.join(WAVELETS)})"


class _Plan:
    """Everything that depends only on (wavelet, size, levels): the transform, its zero trees and
    the step scale of every band (sqrt(g_ref / g_band), g_ref = the finest LH band's gain)."""

    def __init__(self, wname: str, size: int, levels: int):
        self.transform = t = Plan(wname, size, levels)
        self.trees = ZeroTrees(t)
        self.size, self.levels, self.nsyms, self.offsets = size, levels, t.nsyms, t.offsets
        ref = t.gains[0][0] if levels else t.gain_ll
        self.ll_scale = math.sqrt(ref / t.gain_ll)
        self.scales = [tuple(math.sqrt(ref / g) for g in row) for row in t.gains]

    @cached_property
    def inv_scale_vec(self) -> dict:
        """{dtype: [1 / scale of each coefficient of level k, (nsyms[k],)]} (the encoder's; built
        when first used: a decoder needs none)."""
        t = self.transform
        scale_vec = [np.concatenate([np.full(3 * r * c, self.scales[k][o]) for o, (r, c) in enumerate(t.shapes[k])])
                     for k in range(self.levels)]
        return {dt: [(1.0 / v).astype(dt) for v in scale_vec] for dt in (np.float32, np.float64)}


@lru_cache(maxsize=32)
def _plan(wname: str, size: int, levels: int) -> _Plan:
    return _Plan(wname, size, levels)


# ---------------------------------------------------------------------------------------------
# Encoder
# ---------------------------------------------------------------------------------------------

def _options(options: dict | None, path=None) -> dict:
    opts = merge_options("wavelet", DEFAULT_OPTIONS, options, path)
    if not isinstance(opts["wavelet"], str):
        raise GvbError(f"wavelet option wavelet = {opts['wavelet']!r} must be a name", path)
    if opts["wavelet"] not in WAVELETS:
        raise GvbError(_unsupported(opts["wavelet"]), path)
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


def _ll_dpcm(qa: np.ndarray) -> np.ndarray:
    """Planar DPCM of the LL band (3, n, n) int: differences along rows then columns, 0 before the first."""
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
    trees = plan.trees
    rnd = 1.0 - float(opts["deadzone"])

    ll, flats = plan.transform.forward(np.ascontiguousarray(img.transpose(2, 0, 1), dtype=_work_dtype(step32)))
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
            classes[k + 1] = context_classes(trees, k + 1, mags[k + 1])
        parent_offset = None                      # the offset of each parent's children (else rnd)
        if k < levels - 1 and opts["adaptive_deadzone"]:
            offset = np.full(N_CLASSES, rnd, dtype=u.dtype)
            for c, dz in enumerate(QUIET_DEADZONE):
                offset[c] = min(rnd, 1.0 - dz)
            parent_offset = offset[classes[k + 1]]
        # no offset exceeds rnd, so only a coefficient with u >= 1 - rnd can reach 1: where those are
        # few (the fine levels of a residual), the others are left 0 and the few alone get their offset
        cand = np.flatnonzero(u >= 1.0 - rnd - 1e-4)
        if 4 * cand.size < u.size:
            uc = u[cand]
            uc += rnd if parent_offset is None else parent_offset[trees.parent_of[k][cand]]
            mags[k] = np.zeros(u.size, dtype=np.int32)
            mags[k][cand] = uc.astype(np.int32)   # truncation = floor, u >= 0
        else:
            u += rnd if parent_offset is None else parent_offset[trees.parent_of[k]]
            mags[k] = u.astype(np.int32)
        negs[k] = flats[k] < 0
    qa = np.rint(ll * (1.0 / ll_step)).astype(np.int64)

    w = Writer()
    res = _ll_dpcm(qa).ravel()
    w.group(np.abs(res), res < 0, None, [res.size])
    # desc[k]: coefficient of level k has a nonzero descendant
    desc = [None] * levels
    for k in range(1, levels):
        below = mags[k - 1] > 0 if k == 1 else (mags[k - 1] > 0) | desc[k - 1]
        desc[k] = any_child(trees, k, below)

    def visit(k, positions, groups):
        m = mags[k][positions]
        flags = None if k == 0 else (~desc[k][positions]).astype(np.int64)
        w.group(m, negs[k][positions], flags, groups)
        return flags

    traverse(trees, visit, mags, classes)
    body = _HEADER.pack(MAGIC, VERSION, WAVELET_IDS.index(wname), levels, 0, size, step32) + w.payload()
    return body + struct.pack("<I", zlib.crc32(body)), (plan, step32, qa, mags, negs)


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


def _synthesize(plan: _Plan, step32: float, qa: np.ndarray, flats, planes: np.ndarray | None = None) -> np.ndarray:
    """The float64 (N, N, 3) image, a view of channel planes (3, N, N) in memory (``planes`` if
    given, else new): the last inverse step writes straight into them (contiguous rows), and the
    prediction and the mesh read them plane by plane."""
    if planes is None:
        planes = np.empty((3, plan.size, plan.size), dtype=np.float64)
    plan.transform.inverse(_ll_values(plan, step32, qa), flats, out=planes)
    return planes.transpose(1, 2, 0)


def _ll_values(plan: _Plan, step32: float, qa: np.ndarray) -> np.ndarray:
    """The LL band (3, n, n) in the transform's dtype from its quantized values."""
    return (qa.astype(np.float64) * (step32 * plan.ll_scale)).astype(_work_dtype(step32))


# ---------------------------------------------------------------------------------------------
# Decoder
# ---------------------------------------------------------------------------------------------

def decode_frame(data: bytes, size: int, path=None, level: int = 0, out: np.ndarray | None = None) -> np.ndarray:
    """Decode one block into a float64 (size, size, 3) frame, or at a level of detail L >= 1
    into the (n, n, 3) frame, n = (size - 1) / 2^L + 1, that the synthesis gives on every 2^L-th
    row and column with the L finest levels of bands left out (they are not even entropy-decoded:
    wavelet_transform.coarse_samples). out: float64 or float32 channel planes (3, n, n) to write it into (the
    frame returned is then their (n, n, 3) view).

    Raises GvbError (naming ``path``) for a block that is empty, truncated, corrupted, not a
    wavelet block, or for another frame size; allocates only what ``size`` implies."""
    size, level = _checked_call(size, level, path)
    data, levels, wname, step32 = _parse(data, size, path)
    with _damaged(data, path):
        return _decode_body(data, size, levels, wname, step32, path, level, out)


def decode_frames_into(blocks, size: int, level: int, out: np.ndarray, path=None) -> None:
    """decode_frame(blocks[b], size, path, level, out[b]) for every block, out (B, 3, n, n)
    float64: the same values, bit for bit, with the synthesis of the blocks run as one stack of
    images (per image the same elementwise operations: a coarse level costs one set of numpy
    calls for all of them) where they share their wavelet, levels and arithmetic, at a level of
    detail (at level 0 block by block: the finest level's synthesis is most of the work, and a
    stack of them gained nothing, benchmarks/results-unpack-fixed.txt). A damaged block raises
    decode_frame's GvbError (the headers are all checked first: for the whole run)."""
    size, level = _checked_call(size, level, path)
    parsed = [_parse(data, size, path) for data in blocks]
    kinds = {(levels, wname, _work_dtype(step32)) for _, levels, wname, step32 in parsed}
    levels, wname, dt = next(iter(kinds)) if len(kinds) == 1 else (None, None, None)
    if levels is None or len(blocks) < 2 or level == 0 or level > levels:
        for data, planes in zip(blocks, out):       # (a level beyond the transform's: samples of the LL band)
            decode_frame(data, size, path, level, planes)
        return
    plan = _plan(wname, size, levels)
    count = len(blocks)
    flats = [_zeros(f"stack{k}", (count, plan.nsyms[k]), dt) for k in range(level, levels)]
    ll = scratch("stack_ll", (count, 3) + plan.transform.ll_shape, dt)
    for b, (data, _, _, step32) in enumerate(parsed):
        with _damaged(data, path):
            qa = _read_bands(data, plan, step32, level, path, [f[b] for f in flats])
        ll[b] = _ll_values(plan, step32, qa)
    coarse_samples(plan.transform.inverse(ll, flats, finest=level), wname, level, out=out)


def _checked_call(size, level, path) -> tuple[int, int]:
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not MIN_SIZE <= size <= MAX_SIZE:
        raise GvbError(f"wavelet frame size {size!r} must be an integer in {MIN_SIZE}..{MAX_SIZE}", path)
    size = int(size)
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or level < 0 \
            or (size - 1) % (1 << int(level)):
        raise GvbError(f"wavelet level {level!r} must be an integer L >= 0 with 2^L dividing {size - 1}", path)
    return size, int(level)


def _parse(data, size: int, path) -> tuple[bytes, int, str, float]:
    """(the block as bytes, its levels, wavelet name, step) once its header and checksum hold; else
    the GvbError that names what is wrong."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise GvbError(f"wavelet block is {type(data).__name__}, expected bytes", path)
    data = bytes(data)
    n = len(data)
    if n == 0:
        raise block_error("empty", n, path)
    if data[:4] != MAGIC[:min(4, n)]:
        raise block_error(f"not a wavelet block (starts with {data[:4]!r}, expected {MAGIC!r})", n, path)
    if n < _HEADER.size + 2 + 4:
        raise block_error(f"truncated (shorter than the {_HEADER.size + 6}-byte minimum)", n, path)
    if zlib.crc32(data[:-4]) != struct.unpack_from("<I", data, n - 4)[0]:
        raise block_error("corrupted or truncated (checksum mismatch)", n, path)
    _, version, wid, levels, flags, hsize, step32 = _HEADER.unpack_from(data, 0)
    if version != VERSION:
        raise block_error(f"version {version} is not supported (expected {VERSION})", n, path)
    if hsize != size:
        raise block_error(f"is for {hsize}x{hsize} frames, expected {size}x{size}", n, path)
    if wid >= len(WAVELET_IDS):
        raise block_error(f"unknown wavelet id {wid}", n, path)
    if WAVELET_IDS[wid] not in WAVELETS:
        raise block_error(_unsupported(WAVELET_IDS[wid]), n, path)
    if levels > max_levels(size):
        raise block_error(f"{levels} levels is more than a {size}x{size} frame allows ({max_levels(size)})", n, path)
    if flags != 0:
        raise block_error(f"unknown flags {flags:#x}", n, path)
    if not (math.isfinite(step32) and MIN_STEP <= step32 <= MAX_STEP):
        raise block_error(f"bad step {step32!r}", n, path)
    return data, levels, WAVELET_IDS[wid], float(step32)


@contextmanager
def _damaged(data: bytes, path):
    """Whatever a damaged block's payload raises becomes its GvbError (constriction rejects
    impossible ANS data with ValueError; anything else is still a damaged block, not a crash)."""
    try:
        yield
    except GvbError:
        raise
    except (ValueError, IndexError, OverflowError, TypeError, RuntimeError) as err:
        raise block_error(f"corrupted ({err})", len(data), path) from None


def _read_bands(data: bytes, plan: _Plan, step32: float, finest: int, path, flats) -> np.ndarray:
    """Entropy-decode a block's LL band and its levels finest.. (the finer ones' data is left
    unread): the quantized LL band (3, n, n) int; flats[k - finest] (nsyms[k],), zeroed by the
    caller, receive level k's coefficients times their band's step."""
    levels = plan.levels
    r = Reader(data, _HEADER.size, len(data) - 4, path)
    count = 3 * plan.transform.ll_shape[0] * plan.transform.ll_shape[1]
    m, neg, _ = r.group([count], False)
    qa = _ll_undpcm(np.where(neg, -m, m).reshape((3,) + plan.transform.ll_shape))
    # the magnitudes of the levels with children (the finest level's are never read back)
    dense = [None if k <= finest else _zeros(f"dense{k}", plan.nsyms[k], np.int32) for k in range(levels)]
    dt = flats[0].dtype if flats else np.float32

    def visit(k, positions, groups):
        m, neg, flags = r.group(groups, k > 0)
        if k > finest:
            dense[k][positions] = m
        flats[k - finest][positions] = _values(m, neg, dt)
        return flags

    traverse(plan.trees, visit, dense, finest=finest)
    if finest == 0:
        r.finish()                      # a partial decode leaves the finer levels' data unread
    for k in range(finest, levels):
        _scale_bands(plan, k, flats[k - finest], step32)
    return qa


def _decode_body(data: bytes, size: int, levels: int, wname: str, step32: float, path, level: int = 0,
                 planes: np.ndarray | None = None) -> np.ndarray:
    plan = _plan(wname, size, levels)
    finest = min(level, levels)         # the finest transform level decoded
    dt = _work_dtype(step32)
    flats = [_zeros(f"flat{k}", plan.nsyms[k], dt) for k in range(finest, levels)]
    qa = _read_bands(data, plan, step32, finest, path, flats)
    if level == 0:
        return _synthesize(plan, step32, qa, flats, planes)
    a = plan.transform.inverse(_ll_values(plan, step32, qa), flats, finest=finest)
    n = (size - 1) // (1 << level) + 1
    if planes is None:
        planes = np.empty((3, n, n), dtype=np.float64)
    step = 1 << (level - finest)        # levels beyond the transform's: every 2^(L - levels)-th sample
    coarse_samples(a, wname, finest, out=planes) if step == 1 else \
        np.copyto(planes, coarse_samples(a, wname, finest)[:, ::step, ::step])
    return planes.transpose(1, 2, 0)


def _zeros(name: str, shape: int | tuple, dtype) -> np.ndarray:
    """This thread's zeroed work array (n,) or shape of that name (wavelet_transform.scratch): no
    fresh pages per frame."""
    out = scratch(name, shape if isinstance(shape, tuple) else (shape,), dtype)
    out.fill(0)
    return out


class Wavelet(FrameCodec):
    """The built-in wavelet coder: it returns its own reconstruction (no second decode)."""

    name = "wavelet"
    codec_id = "V_GVB/WAVELET"
    lossless = False
    depth = 16
    # the finest band's quantization step, larger = fewer bytes, bisected on a log scale
    quality = Quality(option="step", low=2.0 ** -4, high=2.0 ** 16, better="low", log=True, slope=-0.75)

    def encode(self, payload: np.ndarray, is_residual: bool, options: dict,
               reconstruct: bool = True) -> tuple[bytes, np.ndarray | None]:
        if not reconstruct:
            return encode_frame(payload, options=options), None
        return encode_frame_with_reconstruction(payload, options=options)

    def decode(self, data: bytes, size: int, is_residual: bool, path=None) -> np.ndarray:
        return decode_frame(data, size, path)

    def decode_level(self, data: bytes, size: int, is_residual: bool, level: int, path=None) -> np.ndarray:
        """Only the bands a level needs (decode_frame): not the level-0 frame's pixels, but close."""
        return decode_frame(data, size, path, level)

    def decode_into(self, data: bytes, size: int, is_residual: bool, level: int, out: np.ndarray, path=None) -> None:
        """The synthesis written straight into out: (3, n, n) float64 or float32 channel planes (decode_frame)."""
        decode_frame(data, size, path, level, out)

    def decode_stack_into(self, blocks, size: int, residuals, level: int, out: np.ndarray, path=None) -> None:
        """The blocks' syntheses as one stack, written into out (B, 3, n, n) (decode_frames_into)."""
        decode_frames_into(blocks, size, level, out, path)


CODEC = Wavelet()
