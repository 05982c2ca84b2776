"""The runs of a comparison: pack + unpack + measure one preset at one rate, or one baseline; side by
side on a local Dask cluster (the engine of `gvb batch`).

Every job catches its own failure: a codec that errors becomes a Run with status "failed" and
its message, and the other jobs go on.
"""

from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..animation import Animation
from ..gim.atlas import Atlas
from ..container.sideband import encoded_size
from ..metrics import kg_error
from ..presets import load_preset
from ..repair import DEFAULT_TOLERANCE
from .measure import frame_errors, summarize

Progress = Callable[[int, int], None]
UNCODED = "uncoded 16-bit geometry video"


@dataclass
class Run:
    """One point of the comparison: a geometry video (kind "video") or a baseline (kind "baseline").

    family: the curve it belongs to (preset name or baseline name); bpv = bytes x 8 / (V x T);
    encode_s: wall seconds of the final coding pass (video: container included, rate search not)
    or of all frames (baselines); search_s: the rate search's extra passes; decode_s: unpack of all
    frames (the better of two); errors: lists psnr (dB), rms_pct, hausdorff_pct (% of the diagonal),
    one per frames entry; kg: Karni & Gotsman's error on the input's own vertices (baselines that
    keep them, and geometry videos read back at each vertex's place).
    """

    name: str
    family: str
    kind: str
    codec: str = ""
    lossless: bool = False
    target_bpv: float | None = None
    params: dict = field(default_factory=dict)
    status: str = "ok"
    error: str | None = None
    bytes: int | None = None
    bpv: float | None = None
    sideband_bytes: int | None = None
    frame_types: str = ""
    encode_s: float | None = None
    search_s: float | None = None
    decode_s: float | None = None
    n_frames: int = 0
    frames: list[int] = field(default_factory=list)
    errors: dict = field(default_factory=dict)
    kg: float | None = None  # KG error (%) on the input's connectivity, evaluated frames; None: not available
    file: str | None = None
    hidden: bool = False  # packed only to derive a baseline from, not listed

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def summary(self) -> dict:
        """psnr_mean, psnr_worst, worst_frame, rms/hausdorff mean and worst, encode/decode frames/s."""
        if not self.ok:
            return {}

        def per_second(seconds: float | None) -> float | None:
            return self.n_frames / seconds if seconds else None

        return {**summarize(self.frames, self.errors), "encode_fps": per_second(self.encode_s),
                "decode_fps": per_second(self.decode_s)}

    def to_dict(self) -> dict:
        out = asdict(self)
        del out["hidden"]
        return {**out, **self.summary()}


@dataclass(frozen=True)
class Job:
    """kind "video" (preset at target_bpv, None = once at the preset's own setting), "pca" (careful),
    "pca-naive", "draco" or "raw"."""

    kind: str
    preset: str = ""
    target_bpv: float | None = None
    hidden: bool = False


@dataclass
class Context:
    """What every job needs; sent once to each worker process."""

    anim: Animation
    chart: Atlas
    size: int
    frames: list[int]
    workdir: Path
    gop: int | None = None
    bpvs: tuple[float, ...] = ()
    draco_qbits: tuple[int, ...] = ()
    vertex_map: np.ndarray | None = None  # welded vertex of each input vertex (repair.prepare); None: identity
    weld_tolerance: float | None = DEFAULT_TOLERANCE  # every pack welds as the chart's mesh was (None: no weld)
    segment: int | None = None  # --segment for the presets with a temporal transform (and wavelet-auto's)


def job_name(job: Job) -> str:
    if job.kind != "video":
        return job.kind
    name = load_preset(job.preset)["name"]
    return name if job.target_bpv is None else f"{name} @ {job.target_bpv:g} bpv"


def video_params(sideband) -> dict:
    """A geometry video's settings for the report: its codec options, with a temporal transform
    the components of each segment ("k") and the segments' first frames, and for wavelet-auto
    the preset and size it chose ("chose")."""
    t, auto = sideband.temporal, sideband.codec.auto
    extra = {} if t is None else {"k": list(t.components), "segments": list(t.segments),
                                  **({"modes": list(t.modes)} if t.modes else {})}
    if auto:  # what a mode-choosing preset (wavelet-auto) chose
        extra["chose"] = f"{auto['chose']} {auto['size']}"
    return {**sideband.codec.options, **extra}


def video_run(ctx: Context, job: Job) -> Run:
    """Pack anim with job.preset on the shared chart (at job.target_bpv), unpack it and measure."""
    from ..pipeline import pack, unpack

    settings = load_preset(job.preset)
    path = ctx.workdir / (re.sub(r"[^A-Za-z0-9.-]+", "_", job_name(job)) + ".mkv")
    overrides = {k: v for k, v in (("bpv", job.target_bpv), ("gop", ctx.gop)) if v is not None}
    if ctx.segment is not None and ("temporal" in settings or "auto" in settings):
        overrides["segment"] = ctx.segment
    # a mode-choosing preset (wavelet-auto) also chooses the size, starting from the shared chart's
    result = pack(ctx.anim, path, preset=job.preset, size=None if "auto" in settings else ctx.size,
                  chart=ctx.chart, overrides=overrides,
                  weld_tolerance=ctx.weld_tolerance)
    t0 = time.perf_counter()  # the first may pay for imports and cold caches: the better of two passes
    decoded = unpack(path)
    decode_s = time.perf_counter() - t0
    errors = frame_errors(ctx.anim, ctx.frames, ((decoded.positions[t], decoded.faces) for t in ctx.frames))
    del decoded  # one decoded sequence in memory at a time
    kg, seconds = original_connectivity_kg(ctx, path)
    decode_s = min(decode_s, seconds)
    return Run(name=job_name(job), family=settings["name"], kind="video", codec=settings["codec"],
               lossless=bool(settings.get("lossless")), target_bpv=job.target_bpv,
               params=video_params(result.sideband), bytes=result.bytes, bpv=result.bpv,
               sideband_bytes=encoded_size(result.sideband), frame_types=result.sideband.frame_types,
               encode_s=result.seconds["encode"], search_s=result.seconds["rate_search"], decode_s=decode_s,
               n_frames=ctx.anim.n_frames, frames=ctx.frames, errors=errors, kg=kg, file=str(path), hidden=job.hidden)


def original_connectivity_kg(ctx: Context, path: Path) -> tuple[float, float]:
    """(KG error in % on the evaluated frames, seconds to decode every frame) of a packed file read
    back on the input's own connectivity: each vertex sampled at its place in the decoded image,
    as `gvb unpack --original-connectivity` does (the places come from the chart here, so the
    file need not store them)."""
    from ..gim.atlas import atlas_vertex_places
    from ..gim.original import sample
    from ..pipeline import iter_unpack

    n = sum(len(c.vertices) for c in ctx.chart.charts)
    places = atlas_vertex_places(ctx.chart, n)
    if ctx.vertex_map is not None:
        places = places[np.maximum(ctx.vertex_map, 0)]
    want = set(ctx.frames)
    t0 = time.perf_counter()
    read = {t: sample(image, places) for t, _, image in iter_unpack(path).items if t in want}
    seconds = time.perf_counter() - t0
    return kg_error(ctx.anim.positions[ctx.frames], np.stack([read[t] for t in ctx.frames])), seconds


def baseline_runs(ctx: Context, job: Job) -> list[Run]:
    """The runs of one baseline (compare/baselines.py), measured on the same frames as the videos."""
    from . import baselines

    if job.kind == "pca":
        found = baselines.careful_pca_runs(ctx.anim, list(ctx.bpvs), ctx.frames)
    elif job.kind == "pca-naive":
        found = baselines.pca_runs(ctx.anim, list(ctx.bpvs), ctx.frames)
    elif job.kind == "draco":
        found = baselines.draco_runs(ctx.anim, list(ctx.draco_qbits), ctx.frames)
    else:
        found = [baselines.raw_run(ctx.anim, ctx.frames)]
    return [Run(name=baseline_name(b.name, b.params), family=b.name,
                kind="baseline", codec=b.name, lossless=b.name == "raw float32", target_bpv=b.params.get("target_bpv"),
                params={k: v for k, v in b.params.items() if k != "target_bpv"}, bytes=int(b.bytes),
                bpv=float(b.bpv), encode_s=b.encode_s, decode_s=b.decode_s, n_frames=ctx.anim.n_frames,
                frames=ctx.frames, errors=frame_errors(ctx.anim, ctx.frames, b.meshes),
                kg=baseline_kg(ctx, b.meshes)) for b in found]


def baseline_kg(ctx: Context, meshes: list[tuple[np.ndarray, np.ndarray]]) -> float | None:
    """KG error (%) of a baseline that keeps the input's vertices and faces (PCA, raw); None for one
    that reorders them (Draco)."""
    if any(len(v) != ctx.anim.n_vertices or not np.array_equal(f, ctx.anim.faces) for v, f in meshes):
        return None
    return kg_error(ctx.anim.positions[ctx.frames], np.stack([v for v, _ in meshes]))


def baseline_name(name: str, params: dict) -> str:
    """"pca @ 2 bpv (k=1)", "draco qbits=10": the target rate if any, and the first setting."""
    first = ", ".join(f"{k}={v}" for k, v in list(params.items())[:1] if k != "target_bpv")
    if params.get("target_bpv") is not None:
        return f"{name} @ {params['target_bpv']:g} bpv" + (f" ({first})" if first else "")
    return f"{name} {first}".strip()


def uncoded_run(ffv1: Run, size: int, n_vertices: int) -> Run:
    """The upper reference: 16-bit samples stored as they are (T N^2 3 x 2 bytes + the sideband).

    Its error is the lossless FFV1 decode's (bit-exact); it has no coding speed.
    """
    out = replace(ffv1, name=UNCODED, family=UNCODED, kind="baseline", codec="none", target_bpv=None,
                  params={"bits": 16, "size": size}, frame_types="", encode_s=None, search_s=None, decode_s=None,
                  file=None, hidden=False)
    if ffv1.ok:
        out.bytes = ffv1.n_frames * size * size * 3 * 2 + ffv1.sideband_bytes
        out.bpv = out.bytes * 8 / (n_vertices * ffv1.n_frames)
    return out


def run_job(ctx: Context, job: Job) -> list[Run]:
    """The job's runs; a failure of any kind becomes one failed Run with the error message."""
    try:
        return [video_run(ctx, job)] if job.kind == "video" else baseline_runs(ctx, job)
    except Exception as err:  # noqa: BLE001 - a failing codec is a result to report, not a crash
        message = str(err) or type(err).__name__
        where = getattr(err, "path", None)
        if where and where.startswith(str(ctx.workdir)) and message.startswith(f"{where}: "):
            message = message[len(where) + 2:]  # a temporary file means nothing to the reader
        return [failed_run(ctx, job, message)]


def failed_run(ctx: Context, job: Job, message: str) -> Run:
    video = job.kind == "video"
    return Run(name=job_name(job), family=load_preset(job.preset)["name"] if video else job.kind,
               kind="video" if video else "baseline", target_bpv=job.target_bpv, status="failed", error=message,
               n_frames=ctx.anim.n_frames, hidden=job.hidden)


def outcome(run: Run) -> str:
    """One line on a finished run: its rate and mean PSNR, or why it failed."""
    name = f"{run.name} (for the uncoded baseline)" if run.hidden else run.name
    if not run.ok:
        return f"{name}: failed: {run.error}"
    return f"{name}: {run.bpv:.3f} bpv, mean PSNR {run.summary()['psnr_mean']:.2f} dB"


def execute(ctx: Context, jobs: list[Job], workers: int = 1, progress: Progress | None = None,
            say: Callable[[str], None] | None = None) -> list[Run]:
    """Every job's runs, in job order; workers > 1 runs them side by side on a local Dask cluster of
    that many processes (the batch extra), ctx sent once to each. progress(done, total) after each
    job; say(line) for each finished run."""
    tick = progress or (lambda done, total: None)
    say = say or (lambda msg: None)
    results: list[list[Run]] = [[] for _ in jobs]

    def finished(k: int, done: int) -> None:
        tick(done, len(jobs))
        for run in results[k]:
            say(f"[{done}/{len(jobs)}] {outcome(run)}")

    if workers <= 1:
        for k, job in enumerate(jobs):
            results[k] = run_job(ctx, job)
            finished(k, k + 1)
    else:
        from ..extras import require

        require("batch", "gvb compare --jobs")
        from distributed import as_completed

        from ..batch import dask_client

        with dask_client(workers) as client:
            shared = client.scatter(ctx, broadcast=True)
            futures = {client.submit(run_job, shared, job, pure=False): k for k, job in enumerate(jobs)}
            for done, future in enumerate(as_completed(futures), 1):
                k = futures[future]
                try:
                    results[k] = future.result()
                except Exception as err:  # noqa: BLE001 - e.g. a worker killed by a crashing codec
                    results[k] = [failed_run(ctx, jobs[k], f"the worker process failed: {err}")]
                finished(k, done)
    return [run for runs in results for run in runs]
