"""Mixed files (coding/mixed.py, wavelet-mix) against pure wavelet-pb and wavelet-pca, in one
`gvb compare` run per input, with the three per-segment rules.

    python benchmarks/mixed_segments.py                              # crane, pcow, --segment 64
    python benchmarks/mixed_segments.py --inputs ../shared/data/pcow.npz -- --frames 0:128
    python benchmarks/mixed_segments.py --inputs procedural           # samples.rigid_then_soft
    python benchmarks/mixed_segments.py --calibrate                   # the rules' constants
    python benchmarks/mixed_segments.py --rules matched --inputs ../shared/data/crane.npz   # one rule only

For each input, runs

    gvb compare INPUT -p OUT/mix-matched.toml,OUT/mix-rd.toml,OUT/mix-bytes.toml,wavelet-pb,wavelet-pca
        --bpv 0.5,1,2 --eval-frames 4 --no-baselines --size 257 --segment 64 -o OUT/<name> --force -q

where mix-RULE is wavelet-mix with ``[mix] rule = RULE`` ("matched": the transform at the step
where its error meets the frames', then D + lambda R; "rd": the transform at a quarter of the
step, D + lambda R; "bytes": both at the step, the fewer bytes), and prints per target rate each
preset's mean PSNR (the project's measure) and bpv, the segments' modes and each pack's time
(rate search and final pass). The input "procedural" is samples.rigid_then_soft (32 frames, 642
vertices: 16 rigid, 16 soft and noisy), written as OUT/procedural.npz and compared at --size 65
--segment 16 --bpv 3,5,8, and then packed at fixed steps 4, 8, 16 by each rule and the two pure
modes, each file's per-frame rms error (code units, dB) against the lossless codes printed as its
mean and its jump at the segment boundary (frame 16 minus frame 15).

--calibrate instead packs the first 96 frames of pcow and crane at 257 with --segment 48 (two
segments) with mix-bytes at fixed steps 6 .. 34 and prints each segment's cost both ways, {mode:
(D code units^2, bits)}, the transform at the same step: the slopes dD/dR of each way over step^2
give the rules' weight (the frames') and rd's transform_step (sqrt of the frames' over the
transform's). Results in benchmarks/results-mixed-segments.txt.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from common import SHARED, compare_arguments, compared

INPUTS = ("crane.npz", "pcow.npz")
BPVS = (0.5, 1.0, 2.0)
PROCEDURAL = {"bpvs": (3.0, 5.0, 8.0), "size": "65", "segment": "16"}
RULES = ("matched", "rd", "bytes")
PURE = ("wavelet-pb", "wavelet-pca")
PRESET = Path(__file__).resolve().parents[1] / "geovideo_bridge" / "presets" / "wavelet-mix.toml"


def rule_presets(out: Path, rules=RULES) -> list[str]:
    """wavelet-mix with each rule, as OUT/mix-RULE.toml."""
    text = PRESET.read_text()
    paths = []
    for rule in rules:
        path = out / f"mix-{rule}.toml"
        path.write_text(text.replace('rule = "matched"', f'rule = "{rule}"'))
        paths.append(str(path))
    return paths


def comparison(doc: dict, families: list[str], bpvs=BPVS) -> list[str]:
    """One line per target rate and preset: PSNR (bpv), modes, pack seconds."""
    runs = {(r["family"], r["target_bpv"]): r for r in doc["runs"] if r["status"] == "ok"}
    out = []
    for b in bpvs:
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


def jumps(out: Path, anim, rules=RULES) -> None:
    """Per rule and pure mode at steps 4, 8, 16: mean per-frame rms error (dB of code units) and
    its jump at the boundary of the procedural sequence's two 16-frame segments."""
    from geovideo_bridge.pipeline import pack
    from geovideo_bridge.pipeline.unpack import decode_codes, open_packed

    ref = pack(anim, out / "procedural-ref.mkv", preset="ffv1-lossless", size=65)
    exact = dict(decode_codes(ref.path, open_packed(ref.path)[1]))
    for preset, label in [*zip(rule_presets(out, rules), (f"mix-{r}" for r in rules)), *((p, p) for p in PURE)]:
        for step in (4.0, 8.0, 16.0):
            over = {"quality": step, **({} if preset == "wavelet-pb" else {"segment": 16})}
            r = pack(anim, out / "procedural-step.mkv", preset=preset, size=65, chart=ref.atlas, overrides=over)
            db = np.array([20 * np.log10(np.sqrt(np.mean((c - exact[t]) ** 2)))
                           for t, c in decode_codes(r.path, open_packed(r.path)[1])])
            t = r.sideband.temporal
            modes = "F" if t is None else "".join("T" if t.mode(i) == "transform" else "F"
                                                  for i in range(len(t.segments)))
            print(f"{label:<12s} step {step:4g}: {r.bytes:6d} bytes, segments {modes:<3s} rms error "
                  f"mean {db.mean():6.2f} dB, jump at frame 16 {db[16] - db[15]:+6.2f} dB", flush=True)


def calibrate(out: Path) -> None:
    """The per-segment costs of both ways at fixed steps (see the module docstring)."""
    from geovideo_bridge.animation import Animation
    from geovideo_bridge.coding import mixed
    from geovideo_bridge.pipeline import pack

    got = []
    encode = mixed.encode

    def recorded(*a, **k):
        coded = encode(*a, **k)
        got.append(coded.costs)
        return coded

    mixed.encode = recorded
    preset = rule_presets(out)[RULES.index("bytes")]
    for name in ("pcow", "crane"):
        z = np.load(SHARED / f"{name}.npz")
        anim = Animation(z["faces"].astype(np.int64), z["positions"][:96].astype(np.float64), 30.0, name)
        chart = None
        print(f"# {name}: step, per segment {{mode: (D, bits)}}")
        steps = (6.0, 8.5, 12.0, 17.0, 24.0, 34.0)
        for step in steps:
            r = pack(anim, out / f"calibrate-{name}.mkv", preset=preset, size=257, chart=chart,
                     overrides={"segment": 48, "quality": step})
            chart = r.atlas
            print(step, [{m: (round(d), b) for m, (d, b) in c.items()} for c in got[-1]], flush=True)
        costs = got[-len(steps):]
        for mode in ("frames", "transform"):  # -dD/dR between neighbouring steps, over the mean step squared
            slopes = [(b[mode][0] - a[mode][0]) / (a[mode][1] - b[mode][1]) / ((s0 + s1) / 2) ** 2
                      for s0, s1, before, after in zip(steps, steps[1:], costs, costs[1:])
                      for a, b in zip(before, after)]
            print(f"# {name} {mode}: dD/dR / step^2 {min(slopes):.2f} .. {max(slopes):.2f}")


def main() -> int:
    if "--calibrate" in sys.argv:
        sys.argv.remove("--calibrate")
        args = compare_arguments(__doc__, [], "mixed-segments-results")
        calibrate(args.out)
        return 0
    rules = RULES
    if "--rules" in sys.argv:
        at = sys.argv.index("--rules")
        rules = tuple(sys.argv[at + 1].split(","))
        del sys.argv[at:at + 2]
    args = compare_arguments(__doc__, [str(SHARED / n) for n in INPUTS], "mixed-segments-results")
    presets = rule_presets(args.out, rules) + list(PURE)
    families = [f"mix-{r}" for r in rules] + list(PURE)
    status = 0
    real = [p for p in args.inputs if p != "procedural"]
    runs = [(real, BPVS, "257", "64")]
    if "procedural" in args.inputs:
        from geovideo_bridge.samples import rigid_then_soft

        anim = rigid_then_soft(32)
        path = args.out / "procedural.npz"
        np.savez(path, positions=anim.positions, faces=anim.faces)
        runs.append(([str(path)], PROCEDURAL["bpvs"], PROCEDURAL["size"], PROCEDURAL["segment"]))
    for inputs, bpvs, size, segment in runs:
        args.inputs = inputs
        for name, doc, code in compared(args, ["-p", ",".join(presets), "--bpv", ",".join(f"{b:g}" for b in bpvs),
                                               "--eval-frames", "4", "--no-baselines", "--size", size,
                                               "--segment", segment]):
            status |= code
            print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames; mean PSNR dB (bpv); "
                  "segments: T transform, F I/P/B frames")
            print("\n".join(comparison(doc, families, bpvs)) + "\n", flush=True)
    if "procedural" in [Path(p).stem for p in runs[-1][0]]:
        jumps(args.out, anim, rules)
    return status


if __name__ == "__main__":
    sys.exit(main())
