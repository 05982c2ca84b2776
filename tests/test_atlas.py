"""The atlas: several parts' charts packed into one geometry image (gim/atlas.py)."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
import trimesh

from geovideo_bridge.chart.chart import ChartOptions, build_chart, pixel_scale
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim import atlas as at
from geovideo_bridge.gim.gridmesh import (atlas_grid_mesh, chart_labels, chart_mask, grid_mesh, level_rects,
                                           nearest_chart_pixel, packing_efficiency)
from geovideo_bridge.gim.original import sample, vertex_places
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.gim.seams import cut_nodes, seam_groups
from geovideo_bridge.repair import mesh_parts
from geovideo_bridge.samples import moving_parts

SIZE = 129


def cap(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """mesh without the faces above z = 0.5 of its radius: an open surface with one boundary loop."""
    keep = mesh.vertices[mesh.faces].mean(axis=1)[:, 2] < 0.5 * np.abs(mesh.vertices).max()
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=True)


def forty_parts() -> list[trimesh.Trimesh]:
    out = []
    for k in range(40):
        radius = 0.2 + 0.8 * ((k * 7) % 10) / 10
        if k % 5 == 4:
            out.append(cap(trimesh.creation.icosphere(subdivisions=2, radius=radius)))
        elif k % 5 == 3:
            out.append(trimesh.creation.torus(major_radius=radius, minor_radius=radius / 3, major_sections=12,
                                              minor_sections=6))
        else:
            out.append(trimesh.creation.icosphere(subdivisions=1 + k % 2, radius=radius))
    return out


@pytest.fixture(scope="module")
def built():
    """name -> (Animation, parts, Atlas) for two and forty parts."""
    cases = {"two": [trimesh.creation.icosphere(subdivisions=3, radius=1.0),
                     cap(trimesh.creation.icosphere(subdivisions=2, radius=0.3))],
             "forty": forty_parts()}
    out = {}
    for name, meshes in cases.items():
        anim = moving_parts(meshes)
        parts = mesh_parts(anim.faces, anim.positions[0])
        assert parts.count == len(meshes)
        out[name] = anim, parts, at.build_atlas(anim, parts.labels, SIZE)
    return out


CASES = ["two", "forty"]


@pytest.mark.parametrize("name", CASES)
def test_charts_are_aligned_and_never_overlap(built, name):
    anim, parts, atlas = built[name]
    rects, unit = atlas.rects, 1 << atlas.levels
    assert atlas.levels == 1  # 129: today's default, every chart keeps 5 pixels at level 1
    assert len(rects) == parts.count
    assert (rects[:, :2] % unit == 0).all() and ((rects[:, 2] - 1) % unit == 0).all()
    assert (rects[:, 2] >= 4 * unit + 1).all() and (rects[:, :2] + rects[:, 2:] <= SIZE).all()
    for (r0, c0, s0), (r1, c1, s1) in combinations(rects.tolist(), 2):
        gap = max(r1 - (r0 + s0), r0 - (r1 + s1), c1 - (c0 + s0), c0 - (c1 + s1))
        assert gap >= at.MIN_GUTTER, "two charts closer than the gutter"
    for c in atlas.charts:
        assert (c.side - 1) // c.chart.grid == unit
    assert 0.3 < packing_efficiency(SIZE, rects) <= 1


@pytest.mark.parametrize("name", CASES)
def test_gutter_pixels_copy_a_chart_pixel(built, name):
    anim, _, atlas = built[name]
    s = at.atlas_sampling_matrix(atlas, anim.n_vertices)
    mask = chart_mask(SIZE, atlas.rects).ravel()
    assert not mask.all()
    nearest = nearest_chart_pixel(SIZE, atlas.rects)
    assert mask[nearest].all() and (nearest[mask] == np.flatnonzero(mask)).all()
    gutter = np.flatnonzero(~mask)
    assert (s[gutter] != s[nearest[gutter]]).nnz == 0
    assert np.allclose(np.asarray(s.sum(axis=1)).ravel(), 1)  # every pixel, gutter too, is a surface point


@pytest.mark.parametrize("name", CASES)
def test_every_vertex_is_read_back_near_itself(built, name):
    anim, _, atlas = built[name]
    image = (at.atlas_sampling_matrix(atlas, anim.n_vertices) @ anim.positions[2]).reshape(SIZE, SIZE, 3)
    got = sample(image, at.atlas_vertex_places(atlas, anim.n_vertices))
    assert np.abs(got - anim.positions[2]).max() < 0.5  # parts lie 3 units apart: a wrong place is far off
    for c in atlas.charts:  # what the part's own geometry image of its side gives
        n = len(c.vertices)
        own = (sampling_matrix(c.chart, n, c.side) @ anim.positions[2, c.vertices]).reshape(c.side, c.side, 3)
        assert np.allclose(got[c.vertices], sample(own, vertex_places(c.chart, n, c.side)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", CASES)
def test_seams_stay_in_their_chart_and_closed_parts_are_watertight_at_every_level(built, name):
    anim, parts, atlas = built[name]
    groups = at.atlas_seam_groups(atlas)
    labels = chart_labels(SIZE, atlas.rects).ravel()
    for g in groups:
        assert len(set(labels[g].tolist())) == 1 and labels[g[0]] >= 0
    nodes = at.atlas_cut_nodes(atlas)
    assert len({n["vertex"] for n in nodes}) == len(nodes)
    assert all(labels[n["pixels"]].min() >= 0 for n in nodes)
    first_faces = [int(np.flatnonzero(np.isin(anim.faces[:, 0], c.vertices))[0]) for c in atlas.charts]
    assert parts.labels[first_faces].tolist() == list(range(parts.count))  # charts in part order
    for level in range(atlas.levels + 1):
        step = 1 << level
        assert all(np.divmod(p, SIZE)[0] % step == 0 and p % SIZE % step == 0
                   for n in nodes for p in n["pixels"])
        mesh = atlas_grid_mesh(SIZE, atlas.rects, groups, step)
        face_chart = labels[mesh.vertex_pixels[mesh.faces[:, 0]]]
        assert (labels[mesh.vertex_pixels] >= 0).all()
        for k in range(parts.count):
            faces = mesh.faces[face_chart == k]
            assert (labels[mesh.vertex_pixels[faces]] == k).all()
            edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
            _, counts = np.unique(edges, axis=0, return_counts=True)
            if parts.closed[k]:
                assert (counts == 2).all(), f"part {k} has a crack at level {level}"
            else:
                assert (counts <= 2).all() and (counts == 1).any()


@pytest.mark.parametrize("name", CASES)
def test_level_rects_are_the_decimated_charts(built, name):
    _, _, atlas = built[name]
    for level in range(atlas.levels + 1):
        small = level_rects(atlas.rects, level)
        n = (SIZE - 1) // (1 << level) + 1
        mask = chart_mask(SIZE, atlas.rects)[::1 << level, ::1 << level]
        assert np.array_equal(chart_mask(n, small), mask)
        assert (small[:, 2] >= at.MIN_COARSE_SIDE).all()


def test_sideband_description(built):
    _, _, atlas = built["two"]
    side = at.atlas_sideband(atlas)
    assert side["levels"] == atlas.levels
    assert [[c["row"], c["col"], c["side"]] for c in side["charts"]] == atlas.rects.tolist()


@pytest.mark.parametrize("source", ["sphere", "horse"])
def test_single_part_gives_todays_result_bit_for_bit(source, request):
    if source == "sphere":
        anim = load_animation("samples/sphere.npz")
    else:
        shared = request.getfixturevalue("shared_data")
        anim = load_animation(str(shared / "horse-gallop" / "000[1-4].obj"))
    size = 65
    atlas = at.build_atlas(anim, np.zeros(anim.n_faces, dtype=np.int64), size)
    assert len(atlas.charts) == 1 and atlas.rects.tolist() == [[0, 0, size]]
    chart = atlas.charts[0].chart
    if source == "sphere":  # the chart itself is today's (cheap enough to build twice here)
        today = build_chart(anim, chart_grid(size), ChartOptions(), max_grid=size - 1)
        assert np.array_equal(today.uv, chart.uv) and np.array_equal(today.faces, chart.faces)
        assert today.info == chart.info
    assert atlas.levels == int(np.log2(pixel_scale(chart, size)))
    ours, theirs = at.atlas_sampling_matrix(atlas, anim.n_vertices), sampling_matrix(chart, anim.n_vertices, size)
    for attr in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(ours, attr), getattr(theirs, attr))
    groups = seam_groups(chart, size)
    assert at.atlas_seam_groups(atlas) == groups
    assert at.atlas_cut_nodes(atlas) == cut_nodes(chart, size)
    assert np.array_equal(at.atlas_vertex_places(atlas, anim.n_vertices), vertex_places(chart, anim.n_vertices, size))
    for level in range(atlas.levels + 1):
        a, b = atlas_grid_mesh(size, atlas.rects, groups, 1 << level), grid_mesh(size, groups, 1 << level)
        for attr in ("vertex_pixels", "faces", "uv", "faces_uv"):
            assert np.array_equal(getattr(a, attr), getattr(b, attr))
    assert packing_efficiency(size, atlas.rects) == 1.0


def test_pack_squares():
    rng = np.random.default_rng(3)
    sides = rng.integers(1, 9, 30)
    placed = at.pack_squares(sides, 40)
    assert placed is not None
    grid = np.zeros((40, 40), dtype=int)
    for (r, c), s in zip(placed, sides):
        grid[r:r + s, c:c + s] += 1
    assert grid.max() == 1
    assert at.pack_squares(np.array([3, 3]), 5) is None
    assert at.pack_squares(np.array([4]), 4).tolist() == [[0, 0]]


def test_fewer_levels_when_the_charts_need_it_and_an_error_when_nothing_fits(built):
    anim, parts, _ = built["forty"]
    weights, min_grids = np.ones(40), np.full(40, 4)
    assert at.fit_grids(weights, min_grids, 65, 1) is None  # 40 charts of 9 pixels + gutter do not fit 65
    assert at.fit_grids(weights, min_grids, 65, 0) is not None
    with pytest.raises(GvbError, match="40 parts do not fit"):
        at.build_atlas(anim, parts.labels, 33, ChartOptions(cut="minimal", rotations=1, iterations=1))


def test_gap_leaves_two_gutter_pixels():
    for levels in range(5):
        g = at.gap_units(levels)
        assert g * (1 << levels) - 1 >= at.MIN_GUTTER and (g - 1) * (1 << levels) - 1 < at.MIN_GUTTER
