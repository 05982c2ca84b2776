"""The `gvb` command line: one-line errors with exit status 2 and no output; pack/unpack/info/demo."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from geovideo_bridge.cli import main
from geovideo_bridge.container.sideband import encode_sideband, to_json
from geovideo_bridge.container.track import open_gvb, read_sideband, write_gvb
from geovideo_bridge.formats import load_animation, write_animation, write_pc2
from geovideo_bridge.metrics import surface_distance
from geovideo_bridge.pipeline import read_header
from geovideo_bridge.samples import deforming_sphere


# ---------------------------------------------------------------- helpers

def obj_text(verts: np.ndarray, faces: np.ndarray) -> str:
    v = "".join("v %.17g %.17g %.17g\n" % tuple(p) for p in verts)
    return v + "".join("f %d %d %d\n" % tuple(t + 1) for t in faces)


def write_obj_frames(folder: Path, faces: np.ndarray, positions: np.ndarray) -> list[Path]:
    """folder/0001.obj ... one OBJ per frame; returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for t, p in enumerate(positions):
        paths.append(folder / f"{t + 1:04d}.obj")
        paths[-1].write_text(obj_text(p, faces))
    return paths


def small_sphere(frames: int = 5):
    """faces (80, 3), positions (frames, 42, 3): an icosphere squashed a little more each frame."""
    m = trimesh.creation.icosphere(subdivisions=1)
    v = np.asarray(m.vertices, np.float64)
    scale = 1 + 0.05 * np.arange(frames)[:, None, None] * np.array([1.0, -0.5, 0.3])
    return np.asarray(m.faces, np.int64), v[None] * scale


def two_frames(verts: np.ndarray) -> np.ndarray:
    return np.stack([verts, 1.1 * verts])


def moebius_strip(n: int = 24, w: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A triangulated Moebius strip: faces (2 n w, 3), vertices (n (w + 1), 3); one edge-manifold piece."""
    u = np.linspace(0, 2 * np.pi, n, endpoint=False)
    s = np.linspace(-0.3, 0.3, w + 1)
    uu, ss = np.meshgrid(u, s, indexing="ij")
    r = 1 + ss * np.cos(uu / 2)
    verts = np.stack([r * np.cos(uu), r * np.sin(uu), ss * np.sin(uu / 2)], -1).reshape(-1, 3)

    def vid(i, j):
        return i * (w + 1) + j

    faces = []
    for i in range(n):
        for j in range(w):
            a, d = vid(i, j), vid(i, j + 1)
            if i < n - 1:
                b, c = vid(i + 1, j), vid(i + 1, j + 1)
            else:  # the half twist: strip position s meets -s
                b, c = vid(0, w - j), vid(0, w - j - 1)
            faces += [[a, b, c], [a, c, d]]
    return np.asarray(faces, np.int64), verts


def run_gvb(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(err: str, names: str, *what: str) -> str:
    """err is exactly one line 'gvb: error: ...' naming `names` and matching each regex in `what`."""
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("gvb: error: "), line
    assert "Traceback" not in err
    assert names in line, f"{names!r} not named in: {line}"
    for pattern in what:
        assert re.search(pattern, line, re.IGNORECASE), f"{pattern!r} not in: {line}"
    return line


# ---------------------------------------------------------------- bad inputs

def case_missing(d: Path):
    p = d / "no-such-folder"
    return [str(p)], str(p), [r"does not exist"]


def case_empty_folder(d: Path):
    p = d / "empty"
    p.mkdir()
    return [str(p)], str(p), [r"no OBJ or PLY frames"]


def case_frame_missing_vertex(d: Path):
    faces, pos = small_sphere()
    paths = write_obj_frames(d / "frames", faces, pos)
    last = len(pos[2]) - 1
    keep = ~(faces == last).any(axis=1)
    paths[2].write_text(obj_text(pos[2][:last], faces[keep]))  # frame 3: one vertex less
    return [str(d / "frames")], str(paths[2]), [rf"\b{last}\b vertices", rf"\b{last + 1}\b"]


def case_frame_faces_differ(d: Path):
    faces, pos = small_sphere()
    paths = write_obj_frames(d / "frames", faces, pos)
    other = faces.copy()
    other[[10, 11]] = other[[11, 10]]  # same vertex count, same face count, other face list
    paths[2].write_text(obj_text(pos[2], other))
    return [str(d / "frames")], str(paths[2]), [r"faces differ", r"0001\.obj"]


def case_nan_npz(d: Path):
    faces, pos = small_sphere()
    pos[1, 7, 2] = np.nan
    p = d / "nan.npz"
    np.savez(p, positions=pos, faces=faces)
    return [str(p)], str(p), [r"NaN", r"frame 1\b", r"vertex 7\b"]


def case_nan_obj(d: Path):
    faces, pos = small_sphere()
    pos[3, 5, 0] = np.nan
    paths = write_obj_frames(d / "frames", faces, pos)
    return [str(d / "frames")], str(paths[3]), [r"NaN", r"vertex 5\b"]


def case_non_manifold(d: Path):
    # three triangles on the edge 0-1, the rest of the surface closed around it
    verts = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], np.float64)
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    p = d / "fin.npz"
    np.savez(p, positions=two_frames(verts), faces=faces)
    return [str(p)], str(p), [r"non-manifold", r"shared by more than two faces"]


def case_zero_frames(d: Path):
    faces, pos = small_sphere()
    p = d / "zero.npz"
    np.savez(p, positions=np.zeros((0, pos.shape[1], 3)), faces=faces)
    return [str(p)], str(p), [r"\b0 frames"]


def case_two_pieces(d: Path):
    m = trimesh.creation.icosphere(subdivisions=1)
    v = np.asarray(m.vertices)
    verts = np.concatenate([v, v + [3.0, 0, 0]])
    faces = np.concatenate([m.faces, m.faces + len(v)])
    p = d / "two.npz"
    np.savez(p, positions=two_frames(verts), faces=faces)
    return [str(p)], str(p), [r"\b2 separate connected pieces"]


def case_moebius(d: Path):
    faces, verts = moebius_strip()
    # really one edge-manifold piece, so only the missing orientation can be the problem
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    assert counts.max() == 2
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(verts),) * 2)
    assert connected_components(graph, directed=False)[0] == 1
    p = d / "moebius.npz"
    np.savez(p, positions=two_frames(verts), faces=faces)
    return [str(p)], str(p), [r"not orientable", r"disk"]


def case_pc2_without_base(d: Path):
    faces, pos = small_sphere()
    p = write_pc2(d / "anim.pc2", pos)
    return [str(p)], str(p), [r"base mesh"]


BAD_INPUTS = {
    "missing": case_missing,
    "empty-folder": case_empty_folder,
    "frame-missing-vertex": case_frame_missing_vertex,
    "frame-faces-differ": case_frame_faces_differ,
    "nan-npz": case_nan_npz,
    "nan-obj": case_nan_obj,
    "zero-frames": case_zero_frames,
    "moebius": case_moebius,
    "pc2-without-base": case_pc2_without_base,
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_line_error_and_no_output(tmp_path, capsys, case):
    inputs = tmp_path / "in"
    inputs.mkdir()
    args, names, what = BAD_INPUTS[case](inputs)
    out = tmp_path / "out"
    out.mkdir()
    rc, stdout, err = run_gvb(capsys, "pack", *args, "-o", str(out / "x.mkv"), "--size", "65", "-q")
    assert rc == 2
    assert stdout == ""
    assert_one_line_error(err, names, *what)
    assert list(out.iterdir()) == []  # no .mkv, no .gvb-* temporaries
    # without -q the progress lines come first, the error is still the one last line
    rc, _, err = run_gvb(capsys, "pack", *args, "-o", str(out / "x.mkv"), "--size", "65")
    lines = err.strip("\n").splitlines()
    assert rc == 2 and "Traceback" not in err
    assert [ln for ln in lines if ln.startswith("gvb: error: ")] == lines[-1:]
    assert all(ln.startswith("gvb: ") for ln in lines)
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("case, logged", [(case_non_manifold, r"non-manifold edge|sheet|split"),
                                           (case_two_pieces, r"2 parts: 2 closed")])
def test_inputs_once_refused_are_repaired_or_packed_as_parts(tmp_path, capsys, case, logged):
    """A non-manifold edge is repaired, two pieces become two charts of one image (issue 12)."""
    inputs = tmp_path / "in"
    inputs.mkdir()
    args, _, _ = case(inputs)
    rc, stdout, err = run_gvb(capsys, "pack", *args, "-o", str(tmp_path / "x.mkv"))
    assert rc == 0, err
    assert re.search(logged, err), err
    assert "image size 129x129" in err  # chosen, and said why
    rc, stdout, err = run_gvb(capsys, "unpack", str(tmp_path / "x.mkv"), "-o", str(tmp_path / "x.npz"))
    assert rc == 0, err


@pytest.mark.parametrize("size", ["100", "64", "5"])
def test_bad_size_is_refused(tmp_path, capsys, size):
    faces, pos = small_sphere()
    src = tmp_path / "ok.npz"
    np.savez(src, positions=pos, faces=faces)
    out = tmp_path / "out"
    out.mkdir()
    rc, stdout, err = run_gvb(capsys, "pack", str(src), "-o", str(out / "x.mkv"), "--size", size, "-q")
    assert rc == 2 and stdout == ""
    assert_one_line_error(err, "--size", rf"\b{size}\b", r"2\^k \+ 1")
    assert list(out.iterdir()) == []


def test_missing_output_folder_is_refused(tmp_path, capsys):
    faces, pos = small_sphere()
    src = tmp_path / "ok.npz"
    np.savez(src, positions=pos, faces=faces)
    target = tmp_path / "nowhere" / "x.mkv"
    rc, _, err = run_gvb(capsys, "pack", str(src), "-o", str(target), "--size", "65", "-q")
    assert rc == 2
    assert_one_line_error(err, str(target.parent), r"does not exist")
    assert not target.parent.exists()


def test_failed_pack_leaves_an_existing_output_untouched(tmp_path, capsys):
    _, names, _ = case_two_pieces(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    old = out / "x.mkv"
    old.write_bytes(b"previous result")
    rc, _, err = run_gvb(capsys, "pack", names, "-o", str(old), "--size", "65", "-q")
    assert rc == 2 and err.startswith("gvb: error: ")
    assert old.read_bytes() == b"previous result"
    assert [p.name for p in out.iterdir()] == ["x.mkv"]


def gvb_exe() -> list[str]:
    exe = Path(sys.executable).with_name("gvb")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("gvb")
    if found is None:
        pytest.skip("no gvb executable installed")
    return [found]


def test_real_exit_codes_via_subprocess(tmp_path, packed_cli):
    out = tmp_path / "out"
    out.mkdir()
    missing = tmp_path / "missing-input"
    bad = subprocess.run([*gvb_exe(), "pack", str(missing), "-o", str(out / "x.mkv")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert_one_line_error(bad.stderr, str(missing), r"does not exist")
    assert list(out.iterdir()) == []
    good = subprocess.run([*gvb_exe(), "info", "--json", str(packed_cli["mkv"])],
                          capture_output=True, text=True, timeout=120)
    assert good.returncode == 0, good.stderr
    assert json.loads(good.stdout)["frames"] == packed_cli["frames"]
    usage = subprocess.run([*gvb_exe(), "pack"], capture_output=True, text=True, timeout=120)
    assert usage.returncode == 2 and "Traceback" not in usage.stderr  # argparse: missing arguments


def test_pack_as_the_console_script_ends_at_once_with_its_file_whole(tmp_path):
    """The console script's pack ends with os._exit once its file is in place (cli._exit_now):
    exit 0, its line printed, the same bytes as main(argv) writes in process, no temporaries left;
    an error still exits 2 with one line."""
    sphere = Path(__file__).resolve().parents[1] / "samples" / "sphere.npz"
    args = [str(sphere), "--size", "33", "-p", "wavelet", "--bpv", "4", "-q"]
    script = ("import atexit, sys; from geovideo_bridge.cli import main; "  # as the gvb script runs
              "atexit.register(lambda: print('teardown', file=sys.stderr)); sys.exit(main())")
    out = tmp_path / "o.mkv"
    done = subprocess.run([sys.executable, "-c", script, "pack", *args, "-o", str(out)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0 and "teardown" not in done.stderr, done.stderr  # no interpreter teardown
    assert done.stdout.startswith(f"{out}: ") and "bits per vertex" in done.stdout  # flushed before the exit
    assert main(["pack", *args, "-o", str(tmp_path / "ref.mkv")]) == 0
    assert out.read_bytes() == (tmp_path / "ref.mkv").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.mkv", "ref.mkv"]
    again = subprocess.run([sys.executable, "-c", script, "pack", *args, "-o", str(out)], capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 2 and again.stderr.endswith("teardown\n")  # a failure exits as usual
    assert_one_line_error(again.stderr.removesuffix("teardown\n"), str(out), "already exists")


def test_info_on_a_non_gvb_file(tmp_path, capsys):
    p = tmp_path / "junk.mkv"
    p.write_bytes(b"not a matroska file at all" * 10)
    rc, _, err = run_gvb(capsys, "info", str(p))
    assert rc == 2
    assert_one_line_error(err, str(p))


# ---------------------------------------------------------------- happy paths

@pytest.fixture(scope="module")
def packed_cli(tmp_path_factory):
    """A small sphere written as an OBJ folder and packed by `gvb pack --sidecar` (size 65)."""
    d = tmp_path_factory.mktemp("cli")
    anim = deforming_sphere(frames=4, subdivisions=2)
    frames = d / "frames"
    written = write_animation(frames, anim.faces, anim.positions, None, None, "obj", 30.0)
    assert [p.name for p in written] == [f"frame_{t:04d}.obj" for t in range(1, 5)]
    mkv = d / "sphere.mkv"
    import io
    from contextlib import redirect_stderr, redirect_stdout

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(["pack", str(frames), "-o", str(mkv), "--size", "65", "--sidecar"])
    assert rc == 0, err.getvalue()
    return {"anim": anim, "frames": anim.n_frames, "vertices": anim.n_vertices, "mkv": mkv,
            "stdout": out.getvalue(), "stderr": err.getvalue(), "dir": d}


def my_bpv(mkv: Path, vertices: int, frames: int) -> float:
    return mkv.stat().st_size * 8 / (vertices * frames)


def test_pack_reports_size_and_rate(packed_cli):
    mkv, out = packed_cli["mkv"], packed_cli["stdout"]
    assert mkv.is_file()
    assert str(mkv) in out and f"{mkv.stat().st_size} bytes" in out
    bpv = float(re.search(r"([\d.]+) bits per vertex", out).group(1))
    assert bpv == pytest.approx(my_bpv(mkv, packed_cli["vertices"], packed_cli["frames"]), abs=5e-4)
    assert f"{packed_cli['frames']} frames at 65x65" in out
    assert re.search(rf"read {packed_cli['frames']} frames of {packed_cli['vertices']} vertices",
                     packed_cli["stderr"])
    assert [p.name for p in mkv.parent.iterdir() if p.name.startswith(".gvb-")] == []


def test_sidecar_equals_embedded_sideband(packed_cli):
    mkv = packed_cli["mkv"]
    side = mkv.with_name("sphere.gvb.json")
    assert side.is_file()
    sidecar, sb = json.loads(side.read_text()), read_header(mkv)
    assert sidecar == to_json(sb) and sidecar["version"] == 2 and sidecar["frames"] == packed_cli["frames"]
    # readable without gvb: the arrays as plain JSON lists
    assert sidecar["seams"]["groups"] == [list(g) for g in sb.seams.groups] and len(sidecar["seams"]["groups"]) > 0
    assert sidecar["cut_nodes"] == [{"pixels": list(n.pixels)} for n in sb.cut_nodes]
    assert sidecar["frame_types"] == "I" * packed_cli["frames"]


def test_no_sidecar_without_the_flag(tmp_path, capsys, packed_cli):
    out = tmp_path / "plain.mkv"
    rc, _, err = run_gvb(capsys, "pack", str(packed_cli["dir"] / "frames"), "-o", str(out), "--size", "65", "-q")
    assert rc == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain.mkv"]


def test_info_text(capsys, packed_cli):
    mkv = packed_cli["mkv"]
    rc, out, err = run_gvb(capsys, "info", str(mkv))
    assert rc == 0 and err == ""
    assert re.search(rf"^frames:\s+{packed_cli['frames']} at 30 fps", out, re.MULTILINE), out
    assert re.search(rf"^mesh:\s+{packed_cli['vertices']} vertices", out, re.MULTILINE), out
    assert re.search(r"^image:\s+65x65, 16-bit", out, re.MULTILINE), out
    bpv = float(re.search(r"^rate:\s+([\d.]+) bits per vertex \(", out, re.MULTILINE).group(1))
    assert bpv == pytest.approx(my_bpv(mkv, packed_cli["vertices"], packed_cli["frames"]), abs=5e-4)
    header, arrays = open_gvb(mkv).sideband_parts()
    assert re.search(rf"^sideband:\s+{len(header) + len(arrays)} bytes \({len(header)} JSON header \+ {len(arrays)} "
                     r"arrays\), \d+\.\d % of the file$", out, re.MULTILINE), out
    assert re.search(r"^codec:\s+ffv1 ffv1 yuv444p16le \(lossless, preset ffv1-lossless\)$", out, re.MULTILINE), out


def test_param_frames_shows_in_info_and_a_bad_count_fails(tmp_path, capsys, packed_cli):
    frames = packed_cli["dir"] / "frames"
    rc, out, _ = run_gvb(capsys, "info", str(packed_cli["mkv"]))
    assert re.search(r"^chart:.*param stretch on frame 0$", out, re.MULTILINE), out
    mkv = tmp_path / "k3.mkv"
    rc, _, err = run_gvb(capsys, "pack", str(frames), "-o", str(mkv), "--size", "65", "--param-frames", "3", "-q")
    assert rc == 0, err
    rc, out, _ = run_gvb(capsys, "info", str(mkv))
    assert re.search(r"^chart:.*param stretch on 3 frames \(0, 2, 3\)$", out, re.MULTILINE), out
    rc, _, err = run_gvb(capsys, "pack", str(frames), "-o", str(tmp_path / "bad.mkv"), "--param-frames", "0",
                         "-q")
    assert rc == 2 and not (tmp_path / "bad.mkv").exists()
    assert err == "gvb: error: --param-frames must be at least 1\n"  # an option, like --cut-frames: no file named


def test_info_json(capsys, packed_cli):
    mkv = packed_cli["mkv"]
    rc, out, _ = run_gvb(capsys, "info", "--json", str(mkv))
    assert rc == 0
    info = json.loads(out)
    assert info["frames"] == packed_cli["frames"]
    assert info["bytes"] == mkv.stat().st_size
    assert info["bpv"] == pytest.approx(my_bpv(mkv, packed_cli["vertices"], packed_cli["frames"]), rel=1e-12)
    assert info["mesh"]["vertices"] == packed_cli["vertices"]
    assert info["mesh"]["faces"] == len(packed_cli["anim"].faces)
    assert info["image_size"] == 65
    assert (info["video"]["width"], info["video"]["height"]) == (65, 65)
    assert info["codec"]["name"] == "ffv1" and info["codec"]["lossless"] is True
    assert info["frame_types"] == "I" * packed_cli["frames"]
    assert info["fps"] == 30.0
    header, arrays = open_gvb(mkv).sideband_parts()
    assert info["sideband_bytes"] == {"header": len(header), "arrays": len(arrays), "total": len(header) + len(arrays)}
    assert info["version"] == 2 and info["bpv_stored"] == info["bpv"]


def test_info_shows_bpv_per_stored_vertex_when_vertices_were_welded(tmp_path, capsys, packed_cli):
    mkv, n, t = packed_cli["mkv"], packed_cli["vertices"], packed_cli["frames"]
    sb = read_header(mkv)
    welded = replace(sb, mesh=replace(sb.mesh, stored_vertices=n + 10))  # as if 10 split vertices were welded
    out = tmp_path / "welded.mkv"
    write_gvb(out, mkv, encode_sideband(welded), codec_id="", size=65, fps=30.0, keyframes=())  # the video remuxed
    rc, text, err = run_gvb(capsys, "info", str(out))
    assert rc == 0, err
    size = out.stat().st_size
    assert re.search(rf"^rate:\s+{size * 8 / (n * t):.3f} bits per vertex, {size * 8 / ((n + 10) * t):.3f} per "
                     rf"stored vertex \({n + 10}\) \(", text, re.MULTILINE), text
    rc, text, _ = run_gvb(capsys, "info", "--json", str(out))
    info = json.loads(text)
    assert info["mesh"]["stored_vertices"] == n + 10 and info["bpv_stored"] == pytest.approx(size * 8 / ((n + 10) * t))


def test_unpack_obj(tmp_path, capsys, packed_cli):
    out = tmp_path / "unpacked"
    rc, stdout, err = run_gvb(capsys, "unpack", str(packed_cli["mkv"]), "-o", str(out), "-q")
    assert rc == 0, err
    t = packed_cli["frames"]
    assert sorted(p.name for p in out.iterdir()) == [f"frame_{k:04d}.obj" for k in range(1, t + 1)]
    back = load_animation(out)
    assert back.n_frames == t
    assert f"{t} frames of {back.n_vertices} vertices" in stdout
    # the unpacked surface is the input surface
    anim = packed_cli["anim"]
    for k in (0, t - 1):
        e = surface_distance(anim.positions[k], anim.faces, back.positions[k], back.faces, samples=20000)
        assert e["rms_rel"] < 0.005
    # the OBJ frames carry texture coordinates in [0, 1]
    text = (out / "frame_0001.obj").read_text()
    vt = np.array([[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("vt ")])
    assert len(vt) > 0 and vt.min() >= 0 and vt.max() <= 1


def test_unpack_ply(tmp_path, capsys, packed_cli):
    out = tmp_path / "ply"
    rc, _, err = run_gvb(capsys, "unpack", str(packed_cli["mkv"]), "-o", str(out), "--format", "ply", "-q")
    assert rc == 0, err
    t = packed_cli["frames"]
    assert sorted(p.name for p in out.iterdir()) == [f"frame_{k:04d}.ply" for k in range(1, t + 1)]
    back = load_animation(out)
    assert back.n_frames == t and back.n_vertices > packed_cli["vertices"]


def test_unpack_npz(tmp_path, capsys, packed_cli):
    out = tmp_path / "anim.npz"
    rc, _, err = run_gvb(capsys, "unpack", str(packed_cli["mkv"]), "-o", str(out), "--format", "npz", "-q")
    assert rc == 0, err
    assert [p.name for p in tmp_path.iterdir()] == ["anim.npz"]
    back = load_animation(out)
    obj = tmp_path / "obj"
    assert run_gvb(capsys, "unpack", str(packed_cli["mkv"]), "-o", str(obj), "-q")[0] == 0
    ref = load_animation(obj)
    assert back.positions.shape == ref.positions.shape == (packed_cli["frames"], ref.n_vertices, 3)
    assert np.array_equal(back.faces, ref.faces)
    np.testing.assert_allclose(back.positions, ref.positions, rtol=1e-6, atol=1e-6)
    assert back.fps == 30.0


def test_unpack_of_a_missing_file(tmp_path, capsys):
    p = tmp_path / "nothing.mkv"
    rc, _, err = run_gvb(capsys, "unpack", str(p), "-o", str(tmp_path / "o"), "-q")
    assert rc == 2
    assert_one_line_error(err, str(p))
    assert not (tmp_path / "o").exists()


def test_demo(tmp_path, capsys):
    out = tmp_path / "demo"
    rc, stdout, err = run_gvb(capsys, "demo", "-o", str(out), "--size", "65", "-q")
    assert rc == 0, err
    m = re.search(r"^error\s+RMS surface distance mean ([\d.]+)%, worst ([\d.]+)%", stdout, re.MULTILINE)
    assert m, stdout
    mean, worst = float(m.group(1)), float(m.group(2))
    assert 0 < mean <= worst < 0.5  # percent of the diagonal at 65 x 65
    assert (out / "sphere.mkv").is_file()
    frames = sorted(p.name for p in (out / "unpacked").iterdir())
    n = read_sideband(out / "sphere.mkv")["frames"]
    assert frames == [f"frame_{k:04d}.obj" for k in range(1, n + 1)]
    assert re.search(rf"^unpacked .*: {n} OBJ frames", stdout, re.MULTILINE)
    lossy = re.search(r"^lossy .*sphere-4bpv.mkv: \d+ bytes, ([\d.]+) bits per vertex .*wavelet-pb --bpv 4\D.*\n"
                      r"error\s+RMS surface distance mean ([\d.]+)%", stdout, re.MULTILINE)
    assert lossy, stdout
    assert abs(float(lossy.group(1)) / 4 - 1) <= 0.05 and mean < float(lossy.group(2)) < 1  # the rate it was asked


def test_saved_chart_reproduces_pack(video_codes, tmp_path, capsys, packed_cli):
    """gvb chart + gvb pack --chart gives the same codes as gvb pack computing its own chart."""
    from geovideo_bridge.coding import get_codec

    frames = packed_cli["dir"] / "frames"
    chart = tmp_path / "sphere-chart.npz"
    rc, out, err = run_gvb(capsys, "chart", str(frames), "-o", str(chart), "--size", "65", "-q")
    assert rc == 0, err
    assert chart.is_file() and str(chart) in out
    again = tmp_path / "again.mkv"
    rc, _, err = run_gvb(capsys, "pack", str(frames), "--chart", str(chart), "-o", str(again), "--size", "65", "-q")
    assert rc == 0, err
    a, b = read_header(packed_cli["mkv"]), read_header(again)
    assert a.seams == b.seams and a.cut_nodes == b.cut_nodes
    codec = get_codec("ffv1")
    for x, y in zip(video_codes(codec, packed_cli["mkv"], 65), video_codes(codec, again, 65), strict=True):
        assert np.array_equal(x, y)
    # the same chart serves a larger image whose side - 1 is a multiple of its grid
    big = tmp_path / "big.mkv"
    rc, _, err = run_gvb(capsys, "pack", str(frames), "--chart", str(chart), "-o", str(big), "--size", "129", "-q")
    assert rc == 0, err
    assert read_sideband(big)["image"]["size"] == 129


def test_chart_for_another_mesh_is_refused(tmp_path, capsys, packed_cli):
    chart = tmp_path / "sphere-chart.npz"
    assert run_gvb(capsys, "chart", str(packed_cli["dir"] / "frames"), "-o", str(chart), "--size", "65", "-q")[0] == 0
    faces, pos = small_sphere()
    other = tmp_path / "in" / "other.npz"
    other.parent.mkdir()
    np.savez(other, positions=pos, faces=faces)
    out = tmp_path / "out"
    out.mkdir()
    rc, _, err = run_gvb(capsys, "pack", str(other), "--chart", str(chart), "-o", str(out / "x.mkv"),
                         "--size", "65", "-q")
    assert rc == 2
    assert_one_line_error(err, str(chart), r"another mesh")
    rc, _, err = run_gvb(capsys, "pack", str(other), "--chart", str(tmp_path / "none.npz"),
                         "-o", str(out / "x.mkv"), "--size", "65", "-q")
    assert rc == 2
    assert_one_line_error(err, str(tmp_path / "none.npz"), r"no such chart")
    assert list(out.iterdir()) == []
