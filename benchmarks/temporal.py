"""The temporal transform (wavelet-pca) against wavelet-pb, the careful PCA and Draco, in one `gvb compare` run each.

    python benchmarks/temporal.py                                   # crane, pcow, horse-gallop
    python benchmarks/temporal.py --inputs ../shared/data/pcow.npz -- --jobs 2

For each input, runs

    gvb compare INPUT -p wavelet-pca,wavelet-pb --bpv 0.5,1,2 --eval-frames 4 --draco-qbits 8,10 --size 257
        -o OUT/<name> --force -q

and prints, from results.json, one line per run (family, target, bpv, mean and worst PSNR, KG error,
encode and decode seconds, the transform's components), then per target rate wavelet-pca's PSNR
against wavelet-pb's and the careful PCA's (the PCA at its nearest rate not above wavelet-pca's),
and the encode / decode time ratios against wavelet-pb measured in the same run. Results in
benchmarks/results-temporal.txt.
"""

from __future__ import annotations

import sys

from common import SHARED, compare_arguments, compared

INPUTS = ("crane.npz", "pcow.npz", "horse-gallop")
BPVS = (0.5, 1.0, 2.0)


def table(doc: dict) -> list[str]:
    lines = [f"{'run':34s} {'bpv':>6s} {'PSNR':>6s} {'worst':>6s} {'KG %':>8s} {'enc s':>6s} {'dec s':>6s}  settings"]
    for r in sorted((r for r in doc["runs"] if r["status"] == "ok"), key=lambda r: (r["family"], r["bpv"])):
        p = r["params"]
        extra = f"k={p['k']}" if "k" in p else f"step {p['step']:.3g}" if "step" in p else ""
        kg = "-" if r["kg"] is None else f"{r['kg']:.4f}"
        enc = r.get("encode_s") or 0.0
        dec = r.get("decode_s") or 0.0
        lines.append(f"{r['name'][:34]:34s} {r['bpv']:6.3f} {r['psnr_mean'] or float('inf'):6.2f} "
                     f"{r['psnr_worst'] or float('inf'):6.2f} {kg:>8s} {enc:6.1f} {dec:6.1f}  {extra}")
    return lines


def comparison(doc: dict) -> list[str]:
    """Per target: wavelet-pca vs wavelet-pb (same target) and vs the careful PCA (same target), in dB;
    encode and decode time ratios against wavelet-pb."""
    runs = {(r["family"], r["target_bpv"]): r for r in doc["runs"] if r["status"] == "ok"}
    out = []
    for b in BPVS:
        t, w, p = (runs.get((f, b)) for f in ("wavelet-pca", "wavelet-pb", "pca"))
        if t is None:
            continue
        line = f"@{b:g} bpv: wavelet-pca {t['psnr_mean']:.2f} dB ({t['bpv']:.3f} bpv)"
        if w is not None:
            line += (f"; wavelet-pb {w['psnr_mean']:.2f} ({w['bpv']:.3f}): {t['psnr_mean'] - w['psnr_mean']:+.2f} dB, "
                     f"encode x{(t['encode_s'] + t['search_s']) / max(w['encode_s'] + w['search_s'], 1e-9):.2f} "
                     f"(final pass x{t['encode_s'] / max(w['encode_s'], 1e-9):.2f}), "
                     f"decode x{t['decode_s'] / max(w['decode_s'], 1e-9):.2f}")
        if p is not None:
            line += f"; careful PCA {p['psnr_mean']:.2f} ({p['bpv']:.3f}): {t['psnr_mean'] - p['psnr_mean']:+.2f} dB"
        out.append(line)
    return out


def main() -> int:
    args = compare_arguments(__doc__, [str(SHARED / n) for n in INPUTS], "temporal-results")
    status = 0
    for name, doc, code in compared(args, ["-p", "wavelet-pca,wavelet-pb", "--bpv", ",".join(f"{b:g}" for b in BPVS),
                                           "--eval-frames", "4", "--draco-qbits", "8,10", "--size", "257"]):
        status |= code
        print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames")
        print("\n".join(table(doc) + comparison(doc)) + "\n", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
