"""A timeline of one whole `gvb pack` command, as the console script runs it: when each stage
starts and ends, on which process (the parent or a forked child), in wall seconds from the
interpreter's start.

    python benchmarks/pack_timeline.py -- pack INPUT --chart C --size 257 -p wavelet --bpv 4 -o OUT.mkv
    PYTHONPATH=/path/to/other/tree python -P benchmarks/pack_timeline.py -- pack ...   # another tree

The stages are the functions that do the work (wrapped where the pipeline looks them up, so a
tree that lacks one just leaves it out): reading the input, weld and repair, loading the chart, the
sampling matrix, the codes, the chart summary, every encode_sequence call (the proxy pass, the
sample probes, the final pass) and every closed GOP it codes (with its process), the container,
and main() returning; the process's end is the last line (after the interpreter's exit, measured
by the wrapper script that runs this one: `total`). Each line: start, end, seconds, the
process's CPU seconds and minor page faults during the stage, process (P: the parent, C<pid>: a child), stage. The total
line: the CPU seconds of the command and all its children, and their minor page faults (a count
that the machine's other load does not change; a fork costs both processes a copy of every page
they then write).
"""

from __future__ import annotations

import functools
import os
import resource
import subprocess
import sys
import tempfile
import time

T0 = time.perf_counter()
LOG = os.environ.get("GVB_TIMELINE_LOG")
PARENT = os.getpid()  # the command's process (its forked children have their own ids)


def faults() -> int:
    """This process's minor page faults so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def note(label: str, start: float, end: float, cpu: float | None = None, flt: int | None = None) -> None:
    """One timeline line (appended to LOG by whichever process ran the stage)."""
    who = "P" if os.getpid() == PARENT else f"C{os.getpid()}"
    fd = os.open(LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    cpu_text, faults_text = "" if cpu is None else f"{cpu:7.3f}", "" if flt is None else str(flt)
    line = f"{start - T0:8.3f} {end - T0:8.3f} {end - start:7.3f} {cpu_text:>7} {faults_text:>7}  {who:<8} {label}\n"
    os.write(fd, line.encode())
    os.close(fd)


def wrap(owner, name: str, label: str | None = None) -> None:
    """owner.name replaced by a wrapper that notes each call (absent in that tree: left out)."""
    fn = getattr(owner, name, None)
    if fn is None:
        return

    @functools.wraps(fn)
    def timed(*args, **kwargs):
        t, c, f = time.perf_counter(), time.process_time(), faults()
        try:
            return fn(*args, **kwargs)
        finally:
            what = label or name
            if name == "encode_sequence":
                what += f" size {args[2]}" + (f" frames {len(kwargs['frames'])}" if kwargs.get("frames") else "")
            note(what, t, time.perf_counter(), time.process_time() - c, faults() - f)
    setattr(owner, name, timed)


def instrument() -> None:
    """Wrap the stages once pack's module is first imported (by the command itself, as it would be:
    importing it here would take its imports out of their overlap with the read)."""
    import importlib

    from geovideo_bridge import cli, pipeline

    wrap(cli, "_read_input", "read input (thread)")
    lazy = pipeline.__dict__["__getattr__"]
    done = []

    def getattr_(name):
        if not done:
            done.append(True)
            module = importlib.import_module("geovideo_bridge.pipeline.pack")
            note("pack's modules imported", T0, time.perf_counter(), time.process_time(), faults())
            stages(module)
        return lazy(name)
    pipeline.__getattr__ = getattr_


def stages(pack) -> None:
    """Wrap pack's stages, the GOPs of a child forked per map (fork_map) and those of a forked.Pool."""
    from geovideo_bridge.coding import sequence

    for name in ("prepare_input", "input_atlas", "atlas_sampling_matrix", "sequence_bbox", "static_attachments",
                 "sequence_codes", "chart_summary", "encode_sequence", "write_gvb", "make_sideband"):
        wrap(pack, name)
    wrap(pack, "pack", "pack()")
    original = sequence.fork_map

    def fork_map(fn, items, *args, **kwargs):
        def item(k):
            t, c, f = time.perf_counter(), time.process_time(), faults()
            try:
                return fn(k)
            finally:
                note(f"  GOP item {k}", t, time.perf_counter(), time.process_time() - c, faults() - f)
        return original(item, items, *args, **kwargs)
    sequence.fork_map = fork_map
    coded_run = getattr(sequence, "_coded_run", None)  # a forked.Pool's items (pickled by name to its child)
    if coded_run is not None:
        @functools.wraps(coded_run)
        def pooled(context, run):
            t, c, f = time.perf_counter(), time.process_time(), faults()
            try:
                return coded_run(context, run)
            finally:
                note(f"  GOP at {run[0].index}", t, time.perf_counter(), time.process_time() - c, faults() - f)
        sequence._coded_run = pooled



def main() -> int:
    """Run the command on an instrumented interpreter and print its timeline."""
    argv = sys.argv[1:]
    if argv and argv[0] == "--":
        argv = argv[1:]
    if os.environ.get("GVB_TIMELINE_CHILD"):  # the command itself, instrumented
        from geovideo_bridge import cli

        instrument()
        sys.argv = ["gvb", *argv]
        code = cli.main()
        note("main() returned", T0, time.perf_counter(), time.process_time())
        return code
    with tempfile.NamedTemporaryFile(suffix=".log", delete=False) as f:
        log = f.name
    env = {**os.environ, "GVB_TIMELINE_CHILD": "1", "GVB_TIMELINE_LOG": log}
    t = time.perf_counter()
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, "-P", __file__, *argv], env=env, capture_output=True, text=True)
    total = time.perf_counter() - t
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    lines = sorted(open(log).read().splitlines(), key=lambda s: float(s.split()[0]))
    os.unlink(log)
    print(f"# {' '.join(argv)}: exit {proc.returncode}; load {os.getloadavg()[0]:.2f}")
    print("#  start      end    secs     cpu  faults  process  stage   (cpu, faults: this process's, during the stage)")
    print("\n".join(lines))
    print(f"{'':8} {total:8.3f} {total:7.3f} {'':7} {'':7}  {'':<8} total (process start to exit), cpu "
          f"{c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime:.2f} s (user {c1.ru_utime - c0.ru_utime:.2f}, "
          f"system {c1.ru_stime - c0.ru_stime:.2f}), {c1.ru_minflt - c0.ru_minflt} page faults")
    if proc.returncode:
        print(proc.stderr[-2000:], file=sys.stderr)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
