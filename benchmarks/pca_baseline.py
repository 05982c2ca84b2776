"""The careful PCA baseline against the naive one, the geometry videos and Draco, in one `gvb compare` run each.

    python benchmarks/pca_baseline.py                                  # crane (frames 0:96) and pcow
    python benchmarks/pca_baseline.py --inputs ../shared/data/pcow.npz -- --jobs 2

For each input, runs

    gvb compare INPUT -p wavelet-pb,x265-crf --bpv 0.5,1,2,4 --eval-frames 6 --size 257 -o OUT/<name> --force

(with --frames where given) and prints, from results.json, one line per run (family, target, bpv,
mean and worst PSNR, KG error, the PCA's layout and k), then the claims. Results in
benchmarks/results-pca.txt.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from geovideo_bridge.cli import main as gvb

from common import SHARED, compare_arguments, existing

INPUTS = {"crane": "0:96", "pcow": None}  # crane: 96 of its 175 frames, to keep the run near 15 minutes


def table(doc: dict) -> list[str]:
    lines = [f"{'run':44s} {'bpv':>6s} {'PSNR':>6s} {'worst':>6s} {'KG %':>8s}  settings"]
    for r in sorted((r for r in doc["runs"] if r["status"] == "ok"), key=lambda r: (r["family"], r["bpv"])):
        p = r["params"]
        extra = (f"{p['layout']}, k={p['k']}, step {p['step_pct']:.4f}% of the diagonal, connectivity "
                 f"{p['connectivity_bytes']} B" if r["family"] == "pca" else f"k={p['k']}" if "k" in p else "")
        kg = "-" if r["kg"] is None else f"{r['kg']:.4f}"
        lines.append(f"{r['name'][:44]:44s} {r['bpv']:6.3f} {r['psnr_mean'] or float('inf'):6.2f} "
                     f"{r['psnr_worst'] or float('inf'):6.2f} {kg:>8s}  {extra}")
    return lines


def main() -> int:
    args = compare_arguments(__doc__, [str(SHARED / f"{n}.npz") for n in INPUTS], "pca-results")
    status = 0
    for path in existing(args.inputs):
        name = Path(path).stem
        frames = ["--frames", INPUTS[name]] if INPUTS.get(name) else []
        command = ["compare", path, "-p", "wavelet-pb,x265-crf", "--bpv", "0.5,1,2,4", "--eval-frames", "6",
                   "--size", "257", *frames, "-o", str(args.out / name), "--force", "-q", *args.extra]
        print("gvb " + " ".join(command), flush=True)
        status |= gvb(command)
        doc = json.loads((args.out / name / "results.json").read_text())
        print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames")
        print("\n".join(table(doc)))
        for c in doc["claims"]:
            print(f"- {c['title']}: {c['text']}")
        print(flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
