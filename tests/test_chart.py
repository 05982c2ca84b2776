"""Chart stage: stretch metric, cut growth (single-frame and global), stretch minimization, LOD boundary."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.boundary import Segment, allocate_lengths, keep_loops_open
from geovideo_bridge.chart.chart import (AUTO_STRETCH_RATIO, ChartOptions, build_chart, frames_stretch_ratio,
                                         stretch_summary)
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.chart.cut import grow_cut, initial_cut
from geovideo_bridge.chart.floater import mean_value_weights, solve_fixed_boundary
from geovideo_bridge.chart.stretch import face_stretch, mean_l2_stretch, signed_areas
from geovideo_bridge.chart.stretch_param import stretch_minimize
from geovideo_bridge.chart.topology import check_chartable, edge_topology
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim.gridmesh import grid_mesh
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.gim.seams import cut_nodes, seam_groups


def sphere_with_fingers(frames: int = 4, tips: tuple = ((0, 0, 1),), grow_at: tuple = (None,)) -> Animation:
    """A sphere with long thin protrusions toward each tip; grow_at[k] = (first, last) frame range in
    which finger k is out (None: always out). (T, 642, 3)."""
    base = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(base.vertices, dtype=np.float64)
    out = []
    for t in range(frames):
        p = v.copy()
        for tip, when in zip(tips, grow_at):
            on = when is None or when[0] <= t <= when[1]
            if on:
                d = np.asarray(tip, dtype=np.float64)
                w = np.exp(-30 * np.sum((v - d) ** 2, axis=1))
                p += 2.5 * w[:, None] * d
        out.append(p)
    return Animation(np.asarray(base.faces, dtype=np.int64), np.stack(out), 30.0, "sample:fingers")


def test_stretch_of_an_isometric_flattening_is_one():
    """A planar patch mapped to its own coordinates (rotated) is an isometry: every stretch is 1."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (60, 2))
    tri = trimesh.Trimesh(np.c_[pts, np.zeros(60)], np.asarray(
        __import__("scipy.spatial", fromlist=["Delaunay"]).Delaunay(pts).simplices), process=False)
    faces = np.asarray(tri.faces)
    faces = np.where((signed_areas(pts, faces) > 0)[:, None], faces, faces[:, ::-1])
    angle = 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    verts = np.c_[pts @ rot.T, np.full(60, 2.0)]  # rotated, lifted: still an isometry
    l2, linf, _ = face_stretch(pts, verts, faces)
    assert np.allclose(l2, 1.0) and np.allclose(linf, 1.0)
    assert mean_l2_stretch(pts, verts, faces) == pytest.approx(1.0)
    # a uniform scale is still 1 after normalization; an anisotropic one is not
    assert mean_l2_stretch(pts * 3.0, verts, faces) == pytest.approx(1.0)
    assert mean_l2_stretch(pts * [1.0, 3.0], verts, faces) > 1.1


def test_cut_growth_stops_and_never_worsens_the_minimal_cut():
    anim = sphere_with_fingers()
    faces = check_chartable(anim.faces, anim.n_vertices, anim.source)
    topo = edge_topology(faces)
    cut = initial_cut(faces, topo, anim.positions[0], anim.source)
    assert cut.sum() == 2  # a closed genus-0 surface starts from two edges
    lengths = np.linalg.norm(anim.positions[0][topo.edges[:, 0]] - anim.positions[0][topo.edges[:, 1]], axis=1)
    grown = grow_cut(faces, topo, cut, anim.positions[:1], lengths, anim.source, max_steps=30)
    assert grown.steps >= 1, "the finger must attract a cut"
    assert grown.steps < 30, "growth must stop by itself"
    assert min(grown.history) == grown.history[-1] <= grown.history[0]
    assert all(b < a for a, b in zip(grown.history, grown.history[1:]))
    assert grown.cut[cut].all(), "growth only adds edges"


def test_stretch_minimized_map_beats_floater_without_flips():
    anim = sphere_with_fingers()
    floater = build_chart(anim, 64, ChartOptions(param="floater", rotations=1))
    stretch = build_chart(anim, 64, ChartOptions(param="stretch", rotations=1))
    assert (signed_areas(stretch.uv, stretch.faces) > 0).all()
    assert stretch.info["mean_l2_stretch"] < 0.8 * floater.info["mean_l2_stretch"]
    # same cut and boundary: only the interior differs
    assert np.array_equal(floater.loop, stretch.loop)
    assert np.allclose(floater.uv[floater.loop], stretch.uv[stretch.loop])


def test_reweighting_keeps_the_best_iterate():
    anim = sphere_with_fingers()
    chart = build_chart(anim, 64, ChartOptions(param="floater"))
    verts = chart.lift @ anim.positions[0]
    w = mean_value_weights(verts, chart.faces)
    uv, history = stretch_minimize(verts, chart.faces, w, chart.loop, chart.uv[chart.loop], iterations=6)
    assert history[0] == pytest.approx(mean_l2_stretch(solve_fixed_boundary(w, chart.loop, chart.uv[chart.loop]),
                                                        verts, chart.faces))
    assert mean_l2_stretch(uv, verts, chart.faces) == pytest.approx(min(history))


def test_global_cut_reaches_features_that_appear_in_later_frames():
    """Paper section 4.1 / Figure 11: a finger out only in the second half of the sequence is
    missed by a cut grown on frame 0, but the global cut relieves it."""
    anim = sphere_with_fingers(frames=8, tips=((0, 0, 1), (1, 0, 0)), grow_at=(None, (4, 7)))
    frame0 = build_chart(anim, 64, ChartOptions(cut="frame", cut_frame=0, param="floater"))
    glob = build_chart(anim, 64, ChartOptions(cut="global", cut_frames=8, param="floater"))
    late = anim.positions[4:]
    s_frame0 = np.mean([x["mean_l2_stretch"] for x in stretch_summary(frame0, late)])
    s_global = np.mean([x["mean_l2_stretch"] for x in stretch_summary(glob, late)])
    assert glob.info["cut_frames"] == list(range(8))
    assert s_global < s_frame0
    # the mechanism: only the global cut runs out along the late finger (toward +x)
    finger = np.exp(-30 * np.sum((anim.positions[0] - [1, 0, 0]) ** 2, axis=1))

    def reach(chart):
        on_cut = np.concatenate([s.vertices for s in chart.segments])
        return finger[on_cut].max()

    assert reach(glob) > 0.5 > reach(frame0)


def test_boundary_rotation_search_never_hurts():
    """Shifting the boundary along the perimeter moves the corners; the search keeps shift 0 as a candidate."""
    anim = sphere_with_fingers(frames=8, tips=((0, 0, 1), (1, 0, 0)), grow_at=(None, (4, 7)))
    plain = build_chart(anim, 64, ChartOptions(rotations=1))
    searched = build_chart(anim, 64, ChartOptions(rotations=8))
    assert searched.info["boundary_rotation"] % 8 == 0
    assert searched.info["mean_l2_stretch"] <= plain.info["mean_l2_stretch"] * 1.02


@pytest.mark.parametrize("size,levels", [(129, 1), (257, 2), (257, 3)])
def test_cut_nodes_and_corners_on_the_coarse_grid(size, levels):
    anim = sphere_with_fingers(tips=((0, 0, 1), (1, 0, 0), (0, 1, 0)), grow_at=(None, None, None))
    chart = build_chart(anim, chart_grid(size, levels), ChartOptions(cut="frame"))
    step = 2 ** levels
    assert chart.grid == (size - 1) // step
    for node in cut_nodes(chart, size):
        for p in node["pixels"]:
            r, c = divmod(p, size)
            assert r % step == 0 and c % step == 0, f"cut-node {node['vertex']} at ({r}, {c})"
    corners = np.array([[0, 0], [chart.grid, 0], [chart.grid, chart.grid], [0, chart.grid]], dtype=float)
    for corner in corners:  # each corner of the square is a chart vertex
        assert np.min(np.abs(chart.uv - corner).sum(axis=1)) < 1e-9


@pytest.mark.parametrize("name", ["sphere", "torus"])
def test_decimated_levels_keep_seams_closed(sample_anims, name):
    anim = sample_anims[name]
    size, levels = 129, 1
    chart = build_chart(anim, chart_grid(size, levels), ChartOptions())
    s = sampling_matrix(chart, anim.n_vertices, size)
    image = s @ anim.positions[2]
    groups = seam_groups(chart, size)
    for step in (1, 2):
        g = grid_mesh(size, groups, step=step)
        m = trimesh.Trimesh(image[g.vertex_pixels], g.faces, process=False)
        assert m.is_watertight, f"step {step}: cracks along the seams"
        assert m.euler_number == (2 if name == "sphere" else 0)


def test_explicit_levels_that_do_not_fit_name_the_size():
    """Many cut segments on a tiny perimeter: a clear error naming a size that works."""
    anim = sphere_with_fingers(tips=((0, 0, 1), (1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0), (0, 0, -1)),
                               grow_at=(None,) * 6)
    with pytest.raises(GvbError, match=r"use --size \d+ or larger"):
        build_chart(anim, 2, ChartOptions(cut="frame"))


def test_small_loops_get_three_units():
    def seg(verts, kind, mate=-1, length=1.0):
        v = np.asarray(verts)
        return Segment(loop_start=0, n_edges=len(v) - 1, vertices=v, t=np.linspace(0, 1, len(v)), kind=kind,
                       mate=mate, length3d=length)

    # a long cut a->b, a tiny hole at b (one border segment b->b), the cut back b->a
    segments = [seg([0, 1, 2], "cut", mate=2, length=50.0), seg([2, 7, 8, 2], "border", length=0.01),
                seg([2, 1, 0], "cut", mate=0, length=50.0)]
    keep_loops_open(segments, {2: 0, 7: 0, 8: 0})
    units = allocate_lengths(segments, 16)
    assert units[1] >= 3 and units[0] == units[2] and sum(units) == 16


def test_stretch_into_several_frames_is_the_frames_mean_metric():
    """face_stretch of the K frames side by side (scaled by 1/sqrt(K)) gives l2^2 = the frames' mean l2^2."""
    from geovideo_bridge.chart.chart import param_signal
    from geovideo_bridge.chart.stretch import triangle_areas

    anim = sphere_with_fingers(frames=4, grow_at=((2, 3),))
    chart = build_chart(anim, 32)
    frames = np.arange(4)
    signal = param_signal(chart.lift, anim.positions, frames)
    assert signal.shape == (chart.lift.shape[0], 12)
    each = np.stack([face_stretch(chart.uv, chart.lift @ anim.positions[f], chart.faces)[0] for f in frames])
    joint = face_stretch(chart.uv, signal, chart.faces)[0]
    assert np.allclose(joint ** 2, (each ** 2).mean(axis=0))
    e1, e2 = np.random.default_rng(0).normal(size=(2, 50, 3))
    assert np.allclose(triangle_areas(np.concatenate([e1, 0 * e1], 1), np.concatenate([e2, 0 * e2], 1)),
                       triangle_areas(e1, e2))


def test_param_frames_lowers_the_worst_frames_stretch():
    """A finger that is out only in the later frames: frame 0's map stretches it badly; judging the map on
    all frames lowers the worst frame's stretch. One frame (the default) is today's map, bit for bit."""
    anim = sphere_with_fingers(frames=4, grow_at=((2, 3),))
    one = build_chart(anim, 32, ChartOptions(param_frames=1))
    worst = {k: max(s["mean_l2_stretch"] for s in stretch_summary(build_chart(anim, 32, ChartOptions(param_frames=k)),
                                                                   anim.positions)) for k in (1, 4)}
    assert worst[4] < 0.9 * worst[1]
    assert "param_frames" not in one.info
    assert build_chart(anim, 32, ChartOptions(param_frames=4)).info["param_frames"] == [0, 1, 2, 3]
    verts = one.lift @ anim.positions[0]  # today's algorithm, called directly on frame 0
    uv, _ = stretch_minimize(verts, one.faces, mean_value_weights(verts, one.faces), one.loop, one.uv[one.loop])
    assert np.array_equal(uv, one.uv)
    with pytest.raises(GvbError, match="--param-frames"):
        build_chart(anim, 32, ChartOptions(param_frames=0))


def growing_cap(frames: int = 4, amp: float = 16.0) -> Animation:
    """A sphere whose cap above z = 0.3 stretches to 1 + amp times its height by the last frame
    (thinning to keep its volume): frame 0's map stretches the last frames over 3x. (T, 642, 3)."""
    base = trimesh.creation.icosphere(subdivisions=3)
    out = []
    for t in range(frames):
        v, s = base.vertices.copy(), 1 + amp * t / (frames - 1)
        cap = v[:, 2] > 0.3
        v[cap, 2] = 0.3 + (v[cap, 2] - 0.3) * s
        v[cap, :2] /= np.sqrt(s)
        out.append(v)
    return Animation(positions=np.array(out), faces=base.faces.astype(np.int32), fps=24.0)


def test_param_frames_auto_judges_several_frames_only_when_one_frame_stretches_the_others():
    strong, mild = growing_cap(), sphere_with_fingers(frames=4, grow_at=((2, 3),))
    one = build_chart(strong, 32, ChartOptions(param_frames=1))
    assert frames_stretch_ratio(one, strong, ChartOptions()) > AUTO_STRETCH_RATIO
    auto = build_chart(strong, 32)
    assert auto.info["param_frames"] == [0, 1, 2, 3] and "stretched a frame" in auto.info["param_frames_why"]
    worst = [max(s["mean_l2_stretch"] for s in stretch_summary(c, strong.positions)) for c in (one, auto)]
    assert worst[1] < 0.8 * worst[0]
    # below the ratio: the one-frame map, bit for bit, and nothing added to the chart info
    plain, auto = build_chart(mild, 32, ChartOptions(param_frames=1)), build_chart(mild, 32)
    assert frames_stretch_ratio(plain, mild, ChartOptions()) < AUTO_STRETCH_RATIO
    assert np.array_equal(plain.uv, auto.uv) and plain.info == auto.info
