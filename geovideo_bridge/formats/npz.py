"""NumPy .npz animations: keys `positions` (T, V, 3), `faces` (F, 3), optional `fps`, `uv`, `faces_uv`."""

from __future__ import annotations

import queue
import threading
import zipfile
from pathlib import Path

import numpy as np

from ..animation import Animation
from ..errors import GvbError
from ..atomic import AtomicOutput
from .validate import check_faces, check_positions


def read_npz(path: str | Path, fps: float | None = None) -> Animation:
    """Read an .npz with `positions` (T, V, 3) and `faces` (F, 3, 0-based).

    fps: used if given, else the file's `fps` key, else 30.
    """
    path = Path(path)
    if not path.exists():
        raise GvbError("does not exist", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("positions", "faces") if k not in z.files]
            if missing:
                raise GvbError(f"missing key {' and '.join(map(repr, missing))} "
                               f"(has: {', '.join(map(_shown, sorted(z.files)[:8])) or 'nothing'})", path)
            positions, faces = z["positions"], z["faces"]
            file_fps = z["fps"] if "fps" in z.files else None
    except GvbError:
        raise
    except Exception as e:  # not a zip, damaged member, pickled object arrays ...
        raise GvbError(f"cannot read npz file ({type(e).__name__}: {str(e)[:120]})", path) from None
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise GvbError(f"positions must be T x V x 3, got shape {positions.shape}", path)
    if not (np.issubdtype(positions.dtype, np.floating) or np.issubdtype(positions.dtype, np.integer)):
        raise GvbError(f"positions must be numbers, got {positions.dtype}", path)
    if positions.shape[0] == 0:
        raise GvbError("contains 0 frames", path)
    faces = check_faces(faces, positions.shape[1], path)
    check_positions(positions, path)
    if fps is None:
        fps = 30.0 if file_fps is None else _fps(file_fps, path)
    return Animation(faces=faces, positions=positions.astype(np.float64), fps=float(fps),
                     source=str(path))


def _shown(name: str) -> str:
    """A member name for a one-line message: as it is when printable, else quoted with escapes."""
    return name if name.isprintable() else repr(name)


def _fps(value: np.ndarray, path) -> float:
    """The frame rate in an npz's `fps` array: one finite positive real number."""
    if value.size != 1 or value.dtype.kind not in "fiu" or not np.isfinite(value).all() or value.item() <= 0:
        shown = repr(value.item()) if value.size == 1 else f"{value.dtype} array of shape {value.shape}"
        raise GvbError(f"fps must be one positive number, got {shown[:60]}", path)
    return float(value.item())


def write_npz(out: Path, faces: np.ndarray, positions, uv: np.ndarray | None,
              faces_uv: np.ndarray | None, fps: float) -> Path:
    """Write one .npz: positions float32 (T, N, 3), faces int32 (F, 3), uv float32 (U, 2),
    faces_uv int32 (F, 3) (the uv keys only if uv is given) and fps. Returns the path.

    positions: an array, or frames that come one at a time (formats.frames.FrameStream), which
    go into the file as they come: the same file as np.savez writes (members in the same order,
    each an .npy of format 1.0, stored), without holding the sequence in memory."""
    arrays = {"positions": positions, "faces": np.asarray(faces, np.int32), "fps": np.float64(fps)}
    if uv is not None:
        arrays["uv"] = np.asarray(uv, np.float32)
        arrays["faces_uv"] = np.asarray(faces_uv, np.int32)
    with AtomicOutput(out, suffix=".npz") as tmp, \
            zipfile.ZipFile(tmp, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key, value in arrays.items():
            with zf.open(key + ".npy", "w", force_zip64=True) as member:  # as np.savez opens them
                if key == "positions" and not isinstance(value, np.ndarray):
                    _write_frames(member, value)
                else:
                    np.lib.format.write_array(member, np.asarray(value, np.float32) if key == "positions" else value,
                                              allow_pickle=False)
    return out


WRITE_AHEAD = 8  # frames waiting for the writing thread


def _write_frames(member, frames) -> None:
    """A float32 (T, N, 3) .npy of frames (N, 3) that come one at a time (frames.shape: (T, N, 3)).
    A thread casts them to float32 C order where they are not (a float64 or transposed frame:
    0.3-0.5 ms a frame at 257, off the caller's thread) and writes them (the cast, the zip's CRC
    and the file write release the GIL) while the caller's thread makes the next ones; so a frame
    must not change once the iterator has moved past it."""
    shape = tuple(int(n) for n in frames.shape)
    np.lib.format.write_array_header_1_0(member, {"descr": np.lib.format.dtype_to_descr(np.dtype("<f4")),
                                                  "fortran_order": False, "shape": shape})
    todo: queue.Queue = queue.Queue(WRITE_AHEAD)
    failed: list[BaseException] = []

    def write() -> None:
        while (frame := todo.get()) is not None:
            if not failed:
                try:
                    member.write(np.ascontiguousarray(frame, dtype="<f4").data)
                except BaseException as err:  # reported in the caller's thread
                    failed.append(err)

    writer = threading.Thread(target=write, name="gvb-npz", daemon=True)
    writer.start()
    try:
        for frame in frames:
            if failed:
                break
            frame = np.asarray(frame)
            if frame.shape != shape[1:]:
                raise ValueError(f"a frame of shape {frame.shape}, expected {shape[1:]}")
            todo.put(frame)
    finally:
        todo.put(None)
        writer.join()
    if failed:
        raise failed[0]
