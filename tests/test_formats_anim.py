"""Animators' formats in and out: glTF / GLB (morph targets, skins), USD, PC2, MDD, OBJ + MTL
textures, PLY colours; validity of the GLB we write; one-line errors for malformed files."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from PIL import Image

from geovideo_bridge import cli
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import (OUTPUT_FORMATS, FrameStream, load_animation, output_target, write_animation,
                                     write_mdd)
from geovideo_bridge.formats import glbwrite

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FLOAT, UBYTE, USHORT = 5126, 5121, 5123


# ---------------------------------------------------------------- helpers

def sphere(n_frames=4):
    """faces (80, 3), positions (n_frames, 42, 3): an icosphere stretched differently each frame."""
    m = trimesh.creation.icosphere(subdivisions=1)
    scale = 1.0 + 0.1 * np.arange(n_frames)[:, None, None] * np.array([1.0, -0.5, 0.25])
    return np.asarray(m.faces, np.int64), np.asarray(m.vertices)[None] * scale


def seam_uv(faces, seed=0):
    """Per-corner uv: faces_uv (F, 3) = 0 .. 3F-1, uv (3F, 2) random (every corner its own)."""
    return np.random.default_rng(seed).random((faces.size, 2)), np.arange(faces.size).reshape(-1, 3)


def image(h=8, w=16, channels=3, seed=1):
    return (np.random.default_rng(seed).random((h, w, channels)) * 255).astype(np.uint8)


def error_of(*args, **kw) -> str:
    with pytest.raises(GvbError) as info:
        load_animation(*args, **kw)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(info.value.path))
    return msg


def glb(path, doc, blob: bytes):
    """Write a GLB (container packed here, independently of gvb's writer) from a JSON dict."""
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": len(blob)}], **doc}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = (struct.pack("<II", len(text), 0x4E4F534A) + text
              + struct.pack("<II", len(blob), 0x004E4942) + blob)
    Path(path).write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
    return Path(path)


class Blob:
    """Packs arrays into one buffer for hand-made glTF test files: views and accessors."""

    def __init__(self):
        self.data, self.views, self.accessors = b"", [], []

    def add(self, array, ctype, kind, bounds=False):
        raw = np.ascontiguousarray(array).tobytes()
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)})
        self.data += raw + b"\0" * (-len(raw) % 4)
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype,
               "count": len(array), "type": kind}
        if bounds:
            acc["min"], acc["max"] = array.min(0).tolist(), array.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def doc(self, **parts):
        return {"bufferViews": self.views, "accessors": self.accessors, **parts}


def rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


# ---------------------------------------------------------------- round trips

def test_output_formats_and_targets(tmp_path):
    assert OUTPUT_FORMATS == ("obj", "ply", "npz", "glb", "usd", "pc2", "mdd", "vat")
    assert output_target(tmp_path / "v", "vat") == tmp_path / "v.glb"
    assert output_target(tmp_path / "a", "glb") == tmp_path / "a.glb"
    assert output_target(tmp_path / "a.usda", "usd") == tmp_path / "a.usda"
    assert output_target(tmp_path, "usd") == tmp_path / "animation.usd"
    assert output_target(tmp_path / "c.pc2", "pc2") == tmp_path / "c.pc2"
    with pytest.raises(GvbError, match="not .usdz"):
        output_target(tmp_path / "a.usdz", "usd")


def test_glb_morph_round_trip(tmp_path):
    faces, pos = sphere(5)
    calls = []
    [path] = write_animation(tmp_path / "anim", faces, pos, None, None, "glb", 24.0,
                             progress=lambda i, n: calls.append((i, n)))
    assert path == tmp_path / "anim.glb" and calls[-1] == (5, 5)
    anim = load_animation(path)
    assert anim.fps == 24.0 and anim.n_frames == 5
    np.testing.assert_array_equal(anim.faces, faces)
    np.testing.assert_allclose(anim.positions, pos, rtol=0, atol=1e-6)
    assert anim.uv is None and anim.texture is None and anim.colors is None
    # resampled at another rate with STEP keys: frame k shows the key at or before k / fps
    anim = load_animation(path, fps=48.0)
    assert anim.n_frames == 9 and anim.fps == 48.0
    np.testing.assert_allclose(anim.positions, pos[np.arange(9) // 2], rtol=0, atol=1e-6)


def test_glb_texture_colors_and_seams_round_trip(tmp_path):
    faces, pos = sphere(3)
    uv, faces_uv = seam_uv(faces)
    tex = image(channels=4)
    colors = np.random.default_rng(5).random((pos.shape[1], 3))
    [path] = write_animation(tmp_path / "t.glb", faces, pos, uv, faces_uv, "glb", 30.0,
                             texture=tex, colors=colors)
    anim = load_animation(path)
    assert anim.n_vertices == faces.size  # split: every corner its own uv, so its own vertex
    # corner by corner the same geometry, uv and colour
    np.testing.assert_allclose(anim.positions[:, anim.faces], pos[:, faces], atol=1e-6)
    np.testing.assert_allclose(anim.uv[anim.faces_uv], uv[faces_uv], atol=1e-6)
    np.testing.assert_allclose(anim.colors[anim.faces], colors[faces], atol=1e-6)
    np.testing.assert_array_equal(anim.texture, tex)


def test_glb_is_valid_gltf(tmp_path):
    faces, pos = sphere(6)
    uv = np.random.default_rng(3).random((pos.shape[1], 2))
    [path] = write_animation(tmp_path / "v.glb", faces, pos, uv, faces, "glb", 25.0,
                             texture=image())
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    json_len = struct.unpack_from("<I", data, 12)[0]
    assert (magic, version, length) == (b"glTF", 2, len(data)) and json_len % 4 == 0
    g = pygltflib.GLTF2.load(str(path))
    blob = g.binary_blob()
    assert all(v.byteOffset % 4 == 0 for v in g.bufferViews)
    prim = g.meshes[0].primitives[0]
    position_accessors = [prim.attributes.POSITION] + [t["POSITION"] for t in prim.targets]
    assert len(prim.targets) == 5
    for a in position_accessors:
        acc = g.accessors[a]
        view = g.bufferViews[acc.bufferView]
        values = np.frombuffer(blob, "<f4", acc.count * 3, view.byteOffset).reshape(-1, 3)
        assert acc.min == values.min(0).tolist() and acc.max == values.max(0).tolist()
    [animation] = g.animations
    sampler = animation.samplers[0]
    assert sampler.interpolation == "STEP"
    times_acc = g.accessors[sampler.input]
    times = np.frombuffer(blob, "<f4", times_acc.count, g.bufferViews[times_acc.bufferView].byteOffset)
    assert times_acc.count == 6 and times_acc.min == [0.0] and times_acc.max == [times.max().item()]
    # key t is at t / fps or (float32 rounding) just before it, never after: STEP shows frame t
    exact = np.arange(6) / 25.0
    assert (times <= exact).all() and np.allclose(times, exact, rtol=1e-6, atol=0)
    assert g.accessors[sampler.output].count == 6 * 5
    assert animation.channels[0].target.path == "weights"
    material = g.materials[prim.material]
    assert g.textures[material.pbrMetallicRoughness.baseColorTexture.index].source == 0
    assert g.images[0].mimeType == "image/png" and prim.attributes.TEXCOORD_0 is not None


def test_glb_long_animation_stores_weights_sparse(tmp_path, monkeypatch):
    monkeypatch.setattr(glbwrite, "DENSE_WEIGHTS_MAX_FRAMES", 3)
    faces, pos = sphere(6)
    [path] = write_animation(tmp_path / "s.glb", faces, pos, None, None, "glb", 10.0)
    g = pygltflib.GLTF2.load(str(path))
    out = g.accessors[g.animations[0].samplers[0].output]
    assert out.sparse.count == 5 and out.count == 30 and out.bufferView is None
    np.testing.assert_allclose(load_animation(path).positions, pos, atol=1e-6)


def test_gltf_with_data_uri_and_external_buffer(tmp_path):
    faces, pos = sphere(3)
    [path] = write_animation(tmp_path / "a.glb", faces, pos, None, None, "glb", 30.0)
    g = pygltflib.GLTF2.load(str(path))
    blob = g.binary_blob()
    doc = json.loads(g.to_json())
    doc["buffers"] = [{"byteLength": len(blob),
                       "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]
    (tmp_path / "inline.gltf").write_text(json.dumps(doc))
    doc["buffers"] = [{"byteLength": len(blob), "uri": "my%20data.bin"}]
    (tmp_path / "my data.bin").write_bytes(blob)
    (tmp_path / "external.gltf").write_text(json.dumps(doc))
    for name in ("inline.gltf", "external.gltf"):
        np.testing.assert_allclose(load_animation(tmp_path / name).positions, pos, atol=1e-6)


def test_gltf_morph_linear_weights_and_primitives_merged(tmp_path):
    """Two primitives of one mesh (indices offset when merged), one LINEAR-weighted target."""
    b = Blob()
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    quad = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float32)
    delta_tri = np.tile(np.float32([0, 0, 2]), (3, 1))
    delta_quad = np.tile(np.float32([0, 4, 0]), (4, 1))
    prims = [
        {"attributes": {"POSITION": b.add(tri, FLOAT, "VEC3", True)},
         "targets": [{"POSITION": b.add(delta_tri, FLOAT, "VEC3", True)}]},
        {"attributes": {"POSITION": b.add(quad, FLOAT, "VEC3", True)},
         "indices": b.add(np.array([0, 1, 2, 0, 2, 3], np.uint16), USHORT, "SCALAR"),
         "targets": [{"POSITION": b.add(delta_quad, FLOAT, "VEC3", True)}]},
    ]
    times = b.add(np.float32([0.0, 1.0]), FLOAT, "SCALAR")
    b.accessors[times].update(min=[0.0], max=[1.0])
    weights = b.add(np.float32([0.0, 1.0]), FLOAT, "SCALAR")
    doc = b.doc(meshes=[{"primitives": prims}], nodes=[{"mesh": 0, "translation": [10, 0, 0]}],
                scenes=[{"nodes": [0]}], scene=0,
                animations=[{"samplers": [{"input": times, "output": weights}],
                             "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}])
    anim = load_animation(glb(tmp_path / "m.glb", doc, b.data), fps=4)
    assert anim.n_frames == 5 and anim.n_vertices == 7
    np.testing.assert_array_equal(anim.faces, [[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    w = np.arange(5)[:, None, None] / 4
    expected = np.concatenate([tri + w * delta_tri, quad + w * delta_quad], axis=1) + [10, 0, 0]
    np.testing.assert_allclose(anim.positions, expected, atol=1e-6)


def test_gltf_interleaved_attributes_and_sparse_target(tmp_path):
    """POSITION and TEXCOORD_0 interleaved in one strided bufferView; a sparse morph target
    that moves only vertex 2; a texture image given by a file URI beside the .gltf."""
    b = Blob()
    pos = np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    uv_gl = np.float32([[0, 1], [1, 1], [0, 0]])  # glTF convention: v down
    b.add(np.hstack([pos, uv_gl]), FLOAT, "VEC3")  # one 20-byte stride view, accessor replaced
    b.views[0]["byteStride"] = 20
    b.accessors[0] = {"bufferView": 0, "componentType": FLOAT, "count": 3, "type": "VEC3",
                      "min": [0, 0, 0], "max": [1, 1, 0]}
    b.accessors.append({"bufferView": 0, "byteOffset": 12, "componentType": FLOAT, "count": 3,
                        "type": "VEC2"})
    rows = b.add(np.uint16([2, 0]), USHORT, "SCALAR")  # index 2 (padded to 4 bytes)
    values = b.add(np.float32([[0, 0, 5]]), FLOAT, "VEC3")
    sparse_target = {"componentType": FLOAT, "count": 3, "type": "VEC3", "min": [0, 0, 0],
                     "max": [0, 0, 5],
                     "sparse": {"count": 1,
                                "indices": {"bufferView": b.accessors[rows]["bufferView"],
                                            "componentType": USHORT},
                                "values": {"bufferView": b.accessors[values]["bufferView"]}}}
    b.accessors.append(sparse_target)
    Image.fromarray(image()).save(tmp_path / "tex.png")
    prim = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "targets": [{"POSITION": 4}],
            "material": 0}
    doc = b.doc(meshes=[{"primitives": [prim], "weights": [0.5]}], nodes=[{"mesh": 0}],
                scenes=[{"nodes": [0]}], materials=[{"pbrMetallicRoughness": {
                    "baseColorTexture": {"index": 0}}}],
                textures=[{"source": 0}], images=[{"uri": "tex.png"}])
    (tmp_path / "m.bin").write_bytes(b.data)
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": len(b.data), "uri": "m.bin"}],
           **doc}
    (tmp_path / "m.gltf").write_text(json.dumps(doc))
    anim = load_animation(tmp_path / "m.gltf")
    np.testing.assert_allclose(anim.positions[0], pos + [[0, 0, 0], [0, 0, 0], [0, 0, 2.5]])
    np.testing.assert_allclose(anim.uv, [[0, 0], [1, 0], [0, 1]])  # v flipped to point up
    np.testing.assert_array_equal(anim.texture, image())


def two_joint_skin(tmp_path, mesh_node_translation=(5.0, 0.0, 0.0)):
    """A strip of 5 vertices skinned to joint 0 (at the origin) and joint 1 (at y = 1, child of
    joint 0), under a root translated by z = 3; joint 1 turns 90 degrees about z from t=0 to
    t=1 (LINEAR). Vertex 4 has unnormalized weights 2, 2 on both joints."""
    b = Blob()
    verts = np.float32([[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 2, 0], [0.5, 1, 0]])
    joints = np.uint8([[0, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]])
    weights = np.float32([[1, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [2, 2, 0, 0]])
    bind = [np.eye(4), np.eye(4)]
    bind[0][:3, 3] = [0, 0, 3]          # world of joint 0 at bind time (root z = 3)
    bind[1][:3, 3] = [0, 1, 3]          # joint 1
    ibm = np.stack([np.linalg.inv(m).T for m in bind]).astype(np.float32)  # column-major
    half = np.sin(np.pi / 4)
    prim = {"attributes": {"POSITION": b.add(verts, FLOAT, "VEC3", True),
                           "JOINTS_0": b.add(joints, UBYTE, "VEC4"),
                           "WEIGHTS_0": b.add(weights, FLOAT, "VEC4")},
            "indices": b.add(np.uint16([0, 1, 4, 1, 3, 4, 3, 2, 4, 2, 0, 4]), USHORT, "SCALAR")}
    times = b.add(np.float32([0, 1]), FLOAT, "SCALAR")
    b.accessors[times].update(min=[0.0], max=[1.0])
    rotations = b.add(np.float32([[0, 0, 0, 1], [0, 0, half, half]]), FLOAT, "VEC4")
    doc = b.doc(
        meshes=[{"primitives": [prim]}],
        skins=[{"joints": [1, 2], "inverseBindMatrices": b.add(ibm.reshape(2, 16), FLOAT, "MAT4")}],
        nodes=[{"children": [1, 3], "translation": [0, 0, 3]},                     # 0 root
               {"children": [2]},                                                  # 1 joint 0
               {"translation": [0, 1, 0]},                                         # 2 joint 1
               {"mesh": 0, "skin": 0, "translation": list(mesh_node_translation)}],  # 3 mesh
        scenes=[{"nodes": [0]}],
        animations=[{"name": "bend", "samplers": [{"input": times, "output": rotations}],
                     "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}]}])
    return glb(tmp_path / "skin.glb", doc, b.data), verts.astype(float)


def test_gltf_skin_against_hand_computed_pose(tmp_path):
    path, rest = two_joint_skin(tmp_path)
    anim = load_animation(path, fps=2)
    assert anim.n_frames == 3
    np.testing.assert_allclose(anim.positions[0], rest, atol=1e-6)  # bind pose, mesh node ignored

    def posed(deg):
        """Joint 1 turned by deg: v -> T(0,1,0) R(deg) (v - (0,1,0)) for its vertices."""
        out = rest.copy()
        for v in (2, 3):
            out[v] = rot_z(deg) @ (rest[v] - [0, 1, 0]) + [0, 1, 0]
        out[4] = 0.5 * rest[4] + 0.5 * (rot_z(deg) @ (rest[4] - [0, 1, 0]) + [0, 1, 0])
        return out

    np.testing.assert_allclose(anim.positions[1], posed(45), atol=1e-6)  # slerp half way
    np.testing.assert_allclose(anim.positions[2], posed(90), atol=1e-6)
    # by hand at 90 degrees: (0, 2, 0) -> (-1, 1, 0); vertex 4 blends (0.5, 1, 0) and (0, 1.5, 0)
    np.testing.assert_allclose(anim.positions[2, [2, 3, 4]],
                               [[-1, 1, 0], [-1, 2, 0], [0.25, 1.25, 0]], atol=1e-6)


def test_gltf_node_transform_cubic_spline_and_animation_names(tmp_path):
    b = Blob()
    tri = np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    times = b.add(np.float32([0, 1]), FLOAT, "SCALAR")
    b.accessors[times].update(min=[0.0], max=[1.0])
    # CUBICSPLINE: (in-tangent, value, out-tangent) per key; zero tangents: smoothstep
    cubic = b.add(np.float32([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [4, 0, 0], [0, 0, 0]]),
                  FLOAT, "VEC3")
    steps = b.add(np.float32([[0, 0, 0], [0, 8, 0]]), FLOAT, "VEC3")
    doc = b.doc(meshes=[{"primitives": [{"attributes": {"POSITION": b.add(tri, FLOAT, "VEC3", True)}}]}],
                nodes=[{"mesh": 0}], scenes=[{"nodes": [0]}],
                animations=[{"name": "slide", "samplers": [{"input": times, "output": cubic,
                                                            "interpolation": "CUBICSPLINE"}],
                             "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]},
                            {"name": "jump", "samplers": [{"input": times, "output": steps,
                                                           "interpolation": "STEP"}],
                             "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]}])
    path = glb(tmp_path / "n.glb", doc, b.data)
    s = np.arange(5) / 4
    anim = load_animation(path, fps=4)
    np.testing.assert_allclose(anim.positions[:, 0, 0], 4 * (3 * s**2 - 2 * s**3), atol=1e-6)
    jump = load_animation(path, fps=4, animation="jump")
    np.testing.assert_allclose(jump.positions[:, 0, 1], [0, 0, 0, 0, 8], atol=1e-6)
    assert np.array_equal(load_animation(path, fps=4, animation="#1").positions, jump.positions)
    assert error_of(path, animation="walk") == (
        f"{path}: no animation named 'walk' (has: 'slide', 'jump')")


def test_gltf_without_animation_is_one_frame(tmp_path):
    faces, pos = sphere(1)
    [path] = write_animation(tmp_path / "still.glb", faces, pos, None, None, "glb", 30.0)
    anim = load_animation(path)
    assert anim.n_frames == 1
    np.testing.assert_allclose(anim.positions, pos, atol=1e-6)
    assert error_of(path, animation="walk") == (
        f"{path}: has no animations (asked for --animation 'walk')")


@pytest.mark.parametrize("suffix", [".usda", ".usd"])
def test_usd_round_trip_with_st_texture_and_colors(tmp_path, suffix):
    faces, pos = sphere(4)
    uv, faces_uv = seam_uv(faces)
    tex = image()
    colors = np.random.default_rng(2).random((pos.shape[1], 4))
    written = write_animation(tmp_path / f"a{suffix}", faces, pos, uv, faces_uv, "usd", 12.0,
                              texture=tex, colors=colors)
    assert written == [tmp_path / f"a{suffix}", tmp_path / "a.png"]
    anim = load_animation(written[0])
    assert anim.fps == 12.0 and anim.n_frames == 4
    np.testing.assert_array_equal(anim.faces, faces)
    np.testing.assert_allclose(anim.positions, pos, atol=1e-6)
    np.testing.assert_allclose(anim.uv[anim.faces_uv], uv[faces_uv], atol=1e-6)
    np.testing.assert_allclose(anim.colors, colors, atol=1e-6)
    np.testing.assert_array_equal(anim.texture, tex)
    # at twice the rate USD interpolates the points linearly between samples
    fine = load_animation(written[0], fps=24.0)
    assert fine.n_frames == 7
    np.testing.assert_allclose(fine.positions[1], (pos[0] + pos[1]) / 2, atol=1e-6)


def test_usd_text_has_time_samples_and_rate(tmp_path):
    faces, pos = sphere(2)
    [path] = write_animation(tmp_path / "a.usda", faces, pos, None, None, "usd", 25.0)
    text = path.read_text()
    for needle in ("timeCodesPerSecond = 25", "points.timeSamples", "faceVertexIndices",
                   'subdivisionScheme = "none"'):
        assert needle in text


@pytest.mark.parametrize("cache", ["pc2", "mdd"])
def test_point_cache_round_trip_with_textured_base(tmp_path, cache):
    faces, pos = sphere(5)
    uv, faces_uv = seam_uv(faces)
    tex = image()
    if cache == "pc2":
        written = write_animation(tmp_path / "c", faces, pos, uv, faces_uv, "pc2", 30.0, texture=tex)
        assert [p.name for p in written] == ["c.pc2", "c.obj", "c.mtl", "c.png"]
        anim = load_animation(written[0], base=written[1], fps=24.0)
        assert anim.fps == 24.0
    else:
        written = write_animation(tmp_path / "c", faces, FrameStream(iter(pos), *pos.shape[:2]), uv, faces_uv,
                                  "mdd", 25.0, texture=tex)  # streamed, as unpack hands it over
        assert [p.name for p in written] == ["c.mdd", "c.obj", "c.mtl", "c.png"]
        raw = written[0].read_bytes()
        assert struct.unpack(">ii", raw[:8]) == (5, 42) and len(raw) == 8 + 4 * 5 + pos.size * 4
        anim = load_animation(written[0], base=written[1])
        assert anim.fps == pytest.approx(25.0)  # from the evenly spaced times
    np.testing.assert_array_equal(anim.faces, faces)
    np.testing.assert_array_equal(anim.positions, pos.astype(np.float32))
    np.testing.assert_allclose(anim.uv[anim.faces_uv], uv[faces_uv], atol=1e-8)
    np.testing.assert_array_equal(anim.texture, tex)


def test_mdd_with_a_leading_rest_frame(tmp_path):
    """The layout of Blender's and Maya's classic MDD exporters: a rest frame before the T."""
    faces, pos = sphere(3)
    base = write_animation(tmp_path / "b", faces, pos[:1], None, None, "pc2", 30.0)[1]
    rest = np.zeros((1, pos.shape[1], 3))
    raw = write_mdd(tmp_path / "plain.mdd", pos, 30.0).read_bytes()
    body = np.concatenate([rest, pos]).astype(">f4").tobytes()
    (tmp_path / "blender.mdd").write_bytes(raw[:8 + 4 * 3] + body)
    anim = load_animation(tmp_path / "blender.mdd", base=base)
    np.testing.assert_array_equal(anim.positions, pos.astype(np.float32))


def test_obj_sequence_with_mtl_texture_and_colors_round_trip(tmp_path):
    faces, pos = sphere(3)
    uv, faces_uv = seam_uv(faces)
    tex = image(channels=4)
    colors = np.round(np.random.default_rng(4).random((pos.shape[1], 3)), 3)
    write_animation(tmp_path / "seq", faces, pos, uv, faces_uv, "obj", 30.0, texture=tex,
                    colors=colors)
    names = sorted(p.name for p in (tmp_path / "seq").iterdir())
    assert names == ["frame_0001.obj", "frame_0002.obj", "frame_0003.obj", "material.mtl",
                     "texture.png"]
    text = (tmp_path / "seq" / "frame_0002.obj").read_text()
    assert "mtllib material.mtl\n" in text and "usemtl material\n" in text
    assert "map_Kd texture.png" in (tmp_path / "seq" / "material.mtl").read_text()
    anim = load_animation(tmp_path / "seq")
    np.testing.assert_array_equal(anim.faces, faces)
    np.testing.assert_allclose(anim.positions, pos, atol=1e-6)
    np.testing.assert_array_equal(anim.faces_uv, faces_uv)
    np.testing.assert_allclose(anim.uv, uv, atol=1e-8)
    np.testing.assert_array_equal(anim.texture, tex)
    np.testing.assert_allclose(anim.colors, colors, atol=1e-6)


def test_obj_texture_by_hand_with_options_and_missing_files(tmp_path):
    """A hand-written OBJ + MTL: map_Kd with options, a quad (fan-split for uv too)."""
    Image.fromarray(image()).save(tmp_path / "skin.png")
    (tmp_path / "m.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd -s 1 1 1 skin.png\n")
    obj = ("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
           "usemtl skin\nf 1/1 2/2 3/3 4/4\n")
    (tmp_path / "q.obj").write_text(obj)
    anim = load_animation(tmp_path / "q.obj")
    np.testing.assert_array_equal(anim.faces, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(anim.faces_uv, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(anim.uv, [[0, 0], [1, 0], [1, 1], [0, 1]])
    np.testing.assert_array_equal(anim.texture, image())
    (tmp_path / "skin.png").unlink()  # a texture not copied along: geometry and uv still read
    anim = load_animation(tmp_path / "q.obj")
    assert anim.texture is None and anim.uv is not None


def test_ply_colors_uv_and_texture_round_trip(tmp_path):
    faces, pos = sphere(2)
    uv = np.random.default_rng(6).random((pos.shape[1], 2))
    colors = np.random.default_rng(7).random((pos.shape[1], 4))
    write_animation(tmp_path / "p", faces, pos, uv, faces, "ply", 30.0, texture=image(),
                    colors=colors)
    head = (tmp_path / "p" / "frame_0001.ply").read_bytes()[:600]
    assert b"comment TextureFile texture.png" in head and b"property uchar alpha" in head
    anim = load_animation(tmp_path / "p")
    np.testing.assert_allclose(anim.colors, colors, atol=0.5 / 255)
    np.testing.assert_allclose(anim.uv[anim.faces_uv], uv[faces], atol=1e-8)
    np.testing.assert_array_equal(anim.texture, image())


def test_written_outputs_leave_no_temporaries(tmp_path):
    faces, pos = sphere(2)
    uv, faces_uv = seam_uv(faces)
    for fmt in ("glb", "usd", "pc2"):
        write_animation(tmp_path / f"x_{fmt}", faces, pos, uv, faces_uv, fmt, 30.0, texture=image())
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "x_glb.glb", "x_pc2.mtl", "x_pc2.obj", "x_pc2.pc2", "x_pc2.png", "x_usd.png", "x_usd.usd"]


# ---------------------------------------------------------------- bad input

def test_gltf_container_errors(tmp_path):
    faces, pos = sphere(2)
    [good_path] = write_animation(tmp_path / "good.glb", faces, pos, None, None, "glb", 30.0)
    good = good_path.read_bytes()
    bad = tmp_path / "bad.glb"
    json_len = struct.unpack_from("<I", good, 12)[0]
    cases = [
        (b"PK\3\4" + good[4:], "not a GLB file: magic b'PK\\x03\\x04', expected b'glTF'"),
        (good[:8] + struct.pack("<I", len(good) + 4) + good[12:],
         f"GLB header says {len(good) + 4} bytes, file has {len(good)}"),
        (good[:12] + struct.pack("<I", len(good)) + good[16:],
         f"GLB chunk 0 at byte 12 says {len(good)} bytes, only {len(good) - 20} remain"),
        (good[:6], "truncated GLB header: 6 bytes, need 12"),
        (struct.pack("<4sII", b"glTF", 2, 28 + json_len) + good[12:20 + json_len]
         + struct.pack("<II", 0, 0x004E4942),  # an empty BIN chunk
         f"buffer 0 holds 0 bytes, its byteLength says {len(good) - 28 - json_len}"),
    ]
    for data, problem in cases:
        bad.write_bytes(data)
        assert error_of(bad) == f"{bad}: {problem}"
    text = tmp_path / "a.gltf"
    text.write_text("{ not json")
    assert error_of(text) == f"{text}: not a glTF file: invalid JSON at line 1 column 3 " \
                             "(Expecting property name enclosed in double quotes)"
    text.write_text('{"asset": {"version": "1.0"}}')
    assert error_of(text) == f"{text}: glTF version 1.0 is not supported (need 2.x)"
    text.write_text('{"asset": {"version": "2.0"}, "extensionsRequired": ["KHR_draco_mesh_compression"]}')
    assert error_of(text) == (f"{text}: requires glTF extension KHR_draco_mesh_compression, "
                              "which gvb does not read")


def tiny_doc(b: Blob):
    """One triangle primitive in one mesh node."""
    tri = np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    prim = {"attributes": {"POSITION": b.add(tri, FLOAT, "VEC3", True)}}
    return b.doc(meshes=[{"primitives": [prim]}], nodes=[{"mesh": 0}], scenes=[{"nodes": [0]}])


def test_gltf_structure_errors(tmp_path):
    path = tmp_path / "t.glb"
    b = Blob()
    doc = tiny_doc(b)
    doc["accessors"][0]["count"] = 4  # 48 bytes wanted from a 36-byte view
    glb(path, doc, b.data)
    assert error_of(path) == (f"{path}: accessor 0 (mesh 0 primitive 0 POSITION) needs bytes "
                              "0..48 of bufferView 0, which has 36")
    b = Blob()
    doc = tiny_doc(b)
    doc["bufferViews"][0]["byteOffset"] = 8
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: bufferView 0 (bytes 8..44) lies outside buffer 0 (36 bytes)"
    b = Blob()
    doc = tiny_doc(b)
    doc["meshes"][0]["primitives"][0]["attributes"] = {"NORMAL": 0}
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: mesh 0 primitive 0 has no POSITION attribute"
    b = Blob()
    doc = tiny_doc(b)
    doc["meshes"][0]["primitives"][0]["indices"] = b.add(np.uint16([0, 1, 7]), USHORT, "SCALAR")
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: mesh 0 primitive 0: index 7 out of range (3 vertices)"
    b = Blob()
    doc = tiny_doc(b)
    doc["nodes"] = [{"mesh": 0, "children": [1]}, {"children": [0]}]
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: the node hierarchy has a cycle"
    doc["nodes"] = [{"mesh": 0}, {"children": [0]}, {"children": [0]}]
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: node 0 has more than one parent (node hierarchy is not a tree)"
    b = Blob()
    doc = tiny_doc(b)
    doc["nodes"][0]["mesh"] = 3
    glb(path, doc, b.data)
    assert error_of(path) == f"{path}: node 0 refers to mesh 3, but the file has 1 meshes"


def test_gltf_skin_errors(tmp_path):
    path, _ = two_joint_skin(tmp_path)
    g = pygltflib.GLTF2.load(str(path))
    g.skins[0].joints = [1]  # vertex 2 uses joint 1 of a skin with one joint
    g.save_binary(str(path))
    assert error_of(path) == (f"{path}: node 3 (mesh 0): joint index 1 out of range "
                              "(skin 0 has 1 joints)")


def test_usd_errors(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n( garbage")
    msg = error_of(bad)
    assert msg.startswith(f"{bad}: cannot open USD file (") and "garbage" in msg
    empty = tmp_path / "empty.usda"
    empty.write_text('#usda 1.0\ndef Xform "Root" {}\n')
    assert error_of(empty) == f"{empty}: has no mesh (UsdGeom.Mesh prim)"
    faces, pos = sphere(1)
    [still] = write_animation(tmp_path / "still.usda", faces, pos, None, None, "usd", 30.0)
    text = still.read_text().replace("points.timeSamples = {\n            0:", "points = ")
    still.write_text(text.replace("],\n        }\n        uniform", "]\n        uniform", 1))
    assert error_of(still).startswith(f"{still}: has no time-sampled points")
    faces, pos = sphere(2)
    [grow] = write_animation(tmp_path / "grow.usda", faces, pos, None, None, "usd", 30.0)
    head, points = grow.read_text().split("points.timeSamples", 1)
    grow.write_text(head + "points.timeSamples" + points.replace("1: [", "1: [(0, 0, 0), ", 1))
    assert error_of(grow) == (f"{grow}: /Root/Mesh: 43 points at time code 1, 42 at 0; "
                              "the vertex count must not change")


def test_mdd_errors(tmp_path):
    faces, pos = sphere(2)
    base = write_animation(tmp_path / "b", faces, pos[:1], None, None, "pc2", 30.0)[1]
    good = write_mdd(tmp_path / "good.mdd", pos, 30.0).read_bytes()
    path = tmp_path / "bad.mdd"
    sizes = f"({len(good)} bytes, or {len(good) + 42 * 12} with a rest frame)"
    cases = [
        (good[:-4], f"truncated: header says 2 frames x 42 points {sizes}, "
                    f"file has {len(good) - 4} bytes"),
        (good + b"\0" * 4, f"too long: header says 2 frames x 42 points {sizes}, "
                           f"file has {len(good) + 4} bytes"),
        (good[:5], "truncated MDD header: 5 bytes, need 8"),
        (struct.pack(">ii", 0, 42), "MDD file has 0 frames"),
        (struct.pack(">ii", 2, -1) + good[8:], "bad MDD header: 2 frames, -1 points"),
    ]
    for data, problem in cases:
        path.write_bytes(data)
        assert error_of(path, base=base) == f"{path}: {problem}"
    small = write_mdd(tmp_path / "small.mdd", pos[:, :-1], 30.0)
    assert error_of(small, base=base) == f"{small}: MDD has 41 points, base mesh b.obj has 42 vertices"
    assert "give a base mesh" in error_of(small)


def test_pc2_written_with_base_checks_counts(tmp_path):
    faces, pos = sphere(2)
    pc2, base = write_animation(tmp_path / "c", faces, pos, None, None, "pc2", 30.0)
    small = write_animation(tmp_path / "s", faces[:70], pos[:, :41], None, None, "pc2", 30.0)[0]
    assert error_of(small, base=base) == f"{small}: PC2 has 41 points, base mesh c.obj has 42 vertices"
    assert load_animation(pc2, base=base).n_frames == 2


def test_corrupt_texture_image_is_an_error(tmp_path):
    faces, pos = sphere(1)
    uv, faces_uv = seam_uv(faces)
    write_animation(tmp_path / "s", faces, pos, uv, faces_uv, "obj", 30.0, texture=image())
    (tmp_path / "s" / "texture.png").write_bytes(b"\x89PNG not really")
    msg = error_of(tmp_path / "s")
    assert msg.startswith(f"{tmp_path / 's' / 'texture.png'}: cannot read texture image (")


def test_animation_option_on_other_formats_and_bad_fps(tmp_path):
    faces, pos = sphere(2)
    [npz] = write_animation(tmp_path / "a", faces, pos, None, None, "npz", 30.0)
    assert error_of(npz, animation="walk") == f"{npz}: --animation applies to glTF / GLB files only"
    assert error_of(npz, fps=0.0) == f"{npz}: fps must be a positive number, got 0"


def _mutate(obj, rng):
    """Replace one value somewhere inside a JSON document (in place)."""
    values = [None, -1, 0, 1, 7, 2**40, 0.5, 1e30, "x", True, [], {}, [0, 0, 0, 0]]
    while isinstance(obj, (dict, list)) and obj:
        key = rng.choice(list(obj)) if isinstance(obj, dict) else rng.randrange(len(obj))
        if rng.random() < 0.3 or not isinstance(obj[key], (dict, list)) or not obj[key]:
            obj[key] = rng.choice(values)
            return
        obj = obj[key]


def test_damaged_gltf_never_escapes_as_another_exception(tmp_path):
    """Seeded random damage to a skinned, morphed GLB's JSON and bytes: each file either reads
    or fails with a one-line GvbError."""
    import random

    path, _ = two_joint_skin(tmp_path)
    data = path.read_bytes()
    json_len = struct.unpack_from("<I", data, 12)[0]
    doc, blob = json.loads(data[20:20 + json_len]), data[28 + json_len:]
    rng = random.Random(6)
    bad = tmp_path / "bad.glb"
    outcomes = set()
    for i in range(300):
        if i % 2:
            damaged = bytearray(data)
            for _ in range(rng.randint(1, 4)):
                damaged[rng.randrange(len(damaged))] = rng.randrange(256)
            bad.write_bytes(bytes(damaged))
        else:
            d = json.loads(json.dumps(doc))
            for _ in range(rng.randint(1, 3)):
                _mutate(d, rng)
            d.pop("buffers", None)
            glb(bad, d, blob)
        try:
            load_animation(bad)
            outcomes.add("read")
        except GvbError as e:
            assert "\n" not in str(e)
            outcomes.add("error")
    assert outcomes == {"read", "error"}


# ---------------------------------------------------------------- CLI

def test_cli_animation_flag_and_format_choices(tmp_path, capsys):
    path, _ = two_joint_skin(tmp_path)
    code = cli.main(["pack", str(path), "--animation", "run", "-o", str(tmp_path / "o.mkv"),
                     "--size", "33", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"gvb: error: {path}: no animation named 'run' (has: 'bend')"
    args = cli.build_parser().parse_args(["unpack", "x.mkv", "-o", "y", "--format", "usd"])
    assert args.format == "usd"
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["unpack", "x.mkv", "-o", "y", "--format", "fbx"])


# ---------------------------------------------------------------- real data

def test_real_sequence_through_glb_and_usd(tmp_path):
    src = DATA / "pcow.npz"
    if not src.exists():
        pytest.skip("shared data not available")
    anim = load_animation(src)
    pos = anim.positions[:6]
    for fmt in ("glb", "usd"):
        [path, *_] = write_animation(tmp_path / "cow", anim.faces, pos, None, None, fmt, anim.fps)
        back = load_animation(path)
        np.testing.assert_array_equal(back.faces, anim.faces)
        np.testing.assert_allclose(back.positions, pos, atol=1e-5)
