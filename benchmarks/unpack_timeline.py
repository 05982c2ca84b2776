"""When `gvb unpack FILE -o OUT.npz --format npz` does what, for a stream codec's file: one fresh
interpreter per run, marks in wall and CPU seconds (all the process's threads; ffmpeg apart) from
the moment the interpreter was started: the CLI's import, ffmpeg's start, the decoder's imports,
the setup, the first frame, ffmpeg's last byte read, the file written, and the process's exit
(wall only, seen by the parent).

    python benchmarks/unpack_timeline.py FILE.mkv [--repeat 5]

Runs this checkout (the marks wrap functions of this tree: pipeline/unpack.py sampled_vertices,
ffmpeg.Y4mReader); prints the median of each mark. With bytecode cached (PYTHONPYCACHEPREFIX
outside the tree), as an installed package runs.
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

ROOT = Path(__file__).resolve().parents[1]

# the child's marks from its start (the parent's spawn time in GVB_TIMELINE_SPAWN); unpack_fixed.py's too
PREAMBLE = r"""
import os, sys, time
T0 = float(os.environ.pop("GVB_TIMELINE_SPAWN"))
marks = [("interpreter up", time.time() - T0, time.process_time())]
def mark(name):
    marks.append((name, time.time() - T0, time.process_time()))
import geovideo_bridge.cli as cli
mark("cli imported")
"""

CHILD = PREAMBLE + r"""
import geovideo_bridge.ffmpeg as ff
start = ff.Y4mReader.__init__
def init(self, *args, **kwargs):
    start(self, *args, **kwargs)
    mark("ffmpeg started")
ff.Y4mReader.__init__ = init
read = ff.Y4mReader._read
def reading(self):
    read(self)
    mark("ffmpeg's last byte")
ff.Y4mReader._read = reading
unpack = cli._unpack
def wrapped(args):
    import importlib
    up = importlib.import_module("geovideo_bridge.pipeline.unpack")
    mark("decoder imported")
    looked_up = up.sampled_vertices
    def timed(*a, **k):
        frames = looked_up(*a, **k)
        mark("set up")
        if frames is None:
            return None
        def each():
            for k, item in enumerate(frames):
                if k == 0:
                    mark("first frame")
                yield item
        return each()
    up.sampled_vertices = timed
    return unpack(args)
cli._unpack = wrapped
def report():
    mark("written")
    for name, wall, cpu in sorted(marks, key=lambda m: m[1]):
        print(f"{name}\t{wall}\t{cpu}")
    sys.stdout.flush()
exit_now = getattr(cli, "_exit_now", None)
if exit_now is not None:  # the console script's end (cli.main without arguments)
    def ending(code):
        report()
        exit_now(code)
    cli._exit_now = ending
sys.exit(cli.main() if exit_now is not None else cli.main(sys.argv[1:]) or report())
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    runs: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONPYCACHEPREFIX": os.environ.get(
            "PYTHONPYCACHEPREFIX", f"{tempfile.gettempdir()}/gvb-pycache")}
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        for r in range(args.repeat + 1):  # the first run writes the bytecode: not counted
            spawn = time.time()
            out = subprocess.run([sys.executable, "-P", "-c", CHILD, "unpack", args.file, "-o", f"{tmp}/{r}.npz",
                                  "--format", "npz", "-q"], env={**env, "GVB_TIMELINE_SPAWN": repr(spawn)},
                                 capture_output=True, text=True, check=True).stdout
            out += f"exited\t{time.time() - spawn}\tnan\n"
            for line in out.splitlines():
                if line.count("\t") != 2:
                    continue  # gvb's own line
                name, wall, cpu = line.split("\t")
                if r:
                    runs.setdefault(name, []).append((float(wall), float(cpu)))
    print(f"# {os.cpu_count()} cores; {args.file}; median of {args.repeat}: wall s, CPU s of gvb's process")
    for name, values in runs.items():
        wall, cpu = statistics.median(w for w, _ in values), statistics.median(c for _, c in values)
        print(f"{name:<18} {wall:6.3f}  cpu {cpu:6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
