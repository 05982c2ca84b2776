"""Mixed files (coding/mixed.py, wavelet-mix) against pure wavelet-pb and wavelet-pca, in one
`gvb compare` run per input, with the three per-segment rules.

    python benchmarks/mixed_segments.py                              # crane, pcow, --segment 64
    python benchmarks/mixed_segments.py --inputs ../shared/data/pcow.npz -- --frames 0:128

For each input, runs

    gvb compare INPUT -p OUT/mix-matched.toml,OUT/mix-rd.toml,OUT/mix-bytes.toml,wavelet-pb,wavelet-pca
        --bpv 0.5,1,2 --eval-frames 4 --no-baselines --size 257 --segment 64 -o OUT/<name> --force -q

where mix-RULE is wavelet-mix with ``[mix] rule = RULE`` ("matched": the transform at the step
where its error meets the frames', then D + lambda R; "rd": the transform at a quarter of the
step, D + lambda R; "bytes": both at the step, the fewer bytes), and prints per target rate each
preset's mean PSNR (the project's measure) and bpv, the segments' modes and each pack's time
(rate search and final pass). Results in benchmarks/results-mixed-segments.txt.
"""

from __future__ import annotations

import sys
from pathlib import Path

from common import SHARED, compare_arguments, compared

INPUTS = ("crane.npz", "pcow.npz")
BPVS = (0.5, 1.0, 2.0)
RULES = ("matched", "rd", "bytes")
PURE = ("wavelet-pb", "wavelet-pca")
PRESET = Path(__file__).resolve().parents[1] / "geovideo_bridge" / "presets" / "wavelet-mix.toml"


def rule_presets(out: Path) -> list[str]:
    """wavelet-mix with each rule, as OUT/mix-RULE.toml."""
    text = PRESET.read_text()
    paths = []
    for rule in RULES:
        path = out / f"mix-{rule}.toml"
        path.write_text(text.replace('rule = "matched"', f'rule = "{rule}"'))
        paths.append(str(path))
    return paths


def comparison(doc: dict, families: list[str]) -> list[str]:
    """One line per target rate and preset: PSNR (bpv), modes, pack seconds."""
    runs = {(r["family"], r["target_bpv"]): r for r in doc["runs"] if r["status"] == "ok"}
    out = []
    for b in BPVS:
        for f in families:
            r = runs.get((f, b))
            if r is None:
                out.append(f"{b:4g} {f:<12s} failed")
                continue
            modes = r["params"].get("modes") or (["transform"] * len(r["params"]["segments"])
                                                 if "segments" in r["params"] else ["frames"])
            short = "".join("T" if m == "transform" else "F" for m in modes)
            out.append(f"{b:4g} {f:<12s} {r['psnr_mean']:7.2f} dB ({r['bpv']:.3f} bpv)  segments {short:<6s} "
                       f"pack {r['encode_s'] + r['search_s']:6.1f} s")
    return out


def main() -> int:
    args = compare_arguments(__doc__, [str(SHARED / n) for n in INPUTS], "mixed-segments-results")
    presets = rule_presets(args.out) + list(PURE)
    families = [f"mix-{r}" for r in RULES] + list(PURE)
    status = 0
    for name, doc, code in compared(args, ["-p", ",".join(presets), "--bpv", ",".join(f"{b:g}" for b in BPVS),
                                           "--eval-frames", "4", "--no-baselines", "--size", "257",
                                           "--segment", "64"]):
        status |= code
        print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames; mean PSNR dB (bpv); "
              "segments: T transform, F I/P/B frames")
        print("\n".join(comparison(doc, families)) + "\n", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
