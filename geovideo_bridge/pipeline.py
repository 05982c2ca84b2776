"""The whole chain: animation -> chart -> geometry images -> coded track + sideband in one .mkv, and back."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .animation import Animation
from .chart.chart import Chart, ChartOptions, build_chart, chart_grid, pixel_scale, stretch_summary
from .coding import get_codec
from .coding.sequence import (RESIDUAL_OFFSET, Coded, Plan, coding_sideband, decode_sequence, encode_sequence,
                              is_frame_codec)
from .atomic import AtomicOutput
from .container import sideband as sideband_schema
from .container.mkv import read_sideband, sideband_bytes, write_mkv
from .errors import GvbError
from .gim.gridmesh import GridMesh, grid_mesh
from .gim.quantize import dequantize, quantize, sequence_bbox
from .gim.sampling import sampling_matrix
from .gim.seams import cut_nodes, seam_closer, seam_groups
from .presets import load_preset

Progress = Callable[[int, int], None]


def geometry_images(anim: Animation, sampling, size: int) -> Iterator[np.ndarray]:
    """Float64 geometry images (N, N, 3), one per frame: S @ positions[t]."""
    for t in range(anim.n_frames):
        yield (sampling @ anim.positions[t]).reshape(size, size, 3)


def make_sideband(anim: Animation, chart: Chart, size: int, preset: dict, codec_meta: dict, lo, hi, bits: int) -> dict:
    """The JSON sideband (schema in container/sideband.py) for a packed animation, before coding."""
    return {
        "format": "geovideo-bridge",
        "version": sideband_schema.FORMAT_VERSION,
        "codec": {"name": codec_meta["name"], "pix_fmt": codec_meta.get("pix_fmt") or codec_meta["codec_id"],
                  "lossless": bool(preset.get("lossless", codec_meta["lossless"])), "preset": preset["name"],
                  # samples are 16-bit codes; a 12-bit codec (x265, AV1) rounds them to its depth
                  "depth": int(codec_meta.get("bits") or 16)},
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
    """What pack made. seconds: chart, setup (sampling, seams), rate_search (the extra passes of
    --bpv), encode (the final coding pass with the container)."""

    path: Path
    bytes: int
    bpv: float
    sideband: dict
    seconds: dict


def coding_plan(settings: dict, overrides: dict) -> Plan:
    """The preset's [coding] table and codec options, with command-line overrides applied."""
    coding = {**settings.get("coding", {}), **{k: v for k, v in overrides.items() if k in ("gop", "bframes")}}
    options = dict(settings.get(settings["codec"], {}))
    if overrides.get("quality") is not None:
        options[quality_knob(settings["codec"])["option"]] = overrides["quality"]
    if overrides.get("iframes_only"):
        coding["gop"] = 1
    return Plan(gop=int(coding.get("gop", 1)), bframes=int(coding.get("bframes", 0)),
                affine_bits=int(coding.get("affine_bits", 11)), lossless=bool(settings.get("lossless", False)),
                options=options)


def quality_knob(codec_name: str) -> dict:
    """The codec option that trades bytes for error: {option, low, high, better ("low"/"high"), log}."""
    knob = getattr(get_codec(codec_name), "QUALITY", None)
    if knob is None:
        raise GvbError(f"codec {codec_name} has no quality setting to reach a target rate (it is lossless)")
    return knob


def pack(anim: Animation, out_path, preset: str = "ffv1-lossless", size: int = 257, chart: Chart | None = None,
         chart_options: ChartOptions = ChartOptions(), levels: int | None = None, sidecar: bool = False,
         overrides: dict | None = None, say: Callable[[str], None] | None = None,
         progress: Progress | None = None) -> PackResult:
    """Pack anim into out_path (.mkv): chart, sample, quantize, code (with prediction), attach the sideband.

    chart: a chart computed before (build_chart / load_chart); else one is built with
    chart_options on a boundary grid that leaves `levels` levels of detail (default: 65 coarsest).
    overrides: gop, bframes, iframes_only, quality (the codec's knob), bpv (a target rate that
    the knob is searched for). Lossless presets are verified by decoding. Nothing is written at
    out_path unless every step succeeds.
    """
    say = say or (lambda msg: None)
    overrides = overrides or {}
    settings = load_preset(preset)
    codec = get_codec(settings["codec"])
    plan = coding_plan(settings, overrides)
    bits = int(settings.get("bits", 16))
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
    base = make_sideband(anim, chart, size, settings, codec.CODEC, lo, hi, bits)

    def codes_of(t: int) -> np.ndarray:
        return quantize((sampling @ anim.positions[t]).reshape(size, size, 3), lo, hi, bits).astype(np.float64)

    atomic = AtomicOutput(out_path)
    with atomic:
        track = Path(atomic.temp(".video.mkv"))

        def write(p: Plan, bar: Progress | None = None) -> tuple[int, dict, Coded]:
            coded = encode_sequence(codes_of, anim.n_frames, size, anim.fps, codec, p, track, progress=bar)
            types, coding = coding_sideband(coded, anim.n_frames, p, residual_stream=not is_frame_codec(codec))
            sideband = {**base, "frame_types": types, "coding": coding}
            if p.options:
                sideband["codec"] = {**sideband["codec"], "options": p.options}
            sideband_schema.validate(sideband, out_path)
            if coded.blocks is not None:
                from .container.blocktrack import write_block_mkv

                write_block_mkv(atomic.tmp, coded.blocks, codec.CODEC["codec_id"], size, anim.fps, sideband,
                                keyframes=[t == "I" for t in (types[s.index] for s in coded.specs)])
            else:
                write_mkv(track, sideband, atomic.tmp)
            return os.path.getsize(atomic.tmp), sideband, coded

        t_setup = time.perf_counter() - t1  # sampling matrix, seams, stretch of every frame
        if overrides.get("bpv") is not None:
            target = overrides["bpv"] * anim.n_vertices * anim.n_frames / 8
            plan = search_rate(write, plan, quality_knob(settings["codec"]), target, settings, say)
        t2 = time.perf_counter()
        nbytes, sideband, coded = write(plan, progress)
        t_encode = time.perf_counter() - t2
        if settings.get("lossless"):
            verify_lossless(atomic.tmp, sideband, codes_of, out_path)
        if sidecar:
            write_sidecar(sideband, sidecar_path(out_path))
    return PackResult(path=out_path, bytes=nbytes, bpv=bits_per_vertex(nbytes, sideband), sideband=sideband,
                      seconds={"chart": t_chart, "setup": t_setup, "rate_search": t2 - t1 - t_setup,
                               "encode": t_encode})


def search_rate(write, plan: Plan, knob: dict, target_bytes: float, settings: dict, say) -> Plan:
    """The plan whose quality knob makes the file closest to target_bytes (bisection, log scale if asked).

    Bytes fall monotonically as the knob moves away from its "better" end; stops within 2%.
    """
    lo, hi = float(knob["low"]), float(knob["high"])
    log = knob.get("log", False)
    f = (lambda x: np.log(x)) if log else (lambda x: x)
    g = (lambda y: float(np.exp(y))) if log else (lambda y: float(y))
    a, b = f(lo), f(hi)  # a gives more bytes when better == "low"
    if knob["better"] == "high":
        a, b = b, a
    best = None
    for _ in range(16):
        q = g((a + b) / 2)
        trial = replace(plan, options={**plan.options, knob["option"]: q})
        nbytes, _, _ = write(trial)
        say(f"rate search: {knob['option']} = {q:.4g} gives {nbytes} bytes (target {target_bytes:.0f})")
        if best is None or abs(nbytes - target_bytes) < abs(best[0] - target_bytes):
            best = (nbytes, trial)
        if abs(nbytes - target_bytes) <= 0.02 * target_bytes:
            break
        if nbytes > target_bytes:
            a = f(q)
        else:
            b = f(q)
    if abs(best[0] - target_bytes) > 0.05 * target_bytes:
        say(f"rate search: the closest this codec gets is {best[0]} bytes, "
            f"{100 * (best[0] / target_bytes - 1):+.0f}% off the target")
    return best[1]


def verify_lossless(path, sideband: dict, codes_of, out_path) -> None:
    """Decode the written file and compare with the quantized samples; GvbError on any difference.

    A codec with fewer bits than the samples (x265, AV1: 12) is lossless up to its own rounding.
    """
    codec = get_codec(sideband["codec"]["name"])
    at_depth = getattr(codec, "round_to_depth", lambda codes: codes)
    for t, codes in decode_codes(path, sideband):
        expected = at_depth(codes_of(t))
        if not np.array_equal(codes, expected):
            raise GvbError(f"the {sideband['codec']['name']} encode is not lossless: frame {t} decodes with "
                           f"{int((codes != expected).sum())} differing samples; nothing was written", out_path)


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


def decode_codes(path, sideband: dict, skip_b: bool = False) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) for every frame (but B-frames with
    skip_b), in display order."""
    size = sideband["image"]["size"]
    codec = get_codec(sideband["codec"]["name"])
    coding = sideband["coding"]
    types = sideband["frame_types"]
    if is_frame_codec(codec):
        from .container.blocktrack import read_blocks

        offset = RESIDUAL_OFFSET if codec.CODEC.get("input") == "uint16" else 0
        scale = codec.CODEC.get("scale", 1.0)
        stored = ((lambda b=block, f=f: codec.decode_frame(b, size, path).astype(np.float64) / scale
                   - (0 if types[f] == "I" else offset))
                  for f, (_, block) in zip(coding["order"], read_blocks(path)))
    else:
        offset = coding["residual_offset"]
        stored = ((lambda x=frame, f=f: x.astype(np.float64) - (0 if types[f] == "I" else offset))
                  for f, frame in zip(coding["order"], codec.decode(path, size)))
    yield from decode_sequence(stored, sideband, path, skip_b)


def decode_images(path, sideband: dict, progress: Progress | None = None) -> Iterator[np.ndarray]:
    """Dequantized, seam-closed geometry images (N, N, 3) float64, one per frame, in display order."""
    q = sideband["quantization"]
    close = seam_closer(sideband["seams"]["groups"])
    top = (1 << q["bits"]) - 1
    for t, codes in decode_codes(path, sideband):
        yield close(dequantize(np.clip(codes, 0, top), q["bbox_min"], q["bbox_max"], q["bits"]))
        if progress:
            progress(t + 1, sideband["frames"])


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
    from .container.blocktrack import block_track_info
    from .container.mkv import video_stream_info

    sideband = read_header(path)
    if is_frame_codec(get_codec(sideband["codec"]["name"])):
        track = block_track_info(path)
        video = {"codec": track["codec_id"], "width": track["size"], "height": track["size"],
                 "frames": track["n_blocks"], "pix_fmt": None, "fps": track["fps"]}
    else:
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
