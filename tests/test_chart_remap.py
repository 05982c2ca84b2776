"""Saved charts serve pack whether they were made with or without weld (issue 12): a chart whose
mesh has the prepared input's faces up to vertex order is renumbered onto it (repair/remap.py); a
chart of another mesh is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.errors import GvbError
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.repair import prepare
from geovideo_bridge.repair.remap import vertex_remap
from geovideo_bridge.samples import deforming_sphere

from conftest import one_line_cli_error
from geovideo_bridge.cli import main

SIZE = 33
FAST = ChartOptions(iterations=2, rotations=1)


def pinched_sphere(frames: int = 3) -> Animation:
    """An icosphere whose poles are pushed through to meet at the centre in every frame: the weld
    merges them into one vertex with two fans, and the repair splits it back (as pcow's weld does),
    so the prepared mesh has the input's faces with its vertices renumbered."""
    m = trimesh.creation.icosphere(2)
    v = np.asarray(m.vertices, np.float64)
    v[:, 2] -= np.sign(v[:, 2]) * v[:, 2].max()
    return Animation(faces=np.asarray(m.faces, np.int64),
                     positions=np.stack([v * (1 + 0.1 * t) + [0.05 * t, 0, 0] for t in range(frames)]))


def test_the_weld_renumbers_the_pinched_sphere():
    anim = pinched_sphere()
    prep = prepare(anim)
    assert prep.anim.n_vertices == anim.n_vertices and not np.array_equal(prep.vertex_map, np.arange(anim.n_vertices))
    remap = vertex_remap(anim.faces, np.arange(anim.n_faces), anim.n_vertices, prep.anim.faces, prep.face_map,
                         prep.anim.n_vertices)
    assert remap is not None and np.array_equal(prep.anim.faces, remap[anim.faces[prep.face_map]])
    assert np.allclose(prep.anim.positions[:, remap], anim.positions, atol=1e-5)


def test_a_mesh_that_is_not_a_renumbering_gets_no_remap():
    anim = deforming_sphere(frames=2)
    faces = anim.faces.copy()
    faces[0] = faces[0, ::-1]  # one face turned over
    ident = np.arange(anim.n_faces)
    assert vertex_remap(anim.faces, ident, anim.n_vertices, faces, ident, anim.n_vertices) is None
    assert vertex_remap(anim.faces, ident, anim.n_vertices, anim.faces[1:], ident[1:], anim.n_vertices) is None


def test_a_chart_of_the_inputs_own_vertices_packs_with_the_weld(tmp_path):
    anim = pinched_sphere()
    chart = build_chart(anim, chart_grid(SIZE), FAST, max_grid=SIZE - 1)
    welded, plain = tmp_path / "welded.mkv", tmp_path / "plain.mkv"
    pack(anim, welded, size=SIZE, chart=chart)
    pack(anim, plain, size=SIZE, chart=chart, weld_tolerance=None)
    a, b = unpack(welded), unpack(plain)
    assert a.sideband.mesh.vertices == anim.n_vertices - 1 and b.sideband.mesh.vertices == anim.n_vertices
    assert np.abs(a.positions - b.positions).max() < 1e-4  # the same chart, the same images


@pytest.mark.parametrize("chart_weld, pack_weld", [(["--no-weld"], []), ([], ["--no-weld"])])
def test_chart_files_made_with_or_without_weld_serve_both(tmp_path, chart_weld, pack_weld):
    anim = pinched_sphere()
    src = tmp_path / "pinched.npz"
    np.savez(src, positions=anim.positions, faces=anim.faces, fps=np.float64(30))
    chart = tmp_path / "c.npz"
    assert main(["chart", str(src), "-o", str(chart), "--size", str(SIZE), "-q", *chart_weld]) == 0
    out = tmp_path / "p.mkv"
    assert main(["pack", str(src), "-o", str(out), "--size", str(SIZE), "--chart", str(chart), "-q", *pack_weld]) == 0
    d = unpack(out)
    assert d.positions.shape[0] == anim.n_frames


def test_a_chart_of_another_mesh_is_a_one_line_error(tmp_path, capsys):
    anim = pinched_sphere()
    src, other = tmp_path / "pinched.npz", tmp_path / "sphere.npz"
    np.savez(src, positions=anim.positions, faces=anim.faces, fps=np.float64(30))
    sphere = deforming_sphere(frames=3)
    np.savez(other, positions=sphere.positions, faces=sphere.faces, fps=np.float64(30))
    chart = tmp_path / "c.npz"
    assert main(["chart", str(other), "-o", str(chart), "--size", str(SIZE), "-q"]) == 0
    out = tmp_path / "p.mkv"
    assert "another mesh" in one_line_cli_error(capsys, "pack", str(src), "-o", str(out), "--size", str(SIZE),
                                                "--chart", str(chart), "-q")
    assert not out.exists()
    raw = build_chart(sphere, chart_grid(SIZE), FAST, max_grid=SIZE - 1)
    with pytest.raises(GvbError, match="642 vertices"):
        pack(anim, out, size=SIZE, chart=raw)
