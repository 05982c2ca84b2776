"""Several materials, each with its own texture (issue 12): read from glTF, OBJ and USD, kept by
--keep-connectivity, given back by --original-connectivity as GLB (a primitive each), OBJ (usemtl
runs) and USD (GeomSubsets), and resampled into the geometry image's one texture."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from geovideo_bridge.animation import Material
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_animation
from geovideo_bridge.formats.parts import Part, merge_parts
from geovideo_bridge.formats.texture import png_bytes
from geovideo_bridge.gim import original
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.samples import moving_parts

from test_original_mesh import _validator, validate_glb

RED, BLUE = (255, 0, 0), (0, 0, 255)


def two_materials(frames: int = 3):
    """A sphere and a box, each its own material with its own one-colour texture (red, blue) and
    one uv per vertex; the parts have their own vertices, in order, as glTF primitives do."""
    anim = moving_parts([trimesh.creation.icosphere(2), trimesh.creation.box()], frames=frames)
    rng = np.random.default_rng(5)
    uv = rng.integers(0, 257, (anim.n_vertices, 2)) / 256  # exact in float32, as 1 - v, and in decimal
    which = np.zeros(anim.n_faces, np.int64)
    which[anim.faces.min(axis=1) >= 162] = 1  # the icosphere has 162 vertices
    textures = [np.full((8, 8, 3), c, np.uint8) for c in (RED, BLUE)]
    materials = tuple(Material(name, t, png_bytes(t)) for name, t in zip(("Skin", "Box Paint"), textures))
    return dataclasses.replace(anim, uv=uv, faces_uv=anim.faces,
                               materials=materials, face_materials=which)


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    anim = two_materials()
    path = tmp_path_factory.mktemp("materials") / "two.mkv"
    result = pack(anim, path, size=65)
    return anim, path, result


def _same_materials(back, anim, one_word: bool = False):
    """Same names (one_word: as OBJ and USD spell them, spaces as _), texture files and faces."""
    names = [m.name.replace(" ", "_") if one_word else m.name for m in anim.materials]
    assert [m.name for m in back.materials] == names
    assert [m.texture_file for m in back.materials] == [m.texture_file for m in anim.materials]
    assert np.array_equal(back.face_materials, anim.face_materials)


def test_original_connectivity_gives_each_face_its_material(packed):
    anim, path, _ = packed
    d = unpack(path, original_connectivity=True)
    assert d.texture_file is None and d.material is None
    assert [m.name for m in d.materials] == ["Skin", "Box Paint"]
    assert [m.texture_file for m in d.materials] == [m.texture_file for m in anim.materials]
    assert np.array_equal(d.face_materials, anim.face_materials)
    assert np.array_equal(d.uv[d.faces_uv], anim.uv[anim.faces_uv])


@pytest.mark.parametrize("fmt", ["glb", "obj", "usd"])
def test_own_mesh_with_its_materials_round_trips(packed, tmp_path, fmt):
    anim, path, _ = packed
    d = unpack(path, original_connectivity=True)
    out = tmp_path / ("own" if fmt == "obj" else f"own.{'usda' if fmt == 'usd' else fmt}")
    write_animation(out, d.faces, d.positions, d.uv, d.faces_uv, fmt, d.fps, colors=d.colors,
                    materials=d.materials, face_materials=d.face_materials)
    back = load_animation(out)
    assert back.n_vertices == anim.n_vertices and np.array_equal(back.faces, anim.faces)
    assert np.array_equal(back.uv[back.faces_uv], anim.uv[anim.faces_uv])
    _same_materials(back, anim, one_word=fmt != "glb")
    assert np.allclose(back.positions, d.positions, atol=1e-5)  # the decoded vertices, in float32


def test_formats_with_one_texture_refuse_several(packed, tmp_path):
    anim, path, _ = packed
    d = unpack(path, original_connectivity=True)
    with pytest.raises(GvbError, match="2 materials"):
        write_animation(tmp_path / "ply", d.faces, d.positions, d.uv, d.faces_uv, "ply", d.fps,
                        materials=d.materials, face_materials=d.face_materials)


def test_geometry_image_texture_reads_each_chart_from_its_own_texture(packed):
    """The grid mesh's corners, looked up in the one resampled texture through their UVs, show
    the sphere's texture (red) on the sphere's chart and the box's (blue) on the box's."""
    _, path, result = packed
    d = unpack(path, frames="0:1")
    n, r = result.atlas.size, d.texture.shape[0]
    corner_uv = d.grid.uv[d.grid.faces_uv].reshape(-1, 2)
    pixel = d.grid.vertex_pixels[d.grid.faces].ravel()
    x = np.clip((corner_uv[:, 0] * r).astype(int), 0, r - 1)
    y = np.clip(((1 - corner_uv[:, 1]) * r).astype(int), 0, r - 1)  # row 0 at the top: v = 1
    seen = d.texture[y, x, :3]
    for c in result.atlas.charts:
        colour = RED if c.vertices.min() < 162 else BLUE
        inside = ((pixel // n >= c.row + 2) & (pixel // n <= c.row + c.side - 3)
                  & (pixel % n >= c.col + 2) & (pixel % n <= c.col + c.side - 3))
        assert inside.sum() > 100 and (seen[inside] == colour).all()


def test_connectivity_attachment_version_3_round_trips_and_checks_materials():
    rng = np.random.default_rng(1)
    orig = original.Original(faces=rng.integers(0, 30, (20, 3)), places=rng.random((30, 2)) * 64,
                             uv=rng.random((30, 2)), faces_uv=rng.integers(0, 30, (20, 3)),
                             materials=("a", None, "ü"), face_materials=rng.integers(0, 3, 20))
    data = original.encode(orig, 65)
    assert data[4] == 3
    back = original.decode(data, 65, "x.mkv")
    assert back.materials == ("a", None, "ü") and np.array_equal(back.face_materials, orig.face_materials)
    one = original.encode(dataclasses.replace(orig, materials=(), face_materials=None), 65)
    assert one[4] == 2  # one material: the version-2 layout, as before
    bad = original.encode(dataclasses.replace(orig, materials=("a",)), 65)
    with pytest.raises(GvbError, match="out of range"):
        original.decode(bad, 65, "x.mkv")


def test_merge_parts_keeps_uv_and_groups_faces_by_material():
    def part(n_faces, material, texture):
        return Part(np.zeros((n_faces, 3), np.int64), np.zeros((1, 3, 3)), np.zeros((3, 2)),
                    np.zeros((n_faces, 3), np.int64), material=material, texture=texture)

    merged = merge_parts([part(2, 0, 5), part(1, 1, 6), part(2, 0, 5)])
    assert merged.uv is not None and merged.texture is None and merged.groups == ((0, 5), (1, 6))
    assert merged.face_groups.tolist() == [0, 0, 1, 0, 0]
    same = merge_parts([part(2, 0, 5), part(1, 0, 5)])
    assert same.groups == () and same.texture == 5 and same.material == 0


@pytest.mark.parametrize("name", ["RiggedFigure", "AnimatedMorphSphere", "MorphStressTest"])
def test_gltf_samples_come_back_as_their_own_glb(shared_data, tmp_path, name):
    """The three real samples (first 3 frames, default size): the own-mesh GLB has the input's
    vertex count, faces, corner UVs and materials, and the Khronos validator finds no error."""
    src = load_animation(shared_data / "gltf" / f"{name}.gltf")
    frames = dataclasses.replace(src, positions=src.positions[:3])
    path = tmp_path / "own.mkv"
    pack(frames, path, keep_connectivity=True)
    d = unpack(path, original_connectivity=True)
    out = write_animation(tmp_path / "own.glb", d.faces, d.positions, d.uv, d.faces_uv, "glb", d.fps,
                          texture=d.texture_file, material=d.material, materials=d.materials,
                          face_materials=d.face_materials)[0]
    back = load_animation(out)
    assert back.n_vertices == src.n_vertices and np.array_equal(back.faces, src.faces)
    assert (back.uv is None) == (src.uv is None)
    if src.uv is not None:
        assert np.array_equal(back.uv[back.faces_uv], src.uv[src.faces_uv])
    if src.materials:
        _same_materials(back, src)
    assert kg_error(frames.positions, back.positions) < 1.5  # RiggedFigure 1.25 at the chosen 129: benchmarks/gltf_samples.py
    if _validator() is not None:
        report = validate_glb(out, tmp_path)
        assert report["errors"] == 0, report["messages"]
