"""Who does what in `gvb unpack FILE -o OUT.npz --format npz` of a frame codec's file, for one or
more checkouts: where the machine is shared, wall times say little, but the CPU each process and
thread spends does not depend much on the load, and it bounds what two idle cores can do.

    python benchmarks/unpack_split.py FILE.mkv [FILE.mkv ...] --tree /work/main --tree . [--repeat 5] [--levels 0 1]

Each run is a fresh interpreter running the CLI (bytecode cached outside the trees) with marks at
the decoder's first frame and at the end. Printed per tree, the medians of: wall seconds; CPU
seconds before the first frame (start-up: imports, sideband, mesh, the first block); after it,
the CPU of this process's main thread (prediction, seams, the npz frames' cast), of its other
threads (the npz writer; the decode threads where it cannot fork) and of the forked child (the
blocks it decoded; 0 without one; for a stream codec's file, ffmpeg); and an estimate for two idle cores: the start-up, then the
larger of the main thread's share and half of all the CPU after the first frame (the work split
evenly over the two cores, nothing waiting).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import resource, sys, time
T0 = time.perf_counter()
def cpu(who):
    u = resource.getrusage(who)
    return u.ru_utime + u.ru_stime
import geovideo_bridge.cli as cli
from geovideo_bridge.formats import frames as frames_mod
marks = {}
first = frames_mod.FrameStream.__getitem__
def getitem(self, t):
    if t == 0 and "first" not in marks:
        out = first(self, t)
        marks["first"] = (time.perf_counter() - T0, cpu(resource.RUSAGE_SELF), cpu(resource.RUSAGE_THREAD))
        return out
    return first(self, t)
frames_mod.FrameStream.__getitem__ = getitem
cli.main(sys.argv[1:])
wall, self_cpu, main_cpu = time.perf_counter() - T0, cpu(resource.RUSAGE_SELF), cpu(resource.RUSAGE_THREAD)
w0, s0, m0 = marks["first"]
print("SPLIT", wall, s0, main_cpu - m0, (self_cpu - s0) - (main_cpu - m0), cpu(resource.RUSAGE_CHILDREN))
"""

COLUMNS = ("wall", "start-up", "main thread", "other threads", "child")


def run(tree: Path, path: str, out: str, level: int) -> list[float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONPYCACHEPREFIX": str(Path(tempfile.gettempdir()) / "gvb-split-pycache")}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    text = subprocess.run([sys.executable, "-P", "-c", CHILD, "unpack", path, "-o", out, "--format", "npz", "-q", "--force",
                           "--level", str(level)], env=env, check=True, capture_output=True, text=True).stdout
    line = next(x for x in text.splitlines() if x.startswith("SPLIT "))
    return [float(v) for v in line.split()[1:]]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tree", action="append", type=Path, help="checkout to run (repeatable; default this one)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--levels", type=int, nargs="*", default=[0])
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"# {os.cpu_count()} cores, median of {args.repeat}, load {os.getloadavg()[0]:.1f} at the start; seconds")
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.files:
            for level in args.levels:
                runs: list[list[list[float]]] = [[] for _ in trees]
                for r in range(args.repeat + 1):  # the first round writes the bytecode: not counted
                    for k, tree in enumerate(trees):
                        values = run(tree, path, f"{tmp}/out-{k}.npz", level)
                        if r:
                            runs[k].append(values)
                print(f"{Path(path).name} level {level}" + (f" (load {os.getloadavg()[0]:.1f})"))
                for k in range(len(trees)):
                    med = [statistics.median(v[c] for v in runs[k]) for c in range(len(COLUMNS))]
                    wall, start, main_t, other, child = med
                    idle = start + max(main_t, (main_t + other + child) / 2)
                    print(f"  [{k}] " + "  ".join(f"{name} {value:.3f}" for name, value in zip(COLUMNS, med))
                          + f"  -> two idle cores ~{idle:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
