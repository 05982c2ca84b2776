"""Packing: animation -> chart -> geometry images -> coded track + sideband + attachments in one
.mkv, written atomically; lossless presets checked by decoding."""

from __future__ import annotations

from contextlib import ExitStack, nullcontext
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..animation import Animation
from ..atomic import AtomicOutput
from ..chart.chart import Chart, ChartOptions
from ..chart.grid import chart_grid
from ..chart.io import chart_weld, load_chart
from ..chart.stretch import ParamTerms, map_stretch, normalized_l2
from ..coding import CODECS, get_codec
from ..coding.codec import Codec, FrameCodec
from ..coding.predict import Regions, chart_regions
from ..coding.sequence import (Coded, Plan, encode_sequence, encode_sequences, predicts, proxy_scales,
                                rate_sample)
from ..coding.mixed import mix_plan
from ..coding.temporal import temporal_plan
from ..container.sideband import (AtlasLayout, ChartRect, Codec as CodecPart, Coding, CutNode, Image, Mesh,
                                  Quantization, Seams, Sideband, Temporal, check, encode_sideband, json_bytes,
                                  to_json)
from ..container.track import write_gvb
from ..errors import GvbError
from ..forked import Pool, fork_map, in_background, shared_zeros
from ..gim import original
from ..gim.atlas import (Atlas, atlas_cut_nodes, atlas_sampling_matrix, atlas_seam_groups, atlas_sideband,
                         atlas_triangles, atlas_vertex_places, build_atlas, single_atlas, surface_area)
from ..gim.gridmesh import chart_mask, level_rects, packing_efficiency
from ..gim.quantize import quantize_channel, sequence_bbox
from ..repair import DEFAULT_TOLERANCE, Prepared, choose_size, prepare
from ..presets import load_preset
from .info import bits_per_vertex
from .rate import quality_knob, search_rate
from .unpack import Progress, decode_codes


def make_sideband(prep: Prepared, atlas: Atlas, preset: dict, codec: Codec, lo, hi, bits: int,
                  attachments: dict | None = None, n_input_vertices: int | None = None,
                  n_input_faces: int | None = None, summary: dict | None = None) -> Sideband:
    """The sideband (schema in container/sideband.py) of a packed, prepared animation before coding:
    every frame an I-frame, in display order. attachments: role -> attachment file name;
    n_input_vertices / n_input_faces: the input's (default: the prepared animation's); summary:
    chart_summary(atlas, prep.anim) if made already."""
    anim, size, n = prep.anim, atlas.size, prep.anim.n_frames
    stored = anim.n_vertices if n_input_vertices is None else n_input_vertices
    return Sideband(
        codec=codec_part(codec, preset),
        image=Image(size=size),
        quantization=Quantization(bits=bits, bbox_min=tuple(float(x) for x in lo), bbox_max=tuple(float(x) for x in hi)),
        fps=float(anim.fps), frames=n, frame_types="I" * n,
        mesh=Mesh(vertices=prep.n_welded, faces=anim.n_faces if n_input_faces is None else n_input_faces,
                  stored_vertices=None if stored == prep.n_welded else stored),
        atlas=atlas_layout(atlas),
        chart_parts=tuple(c.part for c in atlas.charts) if atlas.links else (),
        seams=Seams(groups=tuple(tuple(g) for g in atlas_seam_groups(atlas))),
        cut_nodes=tuple(CutNode(pixels=tuple(node["pixels"])) for node in atlas_cut_nodes(atlas)),
        chart=stored_summary(chart_summary(atlas, anim) if summary is None else summary),
        attachments=attachments or {},
        coding=Coding(order=tuple(range(n)), affine_bits=11, references=((),) * n, transforms=((),) * n))


def codec_part(codec: Codec, preset: dict) -> CodecPart:
    """The sideband's codec part before coding: the codec, lossless or not, the preset's name."""
    return CodecPart(name=codec.name, lossless=bool(preset.get("lossless", codec.lossless)), preset=preset["name"])


def atlas_layout(atlas: Atlas) -> AtlasLayout | None:
    """The sideband's atlas part; None for one chart filling the image (the single-chart file)."""
    if len(atlas.charts) == 1 and tuple(atlas.rects[0]) == (0, 0, atlas.size):
        return None
    return AtlasLayout(levels=atlas.levels, charts=tuple(ChartRect(**c) for c in atlas_sideband(atlas)["charts"]))


def chart_summary(atlas: Atlas, anim: Animation) -> dict:
    """The sideband's chart summary: one chart's info, lod_levels and stretch_all_frames; for
    several, the same keys over all charts (stretch area-weighted, worst face the worst of any) and
    per chart its stretch in "charts"."""
    if len(atlas.charts) == 1:
        chart = atlas.charts[0].chart
        return {**chart.info, "lod_levels": atlas.levels, "stretch_all_frames": frames_stretch(chart, anim.positions)}
    per = [frames_stretch(c.chart, anim.positions[:, c.vertices], every=True) for c in atlas.charts]
    area = np.array([max(surface_area(c.chart.lift @ anim.positions[0, c.vertices], c.chart.faces), 1e-300)
                     for c in atlas.charts])
    weights = area / area.sum()
    every = weights @ np.array([p["per_frame"] for p in per])
    first = atlas.charts[0].chart.info
    return {"cut": first.get("cut"), "param": first.get("param"), "param_frame": first.get("param_frame", 0),
            **({"param_frames": first["param_frames"]} if "param_frames" in first else {}),
            "parts": len({c.part for c in atlas.charts}), "lod_levels": atlas.levels,
            "cut_steps": int(sum(c.chart.info.get("cut_steps", 0) for c in atlas.charts)),
            "cut_edges": int(sum(c.chart.info.get("cut_edges", 0) for c in atlas.charts)),
            "segments": int(sum(c.chart.info.get("segments", 0) for c in atlas.charts)),
            "mean_l2_stretch": float(weights @ [c.chart.info["mean_l2_stretch"] for c in atlas.charts]),
            "max_l2_stretch": float(max(c.chart.info["max_l2_stretch"] for c in atlas.charts)),
            "packing_efficiency": packing_efficiency(atlas.size, atlas.rects),
            "stretch_all_frames": {"mean": float(every.mean()), "worst": float(every.max()),
                                   "worst_frame": int(every.argmax())},
            "charts": [{"mean_l2_stretch": float(c.chart.info["mean_l2_stretch"]),
                        "max_l2_stretch": float(c.chart.info["max_l2_stretch"]),
                        "worst_frame_stretch": p["worst"]} for c, p in zip(atlas.charts, per)]}


def stored_summary(summary: dict, digits: int = 4) -> dict:
    """The chart summary as the sideband holds it (informative, for gvb info): every float to
    `digits` significant digits, and the per-chart stretch as one list per key,
    {"mean_l2_stretch": [K], "max_l2_stretch": [K], "worst_frame_stretch": [K]}, not K objects
    (chickenCrossing's 41 charts: 7.8 KB of JSON header before, 1 bpv files a third sideband)."""
    def short(v):
        if isinstance(v, float):
            return float(f"{v:.{digits}g}")
        if isinstance(v, dict):
            return {k: short(x) for k, x in v.items()}
        return [short(x) for x in v] if isinstance(v, (list, tuple)) else v
    out = short(summary)
    if out.get("charts") and isinstance(out["charts"], list):  # (a stored summary stays as it is)
        out["charts"] = {key: [c[key] for c in out["charts"]] for key in out["charts"][0]}
    return out


def coded_sideband(base: Sideband, coded: Coded, plan: Plan) -> Sideband:
    """base with the frame types, coding order, references and affine maps of a coded sequence,
    the codec options it was coded with, and the temporal transform's segments if it has one."""
    n = base.frames
    types, refs = ["I"] * n, [()] * n
    for spec in coded.specs:
        types[spec.index], refs[spec.index] = spec.kind, tuple(spec.refs)
    coding = Coding(order=tuple(s.index for s in coded.specs), affine_bits=plan.affine_bits, affine=plan.affine,
                    references=tuple(refs), transforms=tuple(tuple(coded.maps.get(t, ())) for t in range(n)))
    t = coded.transform
    modes = tuple(getattr(t, "modes", ()))  # a mixed file's (coding/mixed.py), when a segment is of frames
    part = None if t is None else Temporal(transform=plan.temporal.transform, segment=t.segment,
                                           segments=tuple(t.starts), components=tuple(t.components),
                                           modes=modes if "frames" in modes else ())
    return replace(base, frame_types="".join(types), coding=coding, codec=replace(base.codec, options=plan.options),
                   temporal=part)


def frames_stretch(chart: Chart, positions: np.ndarray, every: bool = False) -> dict:
    """Mean L2 stretch of the chart in every frame of positions (T, V, 3), summarized: mean, worst
    and the worst frame (and with every, "per_frame": the T values)."""
    per_frame = frames_mean_l2(chart, positions)
    out = {"mean": float(per_frame.mean()), "worst": float(per_frame.max()), "worst_frame": int(per_frame.argmax())}
    return {**out, "per_frame": per_frame} if every else out


def frames_mean_l2(chart: Chart, positions: np.ndarray, chunk: int = 16) -> np.ndarray:
    """(T,) the chart's mean L2 stretch (chart/stretch.py mean_l2_stretch) in every frame of
    positions (T, V, 3), bit for bit the values stretch_summary gives: the parametrization's terms
    once, one map_stretch a frame without the L-infinity stretch (stretch_summary computes
    face_stretch twice), the surface of chunk frames lifted at once (each column of a sparse
    product is summed alone); runs of chunk frames on this process and a forked child (forked.py)."""
    n_frames, n_vertices = positions.shape[:2]
    terms = ParamTerms.of(chart.uv, chart.faces)
    area2 = np.abs(terms.area2)

    def run(start: int) -> list[float]:
        block = positions[start:start + chunk]
        verts = (chart.lift @ block.transpose(1, 0, 2).reshape(n_vertices, -1)).reshape(-1, len(block), 3)
        return [normalized_l2(*map_stretch(terms, np.ascontiguousarray(verts[:, k]))[::2], area2)
                for k in range(len(block))]

    return np.array([v for values in fork_map(run, range(0, n_frames, chunk)) for v in values], dtype=np.float64)


@dataclass
class PackResult:
    """What pack made. seconds: repair (weld, repair, parts), chart, setup (sampling, seams, the
    quantized codes of every frame), rate_search (--bpv: the probes on a sample and the passes before the last), encode
    (the last coding pass, with the container);
    atlas: the charts it coded on; prepared: the welded, repaired input (repair.prepare)."""

    path: Path
    bytes: int
    bpv: float
    sideband: Sideband
    seconds: dict
    atlas: Atlas | None = None
    prepared: Prepared | None = None
    sampling: object = None  # the atlas's sampling matrix (N^2, V) (gim/atlas.py atlas_sampling_matrix)


def coding_plan(settings: dict, overrides: dict) -> Plan:
    """The preset's [coding] table and codec options, with command-line overrides applied."""
    coding = {**settings.get("coding", {}), **{k: v for k, v in overrides.items() if k in ("gop", "bframes")}}
    options = dict(settings.get(settings["codec"], {}))
    if overrides.get("quality") is not None:
        options[quality_knob(settings["codec"]).option] = overrides["quality"]
    if overrides.get("iframes_only"):
        coding["gop"] = 1
    transform = dict(settings.get("temporal", {}))
    if transform:
        transform.update({k: overrides[k] for k in ("segment", "components") if overrides.get(k) is not None})
    elif overrides.get("segment") is not None or overrides.get("components") is not None:
        raise GvbError(f"--segment and --components need a temporal-transform preset (such as wavelet-pca), "
                       f"not {settings['name']}")
    return Plan(gop=int(coding.get("gop", 1)), bframes=int(coding.get("bframes", 0)),
                affine_bits=int(coding.get("affine_bits", 11)), affine=overrides.get("affine") or "frame",
                lossless=bool(settings.get("lossless", False)), options=options,
                temporal=temporal_plan(transform), mix=mix_plan(settings.get("mix")))


def coding_error(codes_of: Callable[[int], np.ndarray], mask: np.ndarray
                 ) -> Callable[[Iterable[tuple[int, np.ndarray]]], float]:
    """The error of a coding pass: RMS difference in code units, over the chart pixels mask (N, N),
    between the reconstruction of every frame ((t, (N, N, 3)) pairs, one at a time: its file
    decoded) and the codes it coded."""
    def error(frames: Iterable[tuple[int, np.ndarray]]) -> float:
        sq, count = 0.0, 0
        for t, recon in frames:
            sq += float(((recon - codes_of(t))[mask] ** 2).sum())
            count += 1
        return float(np.sqrt(sq / (3 * mask.sum() * max(count, 1))))
    return error


def choose_affine(measured: Callable[[Plan], tuple[int, float]], plan: Plan,
                  searched: Callable[[Plan, float | None], Plan], lossless: bool, target: float | None,
                  regions: Regions, say: Callable[[str], None]) -> Plan:
    """One affine map per frame (plan, already rate-searched to target when there is one) or one
    per chart of regions: both coded, the one that codes better kept, and said with the figures.

    Lossless: the fewer bytes. Lossy: the smaller error at the same file size (at most 2 % more
    bytes than the target, or than per frame's file without one: the rate search's tolerance): with
    a target both are searched to it; without one, per
    chart is searched to the bytes per frame gives at the plan's quality setting and, when it wins
    there, kept at that setting (its curve is the lower one). measured(plan) -> (bytes, error) of its
    pass; searched(plan, target bytes or None) -> plan.
    """
    frame, chart = replace(plan, affine="frame"), replace(plan, affine="chart")
    b_f, e_f = measured(frame)
    if lossless:
        b_c, e_c = measured(chart)
        win, why = b_c < b_f, "fewer bytes, lossless"
    else:
        probe = searched(chart, target if target is not None else b_f)
        b_c, e_c = measured(probe)
        # at most the rate search's 2 % more bytes than the target (both were searched to it) or, without
        # one, than per frame's file
        win = e_c < e_f and b_c <= 1.02 * (b_f if target is None else max(b_f, target))
        why = "smaller error at " + ("the target rate" if target is not None else f"the {b_f} bytes of per frame")
        chart = probe if target is not None else chart
    say(f"affine: per {'chart' if win else 'frame'} ({why if win else 'one map per chart codes no better'}): "
        f"per frame {b_f} bytes, RMS error {e_f:.3g} codes; per chart ({regions.count} maps a frame) {b_c} bytes, "
        f"{e_c:.3g} codes")
    return chart if win else frame


def prepare_input(anim: Animation, weld_tolerance: float | None, say: Callable[[str], None]) -> Prepared:
    """repair.prepare, with the weld tolerance used (relative and absolute) and each repair in the log."""
    prep = prepare(anim, weld_tolerance)
    if weld_tolerance is None:
        say("not welded (--no-weld)")
    else:
        say(f"weld tolerance {weld_tolerance:g} of the bounding-box diagonal = {prep.tolerance:.3g} model units")
    for line in prep.log:
        say(line)
    return prep


def one_part(prep: Prepared) -> None:
    """GvbError unless the prepared input is one part (what a saved chart, gvb chart, holds)."""
    if prep.parts.count > 1:
        raise GvbError(f"the welded input has {prep.parts.describe()}; a saved chart holds one part: pack it "
                       "without --chart (pack charts every part into one image)", prep.anim.source)


def image_size(prep: Prepared, size: int | None, say: Callable[[str], None]) -> int:
    """The given size, or repair.choose_size's for the prepared input (said, with why)."""
    if size is not None:
        return size
    size, why = choose_size(prep.n_welded, prep.parts.count)
    say(f"image size {why}; --size changes it")
    return size


def input_atlas(prep: Prepared, chart: Chart | Atlas | str | os.PathLike | None, size: int,
                chart_options: ChartOptions, levels: int | None, say: Callable[[str], None],
                source: Animation | None = None) -> Atlas:
    """The atlas pack codes on: a given one, one chart (a Chart of the input `source`'s own vertices,
    or a chart file from gvb chart, made with or without weld: saved_chart), or one chart per part
    built now (gim/atlas.py)."""
    anim = prep.anim
    if isinstance(chart, Atlas):
        if chart.size != size or len(np.unique(np.concatenate([c.vertices for c in chart.charts]))) != anim.n_vertices:
            raise GvbError(f"the atlas given is for another mesh or size ({chart.size}x{chart.size}); the prepared "
                           f"input has {anim.n_vertices} vertices at {size}x{size}", anim.source)
        return chart
    if chart is not None:
        return single_atlas(saved_chart(chart, prep, source), size)
    say(f"cutting and parametrizing {anim.n_vertices} vertices"
        + (f" in {prep.parts.count} parts" if prep.parts.count > 1 else "") + f" onto {size}x{size}")
    # default levels may give way to fewer when the cut has many segments; explicit ones may not
    return build_atlas(anim, prep.parts.labels, size, chart_options, levels, progress=say)


def saved_chart(chart: Chart | str | os.PathLike, prep: Prepared, source: Animation | None) -> Chart:
    """A chart made before, on the prepared mesh's vertices. A chart file (gvb chart) names the weld its
    mesh had; a Chart is of the input's own vertices. Either is renumbered onto the prepared mesh where
    its mesh has the same faces up to vertex order (repair.remap), so that charts made with or without
    weld serve both; GvbError (one line) where it is another mesh."""
    from ..repair.remap import chart_onto, vertex_remap

    anim, source = prep.anim, source if source is not None else prep.anim
    if isinstance(chart, (str, os.PathLike)):
        try:
            return load_chart(chart, anim)  # made on this very mesh
        except GvbError as mismatch:
            try:
                made_on = prepare(source, chart_weld(chart))  # the mesh gvb chart made it on, welded as it says
                loaded = load_chart(chart, made_on.anim)
            except GvbError:
                raise mismatch from None
            mesh = (made_on.anim.faces, made_on.face_map, made_on.anim.n_vertices)
    else:
        loaded, mesh = chart, (source.faces, np.arange(source.n_faces), source.n_vertices)
        if chart.lift.shape[1] != source.n_vertices:
            raise GvbError(f"the chart is for a mesh of {chart.lift.shape[1]} vertices; the input has "
                           f"{source.n_vertices}: chart the input (or gvb chart it) and pass that", anim.source)
    remap = vertex_remap(*mesh, anim.faces, prep.face_map, anim.n_vertices)
    if remap is None:
        welded = "welded" if prep.tolerance is not None else "not welded"
        raise GvbError(f"the chart's mesh ({mesh[2]} vertices, {len(mesh[0])} faces) is not the prepared input's "
                       f"({anim.n_vertices} vertices, {anim.n_faces} faces, {welded}) up to vertex order: chart "
                       "it with the same --weld-tolerance / --no-weld as pack", anim.source)
    return chart_onto(loaded, remap, anim.n_vertices)


def pack(anim: Animation, out_path, preset: str = "ffv1-lossless", size: int | None = None,
         chart: Chart | Atlas | str | os.PathLike | None = None, chart_options: ChartOptions = ChartOptions(),
         levels: int | None = None, sidecar: bool = False, overrides: dict | None = None,
         keep_connectivity: bool | None = None, weld_tolerance: float | None = DEFAULT_TOLERANCE,
         say: Callable[[str], None] | None = None, progress: Progress | None = None,
         reuse: dict | None = None) -> PackResult:
    """Pack anim into out_path (.mkv): weld and repair, chart every part, pack the charts into one
    image, sample, quantize, code (with prediction), attach the sideband.

    weld_tolerance: vertices that coincide within it (relative to the bounding-box diagonal) in
    every frame are one surface point (None: no weld); bits per vertex count welded vertices.
    size: the image side (None: repair.choose_size's for the welded input). chart: a gvb chart file
    or a Chart of anim's own vertices, made with or without weld (renumbered onto the prepared mesh
    where its faces are the same up to vertex order, else refused: saved_chart), or an atlas of the
    prepared mesh (gim/atlas.py build_atlas / single_atlas); else one is built with chart_options on
    a grid that leaves `levels` levels of detail (default: 65 coarsest, fewer when charts must stay >= 5 pixels there).
    overrides: gop, bframes, iframes_only, quality (the codec's knob), bpv (a target rate that
    the knob is searched for), affine ("frame" or "chart": one affine map per frame or per chart,
    instead of coding both and keeping the better; see choose_affine. One chart, or a codec
    without affine prediction: per frame), segment and components (a temporal transform's,
    coding/temporal.py). keep_connectivity stores the input's own layout (for unpack's
    original connectivity: its faces, each input vertex's place in the image through the weld map,
    corner UVs, colours, material name and texture file); None (the default) keeps it when the
    input has UVs or a texture, and says what it costs. A texture (anim.uv, faces_uv, texture) and
    vertex colours go in once, resampled into the charts' parametrization. Lossless presets are
    verified by decoding. Nothing is written at out_path unless every step succeeds.
    reuse: what an earlier pack of the same input with the same weld, chart, attachments and bits
    left for the next (pipeline/auto.py's candidates; filled in here): the prepared input, and for
    the latest atlas its sampling matrix, attachments, sideband before coding and codes (kept once
    that pack came through).
    """
    say = say or (lambda msg: None)
    overrides = overrides or {}
    settings = load_preset(preset)
    if "auto" in settings:  # a mode-choosing preset (wavelet-auto): every candidate through pack
        from .auto import pack_auto
        return pack_auto(anim, out_path, settings, pack, size, chart, levels, sidecar, overrides, say,
                         chart_options=chart_options, keep_connectivity=keep_connectivity,
                         weld_tolerance=weld_tolerance, progress=progress)
    codec = get_codec(settings["codec"])
    plan = coding_plan(settings, overrides)
    bits = int(settings.get("bits", 16))
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise GvbError("the output folder does not exist", out_path.parent)
    t0 = time.perf_counter()
    reuse = {} if reuse is None else reuse
    if reuse.get("prepared") is None:
        reuse["prepared"] = prepare_input(anim, weld_tolerance, say)
    prep = reuse["prepared"]
    size = image_size(prep, size, say)
    chart_grid(size, levels)  # GvbError for a bad size or levels
    t_repair = time.perf_counter() - t0
    atlas = input_atlas(prep, chart, size, chart_options, levels, say, anim)
    if len(atlas.charts) > 1:
        say(f"packed {len(atlas.charts)} charts into {size}x{size}: {100 * packing_efficiency(size, atlas.rects):.1f} % "
            f"of the pixels, {atlas.levels} levels of detail")
    t_chart = time.perf_counter() - t0 - t_repair
    t1 = time.perf_counter()
    positions = prep.anim.positions
    # several charts and affine prediction: one map per chart is tried as well as one per frame
    regions = chart_regions(size, atlas.rects) if len(atlas.charts) > 1 and predicts(codec, plan) else None
    if regions is None:
        plan = replace(plan, affine="frame")
    atomic = AtomicOutput(out_path)
    # the chart summary (the stretch of every frame, for the sideband) on a forked child while this
    # process samples, quantizes and starts the rate search
    earlier = reuse.get("setup")
    reused = earlier is not None and earlier["atlas"] is atlas and earlier["bits"] == bits
    with atomic, (nullcontext() if reused else in_background(chart_summary, atlas, prep.anim)) as summary, \
            ExitStack() as stack:
        if reused:  # an earlier pack of the same input (wavelet-auto's candidates): its setup, this codec
            sampling, attachments, codes = earlier["sampling"], earlier["attachments"], earlier["codes"]
            made = [replace(earlier["base"], codec=codec_part(codec, settings))]
        else:
            sampling = atlas_sampling_matrix(atlas, prep.anim.n_vertices)
            lo, hi = sequence_bbox(positions)
            keep = keep_connectivity if keep_connectivity is not None else has_texture_layout(anim)
            attachments, listed = static_attachments(anim, prep, atlas, sampling, keep, say)
            if keep and keep_connectivity is None:
                kept = sum(len(data) for name, _, data in attachments if name in (listed["connectivity"],
                                                                                  listed.get("source_texture")))
                say(f"keeping the input's own mesh (it has UVs): {kept} bytes, "
                    f"{8 * kept / (prep.n_welded * anim.n_frames):.3f} bits per vertex (--no-keep-connectivity "
                    "leaves it out)")
            codes = shared_zeros((anim.n_frames, size, size, 3), np.uint16)  # (made on the pool, below)
            made = []
        # the codes and every pass's GOPs shared with one child forked now (forked.Pool), not one forked a map
        pool = stack.enter_context(Pool(codes=codes, sampling=sampling, positions=positions, codec=codec,
                                        regions=regions)) if pooled(codec, plan) else None
        if not reused:
            sequence_codes(sampling, positions, size, lo, hi, bits, codes, pool)

        def base() -> Sideband:
            """The sideband before coding (make_sideband), once the chart summary is in."""
            if not made:
                made.append(make_sideband(prep, atlas, settings, codec, lo, hi, bits, listed, anim.n_vertices,
                                          anim.n_faces, summary.result()))
            return made[0]

        codes_of = Frames(codes)

        track = Path(atomic.temp(".video.mkv"))
        passes: dict[str, tuple[bytes, Sideband, Coded]] = {}  # plan_key -> (file, ...) of every pass
        on_disk = [""]  # the plan_key whose file atomic.tmp holds
        clock = {"sample": 0.0, "pass": 0.0}  # seconds on the rate sample; of the latest pass

        sampled: dict[str, dict] = {}  # options -> the GOPs a rate sample coded with them

        def write(p: Plan, bar: Progress | None = None) -> tuple[int, Sideband, Coded]:
            """Code the sequence with p (once per plan: a pass is kept and its file put back when asked
            again)."""
            key = plan_key(p)
            if key not in passes:
                t = time.perf_counter()
                coded = encode_sequence(codes_of, anim.n_frames, size, anim.fps, codec, p, track, progress=bar,
                                        regions=regions, reuse=sampled.get(key), pool=pool)
                sideband = check(coded_sideband(base(), coded, p), out_path, CODECS)
                write_gvb(atomic.tmp, coded.track, encode_sideband(sideband, out_path), attachments,
                          codec_id=codec.codec_id, size=size, fps=anim.fps, keyframes=coded.keyframes)
                passes[key], on_disk[0] = (Path(atomic.tmp).read_bytes(), sideband, coded), key
                clock["pass"] = time.perf_counter() - t
            data, sideband, coded = passes[key]
            if on_disk[0] != key:
                Path(atomic.tmp).write_bytes(data)  # an earlier pass came closer to the target
                on_disk[0] = key
            return len(data), sideband, coded

        t_setup = time.perf_counter() - t1  # sampling matrix, seams, codes (the stretch on a forked child meanwhile)
        target = None if overrides.get("bpv") is None else overrides["bpv"] * prep.n_welded * anim.n_frames / 8
        estimate = None  # the rate sample's (with a target, where rate_sample gives one)
        if target is not None:
            frames = rate_sample(anim.n_frames, codec, plan)
            if frames is not None:
                def overhead(coded: Coded | None, p: Plan) -> int:
                    """The bytes of the file besides a whole coded track (or without one: the sideband
                    of I-frames and the attachments)."""
                    if coded is None:
                        return len(encode_sideband(base(), out_path)) + sum(len(data) for _, _, data in attachments)
                    proxy = atomic.temp(".proxy.mkv")
                    write_gvb(proxy, coded.track, encode_sideband(coded_sideband(base(), coded, p), out_path),
                              attachments, codec_id=codec.codec_id, size=size, fps=anim.fps, keyframes=coded.keyframes)
                    return os.path.getsize(proxy) - coded_bytes(coded)

                estimate = sample_estimate(codes, frames, anim.fps, codec, track, overhead, clock, sampled, pool,
                                           regions)
                side = (size - 1) // proxy_step(size) + 1
                scaled = f"a {side}x{side} proxy of the sequence" if proxy_scales(codec) and side < size else "frames"
                say(f"rate search: probes on a sample of {len(frames)} of {anim.n_frames} frames, scaled by "
                    f"{scaled}, then a final pass")
            plan = search_rate(lambda p: write(p, progress), plan, quality_knob(settings["codec"]), target, settings,
                               say, estimate=estimate)

        def searched(p: Plan, to: float | None) -> Plan:
            """p searched to the bytes to (on the rate sample when there is one and to is the target)."""
            return p if to is None else search_rate(lambda q: write(q, progress), p, quality_knob(settings["codec"]),
                                                    to, settings, say, estimate=estimate if to == target else None)

        if regions is not None and overrides.get("affine") is None:
            error = coding_error(codes_of, chart_mask(size, atlas.rects))

            def measured(p: Plan) -> tuple[int, float]:
                """(bytes, coding error) of p's pass, the error from its file decoded (the encoder's
                reconstruction bit for bit, at a fraction of the cost of coding it again to keep it)."""
                nbytes, sideband, _ = write(p, progress)
                return nbytes, error(decode_codes(atomic.tmp, sideband))

            plan = choose_affine(measured, plan, searched, plan.lossless, target, regions, say)
        nbytes, sideband, coded = write(plan, progress)
        t_final = clock["pass"]
        t_search = time.perf_counter() - t1 - t_setup - t_final
        say(f"time: setup {t_setup:.2f} s, rate search {t_search:.2f} s ({clock['sample']:.2f} s on the sample, "
            f"{len(passes) - 1} more passes), final pass {t_final:.2f} s "
            f"({anim.n_frames / max(t_final, 1e-9):.1f} frames/s)")
        if settings.get("lossless"):
            verify_lossless(atomic.tmp, sideband, codes_of, out_path)
        if not reused:  # kept for a later pack of the same input once this one has come through
            reuse["setup"] = {"atlas": atlas, "bits": bits, "sampling": sampling, "attachments": attachments,
                              "base": base(), "codes": codes}
        if sidecar:
            write_sidecar(sideband, sidecar_path(out_path))
    return PackResult(path=out_path, bytes=nbytes, bpv=bits_per_vertex(nbytes, sideband), sideband=sideband,
                      seconds={"repair": t_repair, "chart": t_chart, "setup": t_setup,
                               "rate_search": t_search, "encode": t_final}, atlas=atlas, prepared=prep,
                      sampling=sampling)


PROXY_SIDE = 33   # the smallest image side of the rate sample's proxy (a quarter of the side, or half, or none)


def proxy_step(size: int) -> int:
    """Every how many pixels the rate proxy keeps: 4, or 2 where that would leave fewer than
    PROXY_SIDE, or 1 (no proxy)."""
    return next(k for k in (4, 2, 1) if k == 1 or (size - 1) // k + 1 >= PROXY_SIDE)


def coded_bytes(coded: Coded) -> int:
    """The bytes of a coded track: its blocks, or its video file."""
    return sum(map(len, coded.track)) if isinstance(coded.track, list) else os.path.getsize(coded.track)


def sample_estimate(codes: np.ndarray, frames: list[int], fps: float, codec: Codec, track: Path,
                    overhead: Callable[[Coded | None, Plan], int], clock: dict,
                    runs: dict[str, dict], pool: Pool | None = None, regions: Regions | None = None
                    ) -> Callable[[Plan], float]:
    """The rate search's estimate of a whole file's bytes: the bytes of the sample frames
    (coding/sequence.rate_sample) coded at full size, times the ratio of the whole sequence's bytes
    to the sample's in a proxy, plus what the file holds besides its track. The proxy is every
    frame at every proxy_step-th pixel (a sixteenth of the pixels at 257; how the bytes share out
    over the frames hardly depends on the image size or the knob), coded once with the first
    probe's settings (with its sample, in one map: coding/sequence.py encode_sequences); its file
    gives the rest too (sideband with the affine maps, container, attachments: overhead(proxy, plan)). Where coding/sequence.proxy_scales says no, the ratio is
    that of the frame counts and the rest overhead(None, plan). codes: uint16 (T, N, N, 3);
    clock["sample"] adds up the seconds; runs[plan_key(plan)] receives the sample's coded GOPs
    (Coded.runs), for the final pass to take; pool: the forked.Pool that codes the GOPs (or None);
    regions: the charts' (predict.Regions), for plans with one affine map per chart (the proxy's
    made from them at its level of detail: every proxy_step-th pixel keeps the charts' corners). The
    model (the ratio and the rest) comes from the first plan estimated of each affine kind (one map a
    chart puts more maps in the sideband) and serves the later ones."""
    n_frames, size = codes.shape[:2]
    k = proxy_step(size) if proxy_scales(codec) else 1
    side = (size - 1) // k + 1
    models: dict[str, list[float]] = {}  # affine kind -> [ratio, bytes besides the track]
    charts = {} if regions is None else {size: regions}

    def regions_at(n: int, p: Plan) -> Regions | None:
        """The charts' regions in an n x n image (the full size's, or the proxy's), for p."""
        if p.affine != "chart":
            return None
        if n not in charts:
            charts[n] = chart_regions(n, level_rects(regions.rects, (k - 1).bit_length()))
        return charts[n]

    def estimate(p: Plan) -> float:
        t = time.perf_counter()
        model = models.setdefault(p.affine, [])
        if not model and k > 1:  # a frame codec: the sample's share from the proxy's GOPs, coded with the sample
            proxy, coded = encode_sequences([(Frames(codes, k), n_frames, side, None, regions_at(side, p)),
                                             (Frames(codes), n_frames, size, frames, regions_at(size, p))], codec, p,
                                            pool)
            share = sum(len(block) for start, run in proxy.runs.items() if start in frames for _, _, block in run)
            model[:] = [coded_bytes(proxy) / max(share, 1), overhead(proxy, p)]
        else:
            if not model:
                model[:] = [n_frames / len(frames), overhead(None, p)]
            coded = encode_sequence(Frames(codes), n_frames, size, fps, codec, p, track, regions=regions_at(size, p),
                                    frames=frames, pool=pool)
        runs[plan_key(p)] = coded.runs
        clock["sample"] += time.perf_counter() - t
        return model[1] + coded_bytes(coded) * model[0]
    return estimate


@dataclass(frozen=True, eq=False)
class Frames:
    """codes_of for encode_sequence: frame t (N', N', 3) float64 of uint16 codes (T, N, N, 3),
    every step-th pixel (N' = (N - 1) / step + 1); picklable, so that a forked.Pool's child gets it
    with codes by name."""

    codes: np.ndarray
    step: int = 1

    def __call__(self, t: int) -> np.ndarray:
        frame = self.codes[t] if self.step == 1 else self.codes[t, ::self.step, ::self.step]
        return frame.astype(np.float64)


def pooled(codec: Codec, plan: Plan) -> bool:
    """Whether pack's passes code on a forked.Pool: a frame codec's GOPs (not a temporal transform's
    segments, which code on their own children)."""
    return isinstance(codec, FrameCodec) and plan.temporal is None


def plan_key(plan: Plan) -> str:
    """A plan's codec options and affine kind as a key (the rate search's passes differ in nothing else)."""
    return repr((plan.affine, sorted(plan.options.items())))


def sequence_codes(sampling, positions: np.ndarray, size: int, lo, hi, bits: int, out: np.ndarray | None = None,
                   pool: Pool | None = None) -> np.ndarray:
    """uint16 codes (T, N, N, 3) of every frame of positions (T, V, 3): the geometry image
    sampling (N*N, V) @ positions[t], quantized in the sequence's box; runs of frames on this
    process and a forked child (forked.py), written into shared memory. A run's images come from
    one sparse product a channel (each column of it is summed alone: the same bits as frame by
    frame, the matrix read three times a run), quantized in place on its contiguous (N*N, frames)
    result (gim/quantize.py quantize_channel: 2x faster than quantize on the (N, N, frames, 3) stack).
    out: the shared array to fill (default a new one); pool: a forked.Pool that knows sampling,
    positions and out (else the runs go to a child forked now)."""
    n = positions.shape[0]
    out = shared_zeros((n, size, size, 3), np.uint16) if out is None else out
    context = (sampling, positions, out, lo, hi, bits)
    runs = [range(s, min(s + CODES_RUN, n)) for s in range(0, n, CODES_RUN)]
    if pool is not None:
        pool.map(_codes_run, context, runs)
    else:
        fork_map(lambda frames: _codes_run(context, frames), runs)
    return out


def _codes_run(context: tuple, frames: range) -> None:
    """sequence_codes' run of frames, written into its out (context: sampling, positions, out, lo, hi, bits)."""
    sampling, positions, out, lo, hi, bits = context
    size = out.shape[1]
    for c in range(3):
        codes = quantize_channel(sampling @ positions[frames.start:frames.stop, :, c].T, c, lo, hi, bits)
        out[frames.start:frames.stop, :, :, c] = codes.T.reshape(len(frames), size, size)


CODES_RUN = 8  # frames a worker of sequence_codes takes at a time


def has_texture_layout(anim: Animation) -> bool:
    """Whether pack keeps the input's own layout by default: it has UVs or a texture (a game or
    VFX asset, whose own mesh and material the grid mesh cannot give back)."""
    return anim.uv is not None or anim.texture is not None


def texture_resolution(textures: list[np.ndarray], size: int) -> int:
    """Side of the resampled texture: the inputs' largest side, at least N - 1, at most 2048."""
    return int(min(2048, max(size - 1, *(side for t in textures for side in t.shape[:2]))))


def input_textures(anim: Animation) -> tuple[list, np.ndarray | None]:
    """(textures, face_texture) for gim.texture: [anim.texture] and None, or with several materials
    each one's texture (None without) and each face's material."""
    if anim.materials:
        return [m.texture for m in anim.materials], anim.face_materials
    return [anim.texture], None


def static_attachments(anim: Animation, prep: Prepared, atlas: Atlas, sampling, keep_connectivity: bool,
                       say: Callable[[str], None]) -> tuple[list[tuple[str, str, bytes]], dict[str, str]]:
    """(attachments [(name, MIME, bytes)], the sideband's attachments: role -> file name) for what
    does not change over time: texture, vertex colours, the input anim's own layout (gim/original.py:
    faces, each input vertex's place through the weld map, corner UVs, colours, material, its
    texture file)."""
    files, listed = [], {}
    size, welded = atlas.size, prep.anim
    textures, face_texture = input_textures(welded)
    textured = any(t is not None for t in textures) and welded.uv is not None and welded.faces_uv is not None
    if textured or welded.colors is not None:
        from ..formats.texture import png_bytes  # PIL: only for a texture or colours
        from ..gim import texture
    if textured:
        r = texture_resolution([t for t in textures if t is not None], size)
        image = texture.resample_atlas_texture(atlas, prep.parts.labels, welded.faces, welded.uv, welded.faces_uv,
                                               textures, r, face_texture)
        files.append((texture.TEXTURE_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["texture"] = texture.TEXTURE_ATTACHMENT
    if welded.colors is not None:
        image = texture.colors_image(sampling, welded.colors, size)
        files.append((texture.COLORS_ATTACHMENT, texture.MIME, png_bytes(image)))
        listed["colors"] = texture.COLORS_ATTACHMENT
    if keep_connectivity:
        places = original.input_places(atlas_vertex_places(atlas, welded.n_vertices), prep.vertex_map)
        corners = original.face_corner_places(*atlas_triangles(atlas), np.asarray(prep.vertex_map)[anim.faces])
        more, roles = original.attachments(anim, places, size, corners)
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
