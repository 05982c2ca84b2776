"""`gvb batch` of 8 sequences with 1 and with 2 workers, whole commands, in the same run.

    python benchmarks/batch.py                  # pcow cut into 8 clips of 25 frames (one body mesh)
    python benchmarks/batch.py --set mix        # 4 pcow clips of 51 frames and 4 crane clips of 43
    python benchmarks/batch.py --repeat 3       # the runs interleaved, the median printed
    python benchmarks/batch.py --tree /work/main --tree .   # two checkouts, interleaved in one run

Each `gvb batch CLIPS -o DIR --size 257 -p wavelet --bpv 4 --workers N` runs in a fresh interpreter
(imports, cluster start and the charts included), with the CPU seconds of all its processes (the
script adopts the orphans, so a forkserver's workers count too; the
same for 1 and 2 workers when parallelism costs nothing: on a busy machine the wall-time ratio
drops below the CPU ratio, which stays honest); the two runs' outputs are compared byte for byte,
and one clip is packed alone with `gvb pack --chart` to check it gives the batch's file. Target
(issue 14): 2 workers >= 1.6x faster than 1. Data: ../shared/data (Briceño et al. 2003, pcow;
Vlasic et al. 2008, crane).
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
PACK = ["--size", "257", "-p", "wavelet", "--bpv", "4"]
SETS = {"pcow": [("pcow", 8)], "mix": [("pcow", 4), ("crane", 4)]}  # (sequence, clips cut from it)


def write_clips(folder: Path, which: str) -> list[str]:
    """The set's sequences cut into equal clips of consecutive frames, as npz files in folder."""
    paths = []
    for name, n in SETS[which]:
        with np.load(SHARED / f"{name}.npz") as z:
            positions, faces = z["positions"], z["faces"]
        length = len(positions) // n
        for k in range(n):
            paths.append(str(folder / f"{name}-{k + 1}.npz"))
            np.savez(paths[-1], positions=positions[k * length:(k + 1) * length], faces=faces, fps=np.float64(30))
    return paths


def subreaper() -> None:
    """Become the parent of this process's orphaned descendants (Linux), so that their CPU time
    counts in RUSAGE_CHILDREN: a forkserver that gvb batch leaves behind, and the worker processes
    it forked and reaped."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        pass


def reap_orphans() -> None:
    """Wait for every remaining child (the orphans this subreaper adopted)."""
    while True:
        try:
            os.wait()
        except ChildProcessError:
            return


def gvb(*argv: str, tree: Path = ROOT) -> tuple[float, float]:
    """(wall seconds, CPU seconds of it and its worker processes) of one `gvb ...` command in a fresh
    interpreter, with tree's package first on the path; SystemExit when it fails."""
    code = "import sys; from geovideo_bridge.cli import main; sys.exit(main(sys.argv[1:]))"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-P", "-c", code, *argv], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    seconds = time.perf_counter() - t0
    reap_orphans()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"gvb {' '.join(argv[:2])} ... failed: {proc.stderr.strip().splitlines()[-3:]}")
    return seconds, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", choices=sorted(SETS), default="pcow")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--tree", action="append", type=Path, help="checkout to time (repeatable; default this one)")
    args = ap.parse_args()
    subreaper()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    missing = [name for name, _ in SETS[args.set] if not (SHARED / f"{name}.npz").exists()]
    if missing:
        print(f"skip: {', '.join(missing)} not in {SHARED}", file=sys.stderr)
        return 0
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        clips = write_clips(Path(tmp), args.set)
        frames = sum(len(np.load(c)["positions"]) for c in clips)
        print(f"# {os.cpu_count()} cores, Python {sys.version.split()[0]}; {len(clips)} clips of set {args.set}, "
              f"{frames} frames; gvb batch {' '.join(PACK)}; median of {args.repeat}")
        times: dict[tuple[int, int], list[tuple[float, float]]] = {(t, w): [] for t in range(len(trees)) for w in (1, 2)}
        for r in range(args.repeat):
            for (t, workers), runs in times.items():
                out = f"{tmp}/out-{t}-{workers}-{r}"
                runs.append(gvb("batch", *clips, "-o", out, *PACK, "--workers", str(workers), "-q", tree=trees[t]))
        names = [Path(c).stem for c in clips]
        for t, tree in enumerate(trees):
            outs = {w: Path(f"{tmp}/out-{t}-{w}-0") for w in (1, 2)}
            same = all((outs[1] / f"{n}.mkv").read_bytes() == (outs[2] / f"{n}.mkv").read_bytes() for n in names)
            with open(outs[1] / "summary.csv", newline="") as f:
                row = next(csv.DictReader(f))
            gvb("pack", clips[0], "-o", f"{tmp}/single-{t}.mkv", "--chart", str(outs[1] / row["chart"]), *PACK, "-q",
                tree=tree)
            single = Path(f"{tmp}/single-{t}.mkv").read_bytes() == (outs[1] / f"{names[0]}.mkv").read_bytes()
            medians = {w: statistics.median(s for s, _ in times[t, w]) for w in (1, 2)}
            cpu = {w: statistics.median(c for _, c in times[t, w]) for w in (1, 2)}
            print(f"[{t}] {tree}")
            for w, m in medians.items():
                print(f"  {w} worker{'s' if w > 1 else ' '}  {m:6.2f} s  {frames / m:6.1f} frames/s  CPU {cpu[w]:6.1f} s"
                      + ("" if w == 1 else f"  {medians[1] / m:.2f}x faster than 1 (target 1.6x)"))
            print(f"  outputs of 1 and 2 workers {'identical' if same else 'DIFFER'}; {names[0]} alone with gvb pack "
                  f"--chart: {'identical' if single else 'DIFFERS'}")
            ok = ok and same and single
        if len(trees) > 1:
            first = {(t, w): (Path(f"{tmp}/out-{t}-{w}-0") / f"{n}.mkv").read_bytes() for t in range(len(trees))
                     for w in (1,) for n in names[:1]}
            print(f"outputs of the trees: {'identical' if len(set(first.values())) == 1 else 'DIFFER'} ({names[0]})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
