"""Running ffmpeg: the executable (argument lists only, never a shell string) and PyAV's probe.

Shared by the stream codecs (coding/) and the video track (container/): planar 16-bit frames
in and out of ffmpeg's rawvideo pipe, the bit-exact flags, a probe of a file's video stream, and
a whole track decoded in its own pixel format (YUV4MPEG, whose header names it: no probe) on a
thread into reused buffers (``Y4mReader``), which ``start_decode`` can start before the rest of
gvb (numpy included) is imported. stderr goes to an anonymous temporary file (no pipe to drain, so
no deadlock while we stream stdin or stdout); on failure its first non-empty line (the cause)
becomes the GvbError message. This module imports numpy only where a function needs it.
"""
from __future__ import annotations

import functools
import math
import mmap
import numbers
import os
import queue
import re
import subprocess
import tempfile
import threading
from collections.abc import Iterable, Iterator, Sequence

from .atomic import AtomicOutput
from .errors import GvbError

BASE_FLAGS = ["-hide_banner", "-loglevel", "error", "-nostdin", "-y"]
# no timestamps, metadata or chapters that would change from run to run
BITEXACT = ["-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1", "-map_chapters", "-1"]


def ffmpeg_exe() -> str:
    """Path of the ffmpeg to run: ``$GVB_FFMPEG`` if set, else imageio-ffmpeg's (``$IMAGEIO_FFMPEG_EXE``,
    else its static build, else what its get_ffmpeg_exe finds)."""
    exe = os.environ.get("GVB_FFMPEG") or os.environ.get("IMAGEIO_FFMPEG_EXE")
    return exe or _bundled_ffmpeg()


@functools.lru_cache(maxsize=1)
def _bundled_ffmpeg() -> str:
    """imageio-ffmpeg's static build, found without importing the package or running the binary
    (its get_ffmpeg_exe runs ``ffmpeg -version`` first: 15-50 ms before an unpack can start ffmpeg):
    the one executable ``ffmpeg-*`` in the package's binaries folder (a wheel holds its platform's);
    else get_ffmpeg_exe's search (a conda or system ffmpeg)."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("imageio_ffmpeg")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        folder = os.path.join(list(spec.submodule_search_locations)[0], "binaries")
        try:
            found = [os.path.join(folder, name) for name in os.listdir(folder) if name.startswith("ffmpeg-")]
        except OSError:
            found = []
        found = [exe for exe in found if os.path.isfile(exe) and os.access(exe, os.X_OK)]
        if len(found) == 1:
            return found[0]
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
    import numpy as np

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


def encode_stream(codec_args: Sequence[str], frames: Iterable, size: int, fps: float, out_path,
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


def decode_stream(path, size: int, pix_fmt: str, height: int | None = None) -> Iterator:
    """The frames of the first video track of ``path``, decoded by ffmpeg to ``pix_fmt`` (planar,
    2 bytes a sample), one at a time, at the codec's depth: for 4:4:4 uint16 (height, size, 3)
    views of the planes (plane k = channel k), for 4:2:0 (``subsampled``) the luma plane, uint16
    (height, size). height None: size."""
    import numpy as np

    height = size if height is None else height
    # passthrough: every decoded frame once, also those ffmpeg would drop for a timestamp before
    # the first keyframe's (VVC's leading pictures)
    for buf in read_ffmpeg(["-i", os.fspath(path), "-map", "0:v:0", "-fps_mode", "passthrough", "-f", "rawvideo",
                            "-pix_fmt", pix_fmt, "pipe:1"], picture_bytes(pix_fmt, size, height), path=path):
        if subsampled(pix_fmt):
            yield np.frombuffer(buf, dtype="<u2", count=size * height).reshape(height, size)
        else:
            yield np.frombuffer(buf, dtype="<u2").reshape(3, height, size).transpose(1, 2, 0)


# YUV4MPEG colour-space tags of the 2-byte-a-sample planar formats ffmpeg's muxer writes as they are
Y4M_FORMATS = {"444p10": "yuv444p10le", "444p12": "yuv444p12le", "444p16": "yuv444p16le",
               "420p10": "yuv420p10le", "420p12": "yuv420p12le", "420p16": "yuv420p16le"}
Y4M_FRAME = b"FRAME\n"
AHEAD_BYTES = 64 << 20  # decoded pictures a Y4mReader holds before ffmpeg waits for the reader


# tracks whose decoder is light next to what gvb does with the pictures (HEVC at 257 on 2 cores: 0.25 CPU-s
# against gvb's 0.4; its frame threads took the core gvb imports and sets up on); the others (FFV1's slices)
# decode on every core, ffmpeg's default
_LIGHT_DECODERS = ("V_MPEGH/ISO/HEVC",)


def decode_threads(codec_id: str | None) -> int | None:
    """Decoder threads for ffmpeg decoding a track of ``codec_id`` beside gvb: for a light decoder
    the cores this process may use but one (at least one), so that gvb's own work keeps a core;
    None (ffmpeg's choice) for the others."""
    if codec_id not in _LIGHT_DECODERS:
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, cores - 1)


def _picture_buffer(n: int):
    """n writable bytes for a picture: an anonymous private mapping, its pages made at once
    (MAP_POPULATE: no fault per page, no zero-fill pass of bytearray's: 169 pictures of 257^2,
    0.05 -> 0.035 CPU-s), a bytearray where mmap has no such flags."""
    try:
        return mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE | getattr(mmap, "MAP_POPULATE", 0))
    except (AttributeError, TypeError, OSError):
        return bytearray(n)


class Y4mReader:
    """ffmpeg decoding the first video track of ``path`` to YUV4MPEG on a pipe, in the track's
    own pixel format (never converted: the muxer refuses a format it cannot carry), read on a
    thread into frame buffers, at most AHEAD_BYTES of them waiting.

    ``header()``: (width, height, pix_fmt) from the stream header, pix_fmt None for a format
    outside Y4M_FORMATS or a track ffmpeg cannot decode (ffmpeg is then stopped). ``buffers()``
    yields each picture as a writable buffer (_picture_buffer): Y4M_FRAME, then its planes (2
    bytes a sample, little endian: ``picture_bytes``); handing one back with ``release`` reuses
    it for a later picture, so a reader that does so allocates no memory per frame. GvbError
    (naming path) for a failed or truncated decode; ``close`` stops ffmpeg at any time. threads:
    the decoder's (None: ffmpeg's default).
    """

    def __init__(self, path, threads: int | None = None):
        self.path = path
        self._err = tempfile.TemporaryFile()
        self._proc = _popen([*(["-threads", str(threads)] if threads else []), "-i", os.fspath(path), "-map", "0:v:0",
                             "-fps_mode", "passthrough", "-f", "yuv4mpegpipe", "-strict", "-1", "pipe:1"],
                            None, subprocess.PIPE, self._err)
        try:  # fewer, larger reads (the kernel's limit for an unprivileged process is 1 MiB)
            import fcntl

            fcntl.fcntl(self._proc.stdout.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):
            pass
        self._ready: queue.Queue = queue.Queue()
        self._free: queue.Queue = queue.Queue()
        self._room = threading.Semaphore(0)
        self._head = threading.Event()
        self._stop = False
        self._header: tuple = (0, 0, None)
        self._failure: str | None = None
        self._thread = threading.Thread(target=self._read, name="gvb-y4m", daemon=True)
        self._thread.start()

    def header(self) -> tuple[int, int, str | None]:
        self._head.wait()
        return self._header

    def _read(self) -> None:
        src = self._proc.stdout
        try:
            line = src.readline(256)
            fields = line.split() if line.endswith(b"\n") else []
            if fields[:1] == [b"YUV4MPEG2"]:
                tags = {f[:1]: f[1:].decode("ascii", "replace") for f in fields[1:]}
                fmt = Y4M_FORMATS.get(tags.get(b"C", ""))
                width, height = int(tags.get(b"W", 0)), int(tags.get(b"H", 0))
                self._header = (width, height, fmt if width > 0 and height > 0 else None)
            self._head.set()
            if self._header[2] is None:
                return
            n = len(Y4M_FRAME) + picture_bytes(self._header[2], width, height)
            for _ in range(max(2, AHEAD_BYTES // n)):
                self._room.release()
            while not self._stop:
                self._room.acquire()
                if self._stop:
                    break
                try:
                    buf = self._free.get_nowait()
                except queue.Empty:
                    buf = _picture_buffer(n)
                got, view = 0, memoryview(buf)
                while got < n:
                    k = src.readinto(view[got:])
                    if not k:
                        break
                    got += k
                if got == 0:
                    break
                if got < n or buf[:len(Y4M_FRAME)] != Y4M_FRAME:
                    self._failure = f"truncated output from ffmpeg ({got} of {n} bytes)"
                    break
                self._ready.put(buf)
        except (OSError, ValueError) as err:  # the pipe closed under us (close), or a damaged header
            self._failure = f"cannot read ffmpeg's output ({err})"
        finally:
            self._head.set()
            self._ready.put(None)

    def buffers(self) -> Iterator:
        """The decoded pictures in stored order (see the class); GvbError at the end if ffmpeg failed."""
        if self.header()[2] is None:
            raise GvbError(f"ffmpeg cannot decode the track as it is: {_first_error(self._err)}", self.path)
        while True:
            buf = self._ready.get()
            if buf is None:
                break
            self._room.release()
            yield buf
        rc = self._proc.wait()
        if self._failure is not None and not self._stop:
            raise GvbError(f"{self._failure}: {_first_error(self._err)}", self.path)
        if rc != 0:
            raise GvbError(f"ffmpeg failed: {_first_error(self._err)}", self.path)

    def release(self, buf) -> None:
        self._free.put(buf)

    def close(self) -> None:
        """Stop ffmpeg (if still running) and the reading thread; idempotent."""
        self._stop = True
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        self._room.release()
        self._thread.join()
        self._proc.stdout.close()
        self._err.close()


_STARTED: dict[str, Y4mReader] = {}


def start_decode(path, codec_id: str | None = None) -> None:
    """Start decoding ``path``'s video track (of Matroska ``codec_id``: decode_threads) now (a
    Y4mReader), for the ``decode_track`` call that comes later in this process (track_reader):
    ffmpeg decodes while Python imports and sets up."""
    key = os.path.realpath(path)
    if key not in _STARTED:
        _STARTED[key] = Y4mReader(path, decode_threads(codec_id))


def stop_started() -> None:
    """Stop the decodes start_decode began that no one took."""
    while _STARTED:
        _STARTED.popitem()[1].close()


def track_reader(path, size: int, height: int, pix_fmt: str, codec_id: str | None = None) -> Y4mReader | None:
    """A Y4mReader decoding the whole track of ``path`` (the one start_decode began, if any; else
    one with decode_threads(codec_id)), when it is ``size`` x ``height`` pictures of ``pix_fmt`` as
    they are; else None (stopped; none started for a ``pix_fmt`` YUV4MPEG cannot carry)."""
    started = _STARTED.pop(os.path.realpath(path), None)
    if pix_fmt not in Y4M_FORMATS.values():
        if started is not None:
            started.close()
        return None
    reader = started or Y4mReader(path, decode_threads(codec_id))
    if reader.header() != (size, height, pix_fmt):
        reader.close()
        return None
    return reader


def reader_frames(reader: Y4mReader, size: int, height: int) -> Iterator:
    """decode_stream's frames from a track_reader (which is closed at the end, or when the
    generator is), each in a buffer of its own."""
    import numpy as np

    subsampled_ = subsampled(reader.header()[2])
    try:
        for buf in reader.buffers():
            if subsampled_:
                yield np.frombuffer(buf, dtype="<u2", count=size * height, offset=len(Y4M_FRAME)).reshape(height, size)
            else:
                yield np.frombuffer(buf, dtype="<u2", offset=len(Y4M_FRAME)).reshape(3, height, size).transpose(1, 2, 0)
    finally:
        reader.close()


def keyframe_args(keyint: int | None) -> list[str]:
    """ffmpeg's GOP options for a keyframe every ``keyint`` frames (all-intra for 1); none for None
    (the encoder's own choice)."""
    if keyint is None:
        return []
    return ["-g", str(keyint)] + (["-keyint_min", "1"] if keyint == 1 else [])
