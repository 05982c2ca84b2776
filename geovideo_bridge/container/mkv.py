"""Matroska files: a geometry-video track plus the JSON sideband as an attachment."""
from __future__ import annotations

import json
import os

from ..atomic import AtomicOutput
from ..coding.ffmpeg import run_ffmpeg
from ..errors import GvbError

SIDEBAND_NAME = "gvb-sideband.json"
SIDEBAND_MIME = "application/json"


def sideband_bytes(sideband: dict) -> bytes:
    """Deterministic JSON encoding: sorted keys, compact separators, ASCII, no NaN/Infinity."""
    try:
        return json.dumps(sideband, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")
    except (TypeError, ValueError) as err:
        raise GvbError(f"sideband cannot be stored as JSON: {err}") from None


def write_mkv(video_path, sideband: dict, out_path) -> None:
    """Remux the video-only Matroska file ``video_path`` (stream copy) into ``out_path`` with
    ``sideband`` attached as ``gvb-sideband.json``. Byte-identical for identical inputs; the
    output appears atomically (temporary file in the same folder, then os.replace)."""
    data = sideband_bytes(sideband)
    _open(video_path).close()  # a clear error for a missing or unreadable input
    out = AtomicOutput(out_path)
    with out as tmp:
        json_path = out.temp(".json")
        with open(json_path, "wb") as f:
            f.write(data)
        run_ffmpeg(["-i", os.fspath(video_path), "-map", "0:v", "-c", "copy",
                    "-attach", json_path, "-metadata:s:t:0", f"mimetype={SIDEBAND_MIME}",
                    "-metadata:s:t:0", f"filename={SIDEBAND_NAME}",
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
        container = av.open(os.fspath(path), "r")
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
            raise GvbError(f"video track codec {st.codec_tag or 'unknown'} is not one ffmpeg decodes", path)
        rate = st.average_rate or st.guessed_rate
        return {"codec": cp.name, "width": cp.width, "height": cp.height,
                "frames": st.frames or None, "pix_fmt": cp.format.name if cp.format else None,
                "fps": float(rate) if rate else None}
