"""Checks shared by the readers; each failure is a one-line GvbError naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import GvbError


def read_file_bytes(path: Path) -> bytes:
    """The whole file; GvbError "does not exist" / "cannot read file (...)" naming it."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise GvbError("does not exist", path) from None
    except OSError as e:
        raise GvbError(f"cannot read file ({e.strerror})", path) from None


def check_faces(faces: np.ndarray, n_vertices: int, path: object) -> np.ndarray:
    """Check a triangle list against a vertex count; return it as (F, 3) int64.

    faces: (F, 3) integer array of 0-based vertex indices.
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise GvbError(f"faces must be F x 3, got shape {faces.shape}", path)
    if faces.shape[0] == 0:
        raise GvbError("mesh has no faces", path)
    if not np.issubdtype(faces.dtype, np.integer):
        raise GvbError(f"faces must be integers, got {faces.dtype}", path)
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= n_vertices:
        raise GvbError(
            f"face indices out of range: found {lo}..{hi} (0-based), mesh has {n_vertices} vertices",
            path)
    return faces.astype(np.int64, copy=False)


def check_finite(vertices: np.ndarray, path: object, frame: str = "frame") -> None:
    """Reject NaN or inf coordinates. vertices: (V, 3); frame names the frame in the message."""
    bad = ~np.isfinite(vertices).all(axis=-1)
    n = int(bad.sum())
    if n:
        first = int(np.argmax(bad))
        what = "vertex" if n == 1 else "vertices"
        raise GvbError(f"{frame} has {n} {what} with NaN or inf coordinates (first: vertex {first})",
                       path)


def check_positions(positions: np.ndarray, path: object) -> None:
    """Reject NaN or inf in a (T, V, 3) array held in one file, naming the first bad frame."""
    bad_frames = ~np.isfinite(positions).reshape(positions.shape[0], -1).all(axis=1)
    if bad_frames.any():
        t = int(np.argmax(bad_frames))
        check_finite(positions[t], path, frame=f"frame {t}")


def check_same_as_first(faces: np.ndarray, n_vertices: int, first_faces: np.ndarray,
                        first_n_vertices: int, first_path: Path, path: object) -> None:
    """Check that a frame has the vertex count and faces of frame 0 (read from first_path).

    faces, first_faces: (F, 3) int64.
    """
    ref = f"frame 0 ({Path(first_path).name})"
    if n_vertices != first_n_vertices:
        raise GvbError(f"frame has {n_vertices} vertices, {ref} has {first_n_vertices}", path)
    if faces.shape != first_faces.shape:
        raise GvbError(f"frame has {faces.shape[0]} faces, {ref} has {first_faces.shape[0]}", path)
    diff = np.any(faces != first_faces, axis=1)
    if diff.any():
        raise GvbError(f"faces differ from {ref}: {int(diff.sum())} of {faces.shape[0]} faces "
                       f"(first: face {int(np.argmax(diff))}); connectivity must be fixed", path)
