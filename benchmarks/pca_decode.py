"""Whole-command decode of the temporal transform (wavelet-pca) against affine I/P GOPs (wavelet-pb)
at the same rate, for one or more checkouts:

    python benchmarks/pca_decode.py --tree /work/main --tree . [--runs 5] [--work DIR]

For each model (crane, pcow from ../shared/data, when there) and rate (crane 0.5/1/2, pcow 1/2
bits per vertex) both files are packed once with the first tree and a saved chart (`gvb chart IN
--size 257 -o C.npz`, then `gvb pack IN --chart C.npz --size 257 -p PRESET --bpv B -o F.mkv`),
kept in --work. Then `gvb unpack F.mkv --format npz -o OUT.npz -q` of every (tree, file) runs
--runs times, interleaved round by round (a fresh interpreter, as the console script runs: its
os._exit shortcut on), and the medians of wall and CPU seconds (user + system, with its forked
children: this script adopts and reaps those the command leaves unreaped, so that every tree's
children count) are reported, with pca / pb per tree. Each tree's npz of a file is compared with the first
tree's (byte for byte: "same" or "differs"). With the machine shared, the minimum wall is the
figure closest to an idle machine's.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from commands import cpu_of_children, run  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
RATES = {"crane": (0.5, 1, 2), "pcow": (1, 2)}
PRESETS = ("wavelet-pca", "wavelet-pb")


def adopt_orphans() -> None:
    """Make this process the reaper of its descendants' orphans (Linux prctl PR_SET_CHILD_SUBREAPER):
    a command's forked child it did not wait for (it ends with os._exit) comes to us."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def reap() -> None:
    """Wait for every child left (the orphans adopt_orphans brings), so that their CPU counts."""
    while True:
        try:
            os.waitpid(-1, 0)
        except ChildProcessError:
            return


def files(tree: Path, work: Path) -> list[tuple[str, float, dict[str, Path]]]:
    """(model, bpv, {preset: packed file}) for every model found, packed once (the chart saved)."""
    out = []
    for model, rates in RATES.items():
        source = SHARED / f"{model}.npz"
        if not source.exists():
            continue
        chart = work / f"{model}-chart.npz"
        if not chart.exists():
            run(tree, f"gvb chart {source} --size 257 -o {chart}")
        for bpv in rates:
            packed = {}
            for preset in PRESETS:
                f = work / f"{model}-{preset}-{bpv:g}.mkv"
                if not f.exists():
                    run(tree, f"gvb pack {source} --chart {chart} --size 257 -p {preset} --bpv {bpv:g} -o {f}")
                packed[preset] = f
            out.append((model, bpv, packed))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", type=Path, help="checkout to time (repeat; default: this one)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--work", type=Path, default=Path("/tmp/gvb-pca-decode"))
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [Path(__file__).resolve().parents[1]])]
    args.work.mkdir(parents=True, exist_ok=True)
    adopt_orphans()
    cases = files(trees[0], args.work)
    wall: dict = {}
    cpu: dict = {}
    digest: dict = {}
    load = os.getloadavg()
    for r in range(args.runs):
        for model, bpv, packed in cases:
            for preset, f in packed.items():
                for i, tree in enumerate(trees):
                    out = args.work / f"out-{i}.npz"
                    c0 = cpu_of_children()
                    wall.setdefault((i, f), []).append(run(tree, f"gvb unpack {f} -o {out} --format npz --force"))
                    reap()
                    cpu.setdefault((i, f), []).append(cpu_of_children() - c0)
                    if r == 0:
                        digest[i, f] = hashlib.sha256(out.read_bytes()).hexdigest()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load average at start "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"{args.runs} runs interleaved, medians")
    for i, tree in enumerate(trees):
        print(f"# tree {i}: {tree}")
    print(f"{'file':<26}{'tree':>5}{'wall med':>10}{'wall min':>10}{'cpu med':>9}"
          f"{'pca/pb wall med':>17}{'min':>6}{'cpu':>6}  npz vs tree 0")
    for model, bpv, packed in cases:
        for i in range(len(trees)):
            fig = {p: (statistics.median(wall[i, f]), min(wall[i, f]), statistics.median(cpu[i, f]))
                   for p, f in packed.items()}
            for preset, f in packed.items():
                w, m, c = fig[preset]
                pb = fig["wavelet-pb"]
                ratio = f"{w / pb[0]:>17.2f}{m / pb[1]:>6.2f}{c / pb[2]:>6.2f}" if preset == "wavelet-pca" else " " * 29
                same = "same" if digest[i, f] == digest[0, f] else "differs"
                print(f"{f.stem:<26}{i:>5}{w:>10.3f}{m:>10.3f}{c:>9.3f}{ratio}  {same}")

if __name__ == "__main__":
    main()
