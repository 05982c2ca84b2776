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
from .coding import CODECS, get_codec
from .coding.codec import Quality
from .coding.sequence import Coded, Plan, coding_sideband, decode_track, encode_sequence
from .atomic import AtomicOutput
from .container import sideband as sideband_schema
from .container.mkv import sideband_bytes
from .container.track import GvbFile, check_track, open_gvb, write_gvb
from .errors import GvbError
from .gim.gridmesh import GridMesh, grid_mesh
from .gim.levels import decimate, level_cost, level_size, max_level
from .gim.quantize import dequantize, quantize, sequence_bbox
from .gim.sampling import sampling_matrix
from .gim.seams import cut_nodes, seam_closer, seam_groups
from .presets import load_preset

Progress = Callable[[int, int], None]


def geometry_images(anim: Animation, sampling, size: int) -> Iterator[np.ndarray]:
    """Float64 geometry images (N, N, 3), one per frame: S @ positions[t]."""
    for t in range(anim.n_frames):
        yield (sampling @ anim.positions[t]).reshape(size, size, 3)


def make_sideband(anim: Animation, chart: Chart, size: int, preset: dict, codec, lo, hi, bits: int) -> dict:
    """The JSON sideband (schema in container/sideband.py) for a packed animation, before coding."""
    return {
        "format": "geovideo-bridge",
        "version": sideband_schema.FORMAT_VERSION,
        "codec": {"name": codec.name, "pix_fmt": codec.pix_fmt or codec.codec_id,
                  "lossless": bool(preset.get("lossless", codec.lossless)), "preset": preset["name"],
                  # samples are 16-bit codes; a 12-bit codec (x265, AV1) rounds them to its depth
                  "depth": codec.depth},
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
        options[quality_knob(settings["codec"]).option] = overrides["quality"]
    if overrides.get("iframes_only"):
        coding["gop"] = 1
    return Plan(gop=int(coding.get("gop", 1)), bframes=int(coding.get("bframes", 0)),
                affine_bits=int(coding.get("affine_bits", 11)), lossless=bool(settings.get("lossless", False)),
                options=options)


def quality_knob(codec_name: str) -> Quality:
    """The codec option that trades bytes for error."""
    knob = get_codec(codec_name).quality
    if knob is None:
        raise GvbError(f"codec {codec_name} has no quality setting to reach a target rate (it is lossless)")
    return knob


def pack(anim: Animation, out_path, preset: str = "ffv1-lossless", size: int = 257, chart: Chart | None = None,
         chart_options: ChartOptions = ChartOptions(), levels: int | None = None, sidecar: bool = False,
         overrides: dict | None = None, keep_connectivity: bool = False, say: Callable[[str], None] | None = None,
         progress: Progress | None = None) -> PackResult:
    """Pack anim into out_path (.mkv): chart, sample, quantize, code (with prediction), attach the sideband.

    chart: a chart computed before (build_chart / load_chart); else one is built with
    chart_options on a boundary grid that leaves `levels` levels of detail (default: 65 coarsest).
    overrides: gop, bframes, iframes_only, quality (the codec's knob), bpv (a target rate that
    the knob is searched for). keep_connectivity stores the input's faces and each vertex's place
    in the image (for unpack's original connectivity). A texture (anim.uv, faces_uv, texture) and
    vertex colours go in once, resampled into the chart's parametrization. Lossless presets are
    verified by decoding. Nothing is written at out_path unless every step succeeds.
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
    base = make_sideband(anim, chart, size, settings, codec, lo, hi, bits)
    attachments, listed = static_attachments(anim, chart, sampling, size, keep_connectivity)
    if listed:
        base["attachments"] = listed

    def codes_of(t: int) -> np.ndarray:
        return quantize((sampling @ anim.positions[t]).reshape(size, size, 3), lo, hi, bits).astype(np.float64)

    atomic = AtomicOutput(out_path)
    with atomic:
        track = Path(atomic.temp(".video.mkv"))

        def write(p: Plan, bar: Progress | None = None) -> tuple[int, dict, Coded]:
            coded = encode_sequence(codes_of, anim.n_frames, size, anim.fps, codec, p, track, progress=bar)
            types, coding = coding_sideband(coded, anim.n_frames, p)
            sideband = {**base, "frame_types": types, "coding": coding}
            if p.options:
                sideband["codec"] = {**sideband["codec"], "options": p.options}
            sideband_schema.validate(sideband, out_path, codecs=CODECS)
            write_gvb(atomic.tmp, coded.track, sideband, attachments, codec_id=codec.codec_id, size=size,
                      fps=anim.fps, keyframes=coded.keyframes)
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


def texture_resolution(texture: np.ndarray, size: int) -> int:
    """Side of the resampled texture: the input's larger side, at least N - 1, at most 2048."""
    return int(min(2048, max(size - 1, *texture.shape[:2])))


def static_attachments(anim: Animation, chart: Chart, sampling, size: int,
                       keep_connectivity: bool) -> tuple[list[tuple[str, str, bytes]], dict]:
    """(attachments [(name, MIME, bytes)], the sideband's "attachments" object) for what does not
    change over time: texture, vertex colours, the original connectivity."""
    from .formats.texture import png_bytes
    from .gim import original, texture

    files, listed = [], {}
    if anim.texture is not None and anim.uv is not None and anim.faces_uv is not None:
        r = texture_resolution(anim.texture, size)
        image = texture.resample_texture(chart, anim.faces, anim.uv, anim.faces_uv, anim.texture, r)
        files.append((texture.TEXTURE_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["texture"] = {"name": texture.TEXTURE_ATTACHMENT, "size": r}
    if anim.colors is not None:
        image = texture.colors_image(sampling, anim.colors, size)
        files.append((texture.COLORS_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["colors"] = {"name": texture.COLORS_ATTACHMENT, "size": size, "channels": int(image.shape[2])}
    if keep_connectivity:
        places = original.vertex_places(chart, anim.n_vertices, size)
        files.append((original.ATTACHMENT, original.MIME, original.encode(anim.faces, places, size)))
        listed["connectivity"] = {"name": original.ATTACHMENT, "vertices": anim.n_vertices, "faces": anim.n_faces}
    return files, listed


def search_rate(write, plan: Plan, knob: Quality, target_bytes: float, settings: dict, say) -> Plan:
    """The plan whose quality knob makes the file closest to target_bytes (bisection, log scale if asked).

    Bytes fall monotonically as the knob moves away from its "better" end; stops within 2%.
    """
    lo, hi = float(knob.low), float(knob.high)
    log = knob.log
    f = (lambda x: np.log(x)) if log else (lambda x: x)
    g = (lambda y: float(np.exp(y))) if log else (lambda y: float(y))
    a, b = f(lo), f(hi)  # a gives more bytes when better == "low"
    if knob.better == "high":
        a, b = b, a
    best = None
    for _ in range(16):
        q = g((a + b) / 2)
        trial = replace(plan, options={**plan.options, knob.option: q})
        nbytes, _, _ = write(trial)
        say(f"rate search: {knob.option} = {q:.4g} gives {nbytes} bytes (target {target_bytes:.0f})")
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
    for t, codes in decode_codes(path, sideband):
        expected = codec.round_to_depth(codes_of(t))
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


def open_packed(path, limits: sideband_schema.Limits | None = None) -> tuple[GvbFile, dict]:
    """(the parsed file, its validated sideband) for a packed file whose track agrees with the
    sideband (codec, image size, frame count). limits: what the file may ask for (None: those in
    effect, see container/sideband.py)."""
    file = open_gvb(path)
    sideband = sideband_schema.validate(file.sideband, path, limits, codecs=CODECS)
    check_track(file.track, get_codec(sideband["codec"]["name"]).codec_id, sideband["image"]["size"],
                sideband["frames"], path)
    return file, sideband


def read_header(path, limits: sideband_schema.Limits | None = None) -> dict:
    """The validated sideband of a packed file (see open_packed)."""
    return open_packed(path, limits)[1]


@dataclass
class Decoded:
    """A decoded geometry video as a mesh sequence (what `unpack` returns).

    positions: (T', M, 3) float64 for the decoded frames (display indices in `frames`);
    faces (F, 3) over the M vertices: the welded grid mesh at the decoded level, or the input's
    own faces with original connectivity; uv (U, 2) in [0, 1] with faces_uv (F, 3), or None;
    fps: the decoded frames' rate (the file's, divided by a frame step); texture (H, W, C) uint8
    and colors (M, C) float64 in [0, 1] when the file has them; grid: the grid mesh (None with
    original connectivity); images: (T', N, N, 3) float64 seam-closed geometry images if kept.
    """

    positions: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    faces_uv: np.ndarray | None
    fps: float
    frames: list[int]
    sideband: dict
    grid: GridMesh | None = None
    texture: np.ndarray | None = None
    colors: np.ndarray | None = None
    images: np.ndarray | None = None


def parse_frames(spec, n_frames: int, path=None) -> list[int]:
    """Display indices from "A:B[:STEP]" (Python slice rules, B exclusive, parts optional), a single
    "K", a slice, an iterable of ints, or None (all frames). GvbError for what selects nothing."""
    if spec is None:
        return list(range(n_frames))
    if isinstance(spec, str):
        try:
            parts = [int(x) if x.strip() else None for x in spec.split(":")]
        except ValueError:
            raise GvbError(f"--frames {spec!r}: expected A:B[:STEP] with whole numbers", path) from None
        if len(parts) == 1:
            parts = [parts[0], None if parts[0] is None or parts[0] == -1 else parts[0] + 1]
        if len(parts) > 3 or (len(parts) == 3 and parts[2] is not None and parts[2] <= 0):
            raise GvbError(f"--frames {spec!r}: expected A:B[:STEP] with STEP > 0", path)
        for k in parts[:2]:
            if k is not None and not -n_frames <= k <= n_frames:
                raise GvbError(f"frame {k} is out of range (the file has frames 0..{n_frames - 1})", path)
        spec = slice(*parts)
    # decoded frames come out in display order, each once
    frames = sorted(set(range(n_frames)[spec] if isinstance(spec, slice) else (int(t) for t in spec)))
    if not frames:
        raise GvbError(f"the frame selection is empty (the file has frames 0..{n_frames - 1})", path)
    bad = [t for t in frames if not 0 <= t < n_frames]
    if bad:
        raise GvbError(f"frame {bad[0]} is out of range (the file has frames 0..{n_frames - 1})", path)
    return frames


def non_b_frames(sideband: dict) -> list[int]:
    """The I and P frames: decoding only them gives a lower frame rate (half with one B between anchors)."""
    return [t for t, kind in enumerate(sideband["frame_types"]) if kind != "B"]


def decode_codes(source: GvbFile | str | os.PathLike, sideband: dict,
                 wanted: list[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) for the `wanted` frames (default
    all) of a packed file (parsed, or its path), in display order. Reads and decodes only the
    stored frames those need: from the I-frame that starts their GOP."""
    file = source if isinstance(source, GvbFile) else open_gvb(source)
    yield from decode_track(get_codec(sideband["codec"]["name"]), file.track, sideband, file.path, wanted)


def decode_images(file: GvbFile, sideband: dict, wanted: list[int] | None = None,
                  progress: Progress | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, dequantized seam-closed geometry image (N, N, 3) float64) for the wanted
    frames (default all), in display order."""
    q = sideband["quantization"]
    close = seam_closer(sideband["seams"]["groups"])
    top = (1 << q["bits"]) - 1
    total = sideband["frames"] if wanted is None else len(wanted)
    for done, (t, codes) in enumerate(decode_codes(file, sideband, wanted), start=1):
        yield t, close(dequantize(np.clip(codes, 0, top), q["bbox_min"], q["bbox_max"], q["bits"]))
        if progress:
            progress(done, total)


@dataclass(frozen=True)
class Reader:
    """How decoded images become meshes: vertices (M, 3) of an image, the faces, UVs, colours."""

    n_vertices: int
    vertices: Callable[[np.ndarray], np.ndarray]
    faces: np.ndarray
    uv: np.ndarray | None
    faces_uv: np.ndarray | None
    grid: GridMesh | None
    texture: np.ndarray | None
    colors: np.ndarray | None


def mesh_reader(file: GvbFile, sideband: dict, level: int = 0, original_connectivity: bool = False) -> Reader:
    """The Reader for a file at a level of detail, on the grid mesh or the input's own connectivity."""
    from .formats.texture import read_image
    from .gim import original

    path = file.path
    size = sideband["image"]["size"]
    top = max_level(sideband)
    if not isinstance(level, int) or isinstance(level, bool) or not 0 <= level <= top:
        raise GvbError(f"level {level!r} is not available: this file has levels 0..{top} "
                       f"({', '.join(str(level_size(size, k)) for k in range(top + 1))} pixels a side)", path)
    attached = sideband.get("attachments", {})
    colors_img = None
    if "colors" in attached:
        colors_img = read_image(_attachment(file, attached["colors"]), path)
        colors_img = colors_img.astype(np.float64) / 255
    if original_connectivity:
        if "connectivity" not in attached:
            raise GvbError("the file has no original connectivity (pack it with --keep-connectivity)", path)
        faces, places = original.decode(_attachment(file, attached["connectivity"]), size, path)
        places = places / (1 << level)
        return Reader(n_vertices=len(places), vertices=lambda image: original.sample(decimate(image, level), places),
                      faces=faces, uv=None, faces_uv=None, grid=None, texture=None,  # the texture needs grid UVs
                      colors=None if colors_img is None else original.sample(decimate(colors_img, level), places))
    grid = grid_mesh(size, sideband["seams"]["groups"], step=1 << level)
    tex = read_image(_attachment(file, attached["texture"]), path) if "texture" in attached else None
    return Reader(n_vertices=len(grid.vertex_pixels), vertices=lambda image: image.reshape(-1, 3)[grid.vertex_pixels],
                  faces=grid.faces, uv=grid.uv, faces_uv=grid.faces_uv, grid=grid, texture=tex,
                  colors=None if colors_img is None else colors_img.reshape(size * size, -1)[grid.vertex_pixels])


def _attachment(file: GvbFile, entry) -> bytes:
    name = entry.get("name") if isinstance(entry, dict) else None
    data = file.attachments.get(name) if isinstance(name, str) else None
    if data is None:
        raise GvbError(f"the sideband lists attachment {name!r}, the file has none by that name", file.path)
    return data


def select_frames(sideband: dict, frames=None, skip_b: bool = False, path=None) -> tuple[list[int], float]:
    """(display indices to decode, their frame rate) for a frame selection and/or --skip-b."""
    wanted = parse_frames(frames, sideband["frames"], path)
    steps = set(np.diff(wanted).tolist())
    fps = sideband["fps"] / (steps.pop() if len(steps) == 1 else 1)  # every STEP-th frame: fps / STEP
    if skip_b:
        keep = set(non_b_frames(sideband))
        kept = [t for t in wanted if t in keep]
        if not kept:
            raise GvbError("the selected frames are all B-frames", path)
        fps *= len(kept) / len(wanted)
        wanted = kept
    return wanted, fps


@dataclass
class FrameStream:
    """A streaming unpack: frames come one at a time from `items`, (t, vertices (M, 3), image
    (N, N, 3)), so memory stays bounded whatever the length."""

    sideband: dict
    reader: Reader
    frames: list[int]
    fps: float
    items: Iterator[tuple[int, np.ndarray, np.ndarray]]


def iter_unpack(path, level: int = 0, frames=None, skip_b: bool = False, original_connectivity: bool = False,
                progress: Progress | None = None) -> FrameStream:
    """unpack's options, frames decoded lazily (see FrameStream)."""
    file, sideband = open_packed(path)
    reader = mesh_reader(file, sideband, level, original_connectivity)
    wanted, fps = select_frames(sideband, frames, skip_b, path)
    items = ((t, reader.vertices(image), image) for t, image in decode_images(file, sideband, wanted, progress))
    return FrameStream(sideband=sideband, reader=reader, frames=wanted, fps=fps, items=items)


def unpack(path, level: int = 0, frames=None, skip_b: bool = False, original_connectivity: bool = False,
           keep_images: bool = False, progress: Progress | None = None) -> Decoded:
    """Decode a packed file into a mesh sequence.

    level: level of detail L (the image decimated by 2^L: 257 -> 129 -> 65); frames: "A:B[:STEP]",
    a slice or indices (only what they need is read and decoded); skip_b: only I and P frames;
    original_connectivity: the input's own vertices and faces (if packed with keep_connectivity).
    """
    stream = iter_unpack(path, level, frames, skip_b, original_connectivity, progress)
    positions, images = [], []
    for _, vertices, image in stream.items:
        positions.append(vertices)
        if keep_images:
            images.append(image)
    r = stream.reader
    return Decoded(positions=np.stack(positions), faces=r.faces, uv=r.uv, faces_uv=r.faces_uv, fps=stream.fps,
                   frames=stream.frames, sideband=stream.sideband, grid=r.grid, texture=r.texture, colors=r.colors,
                   images=np.stack(images) if keep_images else None)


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
