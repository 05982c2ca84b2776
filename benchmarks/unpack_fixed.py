"""The timeline of a whole `gvb unpack FILE -o OUT.npz --format npz [--level L]` for one or more
checkouts: what part of the command shrinks with the level's pixels and what does not.

    python benchmarks/unpack_fixed.py FILE.mkv [FILE.mkv ...] --tree /work/main --tree . [--levels 0 1 2] [--repeat 3]

Each run is a fresh interpreter calling cli.main() as the console script does (bytecode cached
outside the trees, the unpack's os._exit ending included), the trees interleaved. Marks, in wall
seconds from the moment the parent spawned it (the interpreter's own start included) and in CPU
seconds of gvb's process (all its threads; a forked decoder or ffmpeg apart, reported at the end
as "children CPU"): the interpreter up, the CLI imported, the decoder's modules imported
(pipeline/unpack.py and numpy), the file opened and its sideband checked (open_packed), a frame
codec's decode started (the blocks read, the first one decoded, the child forked: decode_codes),
the mesh set up (mesh_reader and, for a stream codec, sampled_vertices), the first and the last
frame handed to the writer, the output written, and the process's end (seen by the parent).
Printed: the median of each mark's time and of the step from the previous mark.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYCACHE = str(Path(tempfile.gettempdir()) / "gvb-commands-pycache")  # shared with commands.py

CHILD = r"""
import os, sys, time
T0 = float(os.environ.pop("GVB_TIMELINE_SPAWN"))
marks = [("interpreter up", time.time() - T0, time.process_time())]
def mark(name):
    marks.append((name, time.time() - T0, time.process_time()))
import geovideo_bridge.cli as cli
mark("cli imported")
unpack = cli._unpack
def timed(module, name, label):
    f = getattr(module, name)
    def g(*a, **k):
        out = f(*a, **k)
        mark(label)
        return out
    setattr(module, name, g)
def wrapped(args):
    import importlib
    up = importlib.import_module("geovideo_bridge.pipeline.unpack")
    mark("decoder imported")
    timed(up, "open_packed", "opened, sideband")
    timed(up, "decode_codes", "decode started")
    timed(up, "mesh_reader", "mesh set up")
    timed(up, "sampled_vertices", "lookup set up")
    iter_unpack = up.iter_unpack
    def it(*a, **k):
        stream = iter_unpack(*a, **k)
        items = stream.items
        def each():
            k = -1
            for k, item in enumerate(items):
                if k == 0:
                    mark("first frame")
                yield item
            mark("last frame")
        stream.items = each()
        return stream
    up.iter_unpack = it
    import geovideo_bridge.pipeline as pipeline
    pipeline.__dict__["iter_unpack"] = it
    return unpack(args)
cli._unpack = wrapped
def report():
    mark("written")
    import resource
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    marks.append(("children CPU", float("nan"), u.ru_utime + u.ru_stime))
    for name, wall, cpu in marks:
        print(f"{name}\t{wall}\t{cpu}")
    sys.stdout.flush()
exit_now = cli._exit_now
def ending(code):
    report()
    exit_now(code)
cli._exit_now = ending
sys.exit(cli.main())
"""


def run_once(tree: Path, file: str, level: int, out: str) -> list[tuple[str, float, float]]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONPYCACHEPREFIX": PYCACHE}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    spawn = time.time()
    text = subprocess.run([sys.executable, "-P", "-c", CHILD, "unpack", file, "-o", out, "--format", "npz", "-q",
                           "--level", str(level)], env={**env, "GVB_TIMELINE_SPAWN": repr(spawn)},
                          capture_output=True, text=True, check=True).stdout
    marks = []
    for line in text.splitlines():
        if line.count("\t") == 2:
            name, wall, cpu = line.split("\t")
            marks.append((name, float(wall), float(cpu)))
    marks.append(("exited", time.time() - spawn, float("nan")))
    os.unlink(out)
    return marks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tree", action="append", type=Path, help="checkout to time (repeatable; default this one)")
    ap.add_argument("--levels", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; median of {args.repeat}; wall s from spawn "
          f"(step), CPU s of gvb's process")
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    with tempfile.TemporaryDirectory() as tmp:
        for file in args.files:
            for level in args.levels:
                runs: list[dict[str, list[tuple[float, float]]]] = [{} for _ in trees]
                order: list[list[str]] = [[] for _ in trees]
                for r in range(args.repeat + 1):  # the first run writes the bytecode: not counted
                    for k, tree in enumerate(trees):
                        marks = run_once(tree, file, level, f"{tmp}/{k}-{r}.npz")
                        if r == 0:
                            order[k] = [m[0] for m in marks]
                            continue
                        for name, wall, cpu in marks:
                            runs[k].setdefault(name, []).append((wall, cpu))
                print(f"\n## {Path(file).name} --level {level}")
                for k in range(len(trees)):
                    print(f"[{k}]")
                    last = 0.0
                    for name in order[k]:
                        values = runs[k].get(name, [])
                        if not values:
                            continue
                        wall = statistics.median(w for w, _ in values)
                        cpu = statistics.median(c for _, c in values)
                        step = "" if wall != wall else f"(+{wall - last:6.3f})"
                        if wall == wall:
                            last = wall
                        print(f"  {name:<18} {wall:6.3f} {step:<10} cpu {cpu:6.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
