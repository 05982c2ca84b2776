"""PC2 point caches (Maya/Blender "POINTCACHE2"): positions only; faces come from a base mesh.

Layout (little-endian): 12-byte signature b"POINTCACHE2\\0", int32 version (1), int32 numPoints,
float32 startFrame, float32 sampleRate, int32 numSamples, then numSamples*numPoints*3 float32.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..animation import Animation
from ..errors import GvbError
from ..atomic import AtomicOutput
from .objply import read_mesh
from .validate import check_positions, read_file_bytes

SIGNATURE = b"POINTCACHE2\0"
HEADER = struct.Struct("<12siiffi")  # 32 bytes


def read_pc2_positions(path: str | Path) -> tuple[np.ndarray, float, float]:
    """Read a PC2 file: positions (T, P, 3) float64, start_frame, sample_rate.

    Raises GvbError for a bad header, a truncated (or over-long) file or zero samples.
    """
    path = Path(path)
    data = read_file_bytes(path)
    if len(data) < HEADER.size:
        raise GvbError(f"truncated PC2 header: {len(data)} bytes, need {HEADER.size}", path)
    sig, version, n_points, start, rate, n_samples = HEADER.unpack_from(data)
    if sig != SIGNATURE:
        raise GvbError(f"bad PC2 header: signature {sig!r}, expected {SIGNATURE!r}", path)
    if version != 1:
        raise GvbError(f"bad PC2 header: version {version}, expected 1", path)
    if n_points < 0 or n_samples < 0:
        raise GvbError(f"bad PC2 header: {n_points} points, {n_samples} samples", path)
    if n_samples == 0:
        raise GvbError("PC2 file has 0 samples", path)
    expected = HEADER.size + n_samples * n_points * 12
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "too long"
        raise GvbError(f"{what}: header says {n_samples} samples x {n_points} points "
                       f"({expected} bytes), file has {len(data)} bytes", path)
    pos = np.frombuffer(data, dtype="<f4", offset=HEADER.size).reshape(n_samples, n_points, 3)
    with np.errstate(invalid="ignore"):  # NaN payloads: check_positions names them, no warning
        return pos.astype(np.float64), float(start), float(rate)


def read_pc2(path: str | Path, base: str | Path | None, fps: float = 30.0) -> Animation:
    """Read a PC2 cache with faces from `base` (an OBJ or PLY of the same vertex count)."""
    if base is None:
        raise GvbError("a PC2 file holds only positions; give a base mesh (OBJ or PLY) "
                       "for its faces", path)
    positions, _, _ = read_pc2_positions(path)
    faces, base_verts = read_mesh(base)
    if positions.shape[1] != len(base_verts):
        raise GvbError(f"PC2 has {positions.shape[1]} points, base mesh {Path(base).name} has "
                       f"{len(base_verts)} vertices", path)
    check_positions(positions, path)
    return Animation(faces=faces, positions=positions, fps=float(fps), source=str(path))


def write_pc2(path: str | Path, positions: np.ndarray, start_frame: float = 0.0,
              sample_rate: float = 1.0) -> Path:
    """Write positions (T, P, 3) as a PC2 file (float32 little-endian), one frame at a time (a
    FrameStream stays streamed). Returns the path."""
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be T x P x 3, got shape {positions.shape}")
    n_frames, n_points = positions.shape[:2]
    path = Path(path)
    with AtomicOutput(path, suffix=".pc2") as tmp, open(tmp, "wb") as f:
        f.write(HEADER.pack(SIGNATURE, 1, n_points, start_frame, sample_rate, n_frames))
        for t in range(n_frames):
            f.write(np.ascontiguousarray(positions[t], dtype="<f4").tobytes())
    return path
