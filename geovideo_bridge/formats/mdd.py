"""MDD point caches (LightWave / Blender): positions only; faces come from a base mesh.

Layout (big-endian): int32 frame count T, int32 point count P, T float32 times (seconds), then
T * P * 3 float32 coordinates, frame after frame. Blender's and Maya's classic exporters write
one more frame, the rest pose, before the T frames; such a file is read as its last T frames.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..animation import Animation
from ..atomic import AtomicOutput
from ..errors import GvbError
from .objply import read_mesh
from .validate import check_positions, read_file_bytes

HEADER = struct.Struct(">ii")


def read_mdd_positions(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an MDD file: positions (T, P, 3) float64 and times (T,) float64 in seconds.

    Raises GvbError for a bad header, a size that disagrees with it (T or T + 1 frames), or zero
    frames.
    """
    path = Path(path)
    data = read_file_bytes(path)
    if len(data) < HEADER.size:
        raise GvbError(f"truncated MDD header: {len(data)} bytes, need {HEADER.size}", path)
    n_frames, n_points = HEADER.unpack_from(data)
    if n_frames < 0 or n_points < 0:
        raise GvbError(f"bad MDD header: {n_frames} frames, {n_points} points", path)
    if n_frames == 0:
        raise GvbError("MDD file has 0 frames", path)
    expected = HEADER.size + 4 * n_frames + 12 * n_frames * n_points
    rest = 12 * n_points if len(data) == expected + 12 * n_points else 0  # a leading rest frame
    if len(data) != expected + rest:
        what = "truncated" if len(data) < expected else "too long"
        raise GvbError(f"{what}: header says {n_frames} frames x {n_points} points "
                       f"({expected} bytes, or {expected + 12 * n_points} with a rest frame), "
                       f"file has {len(data)} bytes", path)
    times = np.frombuffer(data, ">f4", n_frames, HEADER.size).astype(np.float64)
    pos = np.frombuffer(data, ">f4", offset=HEADER.size + 4 * n_frames + rest)
    with np.errstate(invalid="ignore"):  # NaN payloads: check_positions names them
        return pos.reshape(n_frames, n_points, 3).astype(np.float64), times


def mdd_fps(times: np.ndarray) -> float | None:
    """Frames per second of evenly spaced, increasing MDD times (within 0.1 %), else None."""
    step = np.diff(times)
    if len(step) == 0 or not np.isfinite(step).all() or step.min() <= 0:
        return None
    return float(1.0 / step.mean()) if np.ptp(step) <= 1e-3 * step.mean() else None


def read_mdd(path: str | Path, base: str | Path | None, fps: float | None = None) -> Animation:
    """Read an MDD cache with faces from `base` (an OBJ or PLY of the same vertex count).

    fps: None means the rate of the file's times when they are evenly spaced, else 30.
    """
    if base is None:
        raise GvbError("an MDD file holds only positions; give a base mesh (OBJ or PLY) "
                       "for its faces", path)
    positions, times = read_mdd_positions(path)
    faces, base_verts = read_mesh(base)
    if positions.shape[1] != len(base_verts):
        raise GvbError(f"MDD has {positions.shape[1]} points, base mesh {Path(base).name} has "
                       f"{len(base_verts)} vertices", path)
    check_positions(positions, path)
    rate = fps if fps is not None else (mdd_fps(times) or 30.0)
    return Animation(faces=faces, positions=positions, fps=float(rate), source=str(path))


def write_mdd(path: str | Path, positions: np.ndarray, fps: float) -> Path:
    """Write positions (T, P, 3) as an MDD file (float32 big-endian), times t / fps, one frame at
    a time (a FrameStream stays streamed). Returns the path."""
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be T x P x 3, got shape {positions.shape}")
    n_frames, n_points = positions.shape[:2]
    path = Path(path)
    with AtomicOutput(path, suffix=".mdd") as tmp, open(tmp, "wb") as f:
        f.write(HEADER.pack(n_frames, n_points))
        f.write((np.arange(n_frames) / fps).astype(">f4").tobytes())
        for t in range(n_frames):
            f.write(np.ascontiguousarray(positions[t], dtype=">f4").tobytes())
    return path
