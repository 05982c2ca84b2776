"""The `gvb` command line: pack, batch, unpack, frames, mux, view, chart, info, presets, demo, compare."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from .errors import GvbError


@contextmanager
def progress_bar(desc: str, quiet: bool, unit: str = "frame"):
    """A tqdm bar on a terminal (silent when not a TTY or quiet); yields update(done, total)."""
    if quiet or not sys.stderr.isatty():
        yield lambda done, total: None
        return
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: pack forks its coding workers only with no other thread alive
    bar = tqdm(desc=desc, unit=unit, leave=False, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()


def _say(quiet: bool):
    return (lambda msg: None) if quiet else (lambda msg: print(f"gvb: {msg}", file=sys.stderr))


def _read_input(args, say):
    from .chart.grid import chart_grid
    from .formats import load_animation

    if args.size is not None:
        chart_grid(args.size, args.lod_levels)  # bad --size / --lod-levels fail before a long read

    with progress_bar("reading", args.quiet) as bar:
        anim = load_animation(args.input, base=args.base, fps=args.fps, progress=bar, animation=args.animation)
    say(f"read {anim.n_frames} frames of {anim.n_vertices} vertices, {anim.n_faces} faces")
    return anim


def _chart_options(args):
    from .chart.chart import ChartOptions

    cut = args.cut or ("frame" if args.cut_frame is not None else "global")  # --cut-frame K implies --cut frame
    return ChartOptions(cut=cut, cut_frame=args.cut_frame if args.cut_frame is not None else 0,
                        cut_frames=args.cut_frames, param=args.param, param_frame=args.param_frame,
                        param_frames=args.param_frames)


def _describe_chart(info: dict, seconds: float | None = None) -> str:
    frames = info.get("cut_frames") or []
    judged = f" over {len(frames)} frames" if info.get("cut") == "global" else ""
    return (f"cut {info['cut']}{judged}: {info['cut_steps']} growth steps, {info['segments']} boundary segments; "
            f"param {info['param']}: mean L2 stretch {info['mean_l2_stretch']:.3f}, "
            f"worst face {info['max_l2_stretch']:.3g}" + ("" if seconds is None else f"; {seconds:.2f} s"))


def _param_frames(chart: dict) -> str:
    """Which frames the interior map was judged on, as gvb info words it."""
    frames = chart.get("param_frames")
    if not frames:
        return f"frame {chart.get('param_frame', 0)}"
    return f"{len(frames)} frames ({', '.join(map(str, frames))})"


def _overrides(args) -> dict:
    """pack's coding overrides given on the command line (gop, bframes, iframes_only, bpv, quality,
    affine, a temporal transform's segment and components)."""
    given = {"gop": args.gop, "bframes": args.bframes, "iframes_only": args.iframes_only, "bpv": args.bpv,
             "quality": args.quality, "affine": None if args.affine == "auto" else args.affine,
             "segment": getattr(args, "segment", None), "components": getattr(args, "components", None)}
    return {k: v for k, v in given.items() if v is not None}


def _weld(args) -> float | None:
    """The relative weld tolerance of --weld-tolerance / --no-weld (None: no weld). The repair
    stage is imported here, not when the parser is built: it costs 0.3 s that gvb info and
    unpack do not need."""
    if args.no_weld:
        return None
    if args.weld_tolerance is not None:
        return args.weld_tolerance
    from .repair import DEFAULT_TOLERANCE

    return DEFAULT_TOLERANCE


def _parts_in(atlas: dict) -> str:
    """"P in " where P parts have more charts than parts (a part split into several), else ""."""
    return f"{atlas['parts']} in " if atlas["parts"] != atlas["charts"] else ""


def _describe_atlas(info: dict, seconds: float | None = None) -> str:
    """The chart line of pack: one chart's, or for several their count, packing and stretch."""
    if "parts" not in info:
        return _describe_chart(info, seconds)
    charts = len(info.get("charts", ())) or info["parts"]
    return (f"{charts} charts" + (f" of {info['parts']} parts" if charts != info["parts"] else "")
            + f", {100 * info['packing_efficiency']:.1f} % of the image, "
            f"{info['lod_levels']} levels of detail; param {info['param']}: mean L2 stretch "
            f"{info['mean_l2_stretch']:.3f}, worst face {info['max_l2_stretch']:.3g}"
            + ("" if seconds is None else f"; {seconds:.2f} s"))


def cmd_pack(args) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from .atomic import refuse_overwrite

    refuse_overwrite(args.output, args.force)
    say = _say(args.quiet)
    # the input is read on a thread while the pack stage is imported (0.4 s): zlib and numpy's copies release
    # the GIL; the thread has ended before pack starts (which forks its coding workers only without threads)
    with ThreadPoolExecutor(1) as reader:
        reading = reader.submit(_read_input, args, say)
        from .pipeline import pack, sidecar_path

        if args.sidecar:
            refuse_overwrite(sidecar_path(Path(args.output)), args.force)
        anim = reading.result()
    with progress_bar("encoding", args.quiet) as bar:
        result = pack(anim, args.output, preset=args.preset_file or args.preset, size=args.size, chart=args.chart,
                      chart_options=_chart_options(args), levels=args.lod_levels, sidecar=args.sidecar,
                      overrides=_overrides(args), keep_connectivity=args.keep_connectivity,
                      weld_tolerance=_weld(args), say=say, progress=bar)
    say(_describe_atlas(result.sideband.chart, None if args.chart else result.seconds["chart"]))
    n = result.sideband.image.size
    print(f"{result.path}: {result.bytes} bytes, {result.bpv:.3f} bits per vertex, {anim.n_frames} frames at "
          f"{n}x{n} (chart {result.seconds['chart']:.2f} s, encode "
          f"{anim.n_frames / max(result.seconds['encode'], 1e-9):.1f} frames/s)")
    return 0


def cmd_batch(args) -> int:
    from .extras import require

    require("batch", "gvb batch")
    from .batch import SUMMARY, BatchOptions, batch

    opts = BatchOptions(preset=args.preset_file or args.preset, size=args.size, levels=args.lod_levels,
                        chart_options=_chart_options(args), overrides=_overrides(args),
                        keep_connectivity=args.keep_connectivity, sidecar=args.sidecar, chart=args.chart,
                        weld_tolerance=_weld(args), base=args.base, fps=args.fps, animation=args.animation)
    bar_shown = not args.quiet and sys.stderr.isatty()  # a bar on a terminal, else one line per input
    say = _say(args.quiet or bar_shown)
    t0 = time.perf_counter()
    with progress_bar("packing", args.quiet, unit="input") as bar:
        rows = batch(args.inputs, args.output, opts, workers=args.workers, scheduler=args.scheduler,
                     force=args.force, say=say, progress=bar)
    failed = [r for r in rows if r.status != "ok"]
    for r in failed if bar_shown else ():
        print(f"gvb: {r.line()}", file=sys.stderr)
    print(f"{Path(args.output) / SUMMARY}: {len(rows) - len(failed)} of {len(rows)} inputs packed"
          + (f", {len(failed)} failed" if failed else "") + f" ({time.perf_counter() - t0:.1f} s)")
    return 1 if failed else 0


def cmd_chart(args) -> int:
    from .chart.chart import build_chart
    from .chart.grid import chart_grid
    from .atomic import refuse_overwrite
    from .chart.io import save_chart
    from .pipeline import image_size, one_part, prepare_input

    refuse_overwrite(args.output, args.force)
    say = _say(args.quiet)
    anim = _read_input(args, say)
    out = Path(args.output)
    if not out.parent.is_dir():
        raise GvbError("the output folder does not exist", out.parent)
    prep = prepare_input(anim, _weld(args), say)  # welded as pack welds, so pack --chart finds the same mesh
    one_part(prep)
    size = image_size(prep, args.size, say)
    chart = build_chart(prep.anim, chart_grid(size, args.lod_levels), _chart_options(args),
                        max_grid=size - 1, progress=say)
    save_chart(chart, prep.anim, out, weld=_weld(args))
    print(f"{out}: {_describe_chart(chart.info, sum(chart.seconds.values()))}; boundary grid {chart.grid} "
          f"(serves sizes {chart.grid + 1}, {2 * chart.grid + 1}, {4 * chart.grid + 1}, ...)")
    return 0


def _start_decode(args) -> None:
    """For a whole video track (a stream codec's file, every frame), start ffmpeg now, before
    numpy and the decoder's modules are imported, so that it decodes meanwhile. Nothing for a
    file that is not one: the regular path reports what is wrong with it."""
    from .container.blocktrack import BLOCK_CODEC_PREFIX, MatroskaFile
    from .ffmpeg import start_decode

    if args.frames is not None or args.skip_b or args.original_connectivity:
        return
    try:
        f = MatroskaFile(args.input)
        f.close()
    except GvbError:
        return
    if f.codec_id.startswith(BLOCK_CODEC_PREFIX):
        return
    start_decode(args.input, f.codec_id)


def cmd_unpack(args) -> int:
    from .atomic import refuse_overwrite
    from .ffmpeg import stop_started
    from .formats import output_target

    refuse_overwrite(output_target(args.output, args.format), args.force,
                     f"frame_*.{args.format}" if args.format in ("obj", "ply") else None)
    # OpenBLAS (loaded with numpy, after this) starts one thread, not one a core: an unpack's only
    # BLAS work is the temporal transform's matrix products, made on this process and a forked
    # child at once (coding/temporal.py), and BLAS threads on top of those (or of ffmpeg's, or
    # the wavelet decode's child) only spin on the same cores (benchmarks/results-pca-decode.txt)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    _start_decode(args)
    try:
        return _unpack(args)
    finally:
        stop_started()


def _unpack(args) -> int:
    from .formats import FrameStream, write_animation
    from .pipeline import iter_unpack

    stream = iter_unpack(args.input, level=args.level, frames=args.frames, skip_b=args.skip_b,
                         original_connectivity=args.original_connectivity, images=False,
                         dtype="float32" if args.format == "npz" else "float64")  # npz positions are float32
    r = stream.reader
    # frames go from the decoder to the writer one at a time (obj, ply, pc2, mdd): bounded memory
    frames = FrameStream((vertices for _, vertices, _ in stream.items), len(stream.frames), r.n_vertices)
    with progress_bar("decoding and writing", args.quiet) as bar:
        written = write_animation(args.output, r.faces, frames, r.uv, r.faces_uv, args.format, stream.fps,
                                  progress=bar, texture=r.texture if r.texture_file is None else r.texture_file,
                                  colors=r.colors, vat_format=args.vat_format, material=r.material,
                                  materials=r.materials, face_materials=r.face_materials)
    print(f"{args.output}: {len(written)} file(s), {len(stream.frames)} frames of {r.n_vertices} vertices "
          f"and {len(r.faces)} triangles at {stream.fps:g} fps")
    return 0


def cmd_frames(args) -> int:
    from .pipeline.frames_out import SIDEBAND_FILE, write_frames

    with progress_bar("decoding and writing", args.quiet) as bar:
        entry = write_frames(args.input, args.output, args.format, level=args.level, frames=args.frames,
                             residual=args.residual, force=args.force, progress=bar)
    print(f"{args.output}: {len(entry['files'])} {args.format} {entry['content']} images "
          f"({entry['files'][0]} ...) and {SIDEBAND_FILE}")
    return 0


def cmd_mux(args) -> int:
    from .pipeline.mux import mux

    path, sideband = mux(args.input, args.sideband, args.output, force=args.force)
    print(f"{path}: {sideband.frames} frames of {sideband.image.size}x{sideband.image.size}, codec "
          f"{sideband.codec.options.get('codec', sideband.codec.name)}")
    return 0


def cmd_view(args) -> int:
    from .atomic import refuse_overwrite
    from .view import build_page, write_page

    refuse_overwrite(args.output, args.force)
    page = build_page(args.input, level=args.level, frames=args.frames)
    write_page(page, args.output)
    print(f"{args.output}: {page.bytes / 1e6:.1f} MB, {len(page.frames)} frames at {page.size}x{page.size} "
          f"(level {page.level}); open it in a browser with WebGL2")
    return 0


def cmd_presets(args) -> int:
    from .presets import load_preset, preset_names

    for name in preset_names():
        p = load_preset(name)
        print(f"{name:<16} {p.get('description', '')}")
    return 0


def cmd_info(args) -> int:
    from .extras import versions
    from .pipeline import file_info

    if args.versions:
        found = versions()
        print(json.dumps(found, indent=2) if args.json else "\n".join(f"{k + ':':<24}{v}" for k, v in found.items()))
        return 0
    if args.input is None:
        raise GvbError("gvb info needs a FILE (or --versions)")
    info = file_info(args.input)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    c = info["chart"]
    lines = [
        f"file:        {info['file']} ({info['bytes']} bytes, format version {info['version']})",
        f"codec:       {info['codec']['name']} {info['video']['codec']}"
        f"{' ' + info['video']['pix_fmt'] if info['video']['pix_fmt'] else ''} "
        f"({'lossless' if info['codec']['lossless'] else 'lossy'}, preset {info['codec']['preset']})",
        f"image:       {info['image_size']}x{info['image_size']}, {info['quantization']['bits']}-bit XYZ",
        f"frames:      {info['frames']} at {info['fps']:g} fps ({info['frames'] / info['fps']:.2f} s), "
        f"types {info['frame_types'][:40]}{'...' if len(info['frame_types']) > 40 else ''}"
        + (f"; affine: {info['affine']}" if info["affine"] else ""),
        f"mesh:        {info['mesh']['vertices']} vertices, {info['mesh']['faces']} faces per frame",
        f"rate:        {info['bpv']:.3f} bits per vertex"
        + (f", {info['bpv_stored']:.3f} per stored vertex ({info['mesh']['stored_vertices']})"
           if info["bpv_stored"] != info["bpv"] else "")
        + f" ({info['bytes'] * 8 / info['frames'] / 1000:.1f} kbit/frame)",
        f"sideband:    {_sideband_bytes(info['sideband_bytes'], info['bytes'])}",
        f"seams:       {info['seam_groups']} seam-mate groups, {info['cut_nodes']} cut-nodes",
        *([f"parts:       {_parts_in(info['atlas'])}{info['atlas']['charts']} charts, {100 * info['atlas']['packing_efficiency']:.1f} % of the "
           f"image packed; sides {', '.join(map(str, info['atlas']['sides'][:12]))}"
           f"{' ...' if info['atlas']['charts'] > 12 else ''}"] if info["atlas"]["charts"] > 1 else []),
        f"bounding box: {info['quantization']['bbox_min']} .. {info['quantization']['bbox_max']}",
    ]
    if info["temporal"]:
        lines.insert(4, f"transform:   {_describe_temporal(info['temporal'])}")
    if info["codec"].get("auto"):
        lines.insert(2, f"auto:        {_describe_auto(info['codec']['auto'])}")
    if c:
        every = c.get("stretch_all_frames", {})
        lines.append(f"chart:       cut {c.get('cut')} ({c.get('cut_steps')} growth steps, {c.get('cut_edges')} cut edges), "
                     f"param {c.get('param')} on {_param_frames(c)}")  # levels: see below
        lines.append(f"stretch:     mean L2 {c.get('mean_l2_stretch', float('nan')):.3f} on the reference frame, "
                     f"{every.get('mean', float('nan')):.3f} over all frames (worst frame {every.get('worst_frame')}: "
                     f"{every.get('worst', float('nan')):.3f}); worst face L2 {c.get('max_l2_stretch', float('nan')):.3g}")
    for k, c in enumerate(info["levels"]):  # the level-of-service table: what each --level costs
        lines.append(f"{'levels:' if k == 0 else '':<13}--level {c['level']}: {c['size']}x{c['size']}, "
                     f"{c['vertices']} vertices, {c['triangles']} triangles, "
                     f"{c['mesh_bytes'] / 2**20:.2f} MiB per frame (+{c['image_bytes'] / 2**20:.2f} MiB "
                     "image while decoding)")
    lines.append("frame rates: " + "; ".join(f"{r['name']}: {r['frames']} frames at {r['fps']:g} fps"
                                             for r in info["rates"]))
    if info["attachments"]:
        lines.append(f"attachments: {', '.join(info['attachments'])}")
    print("\n".join(lines))
    return 0


def _describe_auto(a: dict) -> str:
    """'wavelet-auto chose wavelet-pca at 257x257, the best measured at 1 bpv: wavelet-pb 257 62.1 dB (1.000 bpv), ...'."""
    trials = ", ".join(f"{p} {n} {db:.2f} dB ({bpv:.3f} bpv)" for p, n, bpv, db in a.get("trials", []))
    return (f"{a.get('by')} chose {a.get('chose')} at {a.get('size')}x{a.get('size')}, the best measured at "
            f"{a.get('target_bpv')} bpv (PSNR at the input's vertices): {trials}")


def _describe_temporal(t: dict) -> str:
    """'pca over time, 2 segments (at most 120 frames: 0, 88), k = 41, 39 basis images'; a mixed
    file (modes): 'pca over time, 2 segments (at most 88 frames), mixed: 0 pca k = 41, 88 I/P/B frames'."""
    n = len(t["segments"])
    starts = ", ".join(map(str, t["segments"][:8])) + (" ..." if n > 8 else "")
    ks = ", ".join(map(str, t["components"][:8])) + (" ..." if n > 8 else "")
    head = f"{t['transform']} over time, {n} segment{'s' if n > 1 else ''} (at most {t['segment']} frames"
    if t.get("modes"):
        kind = t["transform"]
        each = [f"{a} {'I/P/B frames' if m == 'frames' else f'{kind} k = {k}'}"
                for a, m, k in zip(t["segments"], t["modes"], t["components"])]
        return f"{head}), mixed: {', '.join(each[:8])}{' ...' if n > 8 else ''}"
    return f"{head}, starting at {starts}), k = {ks} basis images"


def _sideband_bytes(b: dict, file_bytes: int) -> str:
    """'5324 bytes (930 JSON header + 4394 arrays), 14.5 % of the file' (version 1: JSON only)."""
    parts = f"{b['header']} JSON header + {b['arrays']} arrays" if b["arrays"] else "JSON"
    return f"{b['total']} bytes ({parts}), {100 * b['total'] / file_bytes:.1f} % of the file"


def _numbers(text: str | None, kind, flag: str) -> tuple | None:
    """'1,2,4' -> (1, 2, 4) of kind; None for None."""
    if text is None:
        return None
    try:
        return tuple(kind(x) for x in text.split(","))
    except ValueError:
        what = "whole numbers" if kind is int else "numbers"
        raise GvbError(f"{flag} must be comma-separated {what}, not {text!r}") from None


def cmd_compare(args) -> int:
    import shlex

    from .atomic import refuse_overwrite
    from .extras import require

    require("compare", "gvb compare")
    from .compare import QUICK, CompareOptions, compare

    for name in ("report.html", "results.json", "results.csv"):
        refuse_overwrite(Path(args.output) / name, args.force)
    given = {"presets": tuple(args.presets.split(",")) if args.presets else None, "size": args.size,
             "bpvs": _numbers(args.bpv, float, "--bpv"), "draco_qbits": _numbers(args.draco_qbits, int, "--draco-qbits"),
             "frames": args.frames, "eval_frames": args.eval_frames}
    settings = {**(QUICK if args.quick else {}), **{k: v for k, v in given.items() if v is not None}}
    args.size = settings.setdefault("size", CompareOptions().size)
    say = _say(args.quiet)
    anim = _read_input(args, say)
    opts = CompareOptions(**settings, levels=args.lod_levels, chart=_chart_options(args), gop=args.gop,
                          segment=args.segment,
                          jobs=args.jobs, baselines=not args.no_baselines, keep_files=args.keep_files,
                          weld_tolerance=_weld(args))
    t0 = time.perf_counter()
    with progress_bar("comparing", args.quiet, unit="run") as bar:
        doc = compare(anim, args.output, opts, command=shlex.join(["gvb", *args.argv]), say=say, progress=bar)
    failed = [r["name"] for r in doc["runs"] if r["status"] != "ok"]
    for c in doc["claims"]:
        print(f"{c['title']}: {c['text']}")
    print(f"{Path(args.output) / 'report.html'}: {len(doc['runs'])} runs"
          + (f", {len(failed)} failed ({', '.join(failed)})" if failed else "")
          + f"; results.json and results.csv beside it ({time.perf_counter() - t0:.0f} s)")
    return 0


def cmd_demo(args) -> int:
    import numpy as np

    from .extras import require

    require("compare", "gvb demo")  # its error figures come from pymeshlab
    from .formats import write_animation
    from .metrics import surface_distance
    from .pipeline import pack, unpack
    from .samples import deforming_sphere

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    say = _say(args.quiet)
    anim = deforming_sphere()
    say(f"sample: a deforming sphere, {anim.n_frames} frames of {anim.n_vertices} vertices")

    def packed(path: Path, what: str, **options):
        """Pack and unpack the sample: (its PackResult, the decoded sequence, its figures, its error)."""
        t0 = time.perf_counter()
        result = pack(anim, path, size=args.size, say=say, **options)
        t_pack = time.perf_counter() - t0
        t0 = time.perf_counter()
        decoded = unpack(path)
        t_unpack = time.perf_counter() - t0
        errors = [surface_distance(anim.positions[t], anim.faces, decoded.positions[t], decoded.grid.faces,
                                   samples=50_000) for t in range(anim.n_frames)]
        rms = np.array([e["rms_rel"] for e in errors]) * 100
        psnr = np.array([e["psnr"] for e in errors])
        n = decoded.sideband.image.size
        return result, decoded, (f"{result.path}: {result.bytes} bytes, {result.bpv:.2f} bits per vertex "
                                 f"({t_pack:.1f} s, {what}, {n}x{n}; unpacked in {t_unpack:.1f} s)"), (
            f"RMS surface distance mean {rms.mean():.4f}%, worst {rms.max():.4f}% of the bounding-box "
            f"diagonal; PSNR mean {psnr.mean():.1f} dB")

    _, decoded, figures, error = packed(out / "sphere.mkv", "FFV1 lossless")
    g = decoded.grid
    write_animation(out / "unpacked", g.faces, decoded.positions, g.uv, g.faces_uv, "obj", decoded.fps)
    print(f"packed   {figures}")
    print(f"unpacked {out / 'unpacked'}: {anim.n_frames} OBJ frames of {decoded.positions.shape[1]} vertices")
    print(f"error    {error}")
    _, _, figures, error = packed(out / f"sphere-{args.bpv:g}bpv.mkv", f"wavelet-pb --bpv {args.bpv:g}",
                                  preset="wavelet-pb", overrides={"bpv": args.bpv})
    print(f"lossy    {figures}")
    print(f"error    {error}")
    return 0


def _whole(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return value


class _Unbuilt:
    """The parser of a subcommand the command line does not name: its arguments are not built."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: self


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """gvb's parser. command: only that subcommand's arguments are built (the others are listed
    with their help and take none), as main does for the one its command line names; argparse's
    160 arguments cost 20 ms, before an unpack can start ffmpeg."""
    from .formats import OUTPUT_FORMATS, VAT_FORMATS

    p = argparse.ArgumentParser(prog="gvb", description="Animated meshes as geometry videos in Matroska files.")
    sub = p.add_subparsers(dest="command", required=True)

    def add_parser(name: str, **kwargs):
        parser = sub.add_parser(name, **kwargs)
        return parser if command in (None, name) else _Unbuilt()

    def input_args(sp_, many: bool = False):
        what = "folder or glob of OBJ/PLY frames; .obj, .ply, .npz, .gltf, .glb, .usd/.usda/.usdc/.usdz; or .pc2/.mdd with --base"
        if many:
            sp_.add_argument("inputs", nargs="+", metavar="INPUT", help=what)
        else:
            sp_.add_argument("input", help=what)
        sp_.add_argument("--fps", type=float, default=None, help="frames per second (default 30, or the file's)")
        sp_.add_argument("--base", help="mesh giving the faces of a .pc2 or .mdd point cache")
        sp_.add_argument("--animation", metavar="NAME", help="the glTF animation to sample (default the first)")
        sp_.add_argument("--size", type=int, default=None,
                         help="image side, 2^k + 1 (default: chosen from the welded vertices and parts)")
        sp_.add_argument("--weld-tolerance", type=float, default=None, metavar="REL",
                         help="weld vertices this close in every frame, relative to the bounding-box diagonal "
                              "(default: repair.DEFAULT_TOLERANCE; pack prints the tolerance it used)")
        sp_.add_argument("--no-weld", action="store_true", help="keep split vertices apart (no weld)")
        sp_.add_argument("--lod-levels", type=int, default=None,
                         help="levels of detail L: cut-nodes on multiples of 2^L (default: 65 is the coarsest)")
        sp_.add_argument("--cut", choices=["global", "frame", "minimal"], default=None,
                         help="global: stretch over all frames (default); frame: grow on --cut-frame; minimal: no growth")
        sp_.add_argument("--cut-frame", type=int, default=None, help="the frame a --cut frame grows on (default 0)")
        sp_.add_argument("--cut-frames", type=int, default=8,
                         help="frames (evenly spaced) that judge the global cut (default 8)")
        sp_.add_argument("--param", choices=["stretch", "floater"], default="stretch",
                         help="interior: stretch-minimizing (default) or Floater's mean-value map")
        sp_.add_argument("--param-frame", type=int, default=0, help="reference frame of the parametrization")
        sp_.add_argument("--param-frames", type=int, default=None, metavar="K",
                         help="minimize the interior stretch over K evenly spaced frames at once (1: "
                              "--param-frame alone; default: 1 unless that map stretches a frame more than 3x "
                              "the reference frame, then 8)")
        sp_.add_argument("-q", "--quiet", action="store_true")

    def limit_args(sp_):
        from .container.limits import Limits

        sp_.add_argument("--max-image-size", type=_whole, default=Limits.max_image_size, metavar="N",
                         help=f"refuse files of larger images (default {Limits.max_image_size})")
        sp_.add_argument("--max-frames", type=_whole, default=Limits.max_frames, metavar="N",
                         help=f"refuse files of more frames (default {Limits.max_frames})")

    def pack_args(sp_):
        sp_.add_argument("-p", "--preset", default="ffv1-lossless", help="codec preset name (see gvb presets)")
        sp_.add_argument("--preset-file", help="a preset .toml file (instead of -p)")
        sp_.add_argument("--gop", type=int, help="I-frame every N frames (P/B frames between; overrides the preset)")
        sp_.add_argument("--bframes", type=int, help="B-frames between two anchors")
        sp_.add_argument("--iframes-only", action="store_true", help="no prediction: every frame an I-frame")
        sp_.add_argument("--segment", type=_whole, metavar="W",
                         help="temporal-transform presets (wavelet-pca): at most W frames a segment (default: the "
                              "whole sequence while it fits 256 MiB of frames)")
        sp_.add_argument("--components", type=_whole, metavar="K",
                         help="temporal-transform presets: K basis images a segment (default: chosen from the step)")
        sp_.add_argument("--bpv", type=float, help="target bits per vertex for the whole file (lossy presets)")
        sp_.add_argument("--quality", type=float, help="the codec's quality knob (wavelet step, x265/AV1 crf, ...)")
        sp_.add_argument("--affine", choices=("auto", "frame", "chart"), default="auto",
                         help="several charts: one affine map per frame or per chart (default auto: both are "
                              "coded and the one that codes better is kept)")
        sp_.add_argument("--chart", help="reuse a chart saved by gvb chart")
        sp_.add_argument("--sidecar", action="store_true", help="also write the sideband as OUT.gvb.json")
        sp_.add_argument("--keep-connectivity", action=argparse.BooleanOptionalAction, default=None,
                         help="store the input's own mesh: faces, vertex places, UVs, colours, texture file (for "
                              "unpack --original-connectivity); default: kept when the input has UVs or a texture")
        sp_.add_argument("--force", action="store_true", help="overwrite an existing output (and sidecar)")

    pk = add_parser("pack", help="mesh sequence -> .mkv geometry video")
    input_args(pk)
    pk.add_argument("-o", "--output", required=True, help="output .mkv")
    pack_args(pk)
    pk.set_defaults(run=cmd_pack)

    ba = add_parser("batch", help="many mesh sequences -> DIR/NAME.mkv each and DIR/summary.csv, on Dask; "
                                      "one chart per connectivity")
    input_args(ba, many=True)
    ba.add_argument("-o", "--output", required=True, help="output folder (made if missing)")
    pack_args(ba)
    ba.add_argument("--workers", type=_whole, help="processes of the local Dask cluster (default: the cores)")
    ba.add_argument("--scheduler", metavar="ADDRESS",
                    help="use the Dask cluster at ADDRESS (tcp://host:8786) instead of a local one")
    ba.set_defaults(run=cmd_batch)

    ch = add_parser("chart", help="compute the cut and parametrization once, save them for gvb pack --chart")
    input_args(ch)
    ch.add_argument("-o", "--output", required=True, help="output chart .npz")
    ch.add_argument("--force", action="store_true", help="overwrite an existing output")
    ch.set_defaults(run=cmd_chart)

    up = add_parser("unpack", help=".mkv geometry video -> mesh sequence")
    up.add_argument("input")
    up.add_argument("-o", "--output", required=True,
                    help="output folder (obj, ply) or file (npz, glb, usd, pc2, mdd; vat: OUT.glb with its texture and JSON)")
    up.add_argument("--format", choices=OUTPUT_FORMATS, default="obj")
    up.add_argument("--vat-format", choices=VAT_FORMATS,
                    help="--format vat: the position texture as png16 (default), exr-half or exr-float")
    up.add_argument("--level", type=int, default=0,
                    help="level of detail L: the image decimated by 2^L (257 -> 129 -> 65; gvb info lists them)")
    up.add_argument("--frames", help="A:B[:STEP] (B exclusive, negative from the end: -10:): decode only these frames, "
                    "from the nearest I-frame")
    up.add_argument("--skip-b", action="store_true", help="decode only I and P frames (a lower frame rate)")
    up.add_argument("--original-connectivity", action="store_true",
                    help="the input's own vertices and faces (a file packed with --keep-connectivity)")
    up.add_argument("--force", action="store_true", help="overwrite an existing output (its frame files)")
    up.add_argument("-q", "--quiet", action="store_true")
    limit_args(up)
    up.set_defaults(run=cmd_unpack)

    fr = add_parser("frames", help=".mkv geometry video -> image sequence (16-bit codes or EXR positions) "
                                       "and sideband.json, for an encoder outside gvb")
    fr.add_argument("input")
    fr.add_argument("-o", "--output", required=True, help="output folder: frame_00000.png ... and sideband.json")
    fr.add_argument("--format", choices=("png16", "tiff16", "exr-half", "exr-float"), default="png16",
                    help="png16 / tiff16: the X, Y, Z codes; exr-half / exr-float: positions (default png16)")
    fr.add_argument("--residual", action="store_true",
                    help="the affine residuals (P/B frames minus their prediction, + 32768 in 16 bits) in coding "
                         "order, with the frame types and maps in sideband.json")
    fr.add_argument("--level", type=int, default=0, help="level of detail L: the image decimated by 2^L")
    fr.add_argument("--frames", help="A:B[:STEP] (B exclusive): only these frames")
    fr.add_argument("--force", action="store_true", help="overwrite an existing output (its frame files)")
    fr.add_argument("-q", "--quiet", action="store_true")
    limit_args(fr)
    fr.set_defaults(run=cmd_frames)

    mx = add_parser("mux", help="a video coded elsewhere (stream copy) or an image sequence + sideband.json "
                                    "-> .mkv geometry video")
    mx.add_argument("input", help="a video file, or a folder or glob of the frames gvb frames wrote")
    mx.add_argument("--sideband", required=True, help="the sideband.json gvb frames wrote")
    mx.add_argument("-o", "--output", required=True, help="output .mkv")
    mx.add_argument("--force", action="store_true", help="overwrite an existing output")
    limit_args(mx)
    mx.set_defaults(run=cmd_mux)

    vw = add_parser("view", help=".mkv geometry video -> one self-contained HTML page that plays it (WebGL2)")
    vw.add_argument("input")
    vw.add_argument("-o", "--output", required=True, help="output .html")
    vw.add_argument("--level", type=int, default=None,
                    help="level of detail L (default: the finest whose page stays under 40 MB)")
    vw.add_argument("--frames", help="A:B[:STEP] (B exclusive): only these frames")
    vw.add_argument("--force", action="store_true", help="overwrite an existing output")
    limit_args(vw)
    vw.set_defaults(run=cmd_view)

    pr = add_parser("presets", help="list the codec presets")
    pr.set_defaults(run=cmd_presets)

    inf = add_parser("info", help="describe a .mkv geometry video")
    inf.add_argument("input", nargs="?")
    inf.add_argument("--json", action="store_true", help="machine-readable output")
    inf.add_argument("--versions", action="store_true",
                     help="print the versions of gvb, Python and the libraries that make the bytes (both ffmpeg builds)")
    limit_args(inf)
    inf.set_defaults(run=cmd_info)

    de = add_parser("demo", help="pack and unpack a procedural sample, print size and error")
    de.add_argument("-o", "--output", default="gvb-demo", help="folder for the demo files (default gvb-demo)")
    de.add_argument("--size", type=int, default=None, help="image side (default: chosen, as pack does)")
    de.add_argument("--bpv", type=float, default=4.0, help="bits per vertex of the lossy file (default 4)")
    de.add_argument("-q", "--quiet", action="store_true")
    de.set_defaults(run=cmd_demo)

    cp = add_parser("compare", help="pack with many presets and rates on one chart, measure, report in HTML")
    input_args(cp)
    cp.set_defaults(size=None)  # 257, or 65 with --quick
    cp.add_argument("-o", "--output", required=True, help="output folder: report.html, results.json, results.csv")
    cp.add_argument("-p", "--presets", help="comma-separated preset names or .toml files; all = every preset "
                                            "(default: every lossy preset and ffv1-lossless)")
    cp.add_argument("--bpv", help="comma-separated target bits per vertex (default 1,2,4,8)")
    cp.add_argument("--frames", help="only the input's frames A:B[:STEP] (Python slice rules)")
    cp.add_argument("--gop", type=int, help="I-frame every N frames in every preset (default: each preset's own)")
    cp.add_argument("--segment", type=int, metavar="W",
                    help="at most W frames a temporal segment in the presets with a temporal transform and wavelet-auto")
    cp.add_argument("--eval-frames", type=int, help="measure the error on N evenly spaced frames (default 8)")
    cp.add_argument("--jobs", type=int, default=1,
                    help="run N jobs side by side on a local Dask cluster of N processes (the batch extra; default 1)")
    cp.add_argument("--draco-qbits", help="Draco position bits, comma-separated (default 6,8,10,12,14)")
    cp.add_argument("--no-baselines", action="store_true", help="skip PCA, Draco, raw and uncoded baselines")
    cp.add_argument("--keep-files", action="store_true", help="keep the packed .mkv files in OUTPUT/files")
    cp.add_argument("--force", action="store_true", help="overwrite an earlier report in OUTPUT")
    cp.add_argument("--quick", action="store_true",
                    help="a small report: wavelet and x265-crf at 2 and 8 bpv, size 65, the first 16 frames, "
                         "4 evaluated frames, Draco at 6, 8 and 10 bits (options given explicitly win)")
    cp.set_defaults(run=cmd_compare)
    return p


class Terminated(BaseException):
    """SIGTERM, raised in the main thread like KeyboardInterrupt, so that atomic outputs clean up
    and ffmpeg children are stopped before gvb exits."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextmanager
def _sigterm_raises():
    """Within the block (main thread only), SIGTERM raises Terminated."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if old is None else old)


def _limits(args):
    """The sideband limits of --max-image-size / --max-frames in effect for the command."""
    from .container.limits import Limits, limits_in_effect

    if not hasattr(args, "max_image_size"):
        return limits_in_effect(None)
    return limits_in_effect(Limits(max_image_size=args.max_image_size, max_frames=args.max_frames))


def main(argv: list[str] | None = None) -> int:
    """Run one gvb command; its exit status. argv None: the process's command line (the console
    script), and a successful pack or unpack then ends the process itself (_exit_now)."""
    console = argv is None
    argv = _frames_attached(sys.argv[1:] if console else list(argv))
    named = next((a for a in argv if not a.startswith("-")), None)  # the subcommand (gvb's own options take no value)
    args = build_parser(named).parse_args(argv)
    args.argv = argv  # for reports that record their command line
    code = _run(args)
    if console and code == 0 and args.run in (cmd_pack, cmd_unpack):
        _exit_now(code)
    return code


def _frames_attached(argv: list[str]) -> list[str]:
    """argv with a --frames value that starts with "-" (from the end, Python's way: --frames -10:)
    attached as --frames=-10:, which argparse would otherwise take for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--frames" and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1][1:2] in "0123456789:":
            out.append(f"--frames={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _exit_now(code: int) -> None:
    """End the process with ``code`` now, without the interpreter's teardown (30-40 ms after an
    unpack, 0.1 s after a pack of scipy's modules: every module and array freed one by one), when
    nothing is left to do: the outputs are renamed into place (and pack's temporaries removed),
    ffmpeg is stopped, the forked children are reaped and no other thread runs (else it returns,
    and the process exits as usual). stdout and stderr are flushed first."""
    if threading.active_count() != 1:
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed or broken stream: the usual exit reports it
        return
    os._exit(code)


def _run(args) -> int:
    try:
        with _sigterm_raises(), _limits(args):
            return args.run(args)
    except GvbError as err:
        print(f"gvb: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gvb: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("gvb: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except BrokenPipeError:  # output piped into head and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
