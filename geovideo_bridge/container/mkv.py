"""Matroska files of a stream codec: its video track remuxed by ffmpeg with the sideband's JSON
header (and other files) attached."""
from __future__ import annotations

import os

from ..atomic import AtomicOutput
from ..ffmpeg import run_ffmpeg
from ..errors import GvbError

SIDEBAND_NAME = "gvb-sideband.json"
SIDEBAND_MIME = "application/json"


def write_mkv(video_path, sideband: bytes, out_path, attachments: tuple = ()) -> None:
    """Remux the video-only Matroska file ``video_path`` (stream copy) into ``out_path`` with
    ``sideband`` (the JSON header's bytes) attached as ``gvb-sideband.json``, then each
    ``attachments`` entry (file name, MIME type, bytes). Byte-identical for identical inputs; the
    output appears atomically (temporary file in the same folder, then os.replace)."""
    if not os.path.isfile(video_path):  # a clear error for a missing input
        raise GvbError("no such file", video_path)
    out = AtomicOutput(out_path)
    with out as tmp:
        json_path = out.temp(".json")
        with open(json_path, "wb") as f:
            f.write(sideband)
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
