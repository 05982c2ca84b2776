"""Mesh-sequence readers and writers: OBJ/PLY frame folders or globs, .npz and .pc2 files.

load_animation(path, base=None, fps=None, progress=None) -> Animation
write_animation(out, faces, positions, uv, faces_uv, fmt, fps, progress=None) -> list[Path]
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..animation import Animation
from ..errors import GvbError
from .npz import read_npz, write_npz
from .objply import (MESH_SUFFIXES, find_frames, is_glob, natural_key, read_mesh, read_sequence,
                     write_obj_sequence, write_ply_sequence)
from .pc2 import read_pc2, read_pc2_positions, write_pc2

OUTPUT_FORMATS = ("obj", "ply", "npz")


def load_animation(path: str | Path, base: str | Path | None = None, fps: float | None = None,
                   progress: Callable[[int, int], None] | None = None) -> Animation:
    """Read an animation, choosing the reader from the path.

    path: a folder of *.obj or *.ply frames; a glob pattern (with * ? or [); a .npz file;
          a .pc2 file (then `base`, an OBJ/PLY mesh, gives the faces); or one .obj/.ply (1 frame).
    fps:  frames per second; None means the .npz file's `fps` key if it has one, else 30.
    progress(n_done, n_total) is called after each frame file read.
    Returns an Animation with faces (F, 3) int64 and positions (T, V, 3) float64.
    Raises GvbError with a one-line message naming the offending file.
    """
    p = Path(path)
    rate = 30.0 if fps is None else float(fps)
    if not p.exists():
        if is_glob(path):
            frames = find_frames(path)
            return read_sequence(frames, rate, source=path, progress=progress)
        raise GvbError("does not exist", path)
    if p.is_dir():
        return read_sequence(find_frames(p), rate, source=p, progress=progress)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        return read_npz(p, fps)
    if suffix == ".pc2":
        return read_pc2(p, base, rate)
    if suffix in MESH_SUFFIXES:
        return read_sequence([p], rate, source=p, progress=progress)
    raise GvbError("unknown input format: expected a folder or glob of OBJ/PLY frames, "
                   "or a .obj, .ply, .npz or .pc2 file", p)


def write_animation(out: str | Path, faces: np.ndarray, positions: np.ndarray,
                    uv: np.ndarray | None, faces_uv: np.ndarray | None, fmt: str, fps: float,
                    progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Write an animation; returns the written file paths.

    faces (F, 3) int, positions (T, N, 3) float, uv (U, 2) float in [0, 1] or None,
    faces_uv (F, 3) indices into uv or None.
    fmt "obj": folder `out` of frame_0001.obj ... (v, vt, f v/vt); "ply": folder of binary
    frame_0001.ply ...; "npz": one file `out` (out/animation.npz if out is a folder; ".npz" is
    appended to a name without it).
    Output is written under temporary names and renamed at the end.
    """
    out = Path(out)
    faces = np.asarray(faces, dtype=np.int64)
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
    try:
        if fmt == "obj":
            return write_obj_sequence(out, faces, positions, uv, faces_uv, fps, progress)
        if fmt == "ply":
            return write_ply_sequence(out, faces, positions, uv, faces_uv, progress)
        if fmt == "npz":
            target = out / "animation.npz" if out.is_dir() else out
            if target.suffix.lower() != ".npz":  # as numpy.savez does, so load_animation finds it
                target = target.with_name(target.name + ".npz")
            path = write_npz(target, faces, positions, uv, faces_uv, fps)
            if progress is not None:
                progress(positions.shape[0], positions.shape[0])
            return [path]
    except OSError as e:
        raise GvbError(f"cannot write output ({e.strerror or e})", out) from None
    raise GvbError(f"unknown output format {fmt!r} (expected one of: {', '.join(OUTPUT_FORMATS)})",
                   out)


__all__ = ["load_animation", "write_animation", "read_mesh", "read_sequence", "find_frames",
           "natural_key", "read_npz", "write_npz", "read_pc2", "read_pc2_positions", "write_pc2",
           "OUTPUT_FORMATS"]
