"""The cost of wavelet-auto's candidates: `gvb pack -p wavelet-auto --bpv 1` with a saved chart,
this tree against another (the baseline, e.g. /work/main), interleaved in one run.

    python benchmarks/auto_reuse.py --baseline /work/main                  # pcow, crane's first 96 frames
    python benchmarks/auto_reuse.py --baseline /work/main --repeat 2

For each input: `gvb chart` once (into the output folder), then, --repeat times, alternately the
baseline's and this tree's

    gvb pack INPUT --chart CHART -p wavelet-auto --bpv 1 -o OUT/<name>-<tree>.mkv -q

each in its own process (PYTHONPATH the tree), timed by its wall clock and CPU seconds (user +
sys, the forked children included). Prints the times, their ratios and whether both trees wrote
the same bytes (the same choice). Results in benchmarks/results-auto-reuse.txt.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import SHARED

HERE = Path(__file__).resolve().parents[1]
INPUTS = {"pcow": (SHARED / "pcow.npz", None), "crane-96": (SHARED / "crane.npz", 96)}


def input_file(name: str, path: Path, frames: int | None, out: Path) -> Path:
    """The input as it is, or its first frames as an npz in out."""
    if frames is None:
        return path
    z = np.load(path)
    cut = out / f"{name}.npz"
    np.savez(cut, positions=z["positions"][:frames], faces=z["faces"])
    return cut


def gvb(tree: Path, args: list[str]) -> tuple[float, float]:
    """(wall s, CPU s of the children) of `python -m geovideo_bridge.cli ARGS` with tree first on the path."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    code = "import sys; from geovideo_bridge.cli import main; sys.exit(main(sys.argv[1:]))"
    subprocess.run([sys.executable, "-P", "-c", code, *args], check=True, env={**os.environ, "PYTHONPATH": str(tree)})
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", type=Path, required=True, help="the other tree (its root)")
    ap.add_argument("--out", type=Path, default=Path("auto-reuse-results"))
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    trees = {"baseline": args.baseline.resolve(), "this": HERE}
    for name, (path, frames) in INPUTS.items():
        if not path.exists():
            continue
        source = input_file(name, path, frames, args.out)
        chart = args.out / f"{name}-chart.npz"
        gvb(HERE, ["chart", str(source), "-o", str(chart), "--size", "257", "--force", "-q"])
        times: dict[str, list[tuple[float, float]]] = {k: [] for k in trees}
        for _ in range(args.repeat):
            for label, tree in trees.items():
                out = args.out / f"{name}-{label}.mkv"
                times[label].append(gvb(tree, ["pack", str(source), "--chart", str(chart), "-p", "wavelet-auto",
                                               "--bpv", "1", "-o", str(out), "--force", "-q"]))
        same = filecmp.cmp(args.out / f"{name}-baseline.mkv", args.out / f"{name}-this.mkv", shallow=False)
        best = {k: (min(w for w, _ in v), min(c for _, c in v)) for k, v in times.items()}
        print(f"{name}: wall s baseline {[round(w, 1) for w, _ in times['baseline']]} this "
              f"{[round(w, 1) for w, _ in times['this']]}; CPU s baseline {[round(c, 1) for _, c in times['baseline']]} "
              f"this {[round(c, 1) for _, c in times['this']]}; best this/baseline wall "
              f"{best['this'][0] / best['baseline'][0]:.2f}, CPU {best['this'][1] / best['baseline'][1]:.2f}; "
              f"same bytes: {same}", flush=True)
    print(f"load: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
