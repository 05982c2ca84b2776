"""One coding pass of pack (every closed GOP of a sequence) on one thread, two threads and this process
plus a forked child (forked.py), interleaved in one process, wall and CPU seconds (children included).

    python benchmarks/pass_workers.py INPUT CHART [--preset wavelet] [--quality 340.5] [--size 257] [--repeat 2]

The blocks of every way are compared (they must be the same bytes).
"""

from __future__ import annotations

import argparse
import importlib
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # python -P leaves the script's folder off the path
from pack_stages import OneThread  # noqa: E402 - map in the calling thread


def cpu() -> float:
    """User + system seconds of this process and its finished children."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input")
    ap.add_argument("chart")
    ap.add_argument("--preset", default="wavelet")
    ap.add_argument("--quality", type=float, default=340.5)
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()

    from concurrent.futures import ThreadPoolExecutor

    from geovideo_bridge import forked
    from geovideo_bridge.chart.io import load_chart
    from geovideo_bridge.coding import get_codec, sequence
    from geovideo_bridge.formats import load_animation
    from geovideo_bridge.gim.atlas import atlas_sampling_matrix, single_atlas
    from geovideo_bridge.gim.quantize import sequence_bbox
    from geovideo_bridge.presets import load_preset
    from geovideo_bridge.repair import DEFAULT_TOLERANCE, prepare
    pack = importlib.import_module("geovideo_bridge.pipeline.pack")

    prep = prepare(load_animation(args.input), DEFAULT_TOLERANCE)
    atlas = single_atlas(load_chart(args.chart, prep.anim), args.size)
    lo, hi = sequence_bbox(prep.anim.positions)
    codes = pack.sequence_codes(atlas_sampling_matrix(atlas, prep.anim.n_vertices), prep.anim.positions, args.size,
                                lo, hi, 16)
    settings = load_preset(args.preset)
    codec, plan = get_codec(settings["codec"]), pack.coding_plan(settings, {"quality": args.quality})
    n = prep.anim.n_frames
    ways = {"one thread": (False, OneThread), "two threads": (False, ThreadPoolExecutor),
            "forked": (True, ThreadPoolExecutor)}
    print(f"# {args.input}, preset {args.preset}, quality {args.quality:g}, size {args.size}, {n} frames")
    blocks = {}
    for _ in range(args.repeat):
        for label, (fork, pool) in ways.items():
            forked.ENABLED, forked.ThreadPoolExecutor = fork, pool
            t, c = time.perf_counter(), cpu()
            coded = sequence.encode_sequence(lambda i: codes[i].astype(np.float64), n, args.size, prep.anim.fps,
                                             codec, plan)
            wall = time.perf_counter() - t
            blocks.setdefault(label, coded.track)
            print(f"  {label:<12} wall {wall:6.3f} s  cpu {cpu() - c:6.3f} s  {n / wall:6.1f} frames/s", flush=True)
    same = len({b"".join(track) for track in blocks.values()}) == 1
    print(f"# blocks {'identical' if same else 'DIFFER'} across the ways")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
