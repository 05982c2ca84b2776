"""Whole commands on inputs of several parts (an atlas of charts), for one or more checkouts:

    python benchmarks/multipart_commands.py --tree /work/baseline --tree . [--repeat 2]

Inputs: chickenCrossing (41 parts, 400 frames; 257) and the glTF MorphStressTest (9 parts after the
weld, 282 frames; the size gvb chooses), from ../shared/data (skipped when absent). A saved chart
holds one part, so every pack charts its input itself (the chart time is in the pack's). Per tree,
interleaved, median of --repeat: `gvb pack IN -p wavelet --bpv 4` (several charts: one affine map
per frame or per chart, both rate-searched), then on that tree's file `gvb unpack --format npz`,
`--level 1` and `gvb info`. Wall seconds, frames a second, CPU seconds (with children) and the
ratio to the first tree; the packs' bits per vertex and whether the trees' files are identical.
Commands run as the console script does (commands.py run: bytecode cached outside the trees).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from commands import ROOT, SHARED, digest, run  # noqa: E402

INPUTS = (("chickenCrossing", "chickenCrossing.npz", "--size 257"), ("MorphStressTest", "gltf/MorphStressTest.gltf", ""))
UNPACKS = (("unpack npz", "gvb unpack {file} -o {out}.npz --format npz"),
           ("unpack npz --level 1", "gvb unpack {file} -o {out}.npz --format npz --level 1"),
           ("info", "gvb info {file}"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", action="append", type=Path, help="checkout to time (repeatable; default this one)")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"# {os.cpu_count()} cores, Python {sys.version.split()[0]}, median of {args.repeat}; load "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    from geovideo_bridge.formats import load_animation

    with tempfile.TemporaryDirectory() as tmp:
        for name, rel, size in INPUTS:
            path = SHARED / rel
            if not path.exists():
                print(f"{name}: not in ../shared, skipped")
                continue
            frames = load_animation(str(path)).n_frames
            files = [f"{tmp}/{name}-{k}.mkv" for k in range(len(trees))]
            pack = " ".join(filter(None, ["gvb pack", str(path), size, "-p wavelet --bpv 4 -o {out} --force"]))
            jobs = [("pack wavelet --bpv 4", pack, True)]
            jobs += [(label, cmd, False) for label, cmd in UNPACKS]
            for j, (label, cmd, packs) in enumerate(jobs):
                times: list[list[float]] = [[] for _ in trees]
                cpus: list[list[float]] = [[] for _ in trees]
                for r in range(args.repeat):
                    for k, tree in enumerate(trees):
                        out = files[k] if packs else f"{tmp}/{name}-{k}-{j}-{r}"
                        times[k].append(run(tree, cmd.format(out=out, file=files[k]), cpus[k]))
                medians = [statistics.median(t) for t in times]
                cells = "  ".join(f"[{k}] {m:6.2f} s {frames / m:6.1f} f/s cpu {statistics.median(cpus[k]):5.2f} s"
                                  + ("" if k == 0 else f" {m / medians[0]:5.2f}x") for k, m in enumerate(medians))
                extra = ""
                if packs:
                    from geovideo_bridge.pipeline.info import file_info

                    extra = "  bpv " + " / ".join(f"{file_info(f)['bpv']:.3f}" for f in files)
                    if len(trees) > 1:
                        extra += "  files identical" if len({digest(f) for f in files}) == 1 else "  files differ"
                print(f"{name:<16} {label:<22} {cells}{extra}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
