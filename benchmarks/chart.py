"""Cut and parametrization benchmark: the paper's Figure 4 and 5 experiments on our data.

    python benchmarks/chart.py                            # pcow, horse-gallop, face-poses at 129 and 257
    python benchmarks/chart.py --inputs samples/torus.npz --sizes 257 --single-frames 0 8

For each sequence and size, five charts: minimal cut + Floater; frame-0 cut + Floater (the
pipeline before stretch minimization); global cut + Floater; global cut + stretch-minimized;
frame-0 cut + stretch-minimized. Then, for --single-frames K..., the cut grown on frame K alone
with the stretch parametrization, to compare the global cut with the best single-frame cut.

Per chart: cut time, growth steps, parametrization time, mean and worst-face L2 stretch (frame
average), and the lossless remeshing error: each frame sampled, quantized to 16 bits, welded into
the grid mesh and compared with the original by symmetric RMS surface distance (pymeshlab,
both directions), in % of the bounding-box diagonal, and PSNR; mean and worst frame over
--eval-frames evenly spaced frames.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from geovideo_bridge.chart.chart import ChartOptions, build_chart, stretch_summary
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.compare.measure import eval_frames
from geovideo_bridge.gim.gridmesh import grid_mesh
from geovideo_bridge.gim.quantize import dequantize, quantize, sequence_bbox
from geovideo_bridge.gim.sampling import sampling_matrix
from geovideo_bridge.gim.seams import seam_groups

from common import SHARED, animations, frame_errors_of

CONFIGS = {
    "minimal+floater": ChartOptions(cut="minimal", param="floater"),
    "frame0+floater": ChartOptions(cut="frame", cut_frame=0, param="floater"),
    "global+floater": ChartOptions(cut="global", param="floater"),
    "global+stretch": ChartOptions(cut="global", param="stretch"),
    "frame0+stretch": ChartOptions(cut="frame", cut_frame=0, param="stretch"),
}


def remeshing_error(anim, chart, size: int, frames: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(RMS % of diagonal, PSNR dB) per evaluated frame of the 16-bit lossless geometry video."""
    s = sampling_matrix(chart, anim.n_vertices, size)
    grid = grid_mesh(size, seam_groups(chart, size))
    lo, hi = sequence_bbox(anim.positions)
    meshes = {t: dequantize(quantize(s @ anim.positions[t], lo, hi), lo, hi)[grid.vertex_pixels] for t in frames}
    return frame_errors_of(anim, meshes, grid.faces, frames)


def run(anim, name: str, size: int, label: str, options: ChartOptions, n_eval: int) -> dict:
    t0 = time.perf_counter()
    chart = build_chart(anim, chart_grid(size), options, max_grid=size - 1)
    total = time.perf_counter() - t0
    pick = eval_frames(anim.n_frames, n_eval)
    stretch = stretch_summary(chart, anim.positions[pick])
    rms, psnr = remeshing_error(anim, chart, size, pick)
    return {"sequence": name, "size": size, "config": label, "cut_s": chart.seconds["cut"],
            "steps": chart.info["cut_steps"], "param_s": chart.seconds["param"], "chart_s": total,
            "mean_l2": float(np.mean([x["mean_l2_stretch"] for x in stretch])),
            "worst_l2": float(np.max([x["max_l2_stretch"] for x in stretch])),
            "rms_mean_pct": float(rms.mean()), "rms_max_pct": float(rms.max()),
            "psnr_mean": float(psnr.mean()), "psnr_min": float(psnr.min()), "eval_frames": len(pick)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*",
                    default=[str(SHARED / n) for n in ("pcow.npz", "horse-gallop", "face-poses.npz")])
    ap.add_argument("--sizes", nargs="*", type=int, default=[129, 257])
    ap.add_argument("--configs", nargs="*", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--single-frames", nargs="*", type=float, default=[0.25, 0.5, 0.75, 1.0],
                    help="frames for single-frame cuts, as fractions of the sequence (0 to 1)")
    ap.add_argument("--eval-frames", type=int, default=8)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    print(f"{'sequence':<12}{'size':>5} {'config':<18}{'cut s':>7}{'steps':>6}{'param s':>8}{'mean L2':>8}"
          f"{'worst L2':>9}{'RMS% mean':>10}{'RMS% max':>9}{'PSNR mean':>10}{'PSNR min':>9}")
    for name, anim in animations(args.inputs):
        configs = {k: CONFIGS[k] for k in args.configs}
        for frac in args.single_frames:
            k = int(round(frac * (anim.n_frames - 1)))
            configs[f"frame{k}+stretch"] = ChartOptions(cut="frame", cut_frame=k, param="stretch")
        for size in args.sizes:
            for label, options in configs.items():
                r = run(anim, name, size, label, options, args.eval_frames)
                rows.append(r)
                print(f"{name:<12}{size:>5} {label:<18}{r['cut_s']:>7.2f}{r['steps']:>6}{r['param_s']:>8.2f}"
                      f"{r['mean_l2']:>8.3f}{r['worst_l2']:>9.3g}{r['rms_mean_pct']:>10.5f}{r['rms_max_pct']:>9.5f}"
                      f"{r['psnr_mean']:>10.2f}{r['psnr_min']:>9.2f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
