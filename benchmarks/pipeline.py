"""End-to-end benchmark: chart, pack and unpack speed, file size and reconstruction error.

    python benchmarks/pipeline.py                       # horse-gallop and pcow at 65, 129, 257
    python benchmarks/pipeline.py --inputs ../shared/data/face-poses.npz --sizes 257 --eval-frames 0

Prints one row per (sequence, size) and writes the rows as JSON (--json). Error is the symmetric
RMS surface distance (pymeshlab, both directions, the larger), in % of each original frame's
bounding-box diagonal, and PSNR = 20 log10(diagonal / RMS); measured on --eval-frames evenly
spaced frames (0 = every frame).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path


from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.compare.measure import eval_frames
from geovideo_bridge.pipeline import pack, unpack

from common import SHARED, animations, frame_errors_of


def run_one(anim, size: int, n_eval: int, workdir: Path) -> dict:
    t0 = time.perf_counter()
    # one chart of the input's own vertices for every run, so pack does not weld (weld_tolerance=None)
    chart = build_chart(anim, chart_grid(size), ChartOptions(), max_grid=size - 1)
    t_chart = time.perf_counter() - t0
    out = workdir / f"bench-{size}.mkv"
    result = pack(anim, out, size=size, chart=chart, weld_tolerance=None)
    t_pack = result.seconds["setup"] + result.seconds["encode"]
    t0 = time.perf_counter()
    decoded = unpack(out)
    t_unpack = time.perf_counter() - t0
    T = anim.n_frames
    pick = eval_frames(T, n_eval or T)
    rms, psnr = frame_errors_of(anim, decoded.positions, decoded.grid.faces, pick)
    return {
        "size": size, "frames": T, "vertices": anim.n_vertices,
        "cut_s": chart.seconds["cut"], "param_s": chart.seconds["param"], "chart_s": t_chart,
        "cut_steps": chart.info["cut_steps"], "mean_l2_stretch": chart.info["mean_l2_stretch"],
        "pack_fps": T / t_pack, "unpack_fps": T / t_unpack,
        "bytes": result.bytes, "bpv": result.bpv,
        "rms_mean_pct": float(rms.mean()), "rms_max_pct": float(rms.max()),
        "psnr_mean_db": float(psnr.mean()), "psnr_min_db": float(psnr.min()), "eval_frames": len(pick),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / "horse-gallop"), str(SHARED / "pcow.npz")])
    ap.add_argument("--sizes", nargs="*", type=int, default=[65, 129, 257])
    ap.add_argument("--eval-frames", type=int, default=12, help="frames measured for error (0 = all)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args()
    rows = []
    header = (f"{'sequence':<14}{'size':>5}{'cut s':>7}{'param s':>8}{'steps':>6}{'pack f/s':>9}{'unpack f/s':>11}"
              f"{'bytes':>11}{'bpv':>9}{'RMS% mean':>10}{'RMS% max':>9}{'PSNR dB':>8}")
    print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print(header)
    with tempfile.TemporaryDirectory() as tmp:
        for name, anim in animations(args.inputs):
            for size in args.sizes:
                r = run_one(anim, size, args.eval_frames, Path(tmp))
                r["sequence"] = name
                rows.append(r)
                print(f"{name:<14}{size:>5}{r['cut_s']:>7.2f}{r['param_s']:>8.2f}{r['cut_steps']:>6}"
                      f"{r['pack_fps']:>9.1f}{r['unpack_fps']:>11.1f}{r['bytes']:>11}{r['bpv']:>9.2f}"
                      f"{r['rms_mean_pct']:>10.4f}{r['rms_max_pct']:>9.4f}{r['psnr_mean_db']:>8.1f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
