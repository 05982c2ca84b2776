"""Atomic outputs: write under a temporary name in the target folder, rename at the end.

An error, Ctrl-C or SIGTERM leaves neither a half-written output nor stray temporary files: the
renames that commit an output, and the clean-up after a failure, run with SIGINT and SIGTERM
deferred to their end. ``refuse_overwrite`` is the one check that an existing output is only
replaced with --force.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import GvbError

DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# tempfile makes its files 0600 and folders 0700; an output gets the permissions open() would give
_UMASK = os.umask(0o022)
os.umask(_UMASK)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM arriving inside the block take effect (their handlers run) when it ends.

    Only the main thread can change handlers; elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in DEFERRED_SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


def refuse_overwrite(target, force: bool, pattern: str | None = None) -> None:
    """GvbError "<target>: already exists (use --force to overwrite)" unless ``force``, when writing
    ``target`` would replace what is there: anything at ``target``, or for a folder output
    (``pattern`` given, e.g. "frame_*.obj") files in the folder that match it."""
    if force:
        return
    t = Path(target)
    if pattern is not None and t.is_dir():
        taken = next(t.glob(pattern), None) is not None
    else:
        taken = t.exists() or t.is_symlink()
    if taken:
        raise GvbError("already exists (use --force to overwrite)", t)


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
    os.chmod(tmp, 0o777 & ~_UMASK)
    try:
        yield tmp
        with signals_deferred():
            if not target.exists():
                os.replace(tmp, target)
                return
            new = {p.name for p in tmp.iterdir()}
            for p in tmp.iterdir():
                os.replace(p, target / p.name)
            for old in target.glob(pattern):
                if old.name not in new:
                    old.unlink()
            tmp.rmdir()
    except BaseException:
        with signals_deferred():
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
        os.chmod(p, 0o666 & ~_UMASK)
        return p

    def __enter__(self) -> str:
        self.tmp = self._mkstemp(".tmp" + self.suffix)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        with signals_deferred():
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
