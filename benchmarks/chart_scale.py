"""Chart time and peak memory on a large procedural sequence (default: 40962 vertices, 48 frames).

    python benchmarks/chart_scale.py [--subdivisions 6] [--frames 48]

An icosphere with three long fingers that bend and grow over time, so the cut has work to do.
Prints the cut and parametrization times, growth steps, stretch and the process's peak RSS.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np
import trimesh

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid


def fingers(subdivisions: int, frames: int) -> Animation:
    base = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(base.vertices)
    tips = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float)
    out = []
    for t in range(frames):
        phase = t / max(frames - 1, 1)
        p = v.copy()
        for k, d in enumerate(tips):
            w = np.exp(-30 * np.sum((v - d) ** 2, axis=1))
            grow = 2.0 * (0.5 + 0.5 * np.sin(2 * np.pi * (phase + k / 3)))
            side = np.roll(d, 1) * np.sin(2 * np.pi * phase) * 0.5
            p += w[:, None] * (grow * d + side * w[:, None])
        out.append(p)
    return Animation(np.asarray(base.faces, dtype=np.int64), np.stack(out), 30.0, f"fingers-{len(v)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, default=6)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--size", type=int, default=257)
    args = ap.parse_args()
    anim = fingers(args.subdivisions, args.frames)
    t0 = time.perf_counter()
    chart = build_chart(anim, chart_grid(args.size), ChartOptions(), max_grid=args.size - 1)
    total = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{anim.source}: {anim.n_vertices} vertices, {anim.n_frames} frames; global cut over "
          f"{len(chart.info['cut_frames'])} frames, {chart.info['cut_steps']} steps in {chart.seconds['cut']:.1f} s; "
          f"stretch parametrization {chart.seconds['param']:.1f} s; total {total:.1f} s; "
          f"mean L2 stretch {chart.info['mean_l2_stretch']:.3f}; peak RSS {peak:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
