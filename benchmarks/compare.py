"""`gvb compare` on the research sequences: every preset at 1, 2, 4 and 8 bpv, with the baselines.

    python benchmarks/compare.py                              # pcow and horse-gallop at 257, 8 eval frames
    python benchmarks/compare.py --inputs ../shared/data/pcow.npz --out compare-results -- --jobs 2

For each input that exists, runs

    gvb compare INPUT -p all --bpv 1,2,4,8 -o OUT/<name> --force [extra options after --]

and prints the claims of each report. The reports (report.html, results.json, results.csv) stay in
OUT/<name>. It is long: pcow took 71 minutes at 257 on a shared 2-core machine (AV1's rate search
is most of it); results in benchmarks/results-compare.txt.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from geovideo_bridge.cli import main as gvb

from common import SHARED, compare_arguments, existing


def main() -> int:
    args = compare_arguments(__doc__, [str(SHARED / "pcow.npz"), str(SHARED / "horse-gallop")], "compare-results")
    status = 0
    for path in existing(args.inputs):
        command = ["compare", path, "-p", "all", "--bpv", "1,2,4,8", "-o", str(args.out / Path(path).stem),
                   "--force", *args.extra]
        print("gvb " + " ".join(command), flush=True)
        status = max(status, gvb(command))
        results = args.out / Path(path).stem / "results.json"
        if results.exists():
            print(table(json.loads(results.read_text())))
    return status


def table(doc: dict) -> str:
    """The headline table of a results.json: one line per run, then the claims."""
    def num(x, fmt):
        return f"{'-':>{int(fmt.split('.')[0])}}" if x is None else format(x, fmt)

    lines = [f"{'run':<38} {'bpv':>8} {'PSNR mean':>9} {'worst':>7} {'RMS %':>8} {'Hausd. %':>8} {'KG %':>8} "
             f"{'enc f/s':>8} {'dec f/s':>8}"]
    for r in doc["runs"]:
        if r["status"] != "ok":
            lines.append(f"{r['name']:<38} failed: {r['error']}")
            continue
        lines.append(f"{r['name']:<38} {r['bpv']:>8.3f} {num(r['psnr_mean'], '9.2f')} {num(r['psnr_worst'], '7.2f')} "
                     f"{num(r['rms_pct_mean'], '8.4f')} {num(r['hausdorff_pct_mean'], '8.4f')} "
                     f"{num(r.get('kg'), '8.4f')} {num(r['encode_fps'], '8.1f')} {num(r['decode_fps'], '8.1f')}")
    lines += [""] + [f"{c['title']}: {c['text']}" for c in doc.get("claims", [])]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
