"""The whole chain on the procedural samples: chart, sampling, quantization, FFV1 track, unpack."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.chart import pixel_scale
from geovideo_bridge.coding import get_codec
from geovideo_bridge.container.sideband import Mesh
from geovideo_bridge.container.track import open_gvb, read_sideband
from geovideo_bridge.formats import load_animation, write_animation
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.gim.seams import cut_nodes
from geovideo_bridge.metrics import surface_distance
from geovideo_bridge.pipeline import pack, read_header, unpack
from geovideo_bridge.presets import load_preset

SAMPLES = ["sphere", "torus", "sheet"]
CLOSED = {"sphere": 2, "torus": 0}  # closed samples -> Euler characteristic (genus 0, genus 1)

# Reconstruction error bound at 129 x 129: symmetric RMS surface distance below 0.5 % of the
# bounding-box diagonal. The samples measure about 0.01 % (sphere, sheet) to 0.1 % (torus), so
# the bound has a margin of 5x or more, and still catches a broken chart or a shifted sampling.
RMS_REL_MAX_129 = 0.005
DIST_SAMPLES = 20000  # points pymeshlab samples on each surface (keeps a frame near 0.1 s)


# ---------------------------------------------------------------- helpers

def my_quantize(image: np.ndarray, lo, hi, bits: int) -> np.ndarray:
    """Independent re-implementation of the 16-bit quantization: bin of (x - lo) on [lo, hi]."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    extent = hi - lo
    scale = np.where(extent > 0, (2 ** bits - 1) / np.where(extent > 0, extent, 1), 0.0)
    return np.clip(np.rint((image - lo) * scale), 0, 2 ** bits - 1).astype(np.uint16)


def raw_codes(path, sideband) -> list[np.ndarray]:
    """The uint16 (N, N, 3) frames exactly as the codec decodes them (no dequantization, no seams)."""
    codec, size = get_codec(sideband.codec.name), sideband.image.size
    return [codec.from_samples(x) for x in open_gvb(path).track.samples(0, None, codec.pix_fmt, size)]


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) undirected edges used by exactly one face."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return edges[counts == 1]


def boundary_loop_count(faces: np.ndarray, n_vertices: int) -> int:
    """Number of boundary loops; asserts every boundary vertex has exactly two boundary edges."""
    b = boundary_edges(faces)
    if len(b) == 0:
        return 0
    degree = np.bincount(b.ravel(), minlength=n_vertices)
    assert set(np.unique(degree[degree > 0]).tolist()) == {2}, "boundary is not a set of simple loops"
    g = sp.coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n_vertices, n_vertices))
    _, label = connected_components(g, directed=False)
    return len(np.unique(label[np.unique(b)]))


def boundary_length(verts: np.ndarray, faces: np.ndarray) -> float:
    b = boundary_edges(faces)
    return float(np.linalg.norm(verts[b[:, 0]] - verts[b[:, 1]], axis=1).sum())


def check_frames(anim: Animation) -> list[int]:
    return sorted({0, anim.n_frames - 1})


# ---------------------------------------------------------------- lossless track

@pytest.mark.parametrize("size", [65, 129])
@pytest.mark.parametrize("name", SAMPLES)
def test_codes_are_bit_exact(packed, name, size):
    """The decoded track holds exactly quantize(S @ positions[t]) for every frame."""
    case = packed(name, size)
    anim, sb, n = case.anim, case.sideband, size
    q = sb.quantization
    lo, hi = np.array(q.bbox_min), np.array(q.bbox_max)
    # the stored box is the sequence's own box (so no code saturates and none is wasted)
    flat = anim.positions.reshape(-1, 3)
    np.testing.assert_array_equal(lo, flat.min(axis=0))
    np.testing.assert_array_equal(hi, flat.max(axis=0))
    s = sampling_matrix(case.chart, anim.n_vertices, n)
    codes = raw_codes(case.path, sb)
    assert len(codes) == anim.n_frames
    for t in range(anim.n_frames):
        expected = my_quantize((s @ anim.positions[t]).reshape(n, n, 3), lo, hi, q.bits)
        assert codes[t].dtype == np.uint16 and codes[t].shape == (n, n, 3)
        assert np.array_equal(codes[t], expected), f"frame {t} differs"
    # the codes use the whole 16-bit range over the sequence, per axis
    stacked = np.stack(codes).reshape(-1, 3)
    assert (stacked.max(axis=0) > 0.99 * 65535).all() and (stacked.min(axis=0) < 0.01 * 65535).all()


def test_quantize_channel_gives_quantize_codes_and_sequence_codes_the_frames_codes():
    from geovideo_bridge.forked import Pool, shared_zeros
    from geovideo_bridge.gim.quantize import quantize, quantize_channel
    from geovideo_bridge.pipeline.pack import sequence_codes

    rng = np.random.default_rng(3)
    lo, hi = np.array([-1.0, 2.0, 5.0]), np.array([1.0, 3.5, 5.0])  # a flat z: every code 0
    image = rng.uniform(-1.2, 4.0, (9, 9, 3))  # some outside the box: clipped
    want = quantize(image, lo, hi, 16)
    for c in range(3):
        got = quantize_channel(image[..., c].copy(), c, lo, hi, 16)
        assert got.dtype == np.float64 and np.array_equal(got.astype(np.uint16), want[..., c])
    positions = rng.uniform(-1, 1, (11, 40, 3))  # runs of 8 frames and a last of 3
    s = sp.random(81, 40, density=0.1, random_state=4, format="csr")
    codes = sequence_codes(s, positions, 9, lo, hi, 16)
    for t in range(11):
        assert np.array_equal(codes[t], quantize((s @ positions[t]).reshape(9, 9, 3), lo, hi, 16))
    out = shared_zeros(codes.shape, np.uint16)
    with Pool(sampling=s, positions=positions, out=out) as pool:  # on a pool's child (by name) and here
        assert sequence_codes(s, positions, 9, lo, hi, 16, out, pool) is out and np.array_equal(out, codes)


@pytest.mark.parametrize("name", SAMPLES)
def test_unpacked_positions_are_dequantized_samples(packed, name):
    """unpack() gives S @ positions[t] at each vertex's pixel, to within half a quantization step."""
    case = packed(name, 129)
    anim, sb = case.anim, case.sideband
    q = sb.quantization
    half_step = 0.5 * (np.array(q.bbox_max) - np.array(q.bbox_min)) / (2 ** q.bits - 1)
    s = sampling_matrix(case.chart, anim.n_vertices, case.size)
    dec = unpack(case.path)
    assert dec.positions.shape == (anim.n_frames, len(dec.grid.vertex_pixels), 3)
    assert dec.fps == anim.fps
    for t in range(anim.n_frames):
        exact = (s @ anim.positions[t])[dec.grid.vertex_pixels]
        err = np.abs(dec.positions[t] - exact).max(axis=0)
        assert (err <= half_step * (1 + 1e-9) + 1e-12).all(), (t, err, half_step)


def test_packed_file_does_not_depend_on_the_clock(tmp_path, sample_anims, monkeypatch):
    """Same input -> byte-identical .mkv, however long charting took (clock faked: deterministic)."""
    import time

    anim = sample_anims["torus"]
    real = time.perf_counter
    outputs = []
    for speed, name in ((1.0, "a.mkv"), (1000.0, "b.mkv")):
        start = real()
        monkeypatch.setattr(time, "perf_counter", lambda s=speed, t0=start: t0 + s * (real() - t0) + s)
        outputs.append(pack(anim, tmp_path / name, size=65).path.read_bytes())
        monkeypatch.setattr(time, "perf_counter", real)
    assert outputs[0] == outputs[1]


# ---------------------------------------------------------------- reconstructed topology

@pytest.mark.parametrize("name", ["sphere", "torus"])
def test_closed_inputs_unpack_watertight(packed, name):
    case = packed(name, 129)
    dec = unpack(case.path)
    for t in check_frames(case.anim):
        m = trimesh.Trimesh(dec.positions[t], dec.grid.faces, process=False)
        assert m.is_watertight, f"frame {t}: {len(boundary_edges(dec.grid.faces))} open edges"
        assert m.is_winding_consistent
        assert m.euler_number == CLOSED[name]
        # faces keep the input's outward orientation, and enclose about the same volume
        orig = trimesh.Trimesh(case.anim.positions[t], case.anim.faces, process=False)
        assert orig.volume > 0
        assert m.volume == pytest.approx(orig.volume, rel=0.01)


def test_sheet_keeps_one_boundary_loop(packed):
    case = packed("sheet", 129)
    dec = unpack(case.path)
    n_out = dec.positions.shape[1]
    assert boundary_loop_count(dec.grid.faces, n_out) == 1
    assert boundary_loop_count(case.anim.faces, case.anim.n_vertices) == 1  # the input, for reference
    for t in check_frames(case.anim):
        m = trimesh.Trimesh(dec.positions[t], dec.grid.faces, process=False)
        assert m.is_winding_consistent and m.euler_number == 1  # a disk
        # the loop is the sheet's rim: about the same length as the input's boundary
        assert boundary_length(dec.positions[t], dec.grid.faces) == pytest.approx(
            boundary_length(case.anim.positions[t], case.anim.faces), rel=0.01)


def sphere_with_two_tiny_holes() -> Animation:
    """An icosphere (162 vertices) with two opposite faces removed and shrunk to 5 %: 2 boundary loops."""
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices, np.float64).copy(), np.asarray(m.faces, np.int64)
    c = v[f].mean(axis=1)
    holes = [0, int(np.argmin(c @ c[0]))]
    for h in holes:
        centre = v[f[h]].mean(axis=0)
        v[f[h]] = centre + 0.05 * (v[f[h]] - centre)
    keep = np.ones(len(f), bool)
    keep[holes] = False
    return Animation(f[keep], np.stack([v, v * [1.1, 1.0, 0.9]]), 30.0, "sample:holes")




@pytest.mark.parametrize("size", [65, 129])
def test_small_holes_stay_open(tmp_path, size):
    anim = sphere_with_two_tiny_holes()
    assert boundary_loop_count(anim.faces, anim.n_vertices) == 2
    dec = unpack(pack(anim, tmp_path / "holes.mkv", size=size).path)
    assert boundary_loop_count(dec.grid.faces, dec.positions.shape[1]) == 2


@pytest.mark.parametrize("flip", [False, True], ids=["as-is", "flipped"])
def test_orientation_follows_input(tmp_path, sample_anims, flip):
    """Reversing every input face reverses the output: normals keep the input's side."""
    anim = sample_anims["sphere"]
    if flip:
        anim = replace(anim, faces=np.ascontiguousarray(anim.faces[:, ::-1]))
    dec = unpack(pack(anim, tmp_path / "o.mkv", size=65).path)
    v_in = trimesh.Trimesh(anim.positions[0], anim.faces, process=False).volume
    v_out = trimesh.Trimesh(dec.positions[0], dec.grid.faces, process=False).volume
    assert np.sign(v_in) == np.sign(v_out) == (-1 if flip else 1)


# ---------------------------------------------------------------- reconstruction error

@pytest.mark.parametrize("name", SAMPLES)
def test_reconstruction_error_at_129(packed, name):
    case = packed(name, 129)
    dec = unpack(case.path)
    for t in check_frames(case.anim):
        e = surface_distance(case.anim.positions[t], case.anim.faces, dec.positions[t], dec.grid.faces,
                             samples=DIST_SAMPLES)
        assert 0 < e["rms_rel"] < RMS_REL_MAX_129, f"frame {t}: RMS {100 * e['rms_rel']:.3f}% of diagonal"


def test_error_shrinks_with_resolution(packed):
    """Four times the pixels, smaller error: the images really resample the surface."""
    errs = {}
    for size in (65, 129):
        case = packed("torus", size)
        dec = unpack(case.path)
        errs[size] = surface_distance(case.anim.positions[0], case.anim.faces, dec.positions[0],
                                      dec.grid.faces, samples=DIST_SAMPLES)["rms_rel"]
    assert errs[129] < 0.8 * errs[65], errs


@pytest.mark.parametrize("name", SAMPLES)
def test_vertex_order_does_not_matter(tmp_path, packed, name):
    """Shuffling the input vertices (faces remapped) gives an error of the same order of magnitude."""
    case = packed(name, 129)
    anim = case.anim
    perm = np.random.default_rng(7).permutation(anim.n_vertices)
    shuffled = Animation(faces=np.argsort(perm)[anim.faces], positions=anim.positions[:, perm], fps=anim.fps)
    errs = []
    for a, path in ((anim, case.path), (shuffled, pack(shuffled, tmp_path / "s.mkv", size=129).path)):
        dec = unpack(path)
        errs.append(surface_distance(a.positions[0], a.faces, dec.positions[0], dec.grid.faces,
                                     samples=DIST_SAMPLES)["rms_rel"])
    assert errs[1] < RMS_REL_MAX_129
    assert 1 / 3 < errs[1] / errs[0] < 3, errs


# ---------------------------------------------------------------- seams

@pytest.mark.parametrize("name", SAMPLES)
def test_seam_mates_identical_in_raw_codes(packed, name):
    case = packed(name, 129)
    sb = case.sideband
    groups, nodes = sb.seams.groups, cut_nodes(case.chart, sb.image.size)  # with their vertices
    assert [n["pixels"] for n in nodes] == [list(n.pixels) for n in sb.cut_nodes]
    if name == "sheet":  # already a disk: no cut, hence no seams, one node where the loop starts
        assert groups == () and case.chart.info["cut_edges"] == 0
    else:
        assert len(groups) > 0 and case.chart.info["cut_edges"] > 0
    assert len(nodes) >= 1
    n = sb.image.size
    perimeter = {r * n + c for r in range(n) for c in range(n) if r in (0, n - 1) or c in (0, n - 1)}
    for t, codes in enumerate(raw_codes(case.path, sb)):
        flat = codes.reshape(-1, 3)
        for g in groups:
            assert set(g) <= perimeter
            assert (flat[list(g)] == flat[g[0]]).all(), f"frame {t}: seam group {g[:4]}... differs"
        for node in nodes:
            px = node["pixels"]
            assert (flat[px] == flat[px[0]]).all(), f"frame {t}: cut-node {node['vertex']} differs"
            # a cut-node's pixels hold that original vertex
            want = my_quantize(case.anim.positions[t, node["vertex"]], sb.quantization.bbox_min,
                               sb.quantization.bbox_max, sb.quantization.bits)
            assert (flat[px[0]] == want).all()


# ---------------------------------------------------------------- chart and sampling matrix

@pytest.mark.parametrize("size", [65, 129])
@pytest.mark.parametrize("name", SAMPLES)
def test_chart_and_sampling_matrix(packed, name, size):
    case = packed(name, size)
    chart, anim = case.chart, case.anim
    g = chart.grid
    assert (size - 1) % g == 0 and pixel_scale(chart, size) == (size - 1) // g
    uv, f = chart.uv, chart.faces
    assert np.isfinite(uv).all()
    assert uv.min() >= 0 and uv.max() <= g  # grid units: [0, G]^2, pixels = uv * (N - 1) / G
    p = uv[f]
    area = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                  - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    assert (area > 0).all(), f"{int((area <= 0).sum())} flipped chart triangles"
    assert area.sum() == pytest.approx(g ** 2, rel=1e-9)  # the chart tiles the square
    # the boundary loop lies on the square's perimeter
    lp = uv[chart.loop]
    on_side = np.isclose(lp, 0, atol=1e-9) | np.isclose(lp, g, atol=1e-9)
    assert on_side.any(axis=1).all()
    # lift rows are convex combinations of original vertices
    lift = chart.lift.tocsr()
    assert lift.shape[1] == anim.n_vertices
    assert lift.data.min() >= 0
    np.testing.assert_allclose(np.asarray(lift.sum(axis=1)).ravel(), 1.0, atol=1e-12)

    s = sampling_matrix(chart, anim.n_vertices, size)
    assert s.shape == (size * size, anim.n_vertices)
    per_row = np.diff(s.indptr)
    assert per_row.min() >= 1, "a pixel samples nothing"
    assert s.data.min() >= 0
    np.testing.assert_allclose(np.asarray(s.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    # barycentric weights over a triangle whose corners may be split vertices (2 originals each)
    assert per_row.max() <= 6
    # the square's corners are chart vertices, and a corner pixel samples exactly that vertex
    # (an original vertex, or a point split on an edge: lift's row of it)
    for cu, cv in ((0, 0), (g, 0), (g, g), (0, g)):
        at = np.flatnonzero(np.all(np.isclose(uv, [cu, cv], atol=1e-9), axis=1))
        assert len(at) == 1, f"corner ({cu}, {cv}) is not a chart vertex"
        pixel = (cv // g) * (size - 1) * size + (cu // g) * (size - 1)
        np.testing.assert_allclose(s.getrow(pixel).toarray(), lift.getrow(at[0]).toarray(), atol=1e-12)


def test_one_chart_serves_several_sizes(tmp_path, packed):
    """A chart on a G-unit boundary grid samples any N with N - 1 a multiple of G, seams aligned."""
    case = packed("torus", 65)
    chart, anim = case.chart, case.anim
    for size in (chart.grid + 1, 2 * chart.grid + 1):
        result = pack(anim, tmp_path / f"t{size}.mkv", size=size, chart=chart)
        sb = result.sideband
        assert sb.image.size == size
        flat = raw_codes(result.path, sb)[0].reshape(-1, 3)
        for grp in sb.seams.groups:
            assert (flat[list(grp)] == flat[grp[0]]).all()
        dec = unpack(result.path)
        assert trimesh.Trimesh(dec.positions[0], dec.grid.faces, process=False).is_watertight


# ---------------------------------------------------------------- sideband

@pytest.mark.parametrize("size", [65, 129])
@pytest.mark.parametrize("name", SAMPLES)
def test_sideband_matches_input_and_options(packed, name, size):
    case = packed(name, size)
    anim, sb = case.anim, case.sideband
    assert anim.fps != 30.0  # so the check below can tell the input's rate from the default
    stored = read_header(case.path)
    assert stored == sb and stored.version == read_sideband(case.path)["version"] == 2
    assert stored.frames == anim.n_frames
    assert stored.frame_types == "I" * anim.n_frames
    assert stored.mesh == Mesh(vertices=anim.n_vertices, faces=anim.n_faces)
    assert stored.mesh.stored_vertices == anim.n_vertices  # nothing welds yet
    assert stored.fps == anim.fps
    assert stored.image.size == size
    assert 2 ** stored.chart["lod_levels"] * case.chart.grid == size - 1
    assert stored.quantization.bits == load_preset("ffv1-lossless")["bits"] == 16
    assert stored.codec.name == "ffv1" and stored.codec.lossless is True
    assert stored.codec.preset == "ffv1-lossless"
    video = open_gvb(case.path).track.info()
    assert (video["width"], video["height"]) == (size, size)
    assert video["fps"] == pytest.approx(anim.fps)
    nbytes = case.path.stat().st_size
    assert case.result.bytes == nbytes
    assert case.result.bpv == pytest.approx(nbytes * 8 / (anim.n_vertices * anim.n_frames))


# ---------------------------------------------------------------- writing the result

@pytest.mark.parametrize("name", SAMPLES)
def test_npz_unpack_round_trip(tmp_path, packed, name):
    case = packed(name, 65)
    dec = unpack(case.path)
    g = dec.grid
    written = write_animation(tmp_path / "out.npz", g.faces, dec.positions, g.uv, g.faces_uv, "npz", dec.fps)
    assert written == [tmp_path / "out.npz"]
    back = load_animation(tmp_path / "out.npz")
    assert back.positions.shape == dec.positions.shape
    assert back.faces.shape == g.faces.shape and np.array_equal(back.faces, g.faces)
    assert back.fps == dec.fps == case.anim.fps
    np.testing.assert_allclose(back.positions, dec.positions, rtol=1e-6, atol=1e-6)  # stored as float32
