"""The built-in wavelet frame codec: accuracy, bit-exact reconstruction, rate behaviour, and
that damaged blocks fail with GvbError (never another exception)."""

from __future__ import annotations

import re
import struct
import zlib

import numpy as np
import pytest

from geovideo_bridge.coding import wavelet as W
from geovideo_bridge.coding import wavelet_transform as T
from geovideo_bridge.errors import GvbError
from geovideo_bridge.samples import torus_geometry_image


def residual_like(n: int, seed: int = 0) -> np.ndarray:
    """What a P-frame codes: the small change between two frames plus coding noise."""
    noise = np.random.default_rng(seed).normal(0.0, 1.0, (n, n, 3))
    return torus_geometry_image(n, 0.05) - torus_geometry_image(n, 0.0) + noise


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(65535.0 ** 2 / np.mean((a - b) ** 2)))


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return torus_geometry_image(129)


@pytest.fixture(scope="module")
def block(image) -> bytes:
    return W.encode_frame(image, 32.0)


# --- accuracy and rate ---------------------------------------------------------------------

def test_round_trip_error_is_bounded_by_the_step(image):
    for step in (1.0, 8.0, 64.0, 512.0):
        rec = W.decode_frame(W.encode_frame(image, step), 129)
        assert rec.shape == (129, 129, 3) and rec.dtype == np.float64
        assert np.abs(rec - image).max() <= 3.0 * step, step


def test_quality_and_bytes_move_with_the_step(image):
    steps = [2.0, 8.0, 32.0, 128.0, 512.0]
    sizes, quality = [], []
    for step in steps:
        data, rec = W.encode_frame_with_reconstruction(image, step)
        sizes.append(len(data))
        quality.append(psnr(rec, image))
    assert all(a > b for a, b in zip(sizes, sizes[1:])), sizes        # bytes fall as step grows
    assert all(a > b for a, b in zip(quality, quality[1:])), quality  # PSNR falls as step grows
    assert quality[0] > 95 and quality[-1] > 50


def test_reconstruction_is_bit_identical_to_decoding(image):
    for step in (0.5, 4.0, 100.0):
        for img in (image, residual_like(129)):
            data, rec = W.encode_frame_with_reconstruction(img, step)
            dec = W.decode_frame(data, 129)
            assert dec.dtype == np.float64 and dec.shape == (129, 129, 3)
            assert np.array_equal(dec, rec)
            assert data == W.encode_frame(img, step)          # deterministic, same bytes


def test_residuals_code_to_far_fewer_bytes_than_iframes(image):
    residual = residual_like(129)
    assert abs(residual.mean()) < 50
    for step in (4.0, 16.0):
        i_bytes = len(W.encode_frame(image, step))
        p_bytes = len(W.encode_frame(residual, step))
        assert p_bytes * 3 < i_bytes, (step, p_bytes, i_bytes)


def test_a_perfect_prediction_costs_a_few_bytes():
    data, rec = W.encode_frame_with_reconstruction(np.zeros((257, 257, 3)), 1.0)
    assert len(data) < 40
    assert not rec.any()


@pytest.mark.parametrize("size", [33, 65, 129, 40, 16, 3, 2])
def test_sizes(size):
    img = torus_geometry_image(size)
    data, rec = W.encode_frame_with_reconstruction(img, 4.0)
    assert np.array_equal(W.decode_frame(data, size), rec)
    assert rec.shape == (size, size, 3)
    assert np.abs(rec - img).max() <= 12.0


def test_default_levels_leave_a_coarsest_band_of_8_to_16():
    for size in (33, 65, 129, 257, 513):
        n = size
        for _ in range(W.default_levels(size)):
            n = (n + 1) // 2
        assert 8 <= n <= 16, (size, n)


def test_the_transform_is_non_expansive_and_symmetric():
    plan = T.Plan("bior4.4", 257, 5)
    assert plan.ll_shape == (9, 9)
    assert [s[0] for s in plan.shapes] == [(129, 128), (65, 64), (33, 32), (17, 16), (9, 8)]
    assert 9 * 9 + sum(r * c for sh in plan.shapes for r, c in sh) == 257 * 257


def test_the_supported_wavelets_are_the_lifting_ones():
    assert W.WAVELETS == ("bior4.4", "bior2.2") and set(W.WAVELETS) == set(T.LIFTING)
    assert W.DEFAULT_OPTIONS["wavelet"] in W.WAVELETS


@pytest.mark.parametrize("wavelet", W.WAVELETS)
def test_every_wavelet_round_trips(wavelet):
    img = torus_geometry_image(65)
    data, rec = W.encode_frame_with_reconstruction(img, 8.0, {"wavelet": wavelet})
    assert np.array_equal(W.decode_frame(data, 65), rec)
    assert np.abs(rec - img).max() <= 24.0
    assert data[5] == W.WAVELET_IDS.index(wavelet)


@pytest.mark.parametrize("wavelet", W.WAVELETS)
@pytest.mark.parametrize("n", [33, 32])
def test_lifting_inverts(wavelet, n):
    x = np.random.default_rng(1).normal(0, 1000, (3, n, n))
    bands = T.forward_level(x, wavelet)
    assert [b.shape for b in bands] == [(3, (n + 1) // 2, (n + 1) // 2), (3, (n + 1) // 2, n // 2),
                                        (3, n // 2, (n + 1) // 2), (3, n // 2, n // 2)]
    back = T.inverse_level(*[np.ascontiguousarray(b) for b in bands], wavelet)
    assert np.abs(back - x).max() < 1e-9 * np.abs(x).max()


def _lift_inverse_reference(s, d, wavelet):
    """Inverse lifting along axis -2 with the mirrored neighbours written out at the ends
    (s[-1] side: d[-1] = d[0]; past the end: d[nd] = d[nd - 1], s[ns] = s[ns - 1])."""
    steps, ks, kd = T.LIFTING[wavelet]
    s, d = s * (1.0 / ks), d * (1.0 / kd)
    ns, nd = s.shape[-2], d.shape[-2]
    for cp, cu in reversed(steps):
        s[:, 1:nd] -= (d[:, :-1] + d[:, 1:])[:, :ns - 1] * cu
        s[:, :1] -= (2.0 * cu) * d[:, :1]
        if ns > nd:
            s[:, nd:] -= (2.0 * cu) * d[:, nd - 1:]
        m = min(nd, ns - 1)
        d[:, :m] -= (s[:, :m] + s[:, 1:m + 1]) * cp
        if nd == ns:
            d[:, nd - 1:] -= (2.0 * cp) * s[:, ns - 1:]
    x = np.empty((s.shape[0], ns + nd) + s.shape[2:], dtype=s.dtype)
    x[:, 0::2], x[:, 1::2] = s, d
    return x


@pytest.mark.parametrize("wavelet", W.WAVELETS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_extended_lifting_is_bit_identical_to_mirrored_ends(wavelet, dtype):
    """inverse_level lifts halves extended by mirrored samples: bit for bit the lifting with the
    mirrored neighbours at the ends, at every length (tiny ones reflect more than once)."""
    rng = np.random.default_rng(3)
    for n in [2, 3, 4, 5, 6, 7, 9, 16, 17, 33]:
        lo, hi = (n + 1) // 2, n // 2
        ll, lh, hl, hh = (rng.normal(0, 1000, (3, r, c)).astype(dtype) for r, c in ((lo, lo), (lo, hi), (hi, lo), (hi, hi)))
        rows = _lift_inverse_reference(np.concatenate([ll, hl], axis=-2).swapaxes(-1, -2),
                                       np.concatenate([lh, hh], axis=-2).swapaxes(-1, -2), wavelet).swapaxes(-1, -2)
        want = _lift_inverse_reference(rows[:, :lo], rows[:, lo:], wavelet)
        for reuse in (False, True):
            got = T.inverse_level(ll, lh, hl, hh, wavelet, reuse=reuse)
            assert got.dtype == dtype and np.array_equal(got, want), (n, reuse)


@pytest.mark.parametrize("wavelet", W.WAVELETS)
def test_lifting_equals_pywt(wavelet):
    """The lifting computes PyWavelets' filter bank of the same name: its mode="reflect" (whole-
    sample symmetric) coefficients, of which ours are the one window without repeats."""
    pywt = pytest.importorskip("pywt")
    x = np.random.default_rng(1).normal(0, 1000, (3, 33, 33))
    ref = pywt.dwtn(x, wavelet, mode="reflect", axes=(-2, -1))
    for ours, key in zip(T.forward_level(x, wavelet), ("aa", "ad", "da", "dd")):
        full, (_, r, c) = ref[key], ours.shape
        windows = [(i, j) for i in range(full.shape[1] - r + 1) for j in range(full.shape[2] - c + 1)
                   if np.abs(full[:, i:i + r, j:j + c] - ours).max() < 1e-8 * np.abs(x).max()]
        assert len(windows) == 1, (key, windows)


@pytest.mark.parametrize("wavelet", W.WAVELETS)
@pytest.mark.parametrize("level", [1, 2, 3])
def test_coarse_samples_are_the_synthesis_without_the_finest_bands(wavelet, level):
    """A level of detail from the coarse bands alone: every 2^L-th sample of the image whose L
    finest levels of bands are zero, as the full inverse transform gives it."""
    n, levels = 65, 4
    plan = T.Plan(wavelet, n, levels)
    ll, flats = plan.forward(np.random.default_rng(2).normal(0, 1000, (3, n, n)))
    zero = [np.zeros_like(f) for f in flats[:level]] + flats[level:]
    full = plan.inverse(ll, zero)[:, ::1 << level, ::1 << level]
    got = T.coarse_samples(plan.inverse(ll, flats[level:], finest=level), wavelet, level)
    assert got.shape == full.shape and np.abs(got - full).max() < 1e-9 * np.abs(full).max()


def test_a_level_of_detail_decodes_the_coarse_bands_alone(image):
    """decode_frame at level L stops before the L finest levels of bands (the payload's prefix):
    at level 1 the full decode's every other pixel within a step away from the border (where the
    symmetric extension folds the surface and the finest bands are not small); coarser levels
    within a small fraction of the image's range (the torus curves a lot between their samples)."""
    step = 16.0
    data = W.encode_frame(image, step)
    full = W.decode_frame(data, 129)
    span = np.ptp(image)
    for level in (1, 2, 3, 7):
        got = W.decode_frame(data, 129, level=level)
        n = (129 - 1) // (1 << level) + 1
        assert got.shape == (n, n, 3)
        diff = got - full[::1 << level, ::1 << level]
        if level == 1:
            assert np.abs(diff[3:-3, 3:-3]).max() < step
        if level <= 3:
            assert np.sqrt(np.mean(diff ** 2)) < 0.005 * span
    assert np.array_equal(W.decode_frame(data, 129, level=0), full)
    with pytest.raises(GvbError, match="wavelet level"):
        W.decode_frame(data, 129, level=8)   # 2^8 does not divide 128
    damaged = bytearray(data)
    damaged[len(data) // 2] ^= 0xFF
    with pytest.raises(GvbError):
        W.decode_frame(bytes(damaged), 129, level=1)   # the checksum covers the whole block


def test_levels_option(image):
    for levels in (0, 1, 3, W.max_levels(129)):
        data, rec = W.encode_frame_with_reconstruction(image, 16.0, {"levels": levels})
        assert data[6] == levels
        assert np.array_equal(W.decode_frame(data, 129), rec)


@pytest.mark.parametrize("size", [40, 24, 12, 6])
def test_every_level_count_of_even_sizes(size):
    """Even sizes give parents with up to 3 x 3 children (40 -> 20 -> 10 -> 5 -> 3)."""
    img = residual_like(size)
    for levels in range(W.max_levels(size) + 1):
        data, rec = W.encode_frame_with_reconstruction(img, 0.5, {"levels": levels})
        assert np.array_equal(W.decode_frame(data, size), rec), levels
        assert np.abs(rec - img).max() <= 1.5, levels


@pytest.mark.parametrize("size", [9, 12, 33, 40, 65, 66])
def test_any_child_on_the_band_planes_equals_the_children_table(size, monkeypatch):
    """The encoder's zero-tree flags: the band-plane OR (large levels) and the children table agree,
    for odd sizes (2 children a parent along an axis, 1 at the end) and even ones (up to 3)."""
    from geovideo_bridge.coding import wavelet_entropy as E

    rng = np.random.default_rng(size)
    levels = T.max_levels(size)
    trees = E.ZeroTrees(T.Plan("bior4.4", size, levels))
    for k in range(1, levels):
        for density in (0.02, 0.4):
            flags = rng.random(trees.nsyms[k - 1]) < density
            monkeypatch.setattr(E, "ANY_CHILD_PLANES", 0)
            planes = E.any_child(trees, k, flags)
            monkeypatch.setattr(E, "ANY_CHILD_PLANES", flags.size + 1)
            assert np.array_equal(planes, E.any_child(trees, k, flags)), (k, density)


def test_large_outliers_are_coded():
    """A lone huge value (far beyond any model's main range) still comes back."""
    img = np.zeros((65, 65, 3))
    img[10, 20, 1] = 60000.0
    img[40, 3, 2] = -45000.0
    rec = W.decode_frame(W.encode_frame(img, 0.25), 65)
    assert abs(rec[10, 20, 1] - 60000.0) < 1.0 and abs(rec[40, 3, 2] + 45000.0) < 1.0
    assert np.abs(rec - img).max() < 1.0


def test_adaptive_dead_zone_saves_bytes_on_residuals():
    """Lone coefficients in quiet neighbourhoods (mostly coding noise in a residual) are dropped:
    fewer bytes, the error still bounded by the step."""
    residual = residual_like(129)
    on, rec_on = W.encode_frame_with_reconstruction(residual, 4.0)
    off, rec_off = W.encode_frame_with_reconstruction(residual, 4.0, {"adaptive_deadzone": False})
    assert len(on) < 0.9 * len(off)
    assert np.abs(rec_on - residual).max() <= 3 * 4.0
    assert np.array_equal(W.decode_frame(off, 129), rec_off)


def test_integer_images():
    codes = torus_geometry_image(65).astype(np.uint16)
    assert W.encode_frame(codes, 8.0) == W.encode_frame(codes.astype(np.float64), 8.0)


def test_options_table_in_second_place(image):
    """The sequence coder calls frame codecs as encode_frame(image, options)."""
    assert W.encode_frame(image, {"step": 32.0}) == W.encode_frame(image, 32.0)
    data, rec = W.encode_frame_with_reconstruction(image, {"step": 32.0})
    assert np.array_equal(W.decode_frame(data, 129), rec)
    assert W.CODEC.quality.option in W.DEFAULT_OPTIONS


@pytest.mark.parametrize("kind", ["iframe", "residual"])
def test_bytes_fall_monotonically_as_the_step_grows(image, kind):
    """What the pipeline's rate search (a bisection of CODEC.quality) relies on, over its range."""
    img = image if kind == "iframe" else residual_like(129)
    steps = np.geomspace(W.CODEC.quality.low, W.CODEC.quality.high, 41)
    sizes = [len(W.encode_frame(img, float(step))) for step in steps]
    assert all(a >= b for a, b in zip(sizes, sizes[1:])), sizes
    assert sizes[0] > 20 * sizes[-1]


def test_block_header(block):
    magic, version, wid, levels, flags, size, step = struct.unpack_from("<4sBBBBHf", block)
    assert (magic, version, wid, levels, flags, size, step) == (b"GVW1", 1, 0, 4, 0, 129, 32.0)
    assert struct.unpack("<I", block[-4:])[0] == zlib.crc32(block[:-4])


# --- bad input -----------------------------------------------------------------------------

@pytest.mark.parametrize("bad, message", [
    (np.zeros((65, 64, 3)), "expected (N, N, 3)"),
    (np.zeros((65, 65)), "expected (N, N, 3)"),
    (np.full((65, 65, 3), np.nan), "NaN"),
])
def test_bad_images(bad, message):
    with pytest.raises(GvbError, match=re.escape(message)):
        W.encode_frame(bad, 1.0)


@pytest.mark.parametrize("step", [0.0, -1.0, float("nan"), float("inf"), "8", True, 1e-9])
def test_bad_steps(image, step):
    with pytest.raises(GvbError, match="step"):
        W.encode_frame(image, step)


@pytest.mark.parametrize("options, message", [
    ({"wavlet": "bior4.4"}, "unknown wavelet option"),
    ({"wavelet": "db4"}, r"^wavelet db4 is not supported \(supported: bior4\.4, bior2\.2\)$"),
    ({"wavelet": "bior3.3"}, "not supported"),
    ({"wavelet": "rbio2.2"}, r"^wavelet rbio2\.2 is not supported \(supported: bior4\.4, bior2\.2\)$"),
    ({"levels": 9}, "levels"),
    ({"levels": -1}, "levels"),
    ({"levels": 2.5}, "levels"),
    ({"deadzone": 2.0}, "deadzone"),
    ({"adaptive_deadzone": 1}, "adaptive_deadzone"),
    ({"wavelet": 4.4}, "must be a name"),
])
def test_bad_options(image, options, message):
    with pytest.raises(GvbError, match=message):
        W.encode_frame(image, 8.0, options)


def test_a_step_too_small_for_the_values_is_an_error(image):
    with pytest.raises(GvbError, match="too small"):
        W.encode_frame(image * 1e4, 1e-5)


# --- damaged blocks ------------------------------------------------------------------------

def test_empty_block():
    with pytest.raises(GvbError, match=r"wavelet block \(0 bytes\): empty"):
        W.decode_frame(b"", 129, path="clip.mkv")


def test_error_names_the_path(block):
    with pytest.raises(GvbError) as err:
        W.decode_frame(block[:-1], 129, path="clip.mkv")
    assert str(err.value).startswith("clip.mkv: wavelet block (")


@pytest.mark.parametrize("keep", [1, 3, 10, 17, 25, 100, -1])
def test_truncated_block(block, keep):
    cut = block[:keep] if keep > 0 else block[:keep]
    with pytest.raises(GvbError, match="truncated|checksum"):
        W.decode_frame(cut, 129)


def test_every_truncation_fails_cleanly():
    data = W.encode_frame(torus_geometry_image(33), 16.0)
    for keep in range(len(data)):
        with pytest.raises(GvbError, match="wavelet block"):
            W.decode_frame(data[:keep], 33)


@pytest.mark.parametrize("offset", range(14))
def test_flipped_header_byte(block, offset):
    bad = bytearray(block)
    bad[offset] ^= 0x5A
    with pytest.raises(GvbError, match="wavelet block"):
        W.decode_frame(bytes(bad), 129)


def test_random_bytes():
    rng = np.random.default_rng(7)
    for n in (1, 5, 30, 1000):
        with pytest.raises(GvbError, match="not a wavelet block"):
            W.decode_frame(rng.integers(0, 256, n, dtype=np.uint8).tobytes(), 129)
    # garbage behind a valid magic
    with pytest.raises(GvbError, match="checksum"):
        W.decode_frame(b"GVW1" + rng.integers(0, 256, 500, dtype=np.uint8).tobytes(), 129)


def test_block_for_another_size(block):
    with pytest.raises(GvbError, match=r"129x129 frames, expected 65x65"):
        W.decode_frame(block, 65)


@pytest.mark.parametrize("size", [0, 1, -5, 10 ** 9, 2.5, "129"])
def test_bad_size_argument(block, size):
    with pytest.raises(GvbError, match="size"):
        W.decode_frame(block, size)


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def _mutate(rng, data: bytes) -> bytes:
    b = bytearray(data)
    kind = rng.integers(0, 4)
    if kind == 0:                                   # flip bits
        for _ in range(rng.integers(1, 4)):
            b[rng.integers(0, len(b))] ^= 1 << int(rng.integers(0, 8))
    elif kind == 1:                                 # overwrite a run
        i = int(rng.integers(0, len(b)))
        b[i:i + 8] = rng.integers(0, 256, len(b[i:i + 8]), dtype=np.uint8).tobytes()
    elif kind == 2:                                 # cut
        b = b[:int(rng.integers(0, len(b)))]
    else:                                           # insert
        i = int(rng.integers(0, len(b)))
        b[i:i] = rng.integers(0, 256, int(rng.integers(1, 6)), dtype=np.uint8).tobytes()
    return bytes(b)


def _decodes_or_gvberror(data: bytes, size: int) -> bool:
    try:
        out = W.decode_frame(data, size)
    except GvbError as err:
        assert str(err).startswith("wavelet block ("), str(err)
        return False
    assert out.shape == (size, size, 3) and out.dtype == np.float64
    return True


def test_random_mutations_fail_cleanly():
    """Raw mutations: every one that changes the block is rejected (by the magic, the length or
    the checksum) with GvbError; decode never raises anything else."""
    rng = np.random.default_rng(2024)
    blocks = [W.encode_frame(torus_geometry_image(65), s) for s in (2.0, 64.0)] + [W.encode_frame(residual_like(65), 4.0)]
    for i in range(300):
        bad = _mutate(rng, blocks[i % 3])
        assert bad == blocks[i % 3] or not _decodes_or_gvberror(bad, 65), i


def test_random_mutations_behind_a_valid_checksum_fail_cleanly():
    """Mutations with the checksum recomputed reach the parser and the entropy decoder: each
    decode either succeeds with the right shape or raises GvbError, quickly."""
    rng = np.random.default_rng(99)
    blocks = [W.encode_frame(torus_geometry_image(65), s) for s in (0.5, 8.0, 256.0)] + \
        [W.encode_frame(residual_like(65), 4.0), W.encode_frame(np.zeros((65, 65, 3)), 1.0)]
    ok = 0
    for i in range(400):
        body = blocks[i % len(blocks)][:-4]
        ok += _decodes_or_gvberror(_with_crc(_mutate(rng, body)), 65)
    assert ok < 400       # most mutations are detected


def test_header_fields_checked_before_allocating(block):
    body = bytearray(block[:-4])
    body[6] = 200                                   # levels
    with pytest.raises(GvbError, match="levels"):
        W.decode_frame(_with_crc(bytes(body)), 129)
    body = bytearray(block[:-4])
    body[4] = 9                                     # version
    with pytest.raises(GvbError, match="version 9"):
        W.decode_frame(_with_crc(bytes(body)), 129)
    body = bytearray(block[:-4])
    body[5] = 250                                   # wavelet id
    with pytest.raises(GvbError, match="wavelet id"):
        W.decode_frame(_with_crc(bytes(body)), 129)
    body[5] = W.WAVELET_IDS.index("bior6.8")        # a wavelet of earlier versions
    with pytest.raises(GvbError) as err:
        W.decode_frame(_with_crc(bytes(body)), 129, path="old.mkv")
    assert str(err.value) == (f"old.mkv: wavelet block ({len(body) + 4} bytes): "
                              "wavelet bior6.8 is not supported (supported: bior4.4, bior2.2)")
    body = bytearray(block[:-4])
    body[10:14] = struct.pack("<f", float("nan"))   # step
    with pytest.raises(GvbError, match="step"):
        W.decode_frame(_with_crc(bytes(body)), 129)
    body = bytearray(block[:-4])
    body[14:15] = b"\xff\xff\xff\xff\x7f"           # absurd params length
    with pytest.raises(GvbError, match="exceed"):
        W.decode_frame(_with_crc(bytes(body)), 129)


@pytest.mark.parametrize("wavelet, size, levels", sorted(T.KNOWN_GAINS))
def test_tabulated_band_gains_are_what_the_synthesis_gives(wavelet, size, levels):
    """Plan takes the default sizes' band gains from a table (no 16 syntheses a start): each entry
    equals Plan._gains, the energy of the synthesized impulses."""
    plan = T.Plan(wavelet, size, levels)
    assert (plan.gain_ll, plan.gains) == plan._gains()


def test_a_stack_of_blocks_decodes_to_each_blocks_frame():
    """decode_frames_into (the forked decoder's runs of frames) gives decode_frame's values bit for
    bit at every level, for blocks synthesized in float32 and float64 alike (a mixed run decodes
    one by one), and a damaged block's error."""
    img = residual_like(65)
    blocks = [W.encode_frame(img * (1 + k / 8), step) for k, step in enumerate((8.0, 5.0, 12.0, 1.0))]
    for level in range(4):
        n = 64 // (1 << level) + 1
        for run in (blocks[:3], blocks):
            out = np.empty((len(run), 3, n, n))
            W.decode_frames_into(run, 65, level, out)
            for planes, data in zip(out, run):
                assert np.array_equal(planes.transpose(1, 2, 0), W.decode_frame(data, 65, level=level)), level
    bad = blocks[1][:40] + bytes([blocks[1][40] ^ 0xFF]) + blocks[1][41:]
    with pytest.raises(GvbError, match="x.mkv: wavelet block .*checksum"):
        W.decode_frames_into([blocks[0], bad], 65, 1, np.empty((2, 3, 33, 33)), "x.mkv")
