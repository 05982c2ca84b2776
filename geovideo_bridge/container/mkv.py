"""Matroska files of a stream codec: its video track remuxed by ffmpeg with the JSON sideband (and
other files) attached; the sideband's deterministic JSON bytes."""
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
    if not os.path.isfile(video_path):  # a clear error for a missing input
        raise GvbError("no such file", video_path)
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
