"""wavelet-auto (pipeline/auto.py) against wavelet-pb and wavelet-pca, in one `gvb compare` run per input.

    python benchmarks/auto_mode.py                                  # crane, pcow, horse-gallop, face-poses
    python benchmarks/auto_mode.py --inputs ../shared/data/pcow.npz -- --frames 0:96

For each input, runs

    gvb compare INPUT -p wavelet-auto,wavelet-pb,wavelet-pca --bpv 0.5,1,2,4 --eval-frames 4
        --no-baselines --size 257 -o OUT/<name> --force -q

(wavelet-pb and wavelet-pca at 257; wavelet-auto starts at 257 and chooses the mode and the size)
and prints, from results.json, per target rate each preset's mean PSNR (the project's measure)
and bpv, what wavelet-auto chose, its margin over the better of the other two, and its whole
pack time (rate search included) over wavelet-pb's in the same run. Results in
benchmarks/results-auto-mode.txt.
"""

from __future__ import annotations

import sys

from common import SHARED, compare_arguments, compared

INPUTS = ("crane.npz", "pcow.npz", "horse-gallop", "face-poses.npz")
BPVS = (0.5, 1.0, 2.0, 4.0)
PRESETS = ("wavelet-auto", "wavelet-pb", "wavelet-pca")


def comparison(doc: dict) -> list[str]:
    """One line per target rate: the three presets' PSNR (bpv), what auto chose, its margin over
    the better of the others, and the pack time ratios against wavelet-pb."""
    runs = {(r["family"], r["target_bpv"]): r for r in doc["runs"] if r["status"] == "ok"}
    out = [f"{'bpv':>4s} " + " ".join(f"{p:>20s}" for p in PRESETS) + f"  {'auto chose':<17s} {'margin':>7s}"
           f" {'pack s auto/pb/pca':>20s}"]
    for b in BPVS:
        got = [runs.get((p, b)) for p in PRESETS]
        if got[0] is None:
            continue
        cells = " ".join(f"{'-':>20s}" if r is None else f"{r['psnr_mean']:10.2f} ({r['bpv']:.3f})" for r in got)
        others = [r["psnr_mean"] for r in got[1:] if r is not None]
        margin = got[0]["psnr_mean"] - max(others) if others else float("nan")
        secs = [None if r is None else r["encode_s"] + r["search_s"] for r in got]
        times = "/".join("-" if s is None else f"{s:.1f}" for s in secs)
        ratio = f" x{secs[0] / secs[1]:.2f}" if secs[1] else ""
        out.append(f"{b:4g} {cells}  {got[0]['params'].get('chose', '?'):<17s} {margin:+7.2f} {times:>14s}{ratio}")
    return out


def main() -> int:
    args = compare_arguments(__doc__, [str(SHARED / n) for n in INPUTS], "auto-mode-results")
    status = 0
    for name, doc, code in compared(args, ["-p", ",".join(PRESETS), "--bpv", ",".join(f"{b:g}" for b in BPVS),
                                           "--eval-frames", "4", "--no-baselines", "--size", "257"]):
        status |= code
        print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames; mean PSNR dB (bpv)")
        print("\n".join(comparison(doc)) + "\n", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
