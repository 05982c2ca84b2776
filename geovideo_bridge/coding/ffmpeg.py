"""Running the ffmpeg executable: argument lists only, never a shell string.

stderr goes to an anonymous temporary file (no pipe to drain, so no deadlock while we stream
stdin or stdout); on failure its first non-empty line (the cause) becomes the GvbError message.
"""
from __future__ import annotations

import os
import re
import subprocess
import tempfile
from collections.abc import Iterable, Iterator, Sequence

from ..errors import GvbError

BASE_FLAGS = ["-hide_banner", "-loglevel", "error", "-nostdin", "-y"]


def ffmpeg_exe() -> str:
    """Path of the ffmpeg to run: ``$GVB_FFMPEG`` if set, else imageio-ffmpeg's static build."""
    exe = os.environ.get("GVB_FFMPEG")
    if exe:
        return exe
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as err:  # missing package or binary
        raise GvbError(f"no ffmpeg found ({err}); install imageio-ffmpeg or set GVB_FFMPEG") from None


def _first_error(stderr_file) -> str:
    """The first non-empty stderr line, without ffmpeg's "[name @ 0xADDR] " prefixes.

    ffmpeg logs the cause first and its consequences after (the last line is typically
    "Nothing was written into output file ..."), so the first line is the useful one.
    """
    stderr_file.seek(0)
    for line in stderr_file.read().decode("utf-8", "replace").splitlines():
        line = re.sub(r"\[[^\]]* @ 0x[0-9a-f]+\] ", "", line).strip()
        if line:
            return line
    return "no message"


def _popen(args: Sequence[str], stdin, stdout, stderr) -> subprocess.Popen:
    cmd = [ffmpeg_exe(), *BASE_FLAGS, *map(str, args)]
    if stdin is None:
        # -nostdin alone is enough; keep ffmpeg off our terminal anyway.
        stdin = subprocess.DEVNULL
    try:
        return subprocess.Popen(cmd, stdin=stdin, stdout=stdout, stderr=stderr)
    except OSError as err:
        raise GvbError(f"cannot run ffmpeg: {err.strerror or err}", cmd[0]) from None


def run_ffmpeg(args: Sequence[str], stdin_bytes_iter: Iterable[bytes] | None = None,
               path: object | None = None) -> None:
    """Run ``ffmpeg <BASE_FLAGS> <args>`` to completion, writing each chunk of
    ``stdin_bytes_iter`` (if given) to its stdin as it arrives.

    Raises GvbError (naming ``path``, if given) with ffmpeg's last stderr line on failure.
    An exception raised by the iterator kills ffmpeg and propagates unchanged.
    """
    with tempfile.TemporaryFile() as err:
        proc = _popen(args, subprocess.PIPE if stdin_bytes_iter is not None else None,
                      subprocess.DEVNULL, err)
        try:
            if stdin_bytes_iter is not None:
                try:
                    for chunk in stdin_bytes_iter:
                        proc.stdin.write(chunk)
                    proc.stdin.close()
                except BrokenPipeError:
                    pass  # ffmpeg quit early: its exit status and stderr say why
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        finally:
            if proc.stdin is not None and not proc.stdin.closed:
                try:
                    proc.stdin.close()
                except BrokenPipeError:
                    pass
        if rc != 0:
            raise GvbError(f"ffmpeg failed: {_first_error(err)}", path)


def read_ffmpeg(args: Sequence[str], chunk_size: int, path: object | None = None) -> Iterator[bytes]:
    """Run ffmpeg and yield its stdout in chunks of exactly ``chunk_size`` bytes.

    Memory stays bounded by one chunk. A trailing partial chunk or a non-zero exit raises
    GvbError; closing the generator early kills ffmpeg.
    """
    with tempfile.TemporaryFile() as err:
        proc = _popen(args, None, subprocess.PIPE, err)
        try:
            while True:
                buf = proc.stdout.read(chunk_size)
                if not buf:
                    break
                if len(buf) != chunk_size:
                    proc.wait()
                    raise GvbError(f"truncated output from ffmpeg ({len(buf)} of {chunk_size} bytes): "
                                   f"{_first_error(err)}", path)
                yield buf
            rc = proc.wait()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        if rc != 0:
            raise GvbError(f"ffmpeg failed: {_first_error(err)}", path)


def planar_bytes(frames: Iterable, size: int, out_path, count: list, convert=None) -> Iterator[bytes]:
    """Planar little-endian bytes, (3, size, size) order, of each uint16 (size, size, 3) frame, for
    ffmpeg's yuv444p* rawvideo input (plane k = channel k: no colour conversion). convert maps a
    frame to the codec's samples first (e.g. to 12 bits); count[0] counts the frames."""
    import numpy as np

    for i, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.shape != (size, size, 3) or frame.dtype.kind != "u" or frame.dtype.itemsize != 2:
            raise GvbError(f"frame {i} is {frame.dtype} {frame.shape}, expected uint16 ({size}, {size}, 3)",
                           out_path)
        count[0] += 1
        samples = frame if convert is None else convert(frame)
        yield np.ascontiguousarray(samples.transpose(2, 0, 1), dtype="<u2").tobytes()
