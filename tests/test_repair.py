"""The repair stage: weld split vertices, repair non-manifold connectivity, parts, automatic image size."""

from __future__ import annotations

import dataclasses
import sys

import igl
import numpy as np
import pytest
import trimesh

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.topology import check_chartable, edge_topology, euler_genus
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.repair import SIZES, choose_size, mesh_parts, prepare, repair_connectivity, weld
from geovideo_bridge.repair.weld import close_pairs, weld_clusters


def animate(vertices: np.ndarray, frames: int = 5) -> np.ndarray:
    """(T, V, 3): vertices (V, 3) rotated, scaled and moved a little more each frame."""
    out = []
    for t in range(frames):
        a = 0.3 * t
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(vertices @ rot.T * (1 + 0.1 * t) + [0.2 * t, 0, -0.1 * t])
    return np.stack(out)


def split_per_face(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(faces (F, 3), vertices (3F, 3)): every face with its own three vertices (a flat-shaded export)."""
    v = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].reshape(-1, 3)
    return np.arange(len(v)).reshape(-1, 3), v


def assert_manifold(faces: np.ndarray) -> None:
    """Every edge in at most two faces, every vertex one fan; each part passes the chart's checks."""
    assert edge_topology(faces).edge_faces.max() <= 2
    assert np.asarray(igl.is_vertex_manifold(faces), dtype=bool).all()
    parts = mesh_parts(faces, np.zeros((faces.max() + 1, 3)))
    for p in range(parts.count):
        check_chartable(faces[parts.labels == p], faces.max() + 1, "part")


def assert_round_trip(anim: Animation, prep) -> None:
    """The input's vertices and faces come back through the maps, exactly."""
    assert (prep.vertex_map >= 0).all()
    assert np.array_equal(prep.anim.positions[:, prep.vertex_map], anim.positions)
    inner = prep.anim.positions[:, prep.anim.faces]
    assert np.array_equal(inner, anim.positions[:, anim.faces[prep.face_map]])
    assert np.array_equal(prep.anim.positions, anim.positions[:, prep.source_vertex])


@pytest.mark.parametrize("mesh", [trimesh.creation.box(), trimesh.creation.icosphere(subdivisions=3)],
                         ids=["cube", "sphere"])
def test_split_mesh_welds_to_one_closed_genus0_piece(mesh):
    faces, v = split_per_face(mesh)
    anim = Animation(faces=faces, positions=animate(v))
    w = weld(anim)
    assert w.anim.n_vertices == len(mesh.vertices) and w.n_collapsed == 0
    assert w.source_to_welded.dtype == np.int32
    assert np.array_equal(w.anim.positions[:, w.source_to_welded], anim.positions)
    assert np.array_equal(w.anim.faces, w.source_to_welded[faces])
    assert euler_genus(w.anim.faces) == (0, 0)
    prep = prepare(anim)
    assert prep.log == [w.describe(), "1 part, closed"]
    assert prep.n_welded == len(mesh.vertices)
    assert_round_trip(anim, prep)
    check_chartable(prep.anim.faces, prep.anim.n_vertices, "welded")


def test_weld_keeps_corner_uvs_and_representative_colours():
    faces, v = split_per_face(trimesh.creation.box())
    uv = np.random.default_rng(1).random((len(v), 2))
    colors = np.random.default_rng(2).random((len(v), 3))
    anim = Animation(faces=faces, positions=animate(v), uv=uv, faces_uv=faces.copy(), colors=colors)
    prep = prepare(anim)
    assert prep.anim.uv is uv and np.array_equal(prep.anim.faces_uv, anim.faces_uv[prep.face_map])
    assert np.array_equal(prep.anim.colors, colors[prep.source_vertex])


def test_vertices_that_meet_only_in_frame_0_stay_apart():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [-1, 0, 0], [0, -1, 0]], dtype=float)
    positions = np.repeat(v[None], 4, axis=0)
    positions[1:, 3] += [0, 0, 0.5]  # vertex 3 leaves vertex 0 after frame 0
    anim = Animation(faces=np.array([[0, 1, 2], [3, 4, 5]]), positions=positions)
    assert weld(anim).anim.n_vertices == 6
    together = dataclasses.replace(anim, positions=np.repeat(v[None], 4, axis=0))
    assert weld(together).anim.n_vertices == 5


def test_weld_clusters_stay_within_tolerance_of_their_first_vertex():
    # a chain 0 - 1 - 2 with links of 0.6 tolerance: 0 and 2 are 1.2 apart, so 2 may not join 0
    x = np.array([0.0, 0.6, 1.2, 5.0])
    positions = np.stack([np.stack([x, np.zeros(4), np.zeros(4)], axis=1)] * 3)
    labels = weld_clusters(positions, 1.0)
    first = np.array([np.flatnonzero(labels == c)[0] for c in labels])
    assert np.abs(positions[:, first] - positions).max() <= 1.0
    assert labels[0] == labels[1] and labels[2] != labels[0] and len(set(labels)) == 3


def test_close_pairs_are_the_k_d_trees_with_or_without_the_shortcut(monkeypatch):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    tol = 1e-4
    far = rng.random((500, 3))
    far[::2, 0] = far[1::2, 0]  # x repeats (float32 data does), y and z far apart
    near = far.copy()
    near[7] = near[300] + [1.5e-4, 0, 0]  # within two tolerances: the tree runs, finds nothing here
    near[11] = near[400] + [0, 5e-5, 5e-5]  # a pair within tolerance
    near[12] = near[11] + [0, 0, 9.99e-5]  # and one chained to it
    for pts in (far, near, rng.random((300, 3)) * 0.02):
        got = close_pairs(pts, tol)
        want = cKDTree(pts).query_pairs(tol, output_type="ndarray")
        assert got.dtype == np.int64 and got.shape[1:] == (2,) and {tuple(p) for p in got} == {tuple(p) for p in want}
    assert {tuple(p) for p in close_pairs(near, tol)} == {(11, 400), (11, 12)}
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)  # the shortcut needs no k-d tree
    assert close_pairs(far, tol).shape == (0, 2)
    with pytest.raises(ImportError):
        close_pairs(near, tol)


def test_tolerance_is_relative_to_the_diagonal_and_reported():
    faces, v = split_per_face(trimesh.creation.box())
    positions = animate(v)
    positions[:, 1] += 1e-4  # one copy off by 1e-4: welded at 1e-3 of the diagonal, not at the default
    anim = Animation(faces=faces, positions=positions)
    loose = weld(anim, 1e-3)
    diag = np.linalg.norm(positions.reshape(-1, 3).max(0) - positions.reshape(-1, 3).min(0))
    assert loose.tolerance == pytest.approx(1e-3 * diag)
    assert loose.anim.n_vertices == 8 and weld(anim).anim.n_vertices == 9
    assert f"tolerance {loose.tolerance:.3g}" in loose.describe()
    assert prepare(anim, weld_tolerance=None).anim.n_vertices == len(v)  # no weld: 12 separate triangles


def two_cubes(shift) -> tuple[np.ndarray, np.ndarray]:
    """(faces, vertices) of two unit cubes, the second moved by shift, coinciding vertices merged."""
    b = trimesh.creation.box()
    m = trimesh.Trimesh(np.concatenate([b.vertices, b.vertices + shift]),
                        np.concatenate([b.faces, b.faces + 8]), process=True)
    return np.asarray(m.faces), np.asarray(m.vertices)


def test_bow_tie_vertex_is_split_per_fan():
    faces, v = two_cubes([1, 1, 1])  # the cubes touch at one corner
    assert len(v) == 15
    anim = Animation(faces=faces, positions=animate(v))
    prep = prepare(anim)
    assert prep.log[1:] == ["split 1 non-manifold vertices (several fans of faces) into 2", "2 parts: 2 closed"]
    assert prep.anim.n_vertices == 16 and prep.n_welded == 15
    assert_manifold(prep.anim.faces)
    assert_round_trip(anim, prep)


def cube_with_fin() -> tuple[np.ndarray, np.ndarray]:
    """(faces, vertices) of a unit cube with a triangle hanging off one of its edges."""
    b = trimesh.creation.box()
    e = edge_topology(b.faces).edges[0]
    v = np.concatenate([b.vertices, [b.vertices[e].mean(0) + [1, 0.5, 0.5]]])
    return np.concatenate([b.faces, [[e[0], e[1], 8]]]), v


@pytest.mark.parametrize("make, sheet_faces, n_closed", [(lambda: two_cubes([1, 1, 0]), 2, 2), (cube_with_fin, 1, 1)],
                         ids=["cubes-sharing-an-edge", "cube-with-fin"])
def test_non_manifold_edge_is_split_into_sheets(make, sheet_faces, n_closed):
    faces, v = make()
    anim = Animation(faces=faces, positions=animate(v))
    prep = prepare(anim)
    assert prep.log[1] == (f"split 1 non-manifold edges (3+ faces): {sheet_faces} faces moved into their own "
                           "sheets, 2 vertex copies")
    assert prep.anim.n_vertices == len(v) + 2
    assert_manifold(prep.anim.faces)
    assert_round_trip(anim, prep)
    assert prep.parts.count == 2 and prep.parts.closed.sum() == n_closed


def test_degenerate_and_duplicate_faces_are_dropped_and_counted():
    faces, v = trimesh.creation.box().faces, trimesh.creation.box().vertices
    extra = np.array([[0, 0, 1], [2, 3, 3], faces[0][::-1], faces[5][[1, 2, 0]]])
    anim = Animation(faces=np.concatenate([faces, extra]), positions=animate(v))
    prep = prepare(anim, weld_tolerance=None)
    assert prep.log == ["dropped 2 degenerate faces (a repeated vertex)",
                        "dropped 2 duplicate faces (the same three vertices)", "1 part, closed"]
    assert np.array_equal(prep.face_map, np.arange(12)) and np.array_equal(prep.anim.faces, faces)


def test_random_connectivity_always_comes_out_manifold():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(4, 9))
        faces = rng.integers(0, n, (int(rng.integers(2, 16)), 3))
        r = repair_connectivity(faces, n)
        if len(r.faces):
            assert_manifold_edges_and_vertices(r.faces)
            assert np.array_equal(r.source_vertex[r.faces], faces[r.kept_faces])
            assert np.array_equal(r.source_vertex[r.vertex_map[r.vertex_map >= 0]], np.flatnonzero(r.vertex_map >= 0))


def assert_manifold_edges_and_vertices(faces):
    assert edge_topology(faces).edge_faces.max() <= 2
    assert np.asarray(igl.is_vertex_manifold(faces), dtype=bool).all()


def test_extra_sheets_that_meet_again_are_cut_loose():
    # the edge 1-3 has three faces; the sheet's fans around 1 and 3 join the kept pair's again
    faces = np.array([[3, 1, 4], [3, 1, 5], [4, 5, 2], [5, 2, 1], [1, 5, 4]])
    r = repair_connectivity(faces, 6)
    assert r.counts["edges"] == 1 and r.counts["sheet_faces"] == 1
    assert_manifold_edges_and_vertices(r.faces)
    assert np.array_equal(r.source_vertex[r.faces], faces)


def test_what_cannot_be_coded_is_a_one_line_error():
    v = np.zeros((1, 3, 3))
    with pytest.raises(GvbError, match="mesh has no faces"):
        prepare(Animation(faces=np.zeros((0, 3), dtype=np.int64), positions=v, source="empty.npz"))
    bad = v.copy()
    bad[0, 1, 0] = np.nan
    with pytest.raises(GvbError, match="nan.npz: frame 0 has 1 vertex with NaN"):
        prepare(Animation(faces=np.array([[0, 1, 2]]), positions=bad, source="nan.npz"))
    with pytest.raises(GvbError, match="flat.npz: no faces left"):
        prepare(Animation(faces=np.array([[0, 1, 2]]), positions=v, source="flat.npz"))  # all collapse


def test_parts_sizes_areas_and_closure():
    box = trimesh.creation.box()
    sheet = np.array([[0, 1, 2]]) + 8
    faces = np.concatenate([box.faces, sheet])
    v = np.concatenate([box.vertices, [[5, 0, 0], [6, 0, 0], [5, 1, 0]]])
    parts = mesh_parts(faces, v)
    assert parts.count == 2 and parts.describe() == "2 parts: 1 closed, 1 open"
    assert parts.n_vertices.tolist() == [8, 3] and parts.n_faces.tolist() == [12, 1]
    assert parts.area == pytest.approx([6.0, 0.5]) and parts.closed.tolist() == [True, False]
    assert np.array_equal(parts.labels, [0] * 12 + [1])


def test_chosen_size_grows_with_the_vertex_count():
    counts = [10, 130, 482, 2904, 8431, 15_800, 30_000, 200_000]
    sizes = [choose_size(n)[0] for n in counts]
    assert all(s in SIZES for s in sizes) and sizes == sorted(sizes)
    assert sizes[0] == sizes[1] == 129 and sizes[-1] == 513
    assert choose_size(2904)[0] == 129 and choose_size(8431)[0] == 257
    assert choose_size(3029, n_parts=41)[0] >= choose_size(3029)[0]
    assert "8431 welded vertices" in choose_size(8431)[1]


GLTF_PARTS = {"RiggedFigure": (130, 1), "AnimatedMorphSphere": (482, 1), "MorphStressTest": (1224, 9)}


@pytest.mark.parametrize("name", sorted(GLTF_PARTS))
def test_real_gltf_welds_to_closed_parts(shared_data, name):
    anim = load_animation(shared_data / "gltf" / f"{name}.gltf")
    prep = prepare(anim)
    n_vertices, n_parts = GLTF_PARTS[name]
    assert prep.n_welded == n_vertices and prep.parts.count == n_parts and prep.parts.closed.all()
    assert len(prep.log) == 2  # welded, parts: nothing else needed repair
    assert np.abs(prep.anim.positions[:, prep.vertex_map] - anim.positions).max() <= prep.tolerance


def test_chicken_crossing_parts(shared_data):
    prep = prepare(load_animation(shared_data / "chickenCrossing.npz"))
    assert prep.n_welded == 3029  # two vertices of the 3030 coincide in every frame
    assert prep.parts.describe() == "41 parts: 26 closed, 15 open"


@pytest.mark.parametrize("name", ["RiggedFigure", "AnimatedMorphSphere"])
def test_welded_gltf_packs_losslessly(shared_data, tmp_path, name):
    prep = prepare(load_animation(shared_data / "gltf" / f"{name}.gltf"))
    anim = dataclasses.replace(prep.anim, positions=prep.anim.positions[:12])
    out = tmp_path / f"{name}.mkv"
    result = pack(anim, out, preset="ffv1-lossless", size=65, keep_connectivity=True)  # verified lossless
    assert result.sideband.image.size == 65
    d = unpack(out, original_connectivity=True)
    assert np.array_equal(d.faces, anim.faces) and d.positions.shape == anim.positions.shape
    diag = np.linalg.norm(np.ptp(anim.positions.reshape(-1, 3), axis=0))
    err = np.linalg.norm(d.positions - anim.positions, axis=2) / diag  # remeshing error at 65 x 65
    assert err.mean() < 0.01 and err.max() < 0.05
