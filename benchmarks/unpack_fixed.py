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

    python benchmarks/unpack_fixed.py FILE.mkv --tree /work/main --tree . --decode

--decode: instead, a wavelet file's blocks decoded in this process, per level, CPU ms a frame (best
of --repeat passes over all blocks): one by one (wavelet.decode_frame) and, in a tree that has it,
in the runs of frames the forked decoder's child takes (wavelet.decode_frames_into, the run
length of coding/sequence.py decode_forked), with the time split of the one-by-one decode
(entropy decoding, synthesis, coarse samples).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from unpack_timeline import PREAMBLE  # (the marks from the interpreter's start; benchmarks/ is on the path)

ROOT = Path(__file__).resolve().parents[1]
PYCACHE = str(Path(tempfile.gettempdir()) / "gvb-commands-pycache")  # shared with commands.py

CHILD = PREAMBLE + r"""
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


DECODE = r"""
import sys, time
import numpy as np
from geovideo_bridge.container.track import open_gvb
import geovideo_bridge.coding.wavelet as W
import geovideo_bridge.coding.wavelet_transform as T
path, repeat, levels = sys.argv[1], int(sys.argv[2]), [int(x) for x in sys.argv[3:]]
blocks = list(open_gvb(path).track.blocks(0, None))
size = int.from_bytes(blocks[0][8:10], "little")
acc = {}
def timed(mod, name, key):
    f = getattr(mod, name)
    def g(*a, **k):
        t = time.process_time(); out = f(*a, **k); acc[key] = acc.get(key, 0.0) + time.process_time() - t; return out
    setattr(mod, name, g)
timed(W, "traverse", "entropy"); timed(W, "coarse_samples", "coarse samples"); timed(T.Plan, "inverse", "synthesis")
for level in levels:
    n = (size - 1) // (1 << level) + 1
    out = np.empty((3, n, n))
    cells = []
    best = split = None
    for r in range(repeat + 1):
        acc.clear()
        t = time.process_time()
        for b in blocks:
            W.decode_frame(b, size, None, level, out)
        if r and (best is None or time.process_time() - t < best):  # (the first pass builds the tables)
            best, split = time.process_time() - t, dict(acc)
    cells.append(f"one by one {1e3 * best / len(blocks):.3f}")
    stacked = getattr(W, "decode_frames_into", None)
    if stacked is not None:
        import geovideo_bridge.coding.sequence as S
        run = max(1, min(S.STACK_FRAMES, S.STACK_BYTES // (3 * n * n * 8))) if level else 1
        outs = np.empty((run, 3, n, n))
        best_s = None
        for r in range(repeat + 1):
            t = time.process_time()
            for i in range(0, len(blocks), run):
                part = blocks[i:i + run]
                stacked(part, size, level, outs[:len(part)])
            if r and (best_s is None or time.process_time() - t < best_s):
                best_s = time.process_time() - t
        cells.append(f"in runs of {run} {1e3 * best_s / len(blocks):.3f}")
    parts = ", ".join(f"{k} {1e3 * v / len(blocks):.3f}" for k, v in sorted(split.items()))
    print(f"level {level}: " + ", ".join(cells) + f" ms a frame (one by one: {parts})", flush=True)
"""


def decode_rows(tree: Path, file: str, levels: list[int], repeat: int) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONPYCACHEPREFIX": PYCACHE}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return subprocess.run([sys.executable, "-P", "-c", DECODE, file, str(repeat), *map(str, levels)], env=env,
                          capture_output=True, text=True, check=True).stdout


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
    ap.add_argument("--decode", action="store_true", help="time the wavelet blocks' decode per level in-process")
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    if args.decode:
        print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; CPU ms a frame, best of {args.repeat}")
        for file in args.files:
            for k, tree in enumerate(trees):
                print(f"## {Path(file).name} [{k}] {tree}")
                print(decode_rows(tree, file, args.levels, args.repeat), end="", flush=True)
        return 0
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
