"""What `gvb info` shows: the file, its track, its sideband, the levels of detail and frame rates."""

from __future__ import annotations

import os

from ..gim.levels import level_cost, max_level
from .frames import non_b_frames
from .unpack import open_packed


def file_info(path) -> dict:
    """What `gvb info` shows: codec, size, frames, fps, bytes, bpv and a sideband summary."""
    file, sideband = open_packed(path)
    nbytes = os.path.getsize(path)
    return {
        "file": str(path),
        "bytes": nbytes,
        "bpv": bits_per_vertex(nbytes, sideband),
        "codec": sideband["codec"],
        "video": file.track.info(),
        "image_size": sideband["image"]["size"],
        "frames": sideband["frames"],
        "fps": sideband["fps"],
        "mesh": sideband["mesh"],
        "quantization": sideband["quantization"],
        "frame_types": "".join(sideband["frame_types"]),
        "seam_groups": len(sideband["seams"]["groups"]),
        "cut_nodes": len(sideband["cut_nodes"]),
        "chart": sideband.get("chart", {}),
        "version": sideband["version"],
        "attachments": sorted(sideband.get("attachments", {})),
        "levels": [level_cost(sideband, k) for k in range(max_level(sideband) + 1)],
        "rates": frame_rates(sideband),
    }


def frame_rates(sideband: dict) -> list[dict]:
    """The frame rates a decoder can choose: every frame, and (when there are B-frames) only I
    and P frames, which nothing else needs to decode. {"name", "frames", "fps", "decoded"}:
    decoded counts the frames that must be decoded for it."""
    n, fps = sideband["frames"], sideband["fps"]
    rates = [{"name": "all frames", "frames": n, "fps": fps, "decoded": n}]
    anchors = non_b_frames(sideband)
    if len(anchors) < n:
        rates.append({"name": "--skip-b", "frames": len(anchors), "fps": fps * len(anchors) / n,
                      "decoded": len(anchors)})
    return rates


def bits_per_vertex(nbytes: int, sideband: dict) -> float:
    """All file bytes x 8 / (original vertices x frames)."""
    return nbytes * 8 / (sideband["mesh"]["vertices"] * sideband["frames"])
