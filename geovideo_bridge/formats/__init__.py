"""Mesh-sequence readers and writers: OBJ/PLY frame folders or globs, .npz, .pc2 and .mdd point
caches, glTF 2.0 / GLB (morph targets and skins) and USD (time-sampled points).

load_animation(path, base=None, fps=None, progress=None, animation=None) -> Animation
write_animation(out, faces, positions, uv, faces_uv, fmt, fps, progress=None, texture=None,
                colors=None, vat_format=None, material=None, materials=(), face_materials=None) -> list[Path]
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from ..errors import GvbError
from ..extras import require
from .frames import FrameStream

if TYPE_CHECKING:  # numpy is imported by the functions that need it: gvb's parser (and unpack's early start) need none
    import numpy as np

    from ..animation import Animation

OUTPUT_FORMATS = ("obj", "ply", "npz", "glb", "usd", "pc2", "mdd", "vat")
VAT_FORMATS = ("png16", "exr-half", "exr-float")  # --format vat: the position texture
GLTF_SUFFIXES = (".gltf", ".glb")
USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
INPUT_FORMATS = ("a folder or glob of OBJ/PLY frames, or a .obj, .ply, .npz, .gltf, .glb, .usd, "
                 ".usda, .usdc, .usdz, .pc2 or .mdd file (point caches with --base)")


def load_animation(path: str | Path, base: str | Path | None = None, fps: float | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   animation: str | None = None) -> Animation:
    """Read an animation, choosing the reader from the path.

    path: a folder of *.obj or *.ply frames; a glob pattern (with * ? or [); a .npz file;
          a .gltf/.glb file (morph targets and skins sampled at fps; `animation` names the
          animation, default the first); a .usd/.usda/.usdc/.usdz stage (time-sampled points);
          a .pc2 or .mdd point cache (then `base`, an OBJ/PLY mesh, gives the faces and any
          uv/texture/colours); or one .obj/.ply (1 frame).
    fps:  frames per second; None means the file's own rate where it has one (npz `fps` key,
          glTF written by gvb, USD timeCodesPerSecond, MDD times), else 30.
    progress(n_done, n_total) is called as frames (or meshes) are read.
    Returns an Animation with faces (F, 3) int64, positions (T, V, 3) float64 and, where the
    input has them, uv / faces_uv / texture / colors.
    Raises GvbError with a one-line message naming the offending file.
    """
    # each reader imported where it is needed: the OBJ / PLY one loads trimesh (0.16 s), which an npz does not need
    p = Path(path)
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise GvbError(f"fps must be a positive number, got {fps:g}", path)
    suffix = "" if p.is_dir() else p.suffix.lower()
    if animation is not None and suffix not in GLTF_SUFFIXES:
        raise GvbError("--animation applies to glTF / GLB files only", path)
    rate = 30.0 if fps is None else float(fps)
    if suffix == ".npz" and p.exists():
        from .npz import read_npz

        return read_npz(p, fps)
    from .objply import MESH_SUFFIXES, find_frames, is_glob, read_sequence

    if not p.exists():
        if is_glob(path):
            frames = find_frames(path)
            return read_sequence(frames, rate, source=path, progress=progress)
        raise GvbError("does not exist", path)
    if p.is_dir():
        return read_sequence(find_frames(p), rate, source=p, progress=progress)
    if suffix in GLTF_SUFFIXES:
        from .gltf import read_gltf

        return read_gltf(p, fps, animation, progress)
    if suffix in USD_SUFFIXES:
        require("usd", "reading USD", p)
        from .usd import read_usd  # usd-core: the usd extra

        return read_usd(p, fps, progress)
    if suffix in (".pc2", ".mdd"):
        from .mdd import read_mdd
        from .objattr import mesh_attributes
        from .pc2 import read_pc2

        anim = read_pc2(p, base, rate) if suffix == ".pc2" else read_mdd(p, base, fps)
        return dataclasses.replace(anim, **mesh_attributes(Path(base), anim.faces))
    if suffix in MESH_SUFFIXES:
        return read_sequence([p], rate, source=p, progress=progress)
    raise GvbError(f"unknown input format: expected {INPUT_FORMATS}", p)


def output_target(out: str | Path, fmt: str) -> Path:
    """What write_animation(out, ..., fmt) writes: the folder for obj / ply; for the one-file
    formats the file (out/animation.EXT for a folder `out`, EXT appended to a name without it;
    for pc2 / mdd the point cache, with its base mesh .obj beside it; for vat the .glb mesh, with its
    texture and remap JSON beside it)."""
    out = Path(out)
    if fmt in ("obj", "ply"):
        return out
    ext = {"npz": ".npz", "glb": ".glb", "usd": ".usd", "pc2": ".pc2", "mdd": ".mdd", "vat": ".glb"}.get(fmt)
    if ext is None:
        raise GvbError(f"unknown output format {fmt!r} (expected one of: "
                       f"{', '.join(OUTPUT_FORMATS)})", out)
    target = out / f"animation{ext}" if out.is_dir() else out
    keep = (".usd", ".usda", ".usdc") if fmt == "usd" else (ext,)
    if fmt == "usd" and target.suffix.lower() == ".usdz":
        raise GvbError("gvb writes .usd, .usda or .usdc, not .usdz", out)
    return target if target.suffix.lower() in keep else target.with_name(target.name + ext)


def write_cache_with_base(target: Path, fmt: str, faces: np.ndarray, positions: np.ndarray, fps: float,
                          uv: np.ndarray | None, faces_uv: np.ndarray | None,
                          texture: np.ndarray | None, colors: np.ndarray | None) -> list[Path]:
    """A point cache TARGET (fmt "pc2": sample rate 1 frame; "mdd": times t / fps), frames streamed,
    and its base mesh STEM.obj (frame 0, with uv; STEM.mtl and STEM.png with a texture). Returns
    the written paths, the cache first."""
    from ..atomic import AtomicOutput
    from .mdd import write_mdd
    from .objply import obj_mesh_files
    from .pc2 import write_pc2

    files = obj_mesh_files(target.stem, faces, positions[0], uv, faces_uv, texture, colors)
    paths = [target.with_name(name) for name in files]
    with ExitStack() as outputs:
        for path, data in zip(paths, files.values()):
            Path(outputs.enter_context(AtomicOutput(path, suffix=path.suffix))).write_bytes(data)
        if fmt == "mdd":
            write_mdd(target, positions, fps)
        else:
            write_pc2(target, positions)
    return [target] + paths


def write_animation(out: str | Path, faces: np.ndarray, positions: np.ndarray,
                    uv: np.ndarray | None, faces_uv: np.ndarray | None, fmt: str, fps: float,
                    progress: Callable[[int, int], None] | None = None,
                    texture: np.ndarray | None = None,
                    colors: np.ndarray | None = None, vat_format: str | None = None,
                    material: str | None = None, materials: tuple = (),
                    face_materials: np.ndarray | None = None) -> list[Path]:
    """Write an animation; returns the written file paths.

    faces (F, 3) int, positions (T, N, 3) float (or a FrameStream: obj, ply, pc2 and mdd then write
    one frame at a time; vat reads it once), uv (U, 2) float in [0, 1] (v up) or None,
    faces_uv (F, 3) indices into uv or None; texture (H, W, 3|4) uint8 (row 0 at the top) or a
    texture.ImageFile (a PNG or JPEG file written as it is), used with uv; colors (N, 3|4) float
    in [0, 1]; material: the material's name (obj, glb, usd; default "material" / "surface").
    materials (animation.Material each) with face_materials (F,) int, each face's index into them:
    several materials, each with its name and texture, instead of texture and material (obj, glb
    and usd keep them; npz has no materials; ply, vat, pc2 and mdd refuse them).
    fmt "obj": folder `out` of frame_0001.obj ... (v, vt, f v/vt; material.mtl + texture.png);
    "ply": folder of binary frame_0001.ply ...; "npz": one file (no texture or colours);
    "glb": one animated GLB (morph target per frame, STEP weights at fps; PNG embedded);
    "usd": one USD file (.usd, .usda or .usdc; points time-sampled at timeCodesPerSecond = fps;
    OUT_STEM.png beside it); "pc2" / "mdd": OUT.pc2 / OUT.mdd with its base mesh OUT.obj; "vat": vertex animation
    textures in OpenVAT's layout (formats/vat.py), OUT.glb, OUT_vat.png (vat_format "png16", the
    default) or OUT_vat.exr ("exr-half", "exr-float") and OUT-remap_info.json.
    The file names of the one-file formats follow output_target(out, fmt). Output is written
    under temporary names and renamed at the end.
    """
    import numpy as np

    out = Path(out)
    if vat_format is not None and fmt != "vat":
        raise GvbError("--vat-format applies to --format vat only", out)
    if fmt == "usd":
        require("usd", "writing USD", out)
    faces = np.asarray(faces, dtype=np.int64)
    if not isinstance(positions, FrameStream):
        positions = np.asarray(positions)
    elif fmt in ("glb", "usd"):  # these formats need every frame at once (npz writes them as they come)
        positions = np.asarray(positions)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be T x N x 3, got shape {positions.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be F x 3, got shape {faces.shape}")
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        faces_uv = np.asarray(faces_uv if faces_uv is not None else faces, dtype=np.int64)
        if uv.ndim != 2 or uv.shape[1] != 2 or faces_uv.shape != faces.shape:
            raise ValueError(f"uv must be U x 2 and faces_uv F x 3, got {uv.shape}, "
                             f"{faces_uv.shape}")
    if texture is not None and uv is None:
        raise ValueError("a texture needs uv (and faces_uv) to map it")
    if texture is not None or colors is not None or materials:
        from .texture import ImageFile, check_colors, check_texture, material_image  # PIL: only with a texture or colours

        texture = check_texture(texture) if texture is not None and not isinstance(texture, ImageFile) else texture
        colors = check_colors(colors, positions.shape[1]) if colors is not None else None
    surfaces = [(m.name, material_image(m)) for m in materials] if materials and uv is not None else None
    if surfaces is not None:
        face_materials = np.asarray(face_materials, dtype=np.int64)
        if face_materials.shape != (len(faces),) or face_materials.min() < 0 or face_materials.max() >= len(surfaces):
            raise ValueError(f"face_materials must be {len(faces)} indices into {len(surfaces)} materials")
        if fmt in ("ply", "vat", "pc2", "mdd"):
            raise GvbError(f"--format {fmt} holds one texture and this mesh has {len(surfaces)} materials: "
                           "write glb, obj or usd", out)
    target = output_target(out, fmt)
    try:
        if fmt == "obj":
            from .objply import write_obj_sequence  # trimesh: obj and ply only

            return write_obj_sequence(out, faces, positions, uv, faces_uv, fps, progress,
                                      texture, colors, material, surfaces, face_materials)
        if fmt == "ply":
            from .objply import write_ply_sequence

            return write_ply_sequence(out, faces, positions, uv, faces_uv, progress, texture,
                                      colors)
        if fmt == "npz":
            from .npz import write_npz

            written = [write_npz(target, faces, positions, uv, faces_uv, fps)]
        elif fmt == "glb":
            from .glbwrite import write_glb

            return [write_glb(target, faces, positions, uv, faces_uv, fps, texture, colors,
                              progress, material, surfaces, face_materials)]
        elif fmt == "usd":
            from .usd import write_usd  # usd-core: the usd extra

            return write_usd(target, faces, positions, uv, faces_uv, fps, texture, colors,
                             progress, material, surfaces, face_materials)
        elif fmt == "vat":
            from .vat import write_vat

            return write_vat(target, faces, positions, uv, faces_uv, fps, texture, colors, progress,
                             vat_format or "png16")
        else:
            written = write_cache_with_base(target, fmt, faces, positions, fps, uv, faces_uv, texture, colors)
        if progress is not None:
            progress(positions.shape[0], positions.shape[0])
        return written
    except OSError as e:
        raise GvbError(f"cannot write output ({e.strerror or e})", out) from None


_EXPORTS = {"read_mesh": "objply", "read_sequence": "objply", "find_frames": "objply",
            "natural_key": "objply", "read_npz": "npz", "write_npz": "npz", "read_pc2": "pc2",
            "read_pc2_positions": "pc2", "write_pc2": "pc2", "read_mdd": "mdd", "write_mdd": "mdd",
            "read_gltf": "gltf", "write_glb": "glbwrite", "read_usd": "usd", "write_usd": "usd",
            "write_vat": "vat"}


def __getattr__(name: str):
    """The readers and writers, imported on first use: the format names above need neither
    trimesh nor pxr (the CLI builds its parser from them)."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["load_animation", "write_animation", "output_target", "FrameStream", "OUTPUT_FORMATS",
           "VAT_FORMATS", "INPUT_FORMATS", *_EXPORTS]
