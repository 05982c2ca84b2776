"""The input's own mesh back (issue 12, item 4): vertex order, faces, corner UVs, texture file,
colours and material through --keep-connectivity and --original-connectivity."""

from __future__ import annotations

import dataclasses
import json
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from geovideo_bridge import cli
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_animation
from geovideo_bridge.formats.texture import png_bytes
from geovideo_bridge.gim import original
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.pipeline.unpack import open_packed
from geovideo_bridge.repair import prepare
from geovideo_bridge.samples import deforming_sphere

ROOT = Path(__file__).resolve().parents[1]
SHEET = ROOT / "samples" / "textured-sheet.glb"
GOLDEN = sorted((ROOT / "tests" / "data").glob("golden-*.mkv"))
VALIDATE_JS = """const v = require(process.argv[2]); const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[3])))
 .then(r => console.log(JSON.stringify({errors: r.issues.numErrors, messages: r.issues.messages.map(m => m.code)})));"""


def textured_sphere(frames: int = 4):
    """The deforming sphere, one closed piece, with a uv per face corner (so vertices have several
    uvs, as a split glTF or an OBJ with vt seams), a JPEG-like texture file, uint8 colours."""
    anim = deforming_sphere(frames=frames)
    rng = np.random.default_rng(3)
    corners = 3 * anim.n_faces
    uv = rng.random((corners, 2)).astype(np.float32).astype(np.float64)
    uv[:, 1] = 1.0 - uv[:, 1]  # as a glTF file gives them: float32 with v flipped to OBJ's convention
    image = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    colors = rng.integers(0, 256, (anim.n_vertices, 4)) / 255.0
    return dataclasses.replace(anim, uv=uv, faces_uv=np.arange(corners).reshape(-1, 3), texture=image,
                               texture_file=png_bytes(image), colors=colors, material="Skin Mat")


@pytest.fixture(scope="module")
def sphere_file(tmp_path_factory):
    anim = textured_sphere()
    path = tmp_path_factory.mktemp("own") / "sphere.mkv"
    pack(anim, path, size=65)  # the default keeps the connectivity of an input with UVs
    return anim, path


def test_layout_round_trip_is_exact():
    rng = np.random.default_rng(0)
    faces = rng.integers(0, 50, (40, 3))
    places = rng.random((50, 2)) * 64
    cases = [  # uv as glTF gives them (1 - float32), as an OBJ gives them (float64); colours of each kind
        (1.0 - rng.random((70, 2)).astype(np.float32), rng.integers(0, 256, (50, 3)) / 255.0),
        (rng.random((70, 2)), rng.integers(0, 65536, (50, 4)) / 65535.0),
        (rng.random((70, 2)).astype(np.float32).astype(np.float64), rng.random((50, 3)).astype(np.float32)),
        (rng.random((70, 2)) * 3 - 1, rng.random((50, 3))),
    ]
    for uv, colors in cases:
        orig = original.Original(faces=faces, places=places, uv=np.asarray(uv, np.float64),
                                 faces_uv=rng.integers(0, 70, (40, 3)), colors=np.asarray(colors, np.float64),
                                 material="Material.001")
        back = original.decode(original.encode(orig, 65), 65, "x.mkv")
        assert np.array_equal(back.faces, orig.faces) and np.array_equal(back.faces_uv, orig.faces_uv)
        assert np.array_equal(back.uv, orig.uv) and np.array_equal(back.colors, orig.colors)
        assert back.material == "Material.001"
        assert np.abs(back.places - places).max() <= 0.5 * 64 / 65535 + 1e-12
    glb_like = original.encode(original.Original(faces, places, *cases[0][:1], rng.integers(0, 70, (40, 3))), 65)
    obj_like = original.encode(original.Original(faces, places, cases[1][0], rng.integers(0, 70, (40, 3))), 65)
    assert len(obj_like) > len(glb_like)  # float32 where that is exact, float64 only where it must


def test_version_1_attachments_still_read():
    faces, q = np.array([[0, 1, 2], [2, 1, 3]]), np.array([[0, 0], [65535, 0], [0, 65535], [65535, 65535]], "<u2")
    deltas = np.diff(np.concatenate([[0], faces.ravel()])).astype("<i4")
    body = zlib.compress(q.tobytes()), zlib.compress(deltas.tobytes())
    data = (struct.pack("<4sBxxxIIH", b"GVBC", 1, 4, 2, 33) + struct.pack("<II", *map(len, body))
            + body[0] + body[1])
    back = original.decode(data, 33, "old.mkv")
    assert np.array_equal(back.faces, faces) and np.array_equal(back.places, [[0, 0], [32, 0], [0, 32], [32, 32]])
    assert back.uv is None and back.colors is None and back.material is None


def test_a_damaged_attachment_gives_one_gvb_error():
    anim = textured_sphere(frames=1)
    orig = original.Original(anim.faces, np.random.default_rng(1).random((anim.n_vertices, 2)) * 64, anim.uv,
                             anim.faces_uv, anim.colors, anim.material)
    data = original.encode(orig, 65)
    rng = np.random.default_rng(2)
    damaged = [data[:n] for n in (0, 5, 20, 40, len(data) - 1)] + [data + b"\0" * 3, data[:4] + b"\x07" + data[5:]]
    for _ in range(60):
        b = bytearray(data)
        b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
        damaged.append(bytes(b))
    raised = 0
    for bad in damaged:
        try:
            original.decode(bad, 65, "bad.mkv")
        except GvbError as err:
            assert "bad.mkv" in str(err) and "\n" not in str(err)
            raised += 1
    assert raised >= len(damaged) - 20  # flips inside a place or a float value may decode to other values
    with pytest.raises(GvbError, match="damaged"):
        original.decode(data, 129, "bad.mkv")  # made for another image size


def test_places_compose_through_the_vertex_map():
    welded = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    got = original.input_places(welded, np.array([2, 0, 0, -1, 1, 2]))
    assert np.array_equal(got, [[5, 6], [1, 2], [1, 2], [0, 0], [3, 4], [5, 6]])


def test_a_split_mesh_comes_back_with_its_own_vertices(tmp_path):
    """Every corner its own vertex (a flat-shaded export): welded for the chart, each input vertex
    read at its welded vertex's place, the input's count, order and faces back."""
    anim = deforming_sphere(frames=3)
    corners = anim.faces.ravel()
    split = dataclasses.replace(anim, faces=np.arange(len(corners)).reshape(-1, 3), positions=anim.positions[:, corners])
    prep = prepare(split)
    assert prep.anim.n_vertices == anim.n_vertices
    pack(split, tmp_path / "split.mkv", size=65, keep_connectivity=True)  # pack welds it as prepare does
    d = unpack(tmp_path / "split.mkv", original_connectivity=True)
    assert d.positions.shape == split.positions.shape and np.array_equal(d.faces, split.faces)
    assert kg_error(split.positions, d.positions) < 1.0
    first = np.unique(prep.vertex_map, return_index=True)[1][prep.vertex_map]  # the first copy of each point
    assert np.array_equal(d.positions, d.positions[:, first])  # the copies of a point are read at one place


def test_uvs_faces_order_texture_colours_come_back_exactly(sphere_file):
    anim, path = sphere_file
    d = unpack(path, original_connectivity=True)
    assert d.positions.shape == anim.positions.shape and np.array_equal(d.faces, anim.faces)
    assert np.array_equal(d.uv, anim.uv) and np.array_equal(d.faces_uv, anim.faces_uv)
    assert np.array_equal(d.colors, anim.colors) and d.material == "Skin Mat"
    assert d.texture_file.data == anim.texture_file and np.array_equal(d.texture, anim.texture)
    assert kg_error(anim.positions, d.positions) < 1.0
    grid = unpack(path)  # the grid mesh keeps the resampled texture and grid UVs
    assert grid.texture_file is None and grid.faces.shape != anim.faces.shape


def test_glb_has_the_input_vertices_first_and_one_more_per_extra_uv(sphere_file, tmp_path):
    anim, path = sphere_file
    out = tmp_path / "own.glb"
    assert cli.main(["unpack", str(path), "-o", str(out), "--format", "glb", "--original-connectivity", "-q"]) == 0
    back = load_animation(out)
    n_pairs = len(np.unique(np.stack([anim.faces.ravel(), anim.faces_uv.ravel()], 1), axis=0))
    assert back.n_vertices == n_pairs > anim.n_vertices  # one vertex per (vertex, uv) pair
    d = unpack(path, original_connectivity=True)
    assert np.array_equal(back.positions[0, :anim.n_vertices], d.positions[0].astype(np.float32))
    assert np.allclose(back.positions[:, :anim.n_vertices], d.positions, atol=1e-6)  # later frames: morph offsets
    # the same corner uvs and texture, the same surface through the vertex each GLB vertex copies
    assert np.array_equal(back.uv[back.faces_uv], anim.uv[anim.faces_uv])
    assert np.allclose(back.positions[:, back.faces], d.positions[:, anim.faces], atol=1e-6)
    assert back.texture_file == anim.texture_file and back.material == "Skin Mat"
    assert np.array_equal(back.colors[:anim.n_vertices], anim.colors)  # uint8 colours as normalized uint8


def test_obj_writes_vt_and_the_texture_file(sphere_file, tmp_path):
    anim, path = sphere_file
    out = tmp_path / "obj"
    assert cli.main(["unpack", str(path), "-o", str(out), "--original-connectivity", "-q"]) == 0
    back = load_animation(out)
    assert back.n_vertices == anim.n_vertices and np.array_equal(back.faces, anim.faces)
    assert np.array_equal(back.faces_uv, anim.faces_uv)
    assert np.array_equal(back.uv, anim.uv)  # not float32 values: vt in %.17g
    assert (out / "texture.png").read_bytes() == anim.texture_file and back.material == "Skin_Mat"


def test_usd_writes_the_texture_file_beside_it(sphere_file, tmp_path):
    pytest.importorskip("pxr")
    anim, path = sphere_file
    out = tmp_path / "own.usda"
    assert cli.main(["unpack", str(path), "-o", str(out), "--format", "usd", "--original-connectivity", "-q"]) == 0
    back = load_animation(out)
    assert back.n_vertices == anim.n_vertices and np.array_equal(back.faces, anim.faces)
    assert np.array_equal(back.uv[back.faces_uv], anim.uv[anim.faces_uv].astype(np.float32))
    assert (tmp_path / "own.png").read_bytes() == anim.texture_file and "Skin_Mat" in out.read_text()


def test_textured_glb_sample_round_trips_through_the_cli(tmp_path, capsys):
    mkv, glb = tmp_path / "sheet.mkv", tmp_path / "sheet.glb"
    assert cli.main(["pack", str(SHEET), "-o", str(mkv), "--size", "65"]) == 0
    assert "keeping the input's own mesh" in capsys.readouterr().err
    assert cli.main(["unpack", str(mkv), "-o", str(glb), "--format", "glb", "--original-connectivity", "-q"]) == 0
    src, back = load_animation(SHEET), load_animation(glb)
    assert back.n_vertices == src.n_vertices and np.array_equal(back.faces, src.faces)
    assert np.array_equal(back.uv, src.uv) and np.array_equal(back.colors, src.colors)
    assert back.texture_file == src.texture_file
    assert kg_error(src.positions, back.positions) < 1.0
    without = tmp_path / "plain.mkv"
    assert cli.main(["pack", str(SHEET), "-o", str(without), "--size", "65", "--no-keep-connectivity", "-q"]) == 0
    assert without.stat().st_size < mkv.stat().st_size
    with pytest.raises(GvbError, match="no original connectivity"):
        unpack(without, original_connectivity=True)


@pytest.mark.parametrize("golden", GOLDEN, ids=lambda p: p.name)
def test_old_files_without_connectivity_still_read(golden):
    assert unpack(golden, frames="0:1").positions.shape[0] == 1
    with pytest.raises(GvbError, match="no original connectivity"):
        unpack(golden, original_connectivity=True)


def _validator() -> Path | None:
    """The gltf-validator npm package, where node and it are installed (tests skip otherwise)."""
    node = shutil.which("node")
    for base in (Path("/tmp/node_modules"), ROOT / "node_modules", Path.home() / "node_modules"):
        if node and (base / "gltf-validator").is_dir():
            return base / "gltf-validator"
    return None


def validate_glb(glb: Path, tmp_path: Path) -> dict:
    """The Khronos glTF validator's report on glb: {"errors": count, "messages": codes}."""
    script = tmp_path / "validate.js"
    script.write_text(VALIDATE_JS)
    run = subprocess.run(["node", str(script), str(_validator()), str(glb)], capture_output=True, text=True,
                         timeout=120)
    return json.loads(run.stdout)


@pytest.mark.skipif(_validator() is None, reason="node and the gltf-validator npm package are not installed")
def test_the_khronos_validator_finds_no_errors(sphere_file, tmp_path):
    anim, path = sphere_file
    d = unpack(path, original_connectivity=True)
    out = write_animation(tmp_path / "own.glb", d.faces, d.positions, d.uv, d.faces_uv, "glb", d.fps,
                          texture=d.texture_file, colors=d.colors, material=d.material)[0]
    report = validate_glb(out, tmp_path)
    assert report["errors"] == 0, report["messages"]


def test_corner_places_round_trip_and_older_layouts_have_none():
    rng = np.random.default_rng(4)
    faces, places = rng.integers(0, 30, (20, 3)), rng.random((30, 2)) * 64
    corners = places[faces].copy()
    corners[3, 1] = [10.0, 20.0]  # a vertex on the cut: this face's triangle uses its other copy
    corners[7] = np.nan  # a face the cut split: no chart triangle
    back = original.decode(original.encode(original.Original(faces, places, corners=corners), 65), 65, "x.mkv")
    assert np.array_equal(np.isnan(back.corners), np.isnan(corners))
    assert np.nanmax(np.abs(back.corners - corners)) <= 0.5 * 64 / 65535 + 1e-12
    assert original.decode(original.encode(original.Original(faces, places), 65), 65, "x.mkv").corners is None


@pytest.mark.parametrize("preset", [None, "wavelet-pb"])
def test_own_vertices_are_read_by_least_squares_over_their_triangles(tmp_path, preset):
    """Each pixel inside a chart triangle is a barycentric mix of its corners: a lossless image
    gives the vertices back to the 16-bit quantization, far closer than interpolating the image at
    each vertex's place; a lossy one no worse; every level of detail reads too."""
    anim = deforming_sphere(frames=3)
    path = tmp_path / "own.mkv"
    pack(anim, path, size=65, levels=1, keep_connectivity=True, **({"preset": preset} if preset else {}))
    d = unpack(path, original_connectivity=True, keep_images=True)
    orig = original.decode(open_packed(path)[0].attachments[original.ATTACHMENT], 65, path)
    bilinear = np.stack([original.sample(image, orig.places) for image in d.images])
    ls, bi = kg_error(anim.positions, d.positions), kg_error(anim.positions, bilinear)
    assert ls < (0.05 * bi if preset is None else bi)
    assert unpack(path, original_connectivity=True, level=1).positions.shape == anim.positions.shape


def test_face_corner_places_follow_each_face_s_own_corner_order():
    welded = np.array([[0, 1, 2], [2, 3, 1]])  # the charts' triangles, in their own corner order
    places = np.array([[[0, 0], [1, 0], [0, 1]], [[5, 5], [6, 6], [7, 7]]], dtype=np.float64)
    faces = np.array([[1, 2, 0], [3, 1, 2], [0, 0, 1], [0, 3, 2]])  # rotated, rotated, degenerate, no triangle
    got = original.face_corner_places(welded, places, faces)
    assert np.array_equal(got[0], [[1, 0], [0, 1], [0, 0]]) and np.array_equal(got[1], [[6, 6], [7, 7], [5, 5]])
    assert np.isnan(got[2:]).all()


def test_corner_places_that_cover_the_image_many_times_are_refused():
    """A damaged or hostile attachment whose every triangle spans the image (the reader would visit
    F x N^2 pixels) is one GvbError, not minutes of work."""
    faces = np.tile([[0, 1, 2]], (200, 1))
    places = np.array([[0.0, 0.0], [64.0, 0.0], [0.0, 64.0]])
    data = original.encode(original.Original(faces, places, corners=places[faces]), 65)
    with pytest.raises(GvbError, match="damaged.*cover the image"):
        original.decode(data, 65, "bad.mkv")
