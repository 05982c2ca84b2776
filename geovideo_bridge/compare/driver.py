"""gvb compare: one chart, every preset at every rate plus the baselines, measured on the same frames.

Writes DIR/report.html (one self-contained page), DIR/results.json (every figure, the machine,
package versions and the command line) and DIR/results.csv (one line per run).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from ..animation import Animation
from ..chart.chart import ChartOptions
from ..chart.grid import chart_grid
from ..coding import get_codec
from ..errors import GvbError
from ..gim.atlas import Atlas, build_atlas
from ..pipeline import parse_frames, prepare_input, selected_rate
from ..pipeline.pack import chart_summary
from ..presets import load_preset, preset_names
from ..repair import DEFAULT_TOLERANCE
from . import pictures, plots
from .claims import all_claims
from .measure import eval_frames
from .report import html, write_report
from .runs import Context, Job, Run, execute, uncoded_run
from .results import NULL_MEANS, machine, versions, write_csv, write_json

REFERENCE = "ffv1-lossless"  # the lossless preset of the default list; its decode is the uncoded video's
QUICK = {"presets": ("wavelet", "x265-crf"), "bpvs": (2.0, 8.0), "size": 65, "eval_frames": 4,
         "draco_qbits": (6, 8, 10), "frames": ":16"}


@dataclass(frozen=True)
class CompareOptions:
    """What to compare. presets: () = every lossy preset and ffv1-lossless, ("all",) = every preset;
    names or .toml paths otherwise. frames: "A:B[:STEP]" of the input (None: all). Lossless presets
    and those without a quality knob are packed once, the others at each of bpvs. draco_qbits:
    Draco's position quantization bits, two runs each. picture_backend: "pyvista", "matplotlib" or
    None (pyvista where OpenGL works). keep_files: keep the .mkv files in DIR/files.
    weld_tolerance: the chart's mesh and every run weld at it, as gvb pack (None: no weld)."""

    presets: tuple[str, ...] = ()
    bpvs: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)
    size: int = 257
    levels: int | None = None
    chart: ChartOptions = field(default_factory=ChartOptions)
    frames: str | None = None
    eval_frames: int = 8
    gop: int | None = None
    segment: int | None = None
    jobs: int = 1
    baselines: bool = True
    draco_qbits: tuple[int, ...] = (6, 8, 10, 12, 14)
    keep_files: bool = False
    picture_backend: str | None = None
    weld_tolerance: float | None = DEFAULT_TOLERANCE


def resolve_presets(names: tuple[str, ...]) -> list[str]:
    """The preset list to run; GvbError for an unknown name."""
    if names == ("all",):
        return preset_names()
    if not names:
        lossy = [n for n in preset_names() if not load_preset(n).get("lossless")]
        return lossy + [REFERENCE]
    for n in names:
        load_preset(n)
    return list(dict.fromkeys(names))


def rate_controlled(preset: str) -> bool:
    """Whether the preset is lossy with a quality knob that --bpv can search."""
    settings = load_preset(preset)
    return not settings.get("lossless") and get_codec(settings["codec"]).quality is not None


def plan_jobs(presets: list[str], opts: CompareOptions) -> list[Job]:
    """Each preset at each rate (once where it has no rate), then the baselines."""
    jobs = [Job("video", p, b) for p in presets for b in (opts.bpvs if rate_controlled(p) else (None,))]
    if opts.baselines:
        if REFERENCE not in presets:
            jobs.append(Job("video", REFERENCE, hidden=True))
        jobs += [Job("pca"), Job("pca-naive"), Job("draco"), Job("raw")]
    return jobs


def animation_frames(anim: Animation, spec: str | None) -> Animation:
    """anim with the frames "A:B[:STEP]" (Python slice rules; the frame rate divided by STEP)."""
    if spec is None:
        return anim
    pick = parse_frames(spec, anim.n_frames, anim.source)
    names = tuple(anim.frame_names[t] for t in pick) if anim.frame_names else ()
    return replace(anim, positions=anim.positions[pick], frame_names=names, fps=selected_rate(pick, anim.fps))


def check(opts: CompareOptions) -> None:
    if not opts.bpvs or any(b <= 0 for b in opts.bpvs):
        raise GvbError("--bpv needs one or more rates above 0")
    if opts.eval_frames < 1:
        raise GvbError("--eval-frames must be at least 1")
    if opts.jobs < 1:
        raise GvbError("--jobs must be at least 1")
    if opts.gop is not None and opts.gop < 1:
        raise GvbError("--gop must be at least 1")
    if opts.segment is not None and opts.segment < 1:
        raise GvbError("--segment must be at least 1")
    if opts.baselines and not opts.draco_qbits:
        raise GvbError("--draco-qbits needs one or more bit counts")


def guarded(make: Callable[[], bytes | None], failures: dict, key: str) -> bytes | None:
    """make()'s picture; a failure is noted under key and the report goes on without it."""
    try:
        return make()
    except Exception as err:  # noqa: BLE001 - a picture must not cost the measured figures
        failures[key] = str(err) or type(err).__name__
        return None


def figures(anim: Animation, runs: list[Run], opts: CompareOptions, frames: list[int], say) -> tuple[dict, dict]:
    """({name: PNG bytes or None}, {name: error message}) for the charts and pictures of the report."""
    rate = sorted(opts.bpvs)[len(opts.bpvs) // 2]
    failures: dict[str, str] = {}
    out = {"rd": guarded(lambda: plots.rd_chart(runs), failures, "rd"),
           "frames": guarded(lambda: plots.frames_chart(runs, rate), failures, "frames"),
           "speed": guarded(lambda: plots.speed_chart(runs, rate), failures, "speed")}
    shown = pictures.pictured_runs(runs, rate)
    worst = shown[0].summary()["worst_frame"] if shown else frames[0]
    say("rendering pictures")
    out["renders"] = guarded(lambda: pictures.renders(anim, shown, pictures.shown_frames(frames, worst),
                                                      opts.picture_backend), failures, "renders")
    residual = pictures.residual_run(runs, shown)
    out["residual"] = guarded(lambda: residual and pictures.residual_images(residual), failures, "residual")
    captions = {"renders": [r.name for r in shown], "render_frames": pictures.shown_frames(frames, worst),
                "residual": residual.name if residual else None, "rate": rate}
    return out, {"failed": failures, **captions}


def keep_files(runs: list[Run], out_dir: Path) -> None:
    """Move the packed files into out_dir/files and point the runs at them (paths relative to out_dir)."""
    folder = out_dir / "files"
    folder.mkdir(exist_ok=True)
    for r in runs:
        if r.file:
            shutil.move(r.file, folder / Path(r.file).name)
            r.file = f"files/{Path(r.file).name}"


def document(anim: Animation, opts: CompareOptions, presets: list[str], frames: list[int], atlas: Atlas,
             chart_info: dict, chart_s: float, runs: list[Run], pictured: dict, command: str) -> dict:
    """results.json: the input, settings, chart, every run, the claims, the machine and the command line."""
    return {
        "tool": "gvb compare",
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command,
        "machine": machine(),
        "versions": versions(),
        "input": {"source": anim.source, "frames": anim.n_frames, "vertices": anim.n_vertices,
                  "faces": anim.n_faces, "fps": anim.fps, "frame_range": opts.frames},
        "settings": {**asdict(opts), "presets": presets, "eval_frames": frames},
        "chart": {"seconds": chart_s, "info": chart_info,
                  **{f"{k}_s": sum(c.chart.seconds.get(k, 0.0) for c in atlas.charts) for k in ("cut", "param")}},
        "runs": [r.to_dict() for r in runs],
        "claims": all_claims(runs),
        "pictures": pictured,
        "notes": {"null": NULL_MEANS,
                  "bpv": "all bytes of the file (container and sideband included) x 8 / (vertices x frames)",
                  "encode_fps": "frames / seconds of the final coding pass (video) or of all frames (baselines)",
                  "decode_fps": "frames / seconds to unpack (or decode) all frames (the better of two)",
                  "errors": "symmetric surface distance to the original frame (pymeshlab both ways), in % of "
                            "the frame's bounding-box diagonal; PSNR = 20 log10(diagonal / RMS)",
                  "kg": "Karni & Gotsman: 100 ||A - A'|| / ||A - E(A)|| (Frobenius, E(A): each frame's centroid) "
                        "over the evaluated frames, on the input's own vertices: geometry videos read back at "
                        "each vertex's place in the image (as unpack --original-connectivity), both PCAs and raw "
                        "as decoded; none for Draco, which reorders vertices and faces"},
    }


def compare(anim: Animation, out_dir, opts: CompareOptions = CompareOptions(), command: str = "",
            say: Callable[[str], None] | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the comparison and write out_dir/report.html, results.json and results.csv; returns the JSON document."""
    say = say or (lambda msg: None)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise GvbError("exists and is not a folder", out_dir)
    if not out_dir.parent.is_dir():
        raise GvbError("the folder it would go in does not exist", out_dir.parent)
    check(opts)
    presets = resolve_presets(opts.presets)
    anim = animation_frames(anim, opts.frames)
    frames = eval_frames(anim.n_frames, opts.eval_frames)
    chart_grid(opts.size, opts.levels)
    prep = prepare_input(anim, opts.weld_tolerance, say)  # welded as every run's pack welds
    say(f"charting {prep.anim.n_vertices} vertices, {anim.n_frames} frames onto {opts.size}x{opts.size}")
    t0 = time.perf_counter()
    atlas = build_atlas(prep.anim, prep.parts.labels, opts.size, opts.chart, opts.levels, progress=say)
    chart_s = time.perf_counter() - t0
    chart_info = chart_summary(atlas, prep.anim)
    jobs = plan_jobs(presets, opts)
    say(f"{len(jobs)} jobs: {len(presets)} presets at {len(opts.bpvs)} rates"
        + (", baselines" if opts.baselines else "") + f"; error measured on frames {frames}")
    created = not out_dir.exists()
    out_dir.mkdir(exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".gvb-compare-", dir=out_dir))
    try:
        ctx = Context(anim, atlas, opts.size, frames, work, opts.gop, tuple(opts.bpvs), tuple(opts.draco_qbits),
                      prep.vertex_map, opts.weld_tolerance, opts.segment)
        runs = execute(ctx, jobs, opts.jobs, progress, say)
        if opts.baselines:
            runs.append(uncoded_run(next(r for r in runs if r.family == REFERENCE), opts.size, anim.n_vertices))
        runs = [r for r in runs if not r.hidden]
        pngs, pictured = figures(anim, runs, opts, frames, say)
        if opts.keep_files:
            keep_files(runs, out_dir)
        else:
            for r in runs:
                r.file = None  # the work folder goes
        doc = document(anim, opts, presets, frames, atlas, chart_info, chart_s, runs, pictured, command)
        page = html(doc, runs, pngs)
        write_json(out_dir / "results.json", doc)
        write_csv(out_dir / "results.csv", runs)
        write_report(out_dir / "report.html", page)
    except BaseException:
        if created:  # nothing half-done is left behind
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return doc
