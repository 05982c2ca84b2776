"""Matroska files: a geometry-video track plus the JSON sideband as an attachment."""
from __future__ import annotations

import json
import os

from ..atomic import AtomicOutput
from ..ffmpeg import run_ffmpeg
from ..errors import GvbError

SIDEBAND_NAME = "gvb-sideband.json"
SIDEBAND_MIME = "application/json"


def sideband_bytes(sideband: dict) -> bytes:
    """Deterministic JSON encoding: sorted keys, compact separators, ASCII, no NaN/Infinity."""
    try:
        return json.dumps(sideband, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")
    except (TypeError, ValueError) as err:
        raise GvbError(f"sideband cannot be stored as JSON: {err}") from None


def write_mkv(video_path, sideband: dict, out_path, attachments: tuple = ()) -> None:
    """Remux the video-only Matroska file ``video_path`` (stream copy) into ``out_path`` with
    ``sideband`` attached as ``gvb-sideband.json``, then each ``attachments`` entry (file name,
    MIME type, bytes). Byte-identical for identical inputs; the output appears atomically
    (temporary file in the same folder, then os.replace)."""
    data = sideband_bytes(sideband)
    _open(video_path).close()  # a clear error for a missing or unreadable input
    out = AtomicOutput(out_path)
    with out as tmp:
        json_path = out.temp(".json")
        with open(json_path, "wb") as f:
            f.write(data)
        attach = ["-attach", json_path, "-metadata:s:t:0", f"mimetype={SIDEBAND_MIME}",
                  "-metadata:s:t:0", f"filename={SIDEBAND_NAME}"]
        for k, (name, mime, payload) in enumerate(attachments, start=1):
            extra = out.temp(f".att{k}")
            with open(extra, "wb") as f:
                f.write(payload)
            attach += ["-attach", extra, f"-metadata:s:t:{k}", f"mimetype={mime}",
                       f"-metadata:s:t:{k}", f"filename={name}"]
        run_ffmpeg(["-i", os.fspath(video_path), "-map", "0:v", "-c", "copy", *attach,
                    "-fflags", "+bitexact", "-map_metadata", "-1", "-map_chapters", "-1",
                    "-f", "matroska", tmp], path=out_path)


def _open(path):
    """Open ``path`` with PyAV as a Matroska file; GvbError (one line, naming it) otherwise."""
    import av

    if not os.path.exists(path):
        raise GvbError("no such file", path)
    if not os.path.isfile(path):
        raise GvbError("not a file", path)
    try:
        container = av.open(os.path.abspath(path), "r")  # absolute: never read as "proto:..." by ffmpeg
    except (av.error.FFmpegError, OSError, ValueError) as err:
        reason = getattr(err, "strerror", None) or type(err).__name__
        raise GvbError(f"not a readable media file ({reason})", path) from None
    if "matroska" not in container.format.name:
        name = container.format.name
        container.close()
        raise GvbError(f"not a Matroska file (detected {name})", path)
    return container


def read_sideband(path) -> dict:
    """The parsed JSON sideband attached to ``path`` (not yet validated: see sideband.validate)."""
    with _open(path) as container:
        atts = list(container.streams.attachments)
        att = next((a for a in atts if a.name == SIDEBAND_NAME), None) or \
            next((a for a in atts if a.mimetype == SIDEBAND_MIME), None)
        if att is None:
            raise GvbError(f"no {SIDEBAND_NAME} attachment: not a geovideo-bridge file", path)
        data = bytes(att.data)
    return parse_sideband(data, path)


def read_attachment(path, name: str) -> bytes | None:
    """The bytes of the attachment called ``name`` in ``path``, or None when it has none.

    ffmpeg presents an image attachment (image/png) as an "attached picture" video stream; its
    one packet holds the file's bytes."""
    with _open(path) as container:
        att = next((a for a in container.streams.attachments if a.name == name), None)
        if att is not None:
            return bytes(att.data)
        pic = next((s for s in container.streams.video if s.metadata.get("filename") == name), None)
        if pic is None:
            return None
        packet = next(iter(container.demux(pic)), None)
        return None if packet is None else bytes(packet)


def parse_sideband(data: bytes, path) -> dict:
    """The JSON object in sideband bytes; one-line GvbError for text that is not one."""
    try:
        side = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise GvbError("sideband attachment is not UTF-8 text", path) from None
    except json.JSONDecodeError as err:
        raise GvbError(f"sideband attachment is not valid JSON ({err.msg} at line {err.lineno} "
                       f"column {err.colno})", path) from None
    except RecursionError:
        raise GvbError("sideband attachment is nested too deeply", path) from None
    except ValueError as err:  # e.g. an integer of more digits than Python converts
        raise GvbError(f"sideband attachment is not readable JSON ({str(err).split(':')[0]})", path) from None
    if not isinstance(side, dict):
        raise GvbError("sideband attachment is not a JSON object", path)
    return side


def video_stream_info(path) -> dict:
    """``{"codec", "width", "height", "frames", "pix_fmt", "fps"}`` of the first video track;
    ``frames`` and ``fps`` are None when the container does not say."""
    with _open(path) as container:
        if not container.streams.video:
            raise GvbError("no video track", path)
        st = container.streams.video[0]
        cp = st.codec_context
        if cp is None:  # a codec ffmpeg does not know (our block tracks): see container/blocktrack.py
            raise GvbError("the video track's codec is not one ffmpeg decodes", path)
        rate = st.average_rate or st.guessed_rate
        return {"codec": cp.name, "width": cp.width, "height": cp.height,
                "frames": st.frames or None, "pix_fmt": cp.format.name if cp.format else None,
                "fps": float(rate) if rate else None}


def check_track(sideband: dict, path) -> None:
    """GvbError unless the video track is the one the (validated) sideband describes: for a frame
    codec, a block track of its CodecID with one block per frame; size x size pixels always."""
    from ..coding import get_codec

    from ..coding.codec import FrameCodec

    codec = get_codec(sideband["codec"]["name"])
    size, frames = sideband["image"]["size"], sideband["frames"]
    if isinstance(codec, FrameCodec):
        from .blocktrack import block_track_info

        track = block_track_info(path)
        got = (track["codec_id"], track["size"], track["n_blocks"])
        want = (codec.codec_id, size, frames)
        if got != want:
            raise GvbError(f"the track holds {got[2]} {got[0]} blocks of {got[1]}x{got[1]}, the sideband says "
                           f"{want[2]} {want[0]} frames of {size}x{size} (damaged file)", path)
        return
    video = video_stream_info(path)
    if (video["width"], video["height"]) != (size, size) or video["frames"] not in (None, frames):
        count = "" if video["frames"] is None else f"{video['frames']} frames of "
        raise GvbError(f"the video track is {count}{video['width']}x{video['height']}, the sideband says "
                       f"{frames} frames of {size}x{size} (damaged file)", path)
