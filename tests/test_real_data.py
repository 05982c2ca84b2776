"""Real research sequences from ../shared/data (skipped when absent): pack at 129, unpack, compare; a
transform file on one and two BLAS threads."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from geovideo_bridge.coding import get_codec
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.metrics import surface_distance
from geovideo_bridge.pipeline import pack, unpack

SIZE = 129
# Real meshes at 129 x 129: symmetric RMS surface distance below 1 % of the bounding-box diagonal
# (horse, cow and face measure about 0.1 %).
RMS_REL_MAX = 0.01
DIST_SAMPLES = 30000

# name -> (path inside shared/data, frames to pack)
DATASETS = {
    "horse-gallop": ("horse-gallop/000[1-8].obj", 8),  # a glob: frames 0001 .. 0008
    "pcow": ("pcow.npz", 8),
    "face-poses": ("face-poses.npz", 3),
}


def boundary_loop_count(faces: np.ndarray, n_vertices: int) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    b = edges[counts == 1]
    if len(b) == 0:
        return 0
    g = sp.coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n_vertices, n_vertices))
    _, label = connected_components(g, directed=False)
    return len(np.unique(label[np.unique(b)]))


@pytest.fixture(scope="module")
def real(shared_data, tmp_path_factory, make_chart):
    """name -> (Animation, Chart, packed path, Decoded); each dataset packed once per module."""
    folder = tmp_path_factory.mktemp("real")
    cache = {}

    def get(name):
        if name not in cache:
            rel, n = DATASETS[name]
            src = shared_data / rel
            anim = load_animation(src if "*" not in rel and "[" not in rel else str(src))
            if anim.n_frames > n:
                anim = replace(anim, positions=anim.positions[:n])
            assert anim.n_frames == n
            chart = make_chart(anim, SIZE)
            # the chart is of the input's own vertices: no weld (pcow's one duplicate pair would merge)
            result = pack(anim, folder / f"{name}.mkv", size=SIZE, chart=chart, weld_tolerance=None)
            cache[name] = (anim, chart, result.path, unpack(result.path))
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(DATASETS))
def test_real_codes_bit_exact(real, name):
    anim, chart, path, _ = real(name)
    s = sampling_matrix(chart, anim.n_vertices, SIZE)
    lo = anim.positions.reshape(-1, 3).min(axis=0)
    hi = anim.positions.reshape(-1, 3).max(axis=0)
    t = anim.n_frames // 2
    expected = np.clip(np.rint(((s @ anim.positions[t]) - lo) * (65535 / (hi - lo))), 0, 65535)
    expected = expected.astype(np.uint16).reshape(SIZE, SIZE, 3)
    codec = get_codec("ffv1")
    frames = (codec.from_samples(x) for x in open_gvb(path).track.samples(0, None, codec.pix_fmt, SIZE))
    try:
        for _ in range(t):
            next(frames)
        got = next(frames)
    finally:
        frames.close()
    assert np.array_equal(got, expected)


@pytest.mark.parametrize("name", list(DATASETS))
def test_real_reconstruction_error(real, name):
    anim, _, _, dec = real(name)
    assert dec.positions.shape[0] == anim.n_frames
    for t in (0, anim.n_frames - 1):
        e = surface_distance(anim.positions[t], anim.faces, dec.positions[t], dec.grid.faces,
                             samples=DIST_SAMPLES)
        assert 0 < e["rms_rel"] < RMS_REL_MAX, f"frame {t}: RMS {100 * e['rms_rel']:.3f}% of diagonal"


@pytest.mark.parametrize("name", [
    "horse-gallop",
    "pcow", "face-poses"])
def test_real_boundary_loops_kept(real, name):
    """Cut seams are welded shut; the input's own boundary loops (hoof slits, face rim) stay open."""
    anim, _, _, dec = real(name)
    assert boundary_loop_count(dec.grid.faces, dec.positions.shape[1]) == \
        boundary_loop_count(anim.faces, anim.n_vertices)


def test_chicken_crossing_packs_its_41_parts_into_one_image(shared_data, tmp_path):
    """Refused until issue 12; now 41 charts in one 257 x 257 image, lossless, every closed part watertight."""
    anim = load_animation(shared_data / "chickenCrossing.npz")
    anim = replace(anim, positions=anim.positions[::100])
    r = pack(anim, tmp_path / "chicken.mkv", size=257)
    assert r.sideband.atlas is not None and len(r.sideband.atlas.charts) == 41
    d = unpack(r.path)
    for t in (0, anim.n_frames - 1):
        e = surface_distance(anim.positions[t], anim.faces, d.positions[t], d.faces, samples=DIST_SAMPLES)
        assert e["rms_rel"] < 1e-3


def test_a_transform_file_has_the_same_bytes_and_frames_on_one_and_two_blas_threads(shared_data, tmp_path):
    """wavelet-pca of pcow's first 96 frames at 257, packed in two processes with OpenBLAS on one and
    on two threads: the same file (the transform runs BLAS on one thread itself; before, its sums
    rounded differently, and gvb batch, whose Dask workers have one thread, wrote other files than
    gvb pack)."""
    import os
    import subprocess
    import sys

    from geovideo_bridge.cli import main

    d = np.load(shared_data / "pcow.npz")
    src, chart = tmp_path / "pcow96.npz", tmp_path / "chart.npz"
    np.savez(src, positions=d["positions"][:96], faces=d["faces"])
    assert main(["chart", str(src), "--size", "257", "-o", str(chart), "-q"]) == 0
    files = []
    for threads in ("1", "2"):
        out = tmp_path / f"pca-{threads}.mkv"
        done = subprocess.run([sys.executable, "-c", "import sys; from geovideo_bridge.cli import main; sys.exit(main())",
                               "pack", str(src), "--chart", str(chart), "--size", "257", "-p", "wavelet-pca",
                               "--bpv", "1", "-o", str(out), "-q"],
                              env={**os.environ, "OPENBLAS_NUM_THREADS": threads}, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
        files.append(out.read_bytes())
    assert files[0] == files[1]
    decoded = []  # and its frames the same (the forked decode: the child's products and this process's)
    for threads in ("1", "2"):
        npz = tmp_path / f"back-{threads}.npz"
        done = subprocess.run([sys.executable, "-c", "import sys; from geovideo_bridge.cli import main; sys.exit(main())",
                               "unpack", str(tmp_path / "pca-1.mkv"), "-o", str(npz), "--format", "npz", "-q"],
                              env={**os.environ, "OPENBLAS_NUM_THREADS": threads}, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
        decoded.append(np.load(npz)["positions"])
    assert np.array_equal(decoded[0], decoded[1])
