"""The static attributes of OBJ and PLY meshes: texture coordinates, the texture image (OBJ
`mtllib`/`usemtl` + MTL `map_Kd`, PLY `comment TextureFile`) and per-vertex colours.

Readers are lenient about files that are referenced but missing (an MTL or texture not copied
along with the frames): the attribute is then absent. A texture file that exists but cannot be
decoded is an error.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from trimesh.exchange.ply import load_ply

from ..animation import Material
from ..errors import GvbError
from .texture import read_image

VT_LINE = re.compile(rb"^[ \t]*vt[ \t]", re.MULTILINE)
_V_LINE = re.compile(rb"^[ \t]*v[ \t]", re.MULTILINE)
_V_RGB = re.compile(rb"^[ \t]*v(?:[ \t]+\S+){6}[ \t]*\r?$", re.MULTILINE)
_PLY_TEXTURE = re.compile(rb"^comment[ \t]+TextureFile[ \t]+(.+?)[ \t]*\r?$", re.MULTILINE)
_PLY_PROPERTY = re.compile(rb"^property[ \t]+\w+[ \t]+(\w+)[ \t]*\r?$", re.MULTILINE)


def parse_obj_uv(data: bytes, path: object) -> tuple[np.ndarray, np.ndarray] | None:
    """uv (U, 2) from `vt` lines and faces_uv (F, 3) from the vt part of the `f` entries,
    polygons split into fans as parse_obj splits them; None when the file has no `vt` lines or
    some face corner has no vt index."""
    if not VT_LINE.search(data):
        return None
    uv: list[tuple[float, float]] = []
    tris: list[tuple[int, int, int]] = []
    for no, line in enumerate(data.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0] not in (b"vt", b"f"):
            continue
        try:
            if parts[0] == b"vt":
                uv.append((float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0))
                continue
            idx = []
            for tok in parts[1:]:
                fields = tok.split(b"/")
                if len(fields) < 2 or not fields[1]:
                    return None
                i = int(fields[1])
                idx.append(i - 1 if i > 0 else len(uv) + i)
        except (ValueError, IndexError):
            text = line.decode("utf-8", "replace").strip()[:60]
            raise GvbError(f"cannot parse OBJ line {no}: {text!r}", path) from None
        tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    faces_uv = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if len(faces_uv) and (faces_uv.min() < 0 or faces_uv.max() >= len(uv)):
        raise GvbError(f"texture coordinate index out of range: found {int(faces_uv.min()) + 1}.."
                       f"{int(faces_uv.max()) + 1}, file has {len(uv)} vt lines", path)
    return np.array(uv, dtype=np.float64).reshape(-1, 2), faces_uv


def parse_obj_colors(data: bytes) -> np.ndarray | None:
    """(V, 3) colours in [0, 1] from `v x y z r g b` lines when every `v` line has them (values
    above 1 are read as 0..255), else None."""
    rows = _V_RGB.findall(data)
    if not rows or len(rows) != len(_V_LINE.findall(data)):
        return None
    try:
        rgb = np.array([r.split()[4:7] for r in rows], dtype=np.float64)
    except ValueError:
        return None
    if not np.isfinite(rgb).all() or rgb.min() < 0:
        return None
    return np.clip(rgb / 255.0 if rgb.max() > 1.0 else rgb, 0.0, 1.0)


def _statement_values(data: bytes, keyword: bytes) -> list[str]:
    """The rest of every line starting with `keyword`, stripped."""
    out = []
    for line in data.splitlines():
        parts = line.strip().split(None, 1)
        if len(parts) == 2 and parts[0] == keyword:
            out.append(parts[1].decode("utf-8", "replace").strip())
    return out


def _existing_file(folder: Path, value: str) -> Path | None:
    """folder/value if that file exists, else folder/(last word of value) if that does (MTL
    statements may carry options before the file name)."""
    value = value.replace("\\", "/")
    for name in (value, value.split()[-1] if value.split() else value):
        candidate = folder / name
        if candidate.is_file():
            return candidate
    return None


def obj_material_maps(data: bytes, obj_path: Path) -> dict[str, Path | None]:
    """Material name -> its map_Kd image (None when it has none, or the file is missing) of
    every MTL file the OBJ's `mtllib` lines name."""
    maps: dict[str, Path | None] = {}
    for lib in _statement_values(data, b"mtllib"):
        mtl = _existing_file(obj_path.parent, lib)
        if mtl is None:
            continue
        current = None
        for line in mtl.read_bytes().splitlines():
            parts = line.strip().split(None, 1)
            if len(parts) == 2 and parts[0] == b"newmtl":
                current = parts[1].decode("utf-8", "replace").strip()
                maps.setdefault(current, None)
            elif len(parts) == 2 and parts[0] == b"map_Kd" and current is not None:
                maps[current] = _existing_file(mtl.parent, parts[1].decode("utf-8", "replace"))
    return maps


def obj_face_materials(data: bytes) -> list[str | None]:
    """The `usemtl` name in force at each triangle (polygons split into fans as parse_obj
    splits them; None before the first `usemtl`)."""
    out: list[str | None] = []
    current = None
    for line in data.splitlines():
        parts = line.split(None, 1)
        if parts and parts[0] == b"usemtl":
            current = parts[1].decode("utf-8", "replace").strip() if len(parts) > 1 else None
        elif parts and parts[0] == b"f":
            out.extend([current] * max(len(parts[1].split()) - 2, 0) if len(parts) > 1 else [])
    return out


def _material(name: str | None, image: Path | None) -> Material:
    encoded = image.read_bytes() if image is not None else None
    return Material(name=name, texture=read_image(encoded, image) if encoded is not None else None,
                    texture_file=encoded)


def obj_attributes(path: Path) -> dict:
    """uv, faces_uv, texture (and texture_file, its bytes), colors and material (the one
    `usemtl` name) of one OBJ file, each None when absent; faces under several `usemtl` names
    (with uv) give materials (each with its map_Kd texture) and face_materials instead."""
    data = path.read_bytes()
    found = parse_obj_uv(data, path)
    uv, faces_uv = found if found is not None else (None, None)
    out = {"uv": uv, "faces_uv": faces_uv, "colors": parse_obj_colors(data), "texture": None,
           "texture_file": None, "material": None, "materials": (), "face_materials": None}
    per_face = obj_face_materials(data)
    names = list(dict.fromkeys(per_face))
    maps = obj_material_maps(data, path) if uv is not None or len(names) == 1 else {}
    if uv is not None and len(names) > 1:
        out["materials"] = tuple(_material(name, maps.get(name)) for name in names)
        out["face_materials"] = np.array([names.index(n) for n in per_face], dtype=np.int64)
        return out
    images = {maps[m] for m in names if maps.get(m) is not None}
    one = _material(names[0] if len(names) == 1 else None, images.pop() if len(images) == 1 and uv is not None else None)
    return {**out, "texture": one.texture, "texture_file": one.texture_file, "material": one.name}


def ply_attributes(path: Path, faces: np.ndarray) -> dict:
    """uv (per vertex, s/t), faces_uv, texture (`comment TextureFile`) and colors (red green
    blue [alpha]) of one PLY file; each None when absent."""
    with open(path, "rb") as f:
        head = f.read(65536).split(b"end_header", 1)[0]
    props = set(_PLY_PROPERTY.findall(head))
    out: dict = {"uv": None, "faces_uv": None, "texture": None, "colors": None, "texture_file": None}
    if not ({b"red", b"green", b"blue"} <= props or ({b"s", b"t"} <= props)
            or {b"u", b"v"} <= props or {b"texture_u", b"texture_v"} <= props):
        return out
    try:
        with open(path, "rb") as f:
            d = load_ply(f, skip_materials=True)
    except Exception as e:  # trimesh's parser raises many kinds; frame 0 was readable though
        raise GvbError(f"cannot parse PLY file ({type(e).__name__})", path) from None
    colors = d.get("vertex_colors")
    if {b"red", b"green", b"blue"} <= props and colors is not None:
        width = 4 if b"alpha" in props else 3
        out["colors"] = np.asarray(colors, np.float64)[:, :width] / 255.0
    uv = getattr(d.get("visual"), "uv", None)
    if uv is not None and len(uv) == len(d["vertices"]):
        out["uv"], out["faces_uv"] = np.asarray(uv, np.float64), faces
        match = _PLY_TEXTURE.search(head)
        image = _existing_file(path.parent, match.group(1).decode("utf-8", "replace")) if match else None
        out["texture_file"] = image.read_bytes() if image is not None else None
        out["texture"] = read_image(out["texture_file"], image) if image is not None else None
    return out


def mesh_attributes(path: Path, faces: np.ndarray) -> dict:
    """uv, faces_uv, texture, texture_file, colors (and material, or materials and
    face_materials, for OBJ) of an OBJ or PLY mesh whose faces are `faces` (F, 3)."""
    if path.suffix.lower() == ".obj":
        attrs = obj_attributes(path)
        if attrs["faces_uv"] is not None and len(attrs["faces_uv"]) != len(faces):
            raise GvbError(f"{len(attrs['faces_uv'])} faces with texture coordinates, "
                           f"{len(faces)} triangles", path)
        if attrs["face_materials"] is not None and len(attrs["face_materials"]) != len(faces):
            raise GvbError(f"{len(attrs['face_materials'])} faces after usemtl lines, {len(faces)} triangles", path)
        return attrs
    return ply_attributes(path, faces)


def mtl_text(material: str, texture_name: str | None) -> bytes:
    """An MTL file with one matte material whose diffuse map is texture_name (None: none)."""
    return (f"newmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\n"
            + (f"map_Kd {texture_name}\n" if texture_name is not None else "")).encode()
