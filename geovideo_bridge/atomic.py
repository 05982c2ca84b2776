"""Atomic outputs: write under a temporary name in the target folder, rename at the end.

An error (or Ctrl-C) leaves neither a half-written output nor stray temporary files.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import GvbError


@contextmanager
def atomic_dir(target: Path, pattern: str) -> Iterator[Path]:
    """Yield an empty temporary folder next to `target`; on success its files become target's.

    If `target` already exists, files in it matching `pattern` (e.g. "frame_*.obj") that the new
    output does not replace are deleted, so no stale frames from an older, longer run remain.
    """
    if target.exists() and not target.is_dir():
        raise GvbError("exists and is not a folder", target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        if not target.exists():
            os.replace(tmp, target)
            return
        new = {p.name for p in tmp.iterdir()}
        for old in target.glob(pattern):
            if old.name not in new:
                old.unlink()
        for p in tmp.iterdir():
            os.replace(p, target / p.name)
        tmp.rmdir()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class AtomicOutput:
    """Context manager giving a temporary path next to ``out_path``; on success it is moved onto
    ``out_path`` with os.replace, on any error it (and any ``extra`` temporaries) is removed.

        with AtomicOutput(out) as tmp:
            run_ffmpeg([..., "-f", "matroska", tmp])
    """

    def __init__(self, out_path: object, suffix: str = ".mkv"):
        self.out_path = os.fspath(out_path)
        self.suffix = suffix
        self.extra: list[str] = []

    def temp(self, suffix: str) -> str:
        """Another temporary file in the same folder, removed on exit either way."""
        p = self._mkstemp(suffix)
        self.extra.append(p)
        return p

    def _mkstemp(self, suffix: str) -> str:
        folder = os.path.dirname(os.path.abspath(self.out_path))
        try:
            fd, p = tempfile.mkstemp(prefix=".gvb-", suffix=suffix, dir=folder)
        except OSError as err:
            raise GvbError(f"cannot write here: {err.strerror or err}", self.out_path) from None
        os.close(fd)
        return p

    def __enter__(self) -> str:
        self.tmp = self._mkstemp(".tmp" + self.suffix)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                try:
                    os.replace(self.tmp, self.out_path)
                except OSError as err:
                    raise GvbError(f"cannot write: {err.strerror or err}", self.out_path) from None
        finally:
            for p in [self.tmp, *self.extra]:
                try:
                    os.remove(p)
                except FileNotFoundError:
                    pass
        return False
