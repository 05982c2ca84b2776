"""Running ffmpeg: the executable (argument lists only, never a shell string) and PyAV's probe.

Shared by the stream codecs (coding/) and the video track (container/): planar 16-bit frames
in and out of ffmpeg's rawvideo pipe, the bit-exact flags, a probe of a file's video stream.
stderr goes to an anonymous temporary file (no pipe to drain, so no deadlock while we stream
stdin or stdout); on failure its first non-empty line (the cause) becomes the GvbError message.
"""
from __future__ import annotations

import math
import numbers
import os
import re
import subprocess
import tempfile
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from .atomic import AtomicOutput
from .errors import GvbError

BASE_FLAGS = ["-hide_banner", "-loglevel", "error", "-nostdin", "-y"]
# no timestamps, metadata or chapters that would change from run to run
BITEXACT = ["-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1", "-map_chapters", "-1"]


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


# what libsvtav1 prints on stderr itself, whatever ffmpeg's log level: never the cause
_CHATTER = re.compile(r"Svt\[(info|warn)\]")


def _first_error(stderr_file) -> str:
    """The first non-empty stderr line, without ffmpeg's "[name @ 0xADDR] " prefixes.

    ffmpeg logs the cause first and its consequences after (the last line is typically
    "Nothing was written into output file ..."), so the first line is the useful one.
    """
    stderr_file.seek(0)
    for line in stderr_file.read().decode("utf-8", "replace").splitlines():
        line = re.sub(r"\[[^\]]* @ 0x[0-9a-f]+\] ", "", line).strip()
        if line and not _CHATTER.match(line):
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


def subsampled(pix_fmt: str) -> bool:
    """A 4:2:0 pixel format (chroma at half width and height), whose samples are its luma plane."""
    return pix_fmt.startswith("yuv420p")


def picture_bytes(pix_fmt: str, width: int, height: int) -> int:
    """Bytes of one planar picture, 2 bytes a sample: three full planes (4:4:4) or a full luma
    plane and two chroma planes of (height / 2, width / 2) (4:2:0, even sides)."""
    return 2 * width * height * (3 if not subsampled(pix_fmt) else 1) + \
        (4 * (width // 2) * (height // 2) if subsampled(pix_fmt) else 0)


def planar_bytes(frames: Iterable, size: int, out_path, count: list, convert=None,
                 tiled: bool = False) -> Iterator[bytes]:
    """Planar little-endian bytes of each uint16 (size, size, 3) frame for ffmpeg's rawvideo input:
    (3, size, size) order for yuv444p* (plane k = channel k: no colour conversion), convert
    mapping a frame to the codec's samples first (e.g. to 12 bits); tiled: convert gives the
    whole planar picture itself (a codec's own layout). count[0] counts the frames."""
    for i, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.shape != (size, size, 3) or frame.dtype.kind != "u" or frame.dtype.itemsize != 2:
            raise GvbError(f"frame {i} is {frame.dtype} {frame.shape}, expected uint16 ({size}, {size}, 3)",
                           out_path)
        count[0] += 1
        samples = frame if convert is None else convert(frame)
        yield np.ascontiguousarray(samples if tiled else samples.transpose(2, 0, 1), dtype="<u2").tobytes()


def probe(path) -> dict:
    """``{"codec", "width", "height", "frames", "pix_fmt", "fps", "codec_id", "profile"}`` of the
    first video stream, as PyAV sees it: ``codec`` the decoder's name, ``codec_id`` the canonical
    codec name (e.g. "av1" whichever decoder PyAV picked), ``profile`` its name; ``frames``,
    ``fps``, ``codec_id`` and ``profile`` are None when unknown."""
    import av

    if not os.path.exists(path):
        raise GvbError("no such file", path)
    try:
        container = av.open(os.path.abspath(path), "r")  # absolute: never read as "proto:..." by ffmpeg
    except (av.error.FFmpegError, OSError, ValueError) as err:
        reason = getattr(err, "strerror", None) or type(err).__name__
        raise GvbError(f"not a readable media file ({reason})", path) from None
    with container:
        if not container.streams.video:
            raise GvbError("no video track", path)
        st = container.streams.video[0]
        cc = st.codec_context
        if cc is None:  # a codec ffmpeg does not know (our block tracks)
            raise GvbError("the video track's codec is not one ffmpeg decodes", path)
        rate = st.average_rate or st.guessed_rate
        info = {"codec": cc.name, "width": cc.width, "height": cc.height, "frames": st.frames or None,
                "pix_fmt": cc.format.name if cc.format else None, "fps": float(rate) if rate else None}
        try:
            info["codec_id"], info["profile"] = cc.codec.canonical_name, cc.profile
        except (av.error.FFmpegError, ValueError, AttributeError):
            info["codec_id"] = info["profile"] = None
    return info


def encode_stream(codec_args: Sequence[str], frames: Iterable[np.ndarray], size: int, fps: float, out_path,
                  pix_fmt: str, convert=None, expect: dict | None = None,
                  picture: tuple[int, int] | None = None, muxer: str = "matroska") -> None:
    """Run ffmpeg on the planar frames (uint16 (size, size, 3) each, streamed; ``convert`` maps
    each to the codec's samples) with ``codec_args`` (``-c:v ...`` and its options) into a
    video-only Matroska at ``out_path`` (atomically). ``picture``: (width, height) of a codec's
    own layout, whose whole planar picture ``convert`` gives (None: size x size 4:4:4, plane k =
    channel k). ``expect``: ``{"codec": name, "profiles": (allowed profile names)}`` to check
    with ``probe`` that the stream is that codec, ``pix_fmt`` and of the picture's size. ``muxer``:
    the file's format ("mp4" keeps decoding timestamps, which Matroska does not store and a
    remux cannot guess for a deep B-frame hierarchy)."""
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 2:
        raise GvbError(f"size = {size!r} must be an integer >= 2", out_path)
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise GvbError(f"fps = {fps!r} must be a finite number > 0", out_path)
    width, height = picture or (size, size)
    count = [0]
    with AtomicOutput(out_path) as tmp:
        run_ffmpeg(["-f", "rawvideo", "-pix_fmt", pix_fmt, "-s", f"{width}x{height}",
                    "-framerate", repr(float(fps)), "-i", "pipe:0", "-map", "0:v:0",
                    *codec_args, "-pix_fmt", pix_fmt, *BITEXACT, "-f", muxer, tmp],
                   planar_bytes(frames, size, out_path, count, convert, picture is not None), path=out_path)
        if count[0] == 0:
            raise GvbError("no frames to encode", out_path)
        if expect is not None:
            info = probe(tmp)
            got = (info["codec_id"], info["pix_fmt"], info["width"], info["height"])
            if got != (expect["codec"], pix_fmt, width, height) or info["profile"] not in expect["profiles"]:
                raise GvbError(f"encoder wrote {info['codec_id']} {info['pix_fmt']} "
                               f"{info['width']}x{info['height']} profile {info['profile']}, "
                               f"expected {expect['codec']} {pix_fmt} {width}x{height}", out_path)
            if info["frames"] is not None and info["frames"] != count[0]:  # a container that counts them
                raise GvbError(f"encoder wrote {info['frames']} of {count[0]} frames", out_path)


def decode_stream(path, size: int, pix_fmt: str, height: int | None = None) -> Iterator[np.ndarray]:
    """The frames of the first video track of ``path``, decoded by ffmpeg to ``pix_fmt`` (planar,
    2 bytes a sample), one at a time, at the codec's depth: for 4:4:4 uint16 (height, size, 3)
    views of the planes (plane k = channel k), for 4:2:0 (``subsampled``) the luma plane, uint16
    (height, size). height None: size."""
    height = size if height is None else height
    # passthrough: every decoded frame once, also those ffmpeg would drop for a timestamp before
    # the first keyframe's (VVC's leading pictures)
    for buf in read_ffmpeg(["-i", os.fspath(path), "-map", "0:v:0", "-fps_mode", "passthrough", "-f", "rawvideo",
                            "-pix_fmt", pix_fmt, "pipe:1"], picture_bytes(pix_fmt, size, height), path=path):
        if subsampled(pix_fmt):
            yield np.frombuffer(buf, dtype="<u2", count=size * height).reshape(height, size)
        else:
            yield np.frombuffer(buf, dtype="<u2").reshape(3, height, size).transpose(1, 2, 0)


def keyframe_args(keyint: int | None) -> list[str]:
    """ffmpeg's GOP options for a keyframe every ``keyint`` frames (all-intra for 1); none for None
    (the encoder's own choice)."""
    if keyint is None:
        return []
    return ["-g", str(keyint)] + (["-keyint_min", "1"] if keyint == 1 else [])
