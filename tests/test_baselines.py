"""Baseline codecs for `gvb compare` (PCA, Draco per frame, raw float32) and the KG error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from geovideo_bridge.animation import Animation
from geovideo_bridge.compare import pca
from geovideo_bridge.compare.baselines import (NAIVE_PCA, careful_pca_runs, draco_connectivity_bytes, draco_runs,
                                               pca_decode, pca_encode, pca_runs, raw_decode, raw_encode, raw_run)
from geovideo_bridge.errors import GvbError
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.samples import bending_torus, deforming_sphere

T = 8


@pytest.fixture(scope="module")
def anim() -> Animation:
    return deforming_sphere(frames=T)


def bpv_of(n_bytes: int, anim: Animation) -> float:
    return n_bytes * 8 / (anim.n_vertices * anim.n_frames)


def max_error(code, anim: Animation) -> float:
    return max(np.abs(code.frame(t) - anim.positions[t]).max() for t in range(anim.n_frames))


def pca_bound(code) -> np.ndarray:
    """(T, 3V) worst-case error of mean + C'B' against the exact mean + CB with all components.

    With C = C' + e_c, |e_c| <= sc/2 and B = B' + e_b, |e_b| <= sb/2 (per component):
    |CB - C'B'| <= |C'| sb/2 + sc/2 |B'| + sc sb / 4, plus half the mean's step.
    """
    sc, sb = code.coeff_steps, code.basis_steps
    return (code.mean_step / 2 + (np.abs(code.coeffs) @ (sb / 2))[:, None]
            + ((sc / 2) @ np.abs(code.bases))[None, :] + sc @ sb / 4)


def check_pca_bound(anim: Animation) -> None:
    code = pca_decode(pca_encode(anim.positions, anim.faces, anim.n_frames))
    assert code.k == anim.n_frames
    decoded = np.stack([code.frame(t) for t in range(anim.n_frames)]).reshape(anim.n_frames, -1)
    err = np.abs(decoded - anim.positions.reshape(anim.n_frames, -1))
    bound = pca_bound(code)
    assert np.all(err <= bound * (1 + 1e-9) + 1e-12)
    extent = np.ptp(anim.positions.reshape(-1, 3), axis=0).max()
    assert bound.max() < 1e-3 * extent  # 16-bit quantization, not truncation


def test_pca_all_components_exact_up_to_quantization(anim):
    check_pca_bound(anim)


def test_pca_all_components_far_better_than_one(anim):
    full = max_error(pca_decode(pca_encode(anim.positions, anim.faces, T)), anim)
    one = max_error(pca_decode(pca_encode(anim.positions, anim.faces, 1)), anim)
    assert full < one / 100


def test_pca_run_decodes_from_its_bytes_alone(anim):
    eval_frames = [0, 5]
    (run,) = pca_runs(anim, [1e9], eval_frames)
    assert run.name == NAIVE_PCA and run.params["k"] == T
    data = pca_encode(anim.positions, anim.faces, run.params["k"])
    assert len(data) == run.bytes
    assert run.bpv == pytest.approx(bpv_of(run.bytes, anim), rel=1e-12)
    code = pca_decode(bytes(data))
    for t, (verts, faces) in zip(eval_frames, run.meshes):
        assert np.array_equal(verts, code.frame(t))
        assert np.array_equal(faces, anim.faces) and faces.dtype == np.int64
    assert run.encode_s > 0 and run.decode_s > 0


def test_pca_k_is_the_largest_that_fits_the_target(anim):
    sizes = np.array([len(pca_encode(anim.positions, anim.faces, k)) for k in range(1, T + 1)])
    assert np.all(np.diff(sizes) > 0)
    bpvs = bpv_of(sizes, anim)
    targets = [(bpvs[i] + bpvs[i + 1]) / 2 for i in (0, 2, 5)] + [bpvs[3], bpvs[-1] * 2]
    runs = pca_runs(anim, targets, [0])
    ks = [r.params["k"] for r in runs]
    assert ks == [1, 3, 6, 4, T]
    for run, target in zip(runs, targets):
        k = run.params["k"]
        assert run.bpv <= target
        assert run.bpv == pytest.approx(bpvs[k - 1])
        if k < T:
            assert bpvs[k] > target  # one more component would not fit


def test_pca_below_one_component_still_uses_one(anim):
    (run,) = pca_runs(anim, [0.01], [0])
    assert run.params["k"] == 1 and run.bpv > 0.01


def test_pca_k_grows_with_bpv(anim):
    runs = pca_runs(anim, [40, 60, 80, 120], [0])
    ks = [r.params["k"] for r in runs]
    assert ks == sorted(ks) and ks[0] < ks[-1]


# ---------------------------------------------------------------- the careful PCA

@pytest.fixture(scope="module")
def torus() -> Animation:
    return bending_torus(frames=24, major=32, minor=12)


def rms(anim: Animation, meshes) -> float:
    """RMS vertex error of a run's decoded evaluation meshes (all frames evaluated)."""
    return float(np.sqrt(np.mean([((v - anim.positions[t]) ** 2).sum(1).mean() for t, (v, _) in enumerate(meshes)])))


def test_symbol_streams_round_trip():
    rng = np.random.default_rng(3)
    for x in (np.zeros(50, np.int64), rng.laplace(0, 3, 4000).round().astype(np.int64),
              np.r_[rng.integers(-3, 4, 100), 5_000_000, -5]):
        data = pca.encode_symbols(x)
        back = pca.decode_symbols(pca.ByteReader(data), len(x))
        assert np.array_equal(back, x)
    assert len(pca.encode_symbols(np.zeros(1000, np.int64))) == 1
    small = rng.laplace(0, 2, 10000).round()
    assert len(pca.encode_symbols(small)) < len(pca.encode_symbols(small * 8))  # the model fits the spread


def test_faces_round_trip(torus):
    data = pca.encode_faces(torus.faces)
    assert np.array_equal(pca.decode_faces(pca.ByteReader(data), torus.n_faces), torus.faces)
    assert len(data) < torus.faces.astype(np.int32).nbytes / 2


def test_mesh_prediction_is_exact_and_predicts(torus):
    pred = pca.mesh_predictor(torus.faces, torus.n_vertices)
    assert len(pred.roots) == 1 and sum(map(len, pred.layers)) == torus.n_vertices
    codes = np.rint(torus.positions[0] / 1e-4).astype(np.int64)  # a smooth field over the mesh
    res = pred.residuals(codes)
    assert np.array_equal(pred.codes(res), codes)
    assert np.abs(res).mean() < np.abs(codes - codes.mean(0).round()).mean() / 10
    noise = np.random.default_rng(0).integers(-9, 10, (torus.n_vertices, 4))
    assert np.array_equal(pred.codes(pred.residuals(noise)), noise)


def test_prediction_with_separate_parts_and_a_loose_vertex():
    a, b = bending_torus(frames=1, major=12, minor=6), deforming_sphere(frames=1, subdivisions=1)
    faces = np.concatenate([a.faces, b.faces + a.n_vertices])
    n = a.n_vertices + b.n_vertices + 1  # the last vertex is in no face
    pred = pca.mesh_predictor(faces, n)
    assert len(pred.roots) == 3 and n - 1 in pred.roots
    codes = np.random.default_rng(2).integers(-100, 100, (n, 3))
    assert np.array_equal(pred.codes(pred.residuals(codes)), codes)


@pytest.mark.parametrize("layout", [0, 1])
def test_careful_pca_decodes_from_its_bytes_and_estimates_its_error(torus, layout):
    (choice, data), = pca.search(torus.positions, torus.faces, [3.0], layouts=(layout,))
    assert choice.layout == layout and choice.k >= 1 and len(data) == choice.bytes
    code = pca.decode(bytes(data))
    assert code.k == choice.k and np.array_equal(code.faces, torus.faces)
    decoded = np.stack([code.frame(t) for t in range(torus.n_frames)])
    mse = np.mean((decoded - torus.positions) ** 2)
    assert mse == pytest.approx(choice.mse, rel=0.05)  # independent component errors: a close estimate
    with pytest.raises(ValueError):
        pca.decode(data[:-3])


def test_careful_pca_lands_within_the_target_and_gains_with_rate(torus):
    targets = [0.5, 1.0, 2.0, 4.0]
    runs = careful_pca_runs(torus, targets, list(range(torus.n_frames)))
    for run, target in zip(runs, targets):
        assert run.name == "pca" and run.bpv <= target and run.bpv > 0.7 * target
        assert run.bpv == pytest.approx(bpv_of(run.bytes, torus), rel=1e-12)
        assert run.params["layout"] in pca.LAYOUTS and run.params["connectivity_bytes"] > 0
        assert all(np.array_equal(f, torus.faces) for _, f in run.meshes)
    errors = [rms(torus, r.meshes) for r in runs]
    assert errors == sorted(errors, reverse=True) and errors[-1] < errors[0] / 8
    (choice, data), = pca.search(torus.positions, torus.faces, [2.0])  # the run's bytes are the search's
    assert len(data) == runs[2].bytes
    assert np.array_equal(pca.decode(data).frame(5), runs[2].meshes[5][0])


def test_careful_pca_beats_the_naive_one_at_equal_rate(torus):
    frames = list(range(torus.n_frames))
    naive_runs = pca_runs(torus, [4.0, 8.0, 16.0], frames)
    for naive, careful in zip(naive_runs, careful_pca_runs(torus, [r.bpv for r in naive_runs], frames)):
        assert careful.bpv <= naive.bpv
        assert rms(torus, careful.meshes) < rms(torus, naive.meshes) / 4  # at least 12 dB better


def nearest(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of a (N, 3) to its nearest point of b (M, 3)."""
    return float(cKDTree(b).query(a)[0].max())


def test_draco_error_falls_with_qbits_and_stays_within_the_step(anim):
    qbits, eval_frames = [8, 11, 14], [0, 6]
    runs = [r for r in draco_runs(anim, qbits, eval_frames) if r.name == "draco"]
    errors = []
    for q, run in zip(qbits, runs):
        assert run.params["qbits"] == q
        worst = 0.0
        for t, (verts, faces) in zip(eval_frames, run.meshes):
            orig = anim.positions[t]
            assert verts.shape == orig.shape and faces.shape == anim.faces.shape
            step = np.ptp(orig, axis=0).max() / (2 ** q - 1)  # Draco's cube: the largest extent
            err = max(nearest(verts, orig), nearest(orig, verts))
            assert err <= np.sqrt(3) / 2 * step * 1.001 + 1e-6
            worst = max(worst, err)
        errors.append(worst)
    assert errors[0] > errors[1] > errors[2]


def test_draco_connectivity_once_is_smaller(anim):
    runs = draco_runs(anim, [10], [1])
    full, once = runs
    assert (full.name, once.name) == ("draco", "draco (connectivity once)")
    conn = draco_connectivity_bytes(anim.positions[0], anim.faces, 10)
    assert conn == once.params["connectivity_bytes"] > 0
    assert once.bytes == full.bytes - (T - 1) * conn < full.bytes
    assert conn < full.bytes / T  # a part of a file, not more
    for run in runs:
        assert run.bpv == pytest.approx(bpv_of(run.bytes, anim), rel=1e-12)


def test_draco_connectivity_estimate_grows_with_the_mesh():
    small, big = (bending_torus(frames=1, major=m, minor=8) for m in (16, 64))
    a = draco_connectivity_bytes(small.positions[0], small.faces, 11)
    b = draco_connectivity_bytes(big.positions[0], big.faces, 11)
    assert 0 < a < b


def test_raw_is_exact(anim):
    run = raw_run(anim, [0, T - 1])
    assert run.bytes > 12 * anim.n_vertices * T
    assert run.bpv == pytest.approx(bpv_of(run.bytes, anim), rel=1e-12)
    for t, (verts, faces) in zip([0, T - 1], run.meshes):
        assert np.array_equal(verts, anim.positions[t].astype(np.float32).astype(np.float64))
        assert np.array_equal(faces, anim.faces)
    f32 = anim.positions.astype(np.float32).astype(np.float64)
    positions, faces = raw_decode(raw_encode(f32, anim.faces))
    assert np.array_equal(positions, f32) and np.array_equal(faces, anim.faces)


def test_bad_eval_frame_names_the_source(anim):
    for call in (lambda: pca_runs(anim, [4], [T]), lambda: careful_pca_runs(anim, [4], [T]),
                 lambda: draco_runs(anim, [11], [-1]),
                 lambda: raw_run(anim, [T + 3])):
        with pytest.raises(GvbError, match="sample:sphere"):
            call()


def centroids(a: np.ndarray) -> np.ndarray:
    return np.broadcast_to(a.mean(axis=1, keepdims=True), a.shape)


def test_kg_error_zero_hundred_and_linear(anim):
    a = anim.positions
    assert kg_error(a, a) == 0
    assert kg_error(a, centroids(a)) == pytest.approx(100, rel=1e-12)
    noise = np.random.default_rng(1).normal(size=a.shape)
    base = kg_error(a, a + 1e-3 * noise)
    assert base > 0
    for s in (0.5, 2.0, 7.0):
        assert kg_error(a, a + s * 1e-3 * noise) == pytest.approx(s * base, rel=1e-9)
    with pytest.raises(ValueError):
        kg_error(a, a[:, :-1])


def test_real_cow_baselines(shared_data):
    data = np.load(shared_data / "pcow.npz")
    cow = Animation(data["faces"].astype(np.int64), data["positions"][:6].astype(np.float64), source="pcow")
    check_pca_bound(cow)
    raw = raw_run(cow, [2])
    assert np.array_equal(raw.meshes[0][0], cow.positions[2])  # float32 input: raw is bit-exact
    full, once = draco_runs(cow, [12], [2])
    verts = full.meshes[0][0]
    assert len(verts) == cow.n_vertices and once.bytes < full.bytes < raw.bytes
    assert nearest(verts, cow.positions[2]) <= np.sqrt(3) / 2 * np.ptp(cow.positions[2], 0).max() / 4095 * 1.001
