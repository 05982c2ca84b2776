"""Write outputs under temporary names and rename them at the end, so errors leave no half output."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from ..errors import GvbError


@contextmanager
def atomic_file(target: Path) -> Iterator[IO[bytes]]:
    """Yield a binary file in target's folder; it becomes `target` only if the block succeeds."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
