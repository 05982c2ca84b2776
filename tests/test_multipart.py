"""Several parts in one geometry image, wired through pack and unpack (issue 12): the weld, the
sideband's atlas, every closed part watertight at every level after lossy coding, the image size
chosen, original connectivity, frame selection and textures on multi-part files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from geovideo_bridge.animation import Animation
from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS
from geovideo_bridge.container.sideband import check
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim.levels import level_groups
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline import file_info, levels_of, pack, read_header, unpack
from geovideo_bridge.repair import mesh_parts
from geovideo_bridge.samples import moving_parts, textured_sheet

FRAMES = 4


def open_cap(subdivisions: int = 2) -> trimesh.Trimesh:
    """An icosphere without its top: open, one boundary loop."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    keep = m.vertices[m.faces].mean(axis=1)[:, 2] < 0.5
    return trimesh.Trimesh(m.vertices, m.faces[keep], process=True)


def torus(radius: float = 1.0) -> trimesh.Trimesh:
    return trimesh.creation.torus(radius, radius / 3, major_sections=16, minor_sections=8)


PARTS = {
    "two closed": lambda: [trimesh.creation.icosphere(subdivisions=2), torus()],
    "five mixed": lambda: [trimesh.creation.icosphere(subdivisions=2), torus(0.8), open_cap(),
                           trimesh.creation.icosphere(subdivisions=1, radius=0.3), torus(0.5)],
}


def split_faces(anim: Animation) -> Animation:
    """anim with every face given its own three vertices (as a flat-shaded export stores it)."""
    return dataclasses.replace(anim, faces=np.arange(3 * anim.n_faces).reshape(-1, 3),
                               positions=anim.positions[:, anim.faces.ravel()])


def pieces(faces: np.ndarray) -> tuple[int, int]:
    """(edge-connected pieces of faces (F, 3), how many of them are watertight: every edge in exactly two faces)."""
    parts = mesh_parts(faces, np.zeros((int(faces.max()) + 1, 3)))
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, inverse, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    bad = np.bincount(np.tile(parts.labels, 3), counts[inverse.ravel()] != 2, minlength=parts.count)
    return parts.count, int((bad == 0).sum())


@pytest.mark.parametrize("what", list(PARTS))
def test_every_closed_part_is_watertight_at_every_level_after_lossy_coding(tmp_path, what):
    meshes = PARTS[what]()
    n_closed = sum(m.is_watertight for m in meshes)
    path = tmp_path / "x.mkv"
    r = pack(moving_parts(meshes), path, preset="wavelet-pb", size=129, levels=2, overrides={"bpv": 2})
    sb = read_header(path)
    assert sb.atlas is not None and len(sb.atlas.charts) == len(meshes) and levels_of(sb) == 2
    assert r.sideband.chart["parts"] == len(meshes)
    per_chart = sb.chart["charts"]  # the stretch of every chart, one list per key, 4 significant digits
    assert sorted(per_chart) == ["max_l2_stretch", "mean_l2_stretch", "worst_frame_stretch"]
    assert all(len(v) == len(meshes) and all(float(f"{x:.4g}") == x for x in v) for v in per_chart.values())
    for level in range(3):
        d = unpack(path, level=level, keep_images=True)
        assert pieces(d.faces) == (len(meshes), n_closed), level  # one grid mesh for every frame
        assert np.isfinite(d.positions).all()
        # seams closed: every seam group's pixels hold one position after lossy decoding
        for g in level_groups(sb.seams.groups, sb.image.size, level):  # in the level's image
            flat = d.images.reshape(FRAMES, -1, 3)[:, list(g)]
            assert np.array_equal(flat, np.repeat(flat[:, :1], len(g), axis=1))


def test_lossless_multi_part_decodes_exactly_and_keeps_the_input_connectivity(tmp_path):
    anim = moving_parts(PARTS["five mixed"]())
    path = tmp_path / "x.mkv"
    r = pack(anim, path, preset="ffv1-lossless", size=129, keep_connectivity=True)  # verified lossless in pack
    d = unpack(path, original_connectivity=True)
    assert d.positions.shape == anim.positions.shape and np.array_equal(d.faces, anim.faces)
    assert kg_error(anim.positions, d.positions) < 1.0  # percent
    info = file_info(path)
    assert info["atlas"]["charts"] == 5 and 0.3 < info["atlas"]["packing_efficiency"] <= 1
    assert r.sideband.mesh.vertices == anim.n_vertices  # nothing to weld


def test_a_split_mesh_is_welded_and_comes_back_in_its_own_layout(tmp_path):
    welded = moving_parts([trimesh.creation.icosphere(subdivisions=2)])
    anim = split_faces(welded)
    path = tmp_path / "x.mkv"
    said: list[str] = []
    r = pack(anim, path, size=65, keep_connectivity=True, say=said.append)
    assert any("weld tolerance 1e-06 of the bounding-box diagonal" in s for s in said)
    assert r.sideband.atlas is None  # one part: the single-chart file
    assert r.sideband.mesh.vertices == welded.n_vertices and r.sideband.mesh.stored_vertices == anim.n_vertices
    assert file_info(path)["bpv_stored"] == pytest.approx(r.bpv * welded.n_vertices / anim.n_vertices)
    d = unpack(path, original_connectivity=True)
    assert d.positions.shape == anim.positions.shape and np.array_equal(d.faces, anim.faces)
    assert kg_error(anim.positions, d.positions) < 1.0
    # without the weld every triangle is a part of its own: far too many for a 65 x 65 image
    with pytest.raises(GvbError, match="parts do not fit"):
        pack(anim, tmp_path / "y.mkv", size=65, weld_tolerance=None)


def test_size_is_chosen_from_the_welded_input_and_the_given_size_rules(tmp_path, capsys):
    anim = moving_parts(PARTS["two closed"]())
    np.savez(tmp_path / "in.npz", positions=anim.positions, faces=anim.faces)
    assert main(["pack", str(tmp_path / "in.npz"), "-o", str(tmp_path / "a.mkv")]) == 0
    err = capsys.readouterr().err
    assert "image size 129x129 for" in err and "2 parts: 2 closed" in err
    assert read_header(tmp_path / "a.mkv").image.size == 129
    assert main(["pack", str(tmp_path / "in.npz"), "-o", str(tmp_path / "b.mkv"), "--size", "65", "-q"]) == 0
    assert read_header(tmp_path / "b.mkv").image.size == 65
    assert main(["info", str(tmp_path / "b.mkv")]) == 0
    out = capsys.readouterr().out
    assert "parts:       2 charts" in out


def test_frames_and_skip_b_on_a_multi_part_file(tmp_path):
    path = tmp_path / "x.mkv"
    pack(moving_parts(PARTS["two closed"]()), path, preset="wavelet-pb", size=65)
    full = unpack(path)
    part = unpack(path, frames="1:3")
    assert np.array_equal(part.positions, full.positions[1:3])
    anchors = unpack(path, skip_b=True)
    assert np.array_equal(anchors.positions, full.positions[anchors.frames])


def test_a_texture_over_several_charts_is_resampled_into_each_chart(tmp_path):
    sheet = textured_sheet(frames=FRAMES, n=12, texture_side=64)
    two = dataclasses.replace(sheet, faces=np.concatenate([sheet.faces, sheet.faces + sheet.n_vertices]),
                              positions=np.concatenate([sheet.positions, sheet.positions + [3.0, 0, 0]], axis=1),
                              uv=np.concatenate([sheet.uv, sheet.uv]),
                              faces_uv=np.concatenate([sheet.faces_uv, sheet.faces_uv + sheet.n_vertices]),
                              colors=None)
    path = tmp_path / "x.mkv"
    pack(two, path, size=65)
    d = unpack(path)
    assert read_header(path).atlas is not None and d.texture is not None
    # each grid vertex's texel shows the input's texture at that surface point: red = u, green = v
    h, w = d.texture.shape[:2]
    corner_uv = d.uv[d.faces_uv].reshape(-1, 2)
    corner_xyz = d.positions[0][d.faces].reshape(-1, 3)
    x = np.clip((corner_uv[:, 0] * w).astype(int), 0, w - 1)
    y = np.clip(((1 - corner_uv[:, 1]) * h).astype(int), 0, h - 1)
    rest = np.where(corner_xyz[:, :1] > 2.0, corner_xyz - [3.0, 0, 0], corner_xyz)
    exact = np.array([sheet.positions[0]]).reshape(-1, 3)
    nearest = np.argmin(((rest[:, None, :2] - exact[None, :, :2]) ** 2).sum(-1), axis=1)
    want = sheet.uv[nearest] * 255
    got = d.texture[y, x, :2].astype(float)
    assert np.median(np.abs(got - want)) < 12


def test_sideband_atlas_is_checked(tmp_path):
    path = tmp_path / "x.mkv"
    sb = pack(moving_parts(PARTS["two closed"]()), path, size=65).sideband
    a, b = sb.atlas.charts
    assert check(sb, path, CODECS) == sb  # the same sideband (its version: the one it is written as)
    overlapping = dataclasses.replace(sb, atlas=dataclasses.replace(sb.atlas, charts=(b, a, a)))
    with pytest.raises(GvbError, match="overlaps an earlier chart"):
        check(overlapping, path, CODECS)
    outside = dataclasses.replace(sb, atlas=dataclasses.replace(sb.atlas, charts=(a, dataclasses.replace(b, col=64))))
    with pytest.raises(GvbError, match="outside the 65x65 image|no chart|overlaps"):
        check(outside, path, CODECS)
    # a seam group whose pixels lie in two charts
    g = sb.seams.groups
    first_b = next(grp for grp in g if grp[0] // 65 >= b.row and b.col <= grp[0] % 65 < b.col + b.side)
    first_a = next(grp for grp in g if grp is not first_b and a.col <= grp[0] % 65 < a.col + a.side
                   and a.row <= grp[0] // 65 < a.row + a.side)
    mixed = tuple(x for x in g if x not in (first_a, first_b)) + (tuple(first_a) + (first_b[0],),)
    with pytest.raises(GvbError, match="is in chart"):
        check(dataclasses.replace(sb, seams=dataclasses.replace(sb.seams, groups=mixed)), path, CODECS)


def test_batch_packs_a_multi_part_input_on_its_own_atlas(tmp_path, capsys):
    pytest.importorskip("distributed")
    import csv

    anim = moving_parts(PARTS["two closed"]())
    np.savez(tmp_path / "pair.npz", positions=anim.positions, faces=anim.faces)
    args = ["--size", "65", "-q"]
    assert main(["batch", str(tmp_path / "pair.npz"), "-o", str(tmp_path / "out"), "--workers", "1", *args]) == 0
    with open(tmp_path / "out" / "summary.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["status"] == "ok" and row["chart"] == "(own atlas)"
    assert main(["pack", str(tmp_path / "pair.npz"), "-o", str(tmp_path / "single.mkv"), *args]) == 0
    assert (tmp_path / "out" / "pair.mkv").read_bytes() == (tmp_path / "single.mkv").read_bytes()
