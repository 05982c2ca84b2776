"""Readers and writers of mesh sequences (geovideo_bridge.formats)."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_animation, write_pc2
from geovideo_bridge.formats.objply import natural_key

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


# ---------------------------------------------------------------- helpers

def sphere():
    """faces (80, 3) int64, vertices (42, 3) float64."""
    m = trimesh.creation.icosphere(subdivisions=1)
    return np.asarray(m.faces, np.int64), np.asarray(m.vertices, np.float64)


def frames(n=3, perm_seed=None):
    """faces (F, 3), positions (n, V, 3): a sphere squashed differently in each frame."""
    faces, verts = sphere()
    if perm_seed is not None:  # shuffle the vertex order, remapping the faces
        perm = np.random.default_rng(perm_seed).permutation(len(verts))
        verts = verts[perm]
        faces = np.argsort(perm)[faces]
    scale = 1.0 + 0.1 * np.arange(n)[:, None, None] * np.array([1.0, -0.5, 0.25])
    return faces, verts[None] * scale + 0.01 * np.arange(n)[:, None, None]


def obj_text(verts, faces, extra=""):
    """OBJ text with exact (%.17g) coordinates and 1-based triangles."""
    v = "".join("v %.17g %.17g %.17g\n" % tuple(p) for p in verts)
    f = "".join("f %d %d %d\n" % tuple(t + 1) for t in faces)
    return v + extra + f


def write_obj(path, verts, faces, extra=""):
    Path(path).write_text(obj_text(verts, faces, extra))
    return Path(path)


def write_seq(folder, faces, positions, names=None):
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"{t + 1:04d}.obj" for t in range(len(positions))]
    for name, p in zip(names, positions):
        write_obj(folder / name, p, faces)
    return folder


def error_of(*args, **kw) -> str:
    with pytest.raises(GvbError) as info:
        load_animation(*args, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


# ---------------------------------------------------------------- reading

def test_natural_key_orders_numbers_by_value():
    names = ["f10.obj", "f2.obj", "f1.obj", "F3.obj"]
    assert sorted(names, key=natural_key) == ["f1.obj", "f2.obj", "F3.obj", "f10.obj"]


def test_folder_frames_in_natural_order(tmp_path):
    faces, pos = frames(3)
    write_seq(tmp_path / "seq", faces, pos, names=["2.obj", "10.obj", "1.obj"])
    (tmp_path / "seq" / "notes.txt").write_text("ignored")
    anim = load_animation(tmp_path / "seq")
    assert anim.frame_names == ("1.obj", "2.obj", "10.obj")
    # the file names were assigned frames 0, 1, 2 in the order 2, 10, 1
    np.testing.assert_array_equal(anim.positions, pos[[2, 0, 1]])
    assert anim.positions.dtype == np.float64 and anim.faces.dtype == np.int64


def test_vertex_order_preserved_obj_and_ply(tmp_path):
    faces, pos = frames(2, perm_seed=7)
    write_seq(tmp_path / "obj", faces, pos)
    anim = load_animation(tmp_path / "obj")
    np.testing.assert_array_equal(anim.positions, pos)
    np.testing.assert_array_equal(anim.faces, faces)
    (tmp_path / "ply").mkdir()
    for t in range(2):
        trimesh.Trimesh(pos[t], faces, process=False).export(tmp_path / "ply" / f"{t}.ply")
    anim = load_animation(tmp_path / "ply")
    np.testing.assert_allclose(anim.positions, pos, atol=1e-6)  # PLY export stores float32
    np.testing.assert_array_equal(anim.faces, faces)


def test_obj_with_vt_vn_polygons_and_negative_indices(tmp_path):
    # a unit square as one quad (with seams: corner uvs differ per face) plus two triangles
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    text = "".join("v %g %g %g\n" % tuple(v) for v in verts)
    text += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\nvn 0 0 1\n"
    text += "usemtl a\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"   # quad -> 2 triangles
    text += "usemtl b\nf 2/5/1 5/1/1 3/2/1\n"         # vertex 2 with another uv
    text += "f -4//1 -1//1 -3//1\n"                   # relative indices: 2 5 3
    path = tmp_path / "square.obj"
    path.write_text(text)
    anim = load_animation(path)
    np.testing.assert_array_equal(anim.positions[0], verts)
    np.testing.assert_array_equal(anim.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2], [1, 4, 2]])
    assert anim.frame_names == ("square.obj",)


def test_glob_pattern(tmp_path):
    faces, pos = frames(3)
    write_seq(tmp_path, faces, pos, names=["a_1.obj", "a_2.obj", "b_1.obj"])
    anim = load_animation(str(tmp_path / "a_*.obj"))
    assert anim.frame_names == ("a_1.obj", "a_2.obj")
    np.testing.assert_array_equal(anim.positions, pos[:2])


def test_progress_is_called_per_frame(tmp_path):
    faces, pos = frames(3)
    calls = []
    load_animation(write_seq(tmp_path / "s", faces, pos), progress=lambda i, n: calls.append((i, n)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_npz_round_trip(tmp_path):
    faces, pos = frames(4)
    np.savez(tmp_path / "a.npz", positions=pos.astype(np.float32), faces=faces.astype(np.int32))
    anim = load_animation(tmp_path / "a.npz", fps=24)
    np.testing.assert_array_equal(anim.positions, pos.astype(np.float32))
    np.testing.assert_array_equal(anim.faces, faces)
    assert anim.fps == 24 and anim.positions.dtype == np.float64 and anim.faces.dtype == np.int64
    np.savez(tmp_path / "b.npz", positions=pos, faces=faces, fps=12.5)
    assert load_animation(tmp_path / "b.npz").fps == 12.5
    assert load_animation(tmp_path / "b.npz", fps=25).fps == 25


def test_pc2_round_trip_with_base(tmp_path):
    faces, pos = frames(5, perm_seed=3)
    pc2 = write_pc2(tmp_path / "a.pc2", pos, start_frame=1.0, sample_rate=1.0)
    raw = pc2.read_bytes()
    assert raw[:12] == b"POINTCACHE2\0"
    assert struct.unpack("<iiffi", raw[12:32]) == (1, pos.shape[1], 1.0, 1.0, 5)
    assert len(raw) == 32 + pos.size * 4
    base = write_obj(tmp_path / "base.obj", pos[0], faces)
    anim = load_animation(pc2, base=base)
    np.testing.assert_array_equal(anim.positions, pos.astype(np.float32))
    np.testing.assert_array_equal(anim.faces, faces)


# ---------------------------------------------------------------- writing

@pytest.mark.parametrize("fmt", ["obj", "ply", "npz"])
def test_writers_round_trip(tmp_path, fmt):
    faces, pos = frames(3, perm_seed=1)
    uv = np.random.default_rng(0).random((pos.shape[1], 2))
    calls = []
    written = write_animation(tmp_path / "out", faces, pos, uv, faces, fmt, 24.0,
                              progress=lambda i, n: calls.append(i))
    assert calls[-1] == 3
    if fmt == "npz":
        assert written == [tmp_path / "out.npz"]
        anim = load_animation(written[0])
        assert anim.fps == 24.0
    else:
        assert [p.name for p in written] == [f"frame_000{t}.{fmt}" for t in (1, 2, 3)]
        anim = load_animation(tmp_path / "out")
    np.testing.assert_allclose(anim.positions, pos, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(anim.faces, faces)
    assert sorted(p.name for p in tmp_path.iterdir()) == [written[0].name if fmt == "npz" else "out"]


def test_obj_writer_text_and_float32_precision(tmp_path):
    faces, pos = frames(2)
    pos = pos.astype(np.float32)
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]])
    faces_uv = np.tile([0, 1, 2], (len(faces), 1))
    write_animation(tmp_path, faces, pos, uv, faces_uv, "obj", 30)
    text = (tmp_path / "frame_0002.obj").read_text()
    assert text.count("\nvt ") == 3
    first_face = re.search(r"^f .*$", text, re.M).group(0)
    a, b, c = faces[0] + 1
    assert first_face == f"f {a}/1 {b}/2 {c}/3"
    anim = load_animation(tmp_path / "frame_0002.obj")
    np.testing.assert_array_equal(anim.positions[0].astype(np.float32), pos[1])


def test_ply_writer_keeps_per_vertex_uv(tmp_path):
    faces, pos = frames(1)
    uv = np.random.default_rng(2).random((pos.shape[1], 2))
    write_animation(tmp_path / "p", faces, pos, uv, faces, "ply", 30)
    data = (tmp_path / "p" / "frame_0001.ply").read_bytes()
    assert b"binary_little_endian" in data[:200] and b"property double s" in data[:400]


def test_npz_writer_keys_and_dtypes(tmp_path):
    faces, pos = frames(2)
    uv = np.random.default_rng(2).random((pos.shape[1], 2))
    (tmp_path / "d").mkdir()
    [path] = write_animation(tmp_path / "d", faces, pos, uv, faces, "npz", 25)
    assert path == tmp_path / "d" / "animation.npz"
    with np.load(path) as z:
        assert z["positions"].dtype == np.float32 and z["positions"].shape == pos.shape
        assert z["faces"].dtype == np.int32 and z["faces_uv"].dtype == np.int32
        assert z["uv"].dtype == np.float32 and float(z["fps"]) == 25


def test_writer_error_leaves_no_output(tmp_path):
    faces, pos = frames(3)

    def fail(i, n):
        if i == 2:
            raise RuntimeError("stop")

    for fmt in ("obj", "ply"):
        with pytest.raises(RuntimeError):
            write_animation(tmp_path / fmt, faces, pos, None, None, fmt, 30, progress=fail)
    assert list(tmp_path.iterdir()) == []


def test_rewriting_a_folder_drops_stale_frames(tmp_path):
    faces, pos = frames(3)
    write_animation(tmp_path / "o", faces, pos, None, None, "obj", 30)
    write_animation(tmp_path / "o", faces, pos[:2], None, None, "obj", 30)
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["frame_0001.obj", "frame_0002.obj"]


def test_unknown_output_format(tmp_path):
    faces, pos = frames(1)
    with pytest.raises(GvbError, match="unknown output format 'stl'"):
        write_animation(tmp_path / "x", faces, pos, None, None, "stl", 30)


# ---------------------------------------------------------------- bad input

def test_missing_path(tmp_path):
    assert error_of(tmp_path / "nope") == f"{tmp_path / 'nope'}: does not exist"


def test_empty_folder_and_glob(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "a.txt").write_text("x")
    assert error_of(tmp_path / "empty") == f"{tmp_path / 'empty'}: no OBJ or PLY frames found"
    pattern = str(tmp_path / "*.obj")
    assert error_of(pattern) == f"{pattern}: no OBJ or PLY frames found"


def test_mixed_obj_and_ply(tmp_path):
    faces, pos = frames(1)
    write_obj(tmp_path / "1.obj", pos[0], faces)
    trimesh.Trimesh(pos[0], faces, process=False).export(tmp_path / "2.ply")
    msg = error_of(tmp_path)
    assert msg.startswith(str(tmp_path)) and "OBJ (1) and PLY (1)" in msg


def test_unparseable_obj_names_frame_and_line(tmp_path):
    faces, pos = frames(3)
    write_seq(tmp_path, faces, pos)
    (tmp_path / "0002.obj").write_text("v 0 0 0\nv 1 oops 0\nv 0 1 0\nf 1 2 3\n")
    assert error_of(tmp_path) == f"{tmp_path / '0002.obj'}: cannot parse OBJ line 2: 'v 1 oops 0'"


def test_unparseable_ply(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
    msg = error_of(tmp_path / "bad.ply")
    assert msg.startswith(f"{tmp_path / 'bad.ply'}: cannot parse PLY file")


def test_vertex_count_differs(tmp_path):
    faces, pos = frames(3)
    write_seq(tmp_path / "horse", faces, pos)
    write_obj(tmp_path / "horse" / "0003.obj", np.vstack([pos[2], [[9, 9, 9]]]), faces)
    n = pos.shape[1]
    assert error_of(tmp_path / "horse") == (
        f"{tmp_path / 'horse' / '0003.obj'}: frame has {n + 1} vertices, frame 0 (0001.obj) has {n}")


def test_faces_differ(tmp_path):
    faces, pos = frames(3)
    write_seq(tmp_path, faces, pos)
    other = faces.copy()
    other[5] = other[5][::-1]
    write_obj(tmp_path / "0002.obj", pos[1], other)
    msg = error_of(tmp_path)
    assert msg.startswith(f"{tmp_path / '0002.obj'}: faces differ from frame 0 (0001.obj): 1 of 80")
    write_obj(tmp_path / "0002.obj", pos[1], faces[:-1])
    assert error_of(tmp_path) == f"{tmp_path / '0002.obj'}: frame has 79 faces, frame 0 (0001.obj) has 80"


def test_nan_coordinates_in_frame_file(tmp_path):
    faces, pos = frames(3)
    pos[1, [4, 9]] = [np.nan, 0, np.inf]
    write_seq(tmp_path, faces, pos)
    msg = error_of(tmp_path)
    assert msg == f"{tmp_path / '0002.obj'}: frame has 2 vertices with NaN or inf coordinates (first: vertex 4)"


def test_nan_coordinates_in_npz(tmp_path):
    faces, pos = frames(3)
    pos[2, 7, 1] = np.nan
    np.savez(tmp_path / "a.npz", positions=pos, faces=faces)
    assert error_of(tmp_path / "a.npz") == (
        f"{tmp_path / 'a.npz'}: frame 2 has 1 vertex with NaN or inf coordinates (first: vertex 7)")


def test_mesh_without_faces(tmp_path):
    write_obj(tmp_path / "pts.obj", np.eye(3), np.zeros((0, 3), int))
    assert error_of(tmp_path / "pts.obj") == f"{tmp_path / 'pts.obj'}: mesh has no faces"
    (tmp_path / "empty.obj").write_text("# nothing\n")
    assert error_of(tmp_path / "empty.obj") == f"{tmp_path / 'empty.obj'}: mesh has no faces"


def test_face_index_out_of_range(tmp_path):
    write_obj(tmp_path / "a.obj", np.eye(3), np.array([[0, 1, 7]]))
    assert error_of(tmp_path / "a.obj") == (
        f"{tmp_path / 'a.obj'}: face indices out of range: found 0..7 (0-based), mesh has 3 vertices")
    (tmp_path / "z.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")  # OBJ is 1-based
    assert "cannot parse OBJ line 4: 'f 0 1 2'" in error_of(tmp_path / "z.obj")
    np.savez(tmp_path / "a.npz", positions=np.zeros((2, 3, 3)), faces=np.array([[0, 1, -1]]))
    assert error_of(tmp_path / "a.npz").endswith("found -1..1 (0-based), mesh has 3 vertices")


@pytest.mark.parametrize("keys, problem", [
    (("faces",), "missing key 'positions' (has: faces)"),
    (("positions",), "missing key 'faces' (has: positions)"),
    ((), "missing key 'positions' and 'faces' (has: other)"),
])
def test_npz_missing_keys(tmp_path, keys, problem):
    faces, pos = frames(2)
    arrays = {"positions": pos, "faces": faces}
    np.savez(tmp_path / "a.npz", **{k: arrays[k] for k in keys}, **({} if keys else {"other": 1}))
    assert error_of(tmp_path / "a.npz") == f"{tmp_path / 'a.npz'}: {problem}"


def test_npz_bad_shapes_and_zero_frames(tmp_path):
    faces, pos = frames(2)
    path = tmp_path / "a.npz"
    np.savez(path, positions=pos[..., :2], faces=faces)
    assert error_of(path) == f"{path}: positions must be T x V x 3, got shape (2, 42, 2)"
    np.savez(path, positions=pos[0], faces=faces)
    assert error_of(path) == f"{path}: positions must be T x V x 3, got shape (42, 3)"
    np.savez(path, positions=pos, faces=np.zeros((5, 4), int))
    assert error_of(path) == f"{path}: faces must be F x 3, got shape (5, 4)"
    np.savez(path, positions=pos[:0], faces=faces)
    assert error_of(path) == f"{path}: contains 0 frames"


def test_npz_not_a_zip(tmp_path):
    (tmp_path / "a.npz").write_bytes(b"not a zip at all")
    assert error_of(tmp_path / "a.npz").startswith(f"{tmp_path / 'a.npz'}: cannot read npz file")


def test_pc2_needs_base(tmp_path):
    pc2 = write_pc2(tmp_path / "a.pc2", frames(2)[1])
    msg = error_of(pc2)
    assert msg.startswith(f"{pc2}: ") and "base mesh" in msg
    assert error_of(pc2, base=tmp_path / "no.obj") == f"{tmp_path / 'no.obj'}: does not exist"


def test_pc2_point_count_differs_from_base(tmp_path):
    faces, pos = frames(2)
    pc2 = write_pc2(tmp_path / "a.pc2", pos[:, :-1])
    base = write_obj(tmp_path / "base.obj", pos[0], faces)
    assert error_of(pc2, base=base) == f"{pc2}: PC2 has 41 points, base mesh base.obj has 42 vertices"


def test_pc2_bad_files(tmp_path):
    faces, pos = frames(2)
    base = write_obj(tmp_path / "base.obj", pos[0], faces)
    good = write_pc2(tmp_path / "good.pc2", pos).read_bytes()
    path = tmp_path / "bad.pc2"
    cases = [
        (good[:-4], f"truncated: header says 2 samples x 42 points ({len(good)} bytes), "
                    f"file has {len(good) - 4} bytes"),
        (good + b"\0" * 12, f"too long: header says 2 samples x 42 points ({len(good)} bytes), "
                            f"file has {len(good) + 12} bytes"),
        (good[:20], "truncated PC2 header: 20 bytes, need 32"),
        (b"POINTCACHE3\0" + good[12:], "bad PC2 header: signature b'POINTCACHE3\\x00', "
                                       "expected b'POINTCACHE2\\x00'"),
        (good[:12] + struct.pack("<i", 2) + good[16:], "bad PC2 header: version 2, expected 1"),
        (good[:28] + struct.pack("<i", 0), "PC2 file has 0 samples"),
    ]
    for data, problem in cases:
        path.write_bytes(data)
        assert error_of(path, base=base) == f"{path}: {problem}"


def test_unknown_input_suffix(tmp_path):
    (tmp_path / "a.stl").write_text("solid")
    assert "unknown input format" in error_of(tmp_path / "a.stl")


# ---------------------------------------------------------------- real data

def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


def test_real_horse_gallop():
    anim = load_animation(need(DATA / "horse-gallop"))
    assert anim.positions.shape == (48, 8431, 3)
    assert anim.faces.shape == (16843, 3)
    assert anim.frame_names[0] == "0001.obj" and anim.frame_names[-1] == "0048.obj"
    assert np.isfinite(anim.positions).all()


def test_real_pcow():
    anim = load_animation(need(DATA / "pcow.npz"))
    assert anim.positions.shape == (204, 2904, 3)
    assert anim.faces.shape == (5804, 3)
