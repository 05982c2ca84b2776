"""OBJ and PLY meshes: single files, frame sequences (one file per frame) and their writers."""

from __future__ import annotations

import glob
import re
import warnings
from itertools import chain
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import trimesh
from trimesh.exchange.ply import load_ply

from ..animation import Animation
from ..errors import GvbError
from ..atomic import atomic_dir
from .objattr import VT_LINE, mesh_attributes, mtl_text
from .texture import ImageFile, colors_u8, image_file
from .validate import check_faces, check_finite, check_same_as_first

Progress = Callable[[int, int], None]
MESH_SUFFIXES = (".obj", ".ply")
_V_LINE = re.compile(rb"^[ \t]*v[ \t]", re.MULTILINE)
_ZERO_INDEX = re.compile(rb"^[ \t]*f[ \t][^\n]*?(?<=[ \t])0(?=[/ \t\r\n]|$)", re.MULTILINE)
_PLY_NV = re.compile(rb"^element[ \t]+vertex[ \t]+(\d+)", re.MULTILINE)


def natural_key(name: str) -> list:
    """Sort key splitting a name into digit and non-digit runs: '2.obj' < '10.obj'."""
    parts = re.split(r"(\d+)", name)
    return [int(p) if i % 2 else p.lower() for i, p in enumerate(parts)] + [name]


def find_frames(path: str | Path) -> list[Path]:
    """The OBJ or PLY frame files of a folder or a glob pattern, in natural order.

    Raises GvbError (naming `path`) if there are none, or if both kinds are present.
    """
    p = Path(path)
    if p.is_dir():
        found = [q for q in p.iterdir() if q.is_file()]
    else:
        found = [Path(q) for q in glob.glob(str(path)) if Path(q).is_file()]
    frames = [q for q in found if q.suffix.lower() in MESH_SUFFIXES]
    kinds = {q.suffix.lower() for q in frames}
    if not frames:
        raise GvbError("no OBJ or PLY frames found", path)
    if len(kinds) > 1:
        n_obj = sum(q.suffix.lower() == ".obj" for q in frames)
        raise GvbError(f"mixes OBJ ({n_obj}) and PLY ({len(frames) - n_obj}) frames; "
                       "keep one kind", path)
    return sorted(frames, key=lambda q: natural_key(q.name))


def _one_line(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:120]}" if text else type(err).__name__


def _parse_obj_fast(lines: list[bytes]) -> tuple[np.ndarray, np.ndarray] | None:
    """Vectorised parse for the common case (`v x y z`, triangles, positive indices), else None."""
    v_tok = [ln[2:].split() for ln in lines if ln[:2] == b"v "]
    f_tok = [ln[2:].split() for ln in lines if ln[:2] == b"f "]
    if any(len(t) != 3 for t in v_tok) or any(len(t) != 3 for t in f_tok):
        return None
    v_tok, f_tok = list(chain.from_iterable(v_tok)), list(chain.from_iterable(f_tok))
    try:
        verts = np.array(list(map(float, v_tok)), dtype=np.float64).reshape(-1, 3)
        faces = np.array([int(t.split(b"/", 1)[0]) for t in f_tok], dtype=np.int64).reshape(-1, 3)
    except (ValueError, OverflowError):  # an index past int64 too: the line-by-line pass names it
        return None
    if faces.size and faces.min() <= 0:  # relative or invalid indices: need the line-by-line pass
        return None
    return faces - 1, verts


def parse_obj(data: bytes, path: object) -> tuple[np.ndarray, np.ndarray]:
    """Parse the `v` and `f` lines of an OBJ file, ignoring everything else.

    Polygons are split into triangle fans; `f` entries may be `1`, `1/2`, `1/2/3`, `1//3` and
    negative (relative) indices. Returns faces (F, 3) int64 0-based and vertices (V, 3) float64.
    """
    lines = data.splitlines()
    fast = _parse_obj_fast(lines)
    if fast is not None and len(fast[1]) == len(_V_LINE.findall(data)):
        return fast
    verts: list[tuple[float, float, float]] = []
    tris: list[tuple[int, int, int]] = []
    for no, line in enumerate(lines, 1):
        parts = line.split()
        if not parts or parts[0] not in (b"v", b"f"):
            continue
        try:
            if parts[0] == b"v":
                x, y, z = parts[1:4]
                verts.append((float(x), float(y), float(z)))
                continue
            n = len(verts)
            idx = []
            for tok in parts[1:]:
                i = int(tok.split(b"/", 1)[0])
                if i == 0 or abs(i) > 1 << 62:  # 0 is no OBJ index; past int64 is no index at all
                    raise ValueError
                idx.append(i - 1 if i > 0 else n + i)
            if len(idx) < 3:
                raise ValueError
            tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
        except ValueError:
            text = line.decode("utf-8", "replace").strip()[:60]
            raise GvbError(f"cannot parse OBJ line {no}: {text!r}", path) from None
    return (np.array(tris, dtype=np.int64).reshape(-1, 3),
            np.array(verts, dtype=np.float64).reshape(-1, 3))


def _read_obj(path: Path, use_trimesh: bool = True) -> tuple[np.ndarray, np.ndarray, bool]:
    """Read an OBJ with trimesh, or with parse_obj if trimesh fails or changes the vertex count.

    Returns faces, vertices and whether trimesh's result was used.
    """
    data = path.read_bytes()
    # trimesh reads index 0 as -1 (last vertex), and may regroup faces by material: with texture
    # coordinates the faces must stay in file order to match faces_uv (objattr.parse_obj_uv)
    if use_trimesh and not _ZERO_INDEX.search(data) and not VT_LINE.search(data):
        n_v = len(_V_LINE.findall(data))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = trimesh.load(path, file_type="obj", process=False, maintain_order=True,
                                 force="mesh")
            if isinstance(m, trimesh.Trimesh) and len(m.vertices) == n_v:
                return m.faces, m.vertices, True
        except Exception:  # e.g. texture visuals need Pillow: use our parser
            pass
    # trimesh split or merged vertices (vt/vn, materials, groups) or failed: parse v/f lines
    return (*parse_obj(data, path), False)


def _read_ply(path: Path, use_trimesh: bool = True) -> tuple[np.ndarray, np.ndarray, bool]:
    """Read a PLY with trimesh.load, or trimesh's raw PLY parser if that fails."""
    m = None
    if use_trimesh:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = trimesh.load(path, file_type="ply", process=False, maintain_order=True,
                                 force="mesh", skip_materials=True)  # objattr reads textures
            m = m if isinstance(m, trimesh.Trimesh) else None
        except Exception:  # e.g. a PLY with uv needs Pillow in trimesh.load
            pass
    if m is not None:
        verts, faces = m.vertices, m.faces
    else:
        try:
            with open(path, "rb") as f:
                d = load_ply(f, skip_materials=True)
            verts, faces = d["vertices"], d.get("faces", np.zeros((0, 3), np.int64))
        except Exception as e:
            raise GvbError(f"cannot parse PLY file ({_one_line(e)})", path) from None
    with open(path, "rb") as f:
        head = f.read(4096).split(b"end_header", 1)[0]
    match = _PLY_NV.search(head)
    if match and int(match.group(1)) != len(verts):
        raise GvbError(f"read {len(verts)} vertices but the header declares {match.group(1)}", path)
    return faces, verts, m is not None


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read one OBJ or PLY mesh keeping the file's vertex order.

    Returns faces (F, 3) int64 0-based and vertices (V, 3) float64. Raises GvbError naming the
    file if it is missing, unreadable, has no faces or has face indices out of range.
    """
    return _read_mesh(Path(path))[:2]


def _read_mesh(path: Path, use_trimesh: bool = True) -> tuple[np.ndarray, np.ndarray, bool]:
    if not path.exists():
        raise GvbError("does not exist", path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise GvbError("not an OBJ or PLY mesh", path)
    try:
        reader = _read_obj if suffix == ".obj" else _read_ply
        faces, verts, used_trimesh = reader(path, use_trimesh)
    except OSError as e:
        raise GvbError(f"cannot read file ({e.strerror})", path) from None
    verts = np.asarray(verts, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise GvbError(f"vertices must be V x 3, got shape {verts.shape}", path)
    faces = np.asarray(faces) if np.size(faces) else np.zeros((0, 3), np.int64)
    faces = check_faces(faces, len(verts), path)
    return faces, verts, used_trimesh


def read_sequence(paths: Sequence[Path], fps: float = 30.0, source: str | Path | None = None,
                  progress: Progress | None = None) -> Animation:
    """Read frame files (in the given order) into an Animation with positions (T, V, 3).

    Every frame must have the vertex count and faces of frame 0 and finite coordinates.
    uv, faces_uv, texture and colors come from frame 0 (objattr.mesh_attributes).
    progress(n_done, n_total) is called after each frame.
    """
    paths = [Path(p) for p in paths]
    faces0, verts0, use_trimesh = _read_mesh(paths[0])  # frame 0 decides the reader for all
    positions = np.empty((len(paths), len(verts0), 3), dtype=np.float64)
    for t, path in enumerate(paths):
        if t == 0:
            verts = verts0
        else:
            faces, verts, _ = _read_mesh(path, use_trimesh)
            check_same_as_first(faces, len(verts), faces0, len(verts0), paths[0], path)
        check_finite(verts, path)
        positions[t] = verts
        if progress is not None:
            progress(t + 1, len(paths))
    return Animation(faces=faces0, positions=positions, fps=float(fps),
                     source=str(source if source is not None else paths[0]),
                     frame_names=tuple(p.name for p in paths), **mesh_attributes(paths[0], faces0))


def _frame_names(n_frames: int, ext: str) -> list[str]:
    width = max(4, len(str(n_frames)))
    return [f"frame_{t + 1:0{width}d}.{ext}" for t in range(n_frames)]


MATERIAL, MTL_NAME, TEXTURE_STEM = "material", "material.mtl", "texture"  # texture.png (or .jpg)


def obj_faces_text(faces: np.ndarray, uv: np.ndarray | None, faces_uv: np.ndarray | None,
                   material: str | None = None, names: list[str] | None = None,
                   face_materials: np.ndarray | None = None) -> bytes:
    """The `usemtl` (when material is given), `vt` and `f v/vt` (or `f v`) lines of an OBJ; with
    names (one per material) and face_materials (F,), a `usemtl` line wherever the faces' material
    changes, faces in their order."""
    head = f"usemtl {material}\n" if material else ""
    if uv is not None:
        uv = np.asarray(uv, np.float64)
        exact = "%.9g" if np.array_equal(uv.astype(np.float32), uv) else "%.17g"  # round-trips float32, else float64
        head += (f"vt {exact} {exact}\n" * len(uv)) % tuple(uv.ravel().tolist())
        corners = np.stack([faces + 1, faces_uv + 1], axis=-1).reshape(-1, 6)  # (F, 6): v/vt per corner
        line = "f %d/%d %d/%d %d/%d\n"
    else:
        corners, line = faces + 1, "f %d %d %d\n"
    if names is None:
        return (head + (line * len(faces)) % tuple(corners.ravel().tolist())).encode()
    starts = np.flatnonzero(np.diff(face_materials, prepend=-1))
    runs = [f"usemtl {names[face_materials[a]]}\n" + (line * (b - a)) % tuple(corners[a:b].ravel().tolist())
            for a, b in zip(starts, [*starts[1:], len(faces)])]
    return (head + "".join(runs)).encode()


def obj_vertices_text(vertices: np.ndarray, colors: np.ndarray | None = None) -> bytes:
    """`v x y z` lines (%.9g, round-trips float32), `v x y z r g b` with colors (N, 3|4)."""
    if colors is None:
        return (("v %.9g %.9g %.9g\n" * len(vertices))
                % tuple(np.asarray(vertices, np.float64).ravel().tolist())).encode()
    rows = np.hstack([np.asarray(vertices, np.float64), np.asarray(colors, np.float64)[:, :3]])
    return (("v %.9g %.9g %.9g %.6g %.6g %.6g\n" * len(rows)) % tuple(rows.ravel().tolist())).encode()


def obj_mesh_files(stem: str, faces: np.ndarray, vertices: np.ndarray, uv: np.ndarray | None,
                   faces_uv: np.ndarray | None, texture: np.ndarray | None = None,
                   colors: np.ndarray | None = None) -> dict[str, bytes]:
    """The files of one OBJ mesh, name -> bytes: STEM.obj and, with a texture and uv, STEM.mtl
    and STEM.png (named by its `mtllib` / `usemtl` / `map_Kd`)."""
    material = stem if texture is not None and uv is not None else None
    head = f"mtllib {stem}.mtl\n".encode() if material else b""
    files = {f"{stem}.obj": head + obj_vertices_text(vertices, colors)
             + obj_faces_text(faces, uv, faces_uv, material)}
    if material:
        image = image_file(texture)
        files[f"{stem}.mtl"] = mtl_text(material, f"{stem}{image.suffix}")
        files[f"{stem}{image.suffix}"] = image.data
    return files


def write_obj_sequence(out: Path, faces: np.ndarray, positions: np.ndarray,
                       uv: np.ndarray | None, faces_uv: np.ndarray | None, fps: float,
                       progress: Progress | None = None, texture: np.ndarray | ImageFile | None = None,
                       colors: np.ndarray | None = None, material: str | None = None,
                       surfaces: list | None = None, face_materials: np.ndarray | None = None) -> list[Path]:
    """Write folder `out` with frame_0001.obj ...: `v`, `vt` and `f v/vt` lines (1-based).

    faces (F, 3), positions (T, N, 3), uv (U, 2) or None, faces_uv (F, 3) into uv or None.
    texture (H, W, 3|4) uint8 or an ImageFile (with uv): material.mtl and texture.png (an
    ImageFile as it is: texture.jpg for a JPEG) once in the folder, and `mtllib`/`usemtl` in
    every frame (material: its name, default "material"); surfaces: several materials,
    (name, texture or None) each, with face_materials (F,) each face's, instead (with uv):
    material.mtl names them all, texture_K.png is material K's, `usemtl` switches between them);
    colors (N, 3|4) in [0, 1]: `v x y z r g b` lines. Coordinates use %.9g (round-trips float32;
    vt of float64 values %.17g). Returns the written frame paths.
    """
    n_frames = positions.shape[0]
    if surfaces is None or uv is None:
        surfaces = [(material, texture)] if texture is not None and uv is not None else []
        face_materials = None
    names = unique_mtl_names([name for name, _ in surfaces])
    files, mtl = {}, b""
    for k, (name, (_, tex)) in enumerate(zip(names, surfaces)):
        image = image_file(tex) if tex is not None else None
        file_name = None if image is None else TEXTURE_STEM + (f"_{k}" if face_materials is not None else "") + image.suffix
        if image is not None:
            files[file_name] = image.data
        mtl += mtl_text(name, file_name)
    if face_materials is None:
        tail = obj_faces_text(faces, uv, faces_uv, names[0] if names else None)
    else:
        tail = obj_faces_text(faces, uv, faces_uv, None, names, np.asarray(face_materials))
    frame_names = _frame_names(n_frames, "obj")
    with atomic_dir(out, "frame_*.obj") as tmp:
        if surfaces:
            (tmp / MTL_NAME).write_bytes(mtl)
            for file_name, data in files.items():
                (tmp / file_name).write_bytes(data)
        for t, name in enumerate(frame_names):
            head = f"# geovideo_bridge frame {t + 1} of {n_frames}, {fps:g} fps\n"
            head += f"mtllib {MTL_NAME}\n" if surfaces else ""
            (tmp / name).write_bytes(head.encode() + obj_vertices_text(positions[t], colors) + tail)
            if progress is not None:
                progress(t + 1, n_frames)
    return [out / n for n in frame_names]


def unique_mtl_names(names: list[str | None]) -> list[str]:
    """MTL material names for materials named `names`: _mtl_name each, made unique by _K suffixes."""
    out: list[str] = []
    for name in names:
        base = candidate = _mtl_name(name)
        k = 1
        while candidate in out:
            candidate, k = f"{base}_{k}", k + 1
        out.append(candidate)
    return out


def _mtl_name(material: str | None) -> str:
    """An MTL material name (one word: whitespace becomes _), default "material"."""
    return "_".join(material.split()) if material and material.strip() else MATERIAL


def vertex_uv(faces: np.ndarray, uv: np.ndarray, faces_uv: np.ndarray,
              n_vertices: int) -> np.ndarray | None:
    """Per-vertex uv (N, 2) if every corner of a vertex has the same uv, else None (seams)."""
    vuv = np.zeros((n_vertices, 2), dtype=np.float64)
    vuv[faces.ravel()] = uv[faces_uv.ravel()]
    return vuv if np.array_equal(vuv[faces], uv[faces_uv]) else None


def write_ply_sequence(out: Path, faces: np.ndarray, positions: np.ndarray,
                       uv: np.ndarray | None, faces_uv: np.ndarray | None,
                       progress: Progress | None = None, texture: np.ndarray | None = None,
                       colors: np.ndarray | None = None) -> list[Path]:
    """Write folder `out` with binary little-endian frame_0001.ply ... (trimesh export, order kept).

    faces (F, 3), positions (T, N, 3); per-vertex uv (`s`, `t`) is written when uv (U, 2) and
    faces_uv (F, 3) give each vertex a single uv, and then a texture as texture.png named by
    `comment TextureFile`; colors (N, 3|4) as uchar red green blue [alpha].
    Returns the written frame paths.
    """
    n_frames, n_verts = positions.shape[:2]
    vuv = vertex_uv(faces, uv, faces_uv, n_verts) if uv is not None else None
    textured = texture is not None and vuv is not None
    names = _frame_names(n_frames, "ply")
    with atomic_dir(out, "frame_*.ply") as tmp:
        if textured:
            image = image_file(texture)
            (tmp / (TEXTURE_STEM + image.suffix)).write_bytes(image.data)
        for t, name in enumerate(names):
            visual = trimesh.visual.TextureVisuals(uv=vuv) if vuv is not None else None
            mesh = trimesh.Trimesh(positions[t], faces, visual=visual, process=False)
            if colors is not None:
                for key, column in zip(("red", "green", "blue", "alpha"), colors_u8(colors).T):
                    mesh.vertex_attributes[key] = column
            data = mesh.export(file_type="ply", encoding="binary")
            if textured:
                comment = f"\ncomment TextureFile {TEXTURE_STEM + image.suffix}\nelement".encode()
                data = data.replace(b"\nelement", comment, 1)
            (tmp / name).write_bytes(data)
            if progress is not None:
                progress(t + 1, n_frames)
    return [out / n for n in names]


def is_glob(path: str | Path) -> bool:
    """True if the path contains glob characters (* ? [)."""
    return any(c in str(path) for c in "*?[")


__all__ = ["find_frames", "natural_key", "parse_obj", "read_mesh", "read_sequence",
           "obj_mesh_files", "write_obj_sequence", "write_ply_sequence", "vertex_uv", "is_glob"]
