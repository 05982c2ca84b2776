"""`gvb batch`: pack many inputs on a Dask cluster, one chart per connectivity, and DIR/summary.csv.

Paths go to the workers, not arrays: each task reads its own input and writes its own output
(atomically, as `gvb pack` does). Per input, a survey task reads it and keys its connectivity
(faces, vertex count, chart options, size, levels); the first input of each key in input order
gets a chart task that builds the chart from its frames and saves it in DIR/.charts/KEY.npz; the
pack tasks of every input with that key depend on it and load it. On a local cluster the first
input's survey and chart run in the client instead, while the cluster starts (seconds of worker
processes importing Dask, which would otherwise come before the batch's longest serial step). So each output is the file that
`gvb pack INPUT --chart DIR/.charts/KEY.npz` (same options) writes. Every task catches its own
failure: a bad input becomes a "failed" row with its one-line message, and the others go on.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import multiprocessing
import os
import re
import threading
import time
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator

from .atomic import AtomicOutput, refuse_overwrite
from .chart.chart import ChartOptions
from .errors import GvbError
from .repair import DEFAULT_TOLERANCE

SUMMARY = "summary.csv"
CHARTS = ".charts"
COLUMNS = ("name", "frames", "bytes", "bpv", "seconds", "status", "message", "chart")
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class BatchOptions:
    """What every input is read and packed with, as `gvb pack` takes it.

    base / fps / animation: the reader's (formats.load_animation); preset, size, levels,
    chart_options, overrides (gop, bframes, iframes_only, bpv, quality), keep_connectivity and
    sidecar, weld_tolerance: pack's. chart: one saved chart for every input (None: one per
    connectivity; an input of several parts gets its own atlas instead).
    """

    preset: str = "ffv1-lossless"
    size: int | None = None
    levels: int | None = None
    chart_options: ChartOptions = field(default_factory=ChartOptions)
    overrides: dict = field(default_factory=dict)
    keep_connectivity: bool | None = None  # None: pack's default (kept for inputs with UVs)
    sidecar: bool = False
    chart: str | None = None
    base: str | None = None
    fps: float | None = None
    animation: str | None = None
    weld_tolerance: float | None = DEFAULT_TOLERANCE


@dataclass
class Row:
    """One line of summary.csv: an input's output name, frames, file bytes, bits per vertex,
    seconds (read + pack on its worker), status ("ok" or "failed"), message (why it failed; for an
    ok one, that it missed its --bpv: rate_missed) and its chart file."""

    name: str
    frames: int | None = None
    bytes: int | None = None
    bpv: float | None = None
    seconds: float | None = None
    status: str = "ok"
    message: str = ""
    chart: str = ""

    def csv(self) -> list[str]:
        shown = {"bpv": "{:.4f}", "seconds": "{:.2f}"}
        values = asdict(self)
        return ["" if values[c] is None else shown.get(c, "{}").format(values[c]) for c in COLUMNS]

    def line(self) -> str:
        """One line on a finished input for the terminal."""
        if self.status != "ok":
            return f"{self.name}: failed: {self.message}"
        return (f"{self.name}: {self.frames} frames, {self.bytes} bytes, {self.bpv:.3f} bpv, {self.seconds:.1f} s"
                + (f" ({self.message})" if self.message else ""))


@dataclass(frozen=True)
class Outcome:
    """What a task returns: its value, or the one-line message of its failure."""

    value: Any = None
    message: str | None = None


def one_line(err: BaseException) -> str:
    """A failure as one line: a GvbError's own message (it names the file), else the type and text."""
    text = str(err) if isinstance(err, GvbError) else f"{type(err).__name__}: {err}"
    return (text.strip().splitlines() or [type(err).__name__])[0]


def guarded(fn: Callable, *args) -> Outcome:
    """Run fn(*args) on a worker; any exception becomes a failed Outcome (nothing crosses as a traceback)."""
    try:
        return Outcome(fn(*args))
    except Exception as err:  # noqa: BLE001 - one bad input is a row of the summary, not a crash
        return Outcome(message=one_line(err))


def output_name(path: str) -> str:
    """The name of an input's output: its stem ('walk.npz' -> 'walk'), a folder's name, or for a
    glob its stem without wildcards ('frames/walk_*.obj' -> 'walk'; 'frames/*.obj' -> 'frames')."""
    p = Path(path)
    stem = re.sub(r"[*?\[\]]", "", p.name if p.is_dir() else p.stem).strip("._- ")
    return stem or p.parent.resolve().name


def output_paths(inputs: list[str], out_dir: Path, force: bool, sidecar: bool) -> list[Path]:
    """DIR/NAME.mkv for each input; GvbError when two inputs would write the same file or (without
    force) an output (or sidecar, or the summary) exists."""
    from .pipeline import sidecar_path

    taken: dict[str, str] = {}
    outs = []
    for path in inputs:
        out = out_dir / f"{output_name(path)}.mkv"
        if out.name.casefold() in taken:
            raise GvbError(f"{taken[out.name.casefold()]} and {path} would both be written to {out}; rename "
                           "one or pack them in separate batches")
        taken[out.name.casefold()] = path
        outs.append(out)
    for out in outs:
        refuse_overwrite(out, force)
        if sidecar:
            refuse_overwrite(sidecar_path(out), force)
    refuse_overwrite(out_dir / SUMMARY, force)
    return outs


# ----- the tasks (run on the workers) -----

def read(path: str, opts: BatchOptions):
    from .formats import load_animation

    return load_animation(path, base=opts.base, fps=opts.fps, animation=opts.animation)


def chart_key(anim, opts: BatchOptions) -> str:
    """16 hex digits naming what a chart depends on besides the frames: the connectivity (faces,
    vertex count), the chart options, the image size and the levels of detail."""
    from .chart.io import fingerprint

    mesh = fingerprint(anim)
    doc = {"vertices": mesh["vertices"], "faces_sha256": mesh["faces_sha256"], "size": opts.size,
           "levels": opts.levels, "chart": asdict(opts.chart_options), "weld": opts.weld_tolerance}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def survey(path: str, opts: BatchOptions) -> str:
    """The chart key of one input (read on the worker)."""
    return chart_key(read(path, opts), opts)


def make_chart(path: str, opts: BatchOptions, chart_path: str, anim=None) -> str:
    """Build the chart from the input's welded frames as `gvb pack` does and save it; returns
    chart_path, or "" for an input of several parts (each of its kind is charted by pack itself).
    anim: the input already read (None: read it)."""
    from .chart.chart import build_chart
    from .chart.grid import chart_grid
    from .chart.io import save_chart
    from .pipeline import image_size, prepare_input

    prep = prepare_input(read(path, opts) if anim is None else anim, opts.weld_tolerance, lambda msg: None)
    if prep.parts.count > 1:
        return ""
    size = image_size(prep, opts.size, lambda msg: None)
    # as pack: default levels may give way to fewer when the cut has many segments; explicit ones may not
    chart = build_chart(prep.anim, chart_grid(size, opts.levels), opts.chart_options,
                        max_grid=size - 1 if opts.levels is None else None)
    save_chart(chart, prep.anim, chart_path, weld=opts.weld_tolerance)
    return chart_path


def survey_and_chart(path: str, opts: BatchOptions, charts_dir: Path) -> tuple[str, Outcome]:
    """(chart key, the guarded make_chart) of one input, read once: what the client computes for
    the first input while a local cluster starts (its chart is the batch's critical path)."""
    anim = read(path, opts)
    key = chart_key(anim, opts)
    charts_dir.mkdir(exist_ok=True)
    return key, guarded(make_chart, path, opts, str(charts_dir / f"{key}.npz"), anim)


def pack_input(path: str, opts: BatchOptions, chart: Outcome, out: str) -> Row:
    """Read one input and pack it on the saved chart (chart.value: its path; "": its own atlas) into out."""
    from .pipeline import pack

    if chart.message is not None:
        raise GvbError(f"the chart failed: {chart.message}")
    t0 = time.perf_counter()
    anim = read(path, opts)
    result = pack(anim, out, preset=opts.preset, size=opts.size, chart=chart.value or None,
                  chart_options=opts.chart_options, levels=opts.levels, sidecar=opts.sidecar,
                  overrides=opts.overrides, keep_connectivity=opts.keep_connectivity,
                  weld_tolerance=opts.weld_tolerance)
    return Row(name=Path(out).stem, frames=anim.n_frames, bytes=result.bytes, bpv=result.bpv,
               seconds=time.perf_counter() - t0, chart="" if chart.value else "(own atlas)",
               message=rate_missed(result.bpv, opts.overrides.get("bpv")))


def rate_missed(bpv: float, target: float | None) -> str:
    """The summary's word on a file that missed its --bpv target by more than the rate search
    promises (pipeline/rate.py PROMISE: its preset cannot code the input so small or so large, for
    the sideband, a kept mesh or the knob's end), else ""."""
    from .pipeline.rate import PROMISE

    if target is None or abs(bpv / target - 1) <= PROMISE:
        return ""
    return f"{100 * (bpv / target - 1):+.0f}% off --bpv {target:g}: the closest this preset gets"


# ----- the client side -----

def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@contextmanager
def dask_client(workers: int, scheduler: str | None = None) -> Iterator:
    """A distributed.Client: of the cluster at `scheduler`, else of a LocalCluster of `workers`
    processes with one thread each (numpy, the codecs and the GIL never share a process)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as err:
            raise GvbError(f"cannot reach the Dask scheduler at {scheduler} ({one_line(err)})") from None
        with client:
            yield client
        return
    # Dask's workers trim malloc's heap at every free of more than 64 KiB: gvb frees and reallocates
    # frame-sized arrays all the time, and spent as long in the kernel as in numpy with it.
    # The worker processes fork from one server process that imported Dask and gvb's pack stack
    # once, instead of each starting a fresh interpreter that imports them again (spawn)
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                          "distributed.worker.multiprocessing-method": method}):
        if method == "forkserver":
            from distributed.utils import get_mp_context

            get_mp_context().set_forkserver_preload(["distributed", "geovideo_bridge.batch",
                                                     "geovideo_bridge.pipeline.pack"])
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client


def result_of(future) -> Outcome:
    """A finished task's Outcome; a worker that died (or any error in Dask itself) a failed one."""
    try:
        return future.result()
    except Exception as err:  # noqa: BLE001 - e.g. KilledWorker after a crashing codec
        return Outcome(message=f"the worker failed: {one_line(err)}")


def run_batch(client, inputs: list[str], outs: list[Path], opts: BatchOptions,
              say: Callable[[str], None] | None = None, progress: Progress | None = None,
              first: Future | None = None) -> list[Row]:
    """Pack inputs[k] into outs[k] on the client's cluster; the summary rows in input order.

    say(line) for each chart started and each input finished; progress(done, total) after each
    input. first: the guarded survey_and_chart of inputs[0], computed outside the cluster (a
    concurrent.futures.Future), instead of its survey and chart tasks.
    """
    from distributed import as_completed

    say = say or (lambda msg: None)
    tick = progress or (lambda done, total: None)
    out_dir = outs[0].parent if outs else Path(".")
    rows: list[Row | None] = [None] * len(inputs)
    finished = as_completed()
    tags: dict = {}  # future -> ("survey" | "pack", k)
    charts: dict[str, tuple[Any, str]] = {}  # key -> (chart future, summary name)
    surveyed: dict[int, Outcome] = {}
    next_k = 0

    def submit_pack(k: int, chart, chart_name: str) -> None:
        f = client.submit(guarded, pack_input, inputs[k], opts, chart, str(outs[k]), pure=False)
        tags[f] = ("pack", k, chart_name)
        finished.add(f)

    def done(k: int, row: Row) -> None:
        rows[k] = row
        n = sum(r is not None for r in rows)
        tick(n, len(inputs))
        say(f"[{n}/{len(inputs)}] {row.line()}")

    def place(k: int, found: Outcome) -> None:
        """Surveys are placed in input order, so the first input of a connectivity makes its chart."""
        if found.message is not None:
            done(k, Row(name=outs[k].stem, status="failed", message=found.message))
            return
        if found.value not in charts:
            chart_path = out_dir / CHARTS / f"{found.value}.npz"
            chart_path.parent.mkdir(exist_ok=True)
            f = client.submit(guarded, make_chart, inputs[k], opts, str(chart_path), pure=False, priority=1)
            charts[found.value] = (f, f"{CHARTS}/{chart_path.name}")
            say(f"chart {found.value}: computed from {inputs[k]}")
        submit_pack(k, *charts[found.value])

    if opts.chart:
        for k in range(len(inputs)):
            submit_pack(k, Outcome(opts.chart), str(opts.chart))
    else:
        for k, path in enumerate(inputs):
            if k == 0 and first is not None:
                continue
            f = client.submit(guarded, survey, path, opts, pure=False)
            tags[f] = ("survey", k, "")
            finished.add(f)
        if first is not None:  # the workers survey the others meanwhile
            found = first.result()
            if found.message is None:
                key, chart = found.value
                charts[key] = (chart, f"{CHARTS}/{key}.npz")
                say(f"chart {key}: computed from {inputs[0]}")
                found = Outcome(key)
            place(0, found)
            next_k = 1
    for f in finished:
        kind, k, chart_name = tags.pop(f)
        found = result_of(f)
        if kind == "survey":
            surveyed[k] = found
            while next_k in surveyed:
                place(next_k, surveyed.pop(next_k))
                next_k += 1
        elif found.message is not None:
            done(k, Row(name=outs[k].stem, status="failed", message=found.message, chart=chart_name))
        else:
            found.value.chart = found.value.chart or chart_name  # an input of several parts: "(own atlas)"
            done(k, found.value)
    return rows


def _on_thread(fn: Callable, *args) -> Future:
    """fn(*args) started on a daemon thread (an interrupt does not wait for it); its Future."""
    future: Future = Future()

    def run() -> None:
        try:
            future.set_result(fn(*args))
        except BaseException as err:  # noqa: BLE001 - handed to whoever waits for the result
            future.set_exception(err)

    threading.Thread(target=run, name="gvb-first-chart", daemon=True).start()
    return future


def write_summary(rows: list[Row], path: Path) -> None:
    """summary.csv (COLUMNS, one row per input in input order), written atomically."""
    with AtomicOutput(path, suffix=".csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(r.csv() for r in rows)


def temporaries(folder: Path) -> set[Path]:
    """The atomic outputs' temporary files in folder and its charts folder."""
    return set(folder.glob(".gvb-*")) | set((folder / CHARTS).glob(".gvb-*"))


def batch(inputs: list[str], out_dir, opts: BatchOptions, workers: int | None = None, scheduler: str | None = None,
          force: bool = False, say: Callable[[str], None] | None = None,
          progress: Progress | None = None) -> list[Row]:
    """Pack every input into out_dir/NAME.mkv on Dask (module docstring), write out_dir/summary.csv.

    workers: processes of the local cluster (default: the cores, at most one per input);
    scheduler: the address of an existing cluster instead. Returns the rows in input order.
    An interrupt cancels the tasks and leaves no temporary files in out_dir.
    """
    from .chart.grid import chart_grid
    from .presets import load_preset

    say = say or (lambda msg: None)
    load_preset(opts.preset)  # a bad preset, size or level count fails before any cluster starts
    if opts.size is not None:  # (else each input's, chosen as pack chooses it)
        chart_grid(opts.size, opts.levels)
    if workers is not None and workers < 1:
        raise GvbError("--workers must be at least 1")
    out_dir = Path(out_dir)
    if not inputs:
        raise GvbError("gvb batch needs at least one INPUT")
    if out_dir.exists() and not out_dir.is_dir():
        raise GvbError("is not a folder (gvb batch writes NAME.mkv for each input and summary.csv into -o DIR)",
                       out_dir)
    outs = output_paths(inputs, out_dir, force, opts.sidecar)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise GvbError(f"cannot make the output folder ({err.strerror})", out_dir) from None
    if scheduler:  # a cluster of its own may run in another folder: every path absolute
        inputs, outs = [os.path.abspath(p) for p in inputs], [o.absolute() for o in outs]
        opts = replace(opts, **{k: os.path.abspath(getattr(opts, k)) for k in ("chart", "base") if getattr(opts, k)})
    before = temporaries(out_dir)
    n = min(workers or default_workers(), len(inputs))
    # a local cluster takes seconds to start (processes that import Dask): the client charts the
    # first input meanwhile, on a thread, so that the packs waiting for that chart start sooner
    first = None if scheduler or opts.chart else _on_thread(guarded, survey_and_chart, inputs[0], opts,
                                                            out_dir / CHARTS)
    try:
        with dask_client(n, scheduler) as client:
            say(f"{len(inputs)} inputs on " + (f"the cluster at {scheduler}" if scheduler else f"{n} worker processes"))
            rows = run_batch(client, inputs, outs, opts, say, progress, first)
    except BaseException:
        for p in temporaries(out_dir) - before:  # the workers stopped mid-write
            p.unlink(missing_ok=True)
        raise
    write_summary(rows, out_dir / SUMMARY)
    return rows
