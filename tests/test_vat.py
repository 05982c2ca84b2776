"""gvb unpack --format vat: OpenVAT's texture layout, the remap JSON, the GLB's TEXCOORD_1 and
the decode an engine's vertex shader does, for every frame and vertex."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pygltflib
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_animation
from geovideo_bridge.formats.vat import vat_layout, write_vat
from geovideo_bridge.pipeline import pack, unpack

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


# ---------------------------------------------------------------- an engine's view of the files

def read_glb(path: Path) -> dict[str, np.ndarray]:
    """The GLB's primitive: POSITION, TEXCOORD_0/1 (and COLOR_0) arrays and the faces."""
    g = pygltflib.GLTF2.load(str(path))
    blob = g.binary_blob()
    prim = g.meshes[0].primitives[0]

    def array(index: int) -> np.ndarray:
        acc = g.accessors[index]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
        dtype = {5126: "<f4", 5123: "<u2", 5125: "<u4"}[acc.componentType]
        view = g.bufferViews[acc.bufferView]
        assert view.byteOffset % 4 == 0 and view.byteOffset + view.byteLength <= len(blob)
        values = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        assert acc.count * width * values.itemsize <= view.byteLength
        return values.reshape(acc.count, width) if width > 1 else values

    out = {name: array(getattr(prim.attributes, name)) for name in ("POSITION", "TEXCOORD_0", "TEXCOORD_1")}
    if prim.attributes.COLOR_0 is not None:
        out["COLOR_0"] = array(prim.attributes.COLOR_0)
    out["faces"] = array(prim.indices).reshape(-1, 3).astype(np.int64)
    out["gltf"] = g
    return out


def read_texture(path: Path) -> np.ndarray:
    """(H, W, 3) texel values: uint16 codes of a PNG, float16/32 of an EXR (row 0 at the top)."""
    if path.suffix == ".png":
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint16 and image.ndim == 3 and image.shape[2] == 3
        return image[..., ::-1]
    channels = OpenEXR.File(str(path), separate_channels=True).channels()
    assert sorted(channels) == ["B", "G", "R"]
    return np.stack([channels[c].pixels for c in "RGB"], axis=-1)


def engine_positions(json_path: Path) -> tuple[np.ndarray, dict, dict]:
    """What a VAT vertex shader computes: for each GLB vertex and frame t, the texel at
    (TEXCOORD_1.u, TEXCOORD_1.v + t / H), remapped with Min / Max, turned from Blender axes back
    to Y-up (R, B, -G) and added to POSITION. Returns (T, M, 3) positions, the JSON, the GLB."""
    info = json.loads(json_path.read_text())
    glb = read_glb(json_path.with_name(info["gvb"]["mesh"]))
    texels = read_texture(json_path.with_name(info["gvb"]["texture"]))
    remap = info["os-remap"]
    frames, (height, width) = remap["Frames"], texels.shape[:2]
    assert (info["gvb"]["width"], info["gvb"]["height"]) == (width, height)
    scale = 65535.0 if texels.dtype == np.uint16 else 1.0
    lo, hi = np.array(remap["Min"]), np.array(remap["Max"])
    uv1 = glb["TEXCOORD_1"].astype(np.float64)
    out = []
    for t in range(frames):
        col = np.floor(uv1[:, 0] * width).astype(int)
        row = np.floor((uv1[:, 1] + t / height) * height).astype(int)
        c = texels[row, col].astype(np.float64) / scale
        offset = lo + c * (hi - lo)
        out.append(glb["POSITION"] + np.stack([offset[:, 0], offset[:, 2], -offset[:, 1]], axis=1))
    return np.stack(out), info, glb


def wave(n_frames: int, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """faces (F, 3) of a strip over n_vertices points, positions (T, V, 3) moving in all axes."""
    rng = np.random.default_rng(7)
    base = rng.normal(size=(n_vertices, 3)) * [1.0, 2.0, 0.5]
    t = np.arange(n_frames)[:, None, None]
    positions = base + 0.3 * np.sin(t + base[None]) * [1.0, -0.5, 2.0]
    i = np.arange(n_vertices - 2)
    return np.stack([i, i + 1, i + 2], axis=1), positions


def step(info: dict) -> np.ndarray:
    """The quantization step per channel in the mesh's axes: (Max - Min) / 65535."""
    span = np.array(info["os-remap"]["Max"]) - np.array(info["os-remap"]["Min"])
    return span[[0, 2, 1]] / 65535.0


# ---------------------------------------------------------------- layout

def test_layout_rule():
    single = vat_layout(4098, 16)  # OpenVAT's "Use Single Row": one column per vertex, one row per frame
    assert (single.width, single.height, single.wraps) == (4098, 16, 1)
    big = vat_layout(66049, 204)  # a 257 x 257 grid: wrapped at a power of two, nearly square
    assert (big.width, big.height, big.wraps) == (4096, 4096, 17)
    assert 17 * 204 <= 4096 < 2 * 17 * 204
    small = vat_layout(150, 5, max_width=64)  # w 64 gives 64 x 16 (too flat), w 32 gives 32 x 32
    assert (small.width, small.height, small.wraps) == (32, 32, 5)


def test_wrapped_texels_and_uv1_centres():
    layout = vat_layout(150, 5, max_width=64)
    values = np.arange(5 * 150 * 3, dtype=np.float32).reshape(5, 150, 3)
    image = layout.place(values)
    assert image.shape == (32, 32, 3)
    for i in (0, 31, 32, 37, 149):
        for t in range(5):  # vertex i, frame t: column i mod W, row floor(i / W) * T + t
            np.testing.assert_array_equal(image[(i // 32) * 5 + t, i % 32], values[t, i])
    assert not image[25:].any() and not image[20:25, 150 - 128:].any()  # unused texels are zero
    texel = layout.uv1().astype(np.float64) * [32, 32] - 0.5  # every uv1 is a texel centre ...
    np.testing.assert_allclose(texel, np.round(texel), atol=1e-4)
    i = np.arange(150)  # ... the vertex's own, in frame 0
    np.testing.assert_array_equal(np.round(texel).astype(int), np.stack([i % 32, (i // 32) * 5], 1))


# ---------------------------------------------------------------- files decode to the positions

@pytest.mark.parametrize("max_width", [8192, 64])
def test_png16_decodes_to_every_frame_and_vertex(tmp_path, max_width):
    faces, pos = wave(7, 150)
    paths = write_vat(tmp_path / "w.glb", faces, pos, None, None, 24.0, max_width=max_width)
    assert [p.name for p in paths] == ["w.glb", "w_vat.png", "w-remap_info.json"]
    decoded, info, glb = engine_positions(paths[2])
    assert info["os-remap"]["Frames"] == 7 and info["gvb"]["vertices"] == 150
    assert info["animations"]["animation"] == {"startFrame": 1, "endFrame": 7, "framerate": 24, "looping": True}
    assert info["gvb"]["wraps"] == (1 if max_width == 8192 else 5)
    np.testing.assert_array_equal(glb["faces"], faces)  # no uv: no split, GLB vertex i is vertex i
    err = np.abs(decoded - pos)
    assert (err <= step(info) / 2 + 1e-6).all(), err.max(axis=(0, 1))
    assert err.max() > 0  # quantized, not exact
    np.testing.assert_allclose(glb["POSITION"], pos[0], atol=1e-6)  # the rest pose is frame 0


def test_exr_float_holds_the_offsets_exactly_and_exr_half_normalized(tmp_path):
    faces, pos = wave(4, 90)
    paths = write_vat(tmp_path / "f.glb", faces, pos, None, None, 30.0, vat_format="exr-float")
    info = json.loads(paths[2].read_text())
    assert paths[1].name == "f_vat.exr" and info["gvb"]["encoding"] == "offset"
    assert info["os-remap"]["Min"] == [0.0] * 3 and info["os-remap"]["Max"] == [1.0] * 3  # identity
    texels = read_texture(paths[1])
    assert texels.dtype == np.float32 and texels.shape == (4, 90, 3)
    d = pos - pos[0]
    np.testing.assert_array_equal(texels, np.stack([d[..., 0], -d[..., 2], d[..., 1]], -1).astype(np.float32))
    decoded, _, _ = engine_positions(paths[2])
    np.testing.assert_allclose(decoded, pos, rtol=0, atol=1e-6)

    paths = write_vat(tmp_path / "h.glb", faces, pos, None, None, 30.0, vat_format="exr-half")
    info = json.loads(paths[2].read_text())
    texels = read_texture(paths[1])
    assert texels.dtype == np.float16 and 0 <= texels.min() and texels.max() <= 1
    decoded, _, _ = engine_positions(paths[2])
    assert (np.abs(decoded - pos) <= step(info) * 65535 * 2.0 ** -12 + 1e-6).all()


def test_seams_colors_and_texture_in_the_glb(tmp_path, sample_anims):
    anim = sample_anims["sphere"]
    rng = np.random.default_rng(1)
    n = anim.n_vertices
    uv = rng.random((anim.faces.size, 2))  # every corner its own uv: every corner its own GLB vertex
    faces_uv = np.arange(anim.faces.size).reshape(-1, 3)
    tex = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    colors = rng.random((n, 3))
    paths = write_animation(tmp_path / "s", anim.faces, anim.positions, uv, faces_uv, "vat", 25.0,
                            texture=tex, colors=colors)
    assert paths[0] == tmp_path / "s.glb"
    decoded, info, glb = engine_positions(paths[2])
    assert len(glb["POSITION"]) == anim.faces.size and info["gvb"]["vertices"] == n  # texture: n columns
    # corner by corner: the same position in every frame, the same uv and colour
    assert (np.abs(decoded[:, glb["faces"]] - anim.positions[:, anim.faces]) <= step(info) / 2 + 1e-6).all()
    np.testing.assert_allclose(glb["TEXCOORD_0"][glb["faces"]], uv[faces_uv] * [1, -1] + [0, 1], atol=1e-6)
    np.testing.assert_allclose(glb["COLOR_0"][glb["faces"]], colors[anim.faces], atol=1e-6)
    g = glb["gltf"]
    material = g.materials[g.meshes[0].primitives[0].material]
    assert material.pbrMetallicRoughness.baseColorTexture.texCoord == 0 and g.images[0].mimeType == "image/png"
    # gvb's own glTF reader takes the file too: a static mesh in the rest pose
    back = load_animation(paths[0])
    assert back.n_frames == 1 and back.texture is not None
    np.testing.assert_allclose(back.positions[0][back.faces], anim.positions[0][anim.faces], atol=1e-6)


def test_glb_structure(tmp_path):
    faces, pos = wave(3, 40)
    path = write_vat(tmp_path / "v.glb", faces, pos, None, None, 30.0)[0]
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    glb = read_glb(path)
    g = glb["gltf"]
    prim = g.meshes[0].primitives[0]
    counts = {g.accessors[a].count for a in (prim.attributes.POSITION, prim.attributes.TEXCOORD_0,
                                              prim.attributes.TEXCOORD_1)}
    assert counts == {40} and glb["faces"].max() < 40 and not prim.targets and not g.animations
    acc = g.accessors[prim.attributes.POSITION]
    assert acc.min == glb["POSITION"].min(0).tolist() and acc.max == glb["POSITION"].max(0).tolist()
    np.testing.assert_array_equal(glb["TEXCOORD_0"], glb["TEXCOORD_1"])  # no uv of its own: uv1 twice


def test_errors(tmp_path):
    faces, pos = wave(2, 10)
    with pytest.raises(GvbError, match="taller than 16384"):
        write_vat(tmp_path / "x.glb", faces, np.zeros((20000, 10, 3)), None, None, 30.0)
    with pytest.raises(GvbError, match="applies to --format vat only"):
        write_animation(tmp_path / "x", faces, pos, None, None, "obj", 30.0, vat_format="png16")
    with pytest.raises(GvbError, match="unknown VAT format"):
        write_vat(tmp_path / "x.glb", faces, pos, None, None, 30.0, vat_format="tiff")
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- gvb unpack --format vat

@pytest.fixture(scope="module")
def packed_files(tmp_path_factory, sample_anims):
    """A sphere packed with its connectivity kept and the textured sheet, both at 33 x 33."""
    d = tmp_path_factory.mktemp("vat")
    sphere = sample_anims["sphere"]
    pack(sphere, d / "sphere.mkv", size=33, keep_connectivity=True)
    pack(load_animation(SAMPLES / "textured-sheet.glb"), d / "sheet.mkv", size=33)
    return {"sphere": (d / "sphere.mkv", sphere), "sheet": d / "sheet.mkv"}


def test_cli_unpack_vat_grid_mesh(tmp_path, capsys, packed_files):
    mkv, _ = packed_files["sphere"]
    assert main(["unpack", str(mkv), "-o", str(tmp_path / "out"), "--format", "vat", "-q"]) == 0
    assert "3 file(s)" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out-remap_info.json", "out.glb", "out_vat.png"]
    ref = unpack(mkv)
    decoded, info, glb = engine_positions(tmp_path / "out-remap_info.json")
    assert info["gvb"]["vertices"] == ref.positions.shape[1] and info["animations"]["animation"]["framerate"] == 25
    assert len(glb["POSITION"]) > ref.positions.shape[1]  # the grid's seam vertices split by their uvs
    err = np.abs(decoded[:, glb["faces"]] - ref.positions[:, ref.faces])
    assert (err <= step(info) / 2 + 1e-6).all()
    # an existing output is kept without --force
    assert main(["unpack", str(mkv), "-o", str(tmp_path / "out"), "--format", "vat", "-q"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_cli_unpack_vat_original_connectivity_exr(tmp_path, packed_files):
    mkv, sphere = packed_files["sphere"]
    rc = main(["unpack", str(mkv), "-o", str(tmp_path), "--format", "vat", "--original-connectivity",
               "--vat-format", "exr-float", "--frames", "1:5", "-q"])
    assert rc == 0
    decoded, info, glb = engine_positions(tmp_path / "animation-remap_info.json")
    assert info["gvb"]["vertices"] == len(glb["POSITION"]) == sphere.n_vertices and info["os-remap"]["Frames"] == 4
    np.testing.assert_array_equal(glb["faces"], sphere.faces)
    ref = unpack(mkv, original_connectivity=True, frames="1:5")
    np.testing.assert_allclose(decoded, ref.positions, rtol=0, atol=1e-5)


def test_cli_unpack_vat_keeps_the_grid_texture(tmp_path, packed_files):
    assert main(["unpack", str(packed_files["sheet"]), "-o", str(tmp_path / "sheet.glb"), "--format", "vat",
                 "--vat-format", "exr-half", "-q"]) == 0
    g = pygltflib.GLTF2.load(str(tmp_path / "sheet.glb"))
    image = g.images[0]
    view = g.bufferViews[image.bufferView]
    png = g.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    assert png[:4] == b"\x89PNG" and g.meshes[0].primitives[0].attributes.TEXCOORD_1 is not None
    assert (tmp_path / "sheet_vat.exr").is_file()
    assert OpenEXR.File(io.BytesIO((tmp_path / "sheet_vat.exr").read_bytes())).header()["compression"] \
        == OpenEXR.ZIP_COMPRESSION
