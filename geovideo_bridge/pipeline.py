"""The whole chain: animation -> chart -> geometry images -> coded track + sideband in one .mkv, and back."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .animation import Animation
from .chart.chart import Chart, ChartOptions, build_chart, chart_grid, pixel_scale, stretch_summary
from .coding import get_codec
from .atomic import AtomicOutput
from .container import sideband as sideband_schema
from .container.mkv import read_sideband, sideband_bytes, write_mkv
from .errors import GvbError
from .gim.gridmesh import GridMesh, grid_mesh
from .gim.quantize import dequantize, quantize, sequence_bbox
from .gim.sampling import sampling_matrix
from .gim.seams import close_seams, cut_nodes, seam_groups
from .presets import load_preset

Progress = Callable[[int, int], None]


def geometry_images(anim: Animation, sampling, size: int) -> Iterator[np.ndarray]:
    """Float64 geometry images (N, N, 3), one per frame: S @ positions[t]."""
    for t in range(anim.n_frames):
        yield (sampling @ anim.positions[t]).reshape(size, size, 3)


def make_sideband(anim: Animation, chart: Chart, size: int, preset: dict, codec_meta: dict, lo, hi, bits: int) -> dict:
    """The JSON sideband (schema in container/sideband.py) for a packed animation."""
    return {
        "format": "geovideo-bridge",
        "version": sideband_schema.FORMAT_VERSION,
        "codec": {"name": codec_meta["name"], "pix_fmt": codec_meta["pix_fmt"],
                  "lossless": bool(preset.get("lossless", codec_meta["lossless"])), "preset": preset["name"]},
        "image": {"size": size, "padding": 0},
        "quantization": {"bits": bits, "bbox_min": [float(x) for x in lo], "bbox_max": [float(x) for x in hi]},
        "fps": float(anim.fps),
        "frames": anim.n_frames,
        "frame_types": ["I"] * anim.n_frames,
        "mesh": {"vertices": anim.n_vertices, "faces": anim.n_faces},
        "seams": {"groups": seam_groups(chart, size)},
        "cut_nodes": cut_nodes(chart, size),
        "chart": {**chart.info, "lod_levels": int(np.log2(pixel_scale(chart, size))),
                  "stretch_all_frames": frames_stretch(chart, anim)},
    }


def frames_stretch(chart: Chart, anim: Animation) -> dict:
    """Mean L2 stretch of the chart in every frame, summarized: mean, worst and the worst frame."""
    per_frame = np.array([x["mean_l2_stretch"] for x in stretch_summary(chart, anim.positions)])
    return {"mean": float(per_frame.mean()), "worst": float(per_frame.max()), "worst_frame": int(per_frame.argmax())}


@dataclass
class PackResult:
    path: Path
    bytes: int
    bpv: float
    sideband: dict
    seconds: dict


def pack(anim: Animation, out_path, preset: str = "ffv1-lossless", size: int = 257, chart: Chart | None = None,
         chart_options: ChartOptions = ChartOptions(), levels: int | None = None, sidecar: bool = False,
         say: Callable[[str], None] | None = None, progress: Progress | None = None) -> PackResult:
    """Pack anim into out_path (.mkv): chart, sample, quantize, encode, attach the sideband.

    chart: a chart computed before (build_chart / load_chart); else one is built with
    chart_options on a boundary grid that leaves `levels` levels of detail (default: 65 coarsest).
    Nothing is written at out_path unless every step succeeds.
    """
    say = say or (lambda msg: None)
    settings = load_preset(preset)
    codec = get_codec(settings["codec"])
    bits = int(settings.get("bits", codec.CODEC["bits"]))
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise GvbError("the output folder does not exist", out_path.parent)
    t0 = time.perf_counter()
    if chart is None:
        say(f"cutting and parametrizing {anim.n_vertices} vertices onto {size}x{size}")
        # default levels may give way to fewer when the cut has many segments; explicit ones may not
        chart = build_chart(anim, chart_grid(size, levels), chart_options,
                            max_grid=size - 1 if levels is None else None, progress=say)
    t_chart = time.perf_counter() - t0
    t1 = time.perf_counter()
    sampling = sampling_matrix(chart, anim.n_vertices, size)
    lo, hi = sequence_bbox(anim.positions)
    sideband = make_sideband(anim, chart, size, settings, codec.CODEC, lo, hi, bits)
    sideband_schema.validate(sideband, out_path)

    def frames():
        for t, image in enumerate(geometry_images(anim, sampling, size)):
            yield quantize(image, lo, hi, bits)
            if progress:
                progress(t + 1, anim.n_frames)

    atomic = AtomicOutput(out_path)
    with atomic:
        video = atomic.temp(".video.mkv")
        codec.encode(frames(), size, anim.fps, video, settings.get(settings["codec"], {}))
        t_encode = time.perf_counter() - t1
        write_mkv(video, sideband, atomic.tmp)
        if sidecar:
            write_sidecar(sideband, sidecar_path(out_path))
    nbytes = out_path.stat().st_size
    return PackResult(path=out_path, bytes=nbytes, bpv=bits_per_vertex(nbytes, sideband), sideband=sideband,
                      seconds={"chart": t_chart, "encode": t_encode})


def sidecar_path(mkv_path: Path) -> Path:
    """OUT.mkv -> OUT.gvb.json beside it."""
    return mkv_path.with_name(mkv_path.stem + ".gvb.json")


def write_sidecar(sideband: dict, path: Path) -> None:
    with AtomicOutput(path, suffix=".json") as tmp:
        Path(tmp).write_bytes(sideband_bytes(sideband))


def bits_per_vertex(nbytes: int, sideband: dict) -> float:
    """All file bytes x 8 / (original vertices x frames)."""
    return nbytes * 8 / (sideband["mesh"]["vertices"] * sideband["frames"])


def read_header(path) -> dict:
    """The validated sideband of a packed file."""
    return sideband_schema.validate(read_sideband(path), path)


@dataclass
class Decoded:
    """A decoded geometry video as a mesh sequence.

    positions: (T, M, 3) float64, faces (F, 3) over the M welded grid vertices, grid: the
    connectivity with UVs; images: (T, N, N, 3) float64 seam-closed geometry images if kept.
    """

    positions: np.ndarray
    grid: GridMesh
    fps: float
    sideband: dict
    images: np.ndarray | None = None


def decode_images(path, sideband: dict, progress: Progress | None = None) -> Iterator[np.ndarray]:
    """Dequantized, seam-closed geometry images (N, N, 3) float64, one per frame."""
    size = sideband["image"]["size"]
    q = sideband["quantization"]
    codec = get_codec(sideband["codec"]["name"])
    groups = sideband["seams"]["groups"]
    n = 0
    for codes in codec.decode(path, size):
        n += 1
        if n > sideband["frames"]:
            break
        yield close_seams(dequantize(codes, q["bbox_min"], q["bbox_max"], q["bits"]), groups)
        if progress:
            progress(n, sideband["frames"])
    if n != sideband["frames"]:
        raise GvbError(f"the video track has {n} frames, the sideband says {sideband['frames']} "
                       "(truncated or damaged file)", path)


def unpack(path, keep_images: bool = False, progress: Progress | None = None) -> Decoded:
    """Decode a packed file into a welded grid-mesh sequence."""
    sideband = read_header(path)
    size = sideband["image"]["size"]
    grid = grid_mesh(size, sideband["seams"]["groups"])
    positions, images = [], []
    for image in decode_images(path, sideband, progress):
        positions.append(image.reshape(-1, 3)[grid.vertex_pixels])
        if keep_images:
            images.append(image)
    return Decoded(positions=np.stack(positions), grid=grid, fps=sideband["fps"], sideband=sideband,
                   images=np.stack(images) if keep_images else None)


def file_info(path) -> dict:
    """What `gvb info` shows: codec, size, frames, fps, bytes, bpv and a sideband summary."""
    from .container.mkv import video_stream_info

    sideband = read_header(path)
    video = video_stream_info(path)
    nbytes = os.path.getsize(path)
    return {
        "file": str(path),
        "bytes": nbytes,
        "bpv": bits_per_vertex(nbytes, sideband),
        "codec": sideband["codec"],
        "video": video,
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
    }
