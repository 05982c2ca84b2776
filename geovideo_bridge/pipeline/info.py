"""What `gvb info` shows: the file, its track, its sideband, the levels of detail and frame rates."""

from __future__ import annotations

import os

from ..container.sideband import Sideband, chart_rects, to_json
from ..gim.gridmesh import packing_efficiency
from ..gim.levels import level_cost
from .frames import non_b_frames
from .unpack import levels_of, open_packed


def file_info(path) -> dict:
    """What `gvb info` shows (plain JSON values): codec, size, frames, fps, bytes, bpv (per vertex
    and, when they differ, per stored vertex), the sideband's bytes as stored and a summary of it
    (with "temporal": the temporal transform, its segments and components, or None)."""
    file, sideband = open_packed(path)
    nbytes = os.path.getsize(path)
    header, arrays = file.sideband_parts()
    plain = to_json(sideband, only=("codec", "mesh", "quantization", "temporal"))
    return {
        "file": str(path),
        "bytes": nbytes,
        "bpv": bits_per_vertex(nbytes, sideband),
        "bpv_stored": bits_per_vertex(nbytes, sideband, stored=True),
        "sideband_bytes": {"header": len(header), "arrays": len(arrays or b""),
                           "total": len(header) + len(arrays or b"")},
        "codec": plain["codec"],
        "video": file.track.info(),
        "image_size": sideband.image.size,
        "frames": sideband.frames,
        "fps": sideband.fps,
        "mesh": plain["mesh"],
        "quantization": plain["quantization"],
        "frame_types": sideband.frame_types,
        "affine": affine_info(sideband),
        "seam_groups": len(sideband.seams.groups),
        "cut_nodes": len(sideband.cut_nodes),
        "chart": sideband.chart,
        "version": sideband.version,
        "attachments": sorted(sideband.attachments),
        "atlas": atlas_info(sideband),
        "levels": [level_cost(sideband.image.size, sideband.seams.groups, k,
                              None if sideband.atlas is None else sideband.atlas.rects)
                   for k in range(levels_of(sideband) + 1)],
        "rates": frame_rates(sideband),
        "temporal": plain.get("temporal"),
    }


def atlas_info(sideband: Sideband) -> dict:
    """The charts of a file: {"charts": K, "parts": P (several charts of one part share seams),
    "sides": [pixels a side of each], "packing_efficiency": chart pixels / N^2, "levels": L} (one
    chart filling the image for a file without an atlas)."""
    rects = chart_rects(sideband)
    parts = len(set(sideband.chart_parts)) if sideband.chart_parts else len(rects)
    return {"charts": len(rects), "parts": parts, "sides": rects[:, 2].tolist(),
            "packing_efficiency": packing_efficiency(sideband.image.size, rects), "levels": levels_of(sideband)}


def affine_info(sideband: Sideband) -> str | None:
    """How P and B frames are predicted: "per frame" (one affine map each), "per chart" (one per
    chart of the atlas), None without predicted frames."""
    if set(sideband.frame_types) <= {"I"}:
        return None
    return f"per {sideband.coding.affine}"


def frame_rates(sideband: Sideband) -> list[dict]:
    """The frame rates a decoder can choose: every frame, and (when there are B-frames) only I
    and P frames, which nothing else needs to decode. {"name", "frames", "fps", "decoded"}:
    decoded counts the frames that must be decoded for it."""
    n, fps = sideband.frames, sideband.fps
    rates = [{"name": "all frames", "frames": n, "fps": fps, "decoded": n}]
    anchors = non_b_frames(sideband)
    if len(anchors) < n:
        rates.append({"name": "--skip-b", "frames": len(anchors), "fps": fps * len(anchors) / n,
                      "decoded": len(anchors)})
    return rates


def bits_per_vertex(nbytes: int, sideband: Sideband, stored: bool = False) -> float:
    """All file bytes x 8 / (vertices x frames): the mesh's vertices, or (stored) the vertices the
    input stored before welding (sideband Mesh.stored_vertices)."""
    mesh = sideband.mesh
    return nbytes * 8 / ((mesh.stored_vertices if stored else mesh.vertices) * sideband.frames)
