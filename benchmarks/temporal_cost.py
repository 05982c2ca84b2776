"""What the temporal transform costs against wavelet-pb: whole packs (rate search included) and whole
unpacks, CPU and wall seconds, in fresh interpreters, checkouts and presets interleaved.

    python benchmarks/temporal_cost.py --tree /path/to/old --tree . --bpv 1
    python benchmarks/temporal_cost.py --inputs ../shared/data/crane.npz --bpv 1 2 --repeat 3

Per input: a chart saved once at --size (`gvb chart`), then per target rate and repeat, for every
tree and every preset (wavelet-pb, and wavelet-pca with align = false, true and "auto", written to
--out): `gvb pack INPUT --chart CHART --size N -p PRESET --bpv B -q` and `gvb unpack OUT.mkv --format
npz -q`. Prints the median CPU seconds (user + system, of the child) and wall seconds of each, the
ratios against wavelet-pb's in the same tree, and whether each preset's file is byte-identical
across the trees. Results in benchmarks/results-temporal-cost.txt.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import SHARED, existing

INPUTS = ("horse-gallop", "pcow.npz", "crane.npz")
ALIGN = {"off": "false", "true": "true", "auto": '"auto"'}


def timed(command: list[str], tree: Path) -> tuple[float, float]:
    """(CPU seconds of the child, wall seconds) of a gvb command run with tree's package."""
    code = "import sys; from geovideo_bridge.cli import main; sys.argv[0] = 'gvb'; sys.exit(main())"
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-P", "-c", code, *command], env=env, check=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / n) for n in INPUTS])
    ap.add_argument("--tree", action="append", type=Path, help="checkout (repeatable; default this one)")
    ap.add_argument("--bpv", type=float, nargs="*", default=[1.0])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--align", nargs="*", default=list(ALIGN), choices=list(ALIGN), help="wavelet-pca variants")
    ap.add_argument("--out", type=Path, default=Path("temporal-cost"))
    args = ap.parse_args()
    trees = args.tree or [Path(__file__).resolve().parents[1]]
    args.out.mkdir(parents=True, exist_ok=True)
    text = (trees[-1] / "geovideo_bridge" / "presets" / "wavelet-pca.toml").read_text()
    presets = {"wavelet-pb": "wavelet-pb"}
    for name in args.align:
        presets[f"pca-align-{name}"] = path = str(args.out / f"wavelet-pca-align-{name}.toml")
        Path(path).write_text(re.sub(r"\nalign = [^\n]*", "", text).replace("[temporal]\n", f"[temporal]\nalign = {ALIGN[name]}\n"))
    print(f"# trees: " + ", ".join(f"[{i}] {t}" for i, t in enumerate(trees)) + f"; median of {args.repeat}; "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    for path in existing(args.inputs):
        name = Path(path).stem
        chart = args.out / f"{name}.chart"
        if not chart.exists():
            timed(["chart", path, "--size", str(args.size), "-o", str(chart), "-q"], trees[-1])
        for bpv in args.bpv:
            runs: dict[tuple[int, str], dict[str, list]] = {}
            for _ in range(args.repeat):
                for label, preset in presets.items():
                    for i, tree in enumerate(trees):
                        mkv = args.out / f"{name}-{bpv:g}-{label}-{i}.mkv"
                        r = runs.setdefault((i, label), {"pack": [], "unpack": []})
                        r["pack"].append(timed(["pack", path, "--chart", str(chart), "--size", str(args.size), "-p", preset,
                                                "--bpv", f"{bpv:g}", "-o", str(mkv), "--force", "-q"], tree))
                        r["unpack"].append(timed(["unpack", str(mkv), "--format", "npz", "-o", str(mkv.with_suffix(".npz")),
                                                  "--force", "-q"], tree))
            print(f"{name} @ {bpv:g} bpv (load {os.getloadavg()[0]:.1f})")
            for i in range(len(trees)):
                med = {label: {k: tuple(statistics.median(x[j] for x in v) for j in (0, 1)) for k, v in runs[i, label].items()}
                       for label in presets}
                for label in presets:
                    mkv = args.out / f"{name}-{bpv:g}-{label}-{i}.mkv"
                    same = "" if i == 0 else ("  file = [0]'s" if mkv.read_bytes() ==
                                              (args.out / f"{name}-{bpv:g}-{label}-0.mkv").read_bytes() else "  file differs from [0]'s")
                    (pc, pw), (uc, uw) = med[label]["pack"], med[label]["unpack"]
                    (bc, bw), (dc, dw) = med["wavelet-pb"]["pack"], med["wavelet-pb"]["unpack"]
                    print(f"  [{i}] {label:16s} {mkv.stat().st_size:8d} B  pack cpu {pc:6.2f} wall {pw:6.2f} "
                          f"(x{pc / bc:.2f} / x{pw / bw:.2f} wavelet-pb)  unpack cpu {uc:5.2f} wall {uw:5.2f} "
                          f"(x{uc / dc:.2f} / x{uw / dw:.2f}){same}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
