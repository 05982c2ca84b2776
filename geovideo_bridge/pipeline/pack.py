"""Packing: animation -> chart -> geometry images -> coded track + sideband + attachments in one
.mkv, written atomically; lossless presets checked by decoding."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..animation import Animation
from ..atomic import AtomicOutput
from ..chart.chart import Chart, ChartOptions, build_chart, chart_grid, pixel_scale, stretch_summary
from ..coding import CODECS, get_codec
from ..coding.codec import Codec
from ..coding.sequence import Coded, Plan, encode_sequence
from ..container.sideband import (Codec as CodecPart, Coding, CutNode, Image, Mesh, Quantization, Seams, Sideband,
                                  check, encode_sideband, json_bytes, to_json)
from ..container.track import write_gvb
from ..errors import GvbError
from ..gim import original
from ..gim.quantize import quantize, sequence_bbox
from ..gim.sampling import sampling_matrix
from ..gim.seams import cut_nodes, seam_groups
from ..presets import load_preset
from .info import bits_per_vertex
from .rate import quality_knob, search_rate
from .unpack import Progress, decode_codes


def make_sideband(anim: Animation, chart: Chart, size: int, preset: dict, codec: Codec, lo, hi, bits: int,
                  attachments: dict | None = None) -> Sideband:
    """The sideband (schema in container/sideband.py) of a packed animation before coding: every
    frame an I-frame, in display order. attachments: role -> attachment file name."""
    n = anim.n_frames
    return Sideband(
        codec=CodecPart(name=codec.name, lossless=bool(preset.get("lossless", codec.lossless)), preset=preset["name"]),
        image=Image(size=size),
        quantization=Quantization(bits=bits, bbox_min=tuple(float(x) for x in lo), bbox_max=tuple(float(x) for x in hi)),
        fps=float(anim.fps), frames=n, frame_types="I" * n,
        mesh=Mesh(vertices=anim.n_vertices, faces=anim.n_faces),
        seams=Seams(groups=tuple(tuple(g) for g in seam_groups(chart, size))),
        cut_nodes=tuple(CutNode(pixels=tuple(node["pixels"])) for node in cut_nodes(chart, size)),
        chart={**chart.info, "lod_levels": int(np.log2(pixel_scale(chart, size))),
               "stretch_all_frames": frames_stretch(chart, anim)},
        attachments=attachments or {},
        coding=Coding(order=tuple(range(n)), affine_bits=11, references=((),) * n, transforms=((),) * n))


def coded_sideband(base: Sideband, coded: Coded, plan: Plan) -> Sideband:
    """base with the frame types, coding order, references and affine maps of a coded sequence,
    and the codec options it was coded with."""
    n = base.frames
    types, refs = ["I"] * n, [()] * n
    for spec in coded.specs:
        types[spec.index], refs[spec.index] = spec.kind, tuple(spec.refs)
    coding = Coding(order=tuple(s.index for s in coded.specs), affine_bits=plan.affine_bits, references=tuple(refs),
                    transforms=tuple(tuple(coded.maps.get(t, ())) for t in range(n)))
    return replace(base, frame_types="".join(types), coding=coding, codec=replace(base.codec, options=plan.options))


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
    sideband: Sideband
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


def pack(anim: Animation, out_path, preset: str = "ffv1-lossless", size: int = 257, chart: Chart | None = None,
         chart_options: ChartOptions = ChartOptions(), levels: int | None = None, sidecar: bool = False,
         overrides: dict | None = None, keep_connectivity: bool | None = None,
         say: Callable[[str], None] | None = None, progress: Progress | None = None,
         layout: original.Layout | None = None) -> PackResult:
    """Pack anim into out_path (.mkv): chart, sample, quantize, code (with prediction), attach the sideband.

    chart: a chart computed before (build_chart / load_chart); else one is built with
    chart_options on a boundary grid that leaves `levels` levels of detail (default: 65 coarsest).
    overrides: gop, bframes, iframes_only, quality (the codec's knob), bpv (a target rate that
    the knob is searched for). keep_connectivity stores the input's own layout (for unpack's
    original connectivity: its faces, each vertex's place in the image, corner UVs, colours,
    material name and texture file); None (the default) keeps it when the input has UVs or a
    texture, and says what it costs. layout: the input when anim is its weld (original.Layout);
    default anim itself. A texture (anim.uv, faces_uv, texture) and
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
    source = anim if layout is None else layout.anim
    keep = keep_connectivity if keep_connectivity is not None else has_texture_layout(source)
    attachments, listed = static_attachments(anim, chart, sampling, size, keep, layout)
    if keep and keep_connectivity is None:
        kept = sum(len(data) for name, _, data in attachments if name in (listed["connectivity"],
                                                                          listed.get("source_texture")))
        say(f"keeping the input's own mesh (it has UVs): {kept} bytes, "
            f"{8 * kept / (anim.n_vertices * anim.n_frames):.3f} bits per vertex (--no-keep-connectivity leaves it out)")
    base = make_sideband(anim, chart, size, settings, codec, lo, hi, bits, listed)

    def codes_of(t: int) -> np.ndarray:
        return quantize((sampling @ anim.positions[t]).reshape(size, size, 3), lo, hi, bits).astype(np.float64)

    atomic = AtomicOutput(out_path)
    with atomic:
        track = Path(atomic.temp(".video.mkv"))

        def write(p: Plan, bar: Progress | None = None) -> tuple[int, Sideband, Coded]:
            coded = encode_sequence(codes_of, anim.n_frames, size, anim.fps, codec, p, track, progress=bar)
            sideband = check(coded_sideband(base, coded, p), out_path, CODECS)
            write_gvb(atomic.tmp, coded.track, encode_sideband(sideband, out_path), attachments,
                      codec_id=codec.codec_id, size=size, fps=anim.fps, keyframes=coded.keyframes)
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


def has_texture_layout(anim: Animation) -> bool:
    """Whether pack keeps the input's own layout by default: it has UVs or a texture (a game or
    VFX asset, whose own mesh and material the grid mesh cannot give back)."""
    return anim.uv is not None or anim.texture is not None


def texture_resolution(texture: np.ndarray, size: int) -> int:
    """Side of the resampled texture: the input's larger side, at least N - 1, at most 2048."""
    return int(min(2048, max(size - 1, *texture.shape[:2])))


def static_attachments(anim: Animation, chart: Chart, sampling, size: int, keep_connectivity: bool,
                       layout=None) -> tuple[list[tuple[str, str, bytes]], dict[str, str]]:
    """(attachments [(name, MIME, bytes)], the sideband's attachments: role -> file name) for what
    does not change over time: texture, vertex colours, the input's own layout (gim/original.py:
    faces, vertex places, corner UVs, colours, material, its texture file). layout
    (original.Layout): the input anim was welded from, with its vertex map; default anim itself."""
    from ..formats.texture import png_bytes
    from ..gim import texture

    files, listed = [], {}
    if anim.texture is not None and anim.uv is not None and anim.faces_uv is not None:
        r = texture_resolution(anim.texture, size)
        image = texture.resample_texture(chart, anim.faces, anim.uv, anim.faces_uv, anim.texture, r)
        files.append((texture.TEXTURE_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["texture"] = texture.TEXTURE_ATTACHMENT
    if anim.colors is not None:
        image = texture.colors_image(sampling, anim.colors, size)
        files.append((texture.COLORS_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["colors"] = texture.COLORS_ATTACHMENT
    if keep_connectivity:
        layout = layout or original.Layout(anim, np.arange(anim.n_vertices))
        places = original.input_places(original.vertex_places(chart, anim.n_vertices, size), layout.vertex_map)
        more, roles = original.attachments(layout.anim, places, size)
        files, listed = files + more, {**listed, **roles}
    return files, listed


def verify_lossless(path, sideband: Sideband, codes_of, out_path) -> None:
    """Decode the written file and compare with the quantized samples; GvbError on any difference.

    A codec with fewer bits than the samples (x265, AV1: 12) is lossless up to its own rounding.
    """
    codec = get_codec(sideband.codec.name)
    for t, codes in decode_codes(path, sideband):
        expected = codec.round_to_depth(codes_of(t))
        if not np.array_equal(codes, expected):
            raise GvbError(f"the {sideband.codec.name} encode is not lossless: frame {t} decodes with "
                           f"{int((codes != expected).sum())} differing samples; nothing was written", out_path)


def sidecar_path(mkv_path: Path) -> Path:
    """OUT.mkv -> OUT.gvb.json beside it."""
    return mkv_path.with_name(mkv_path.stem + ".gvb.json")


def write_sidecar(sideband: Sideband, path: Path) -> None:
    """The whole sideband as readable JSON, its arrays as plain lists (sideband.to_json)."""
    data = json_bytes(to_json(sideband), path)
    with AtomicOutput(path, suffix=".json") as tmp:
        Path(tmp).write_bytes(data)
