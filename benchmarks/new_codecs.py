"""The presets of the bundled ffmpeg's other encoders against x265-crf and av1-crf, on one chart.

    python benchmarks/new_codecs.py                       # pcow, first 48 frames, 257, 2 and 4 bpv
    python benchmarks/new_codecs.py --bpv 1 2 4 8 --configs vp9 svtav1

As benchmarks/rate_distortion.py (whose measure it uses): each lossy configuration is packed at
every target rate with --bpv, unpacked and measured (bytes and bpv of the whole file, mean and
worst-frame PSNR of the symmetric surface distance, encode frames/s of the final coding pass,
unpack frames/s) plus the seconds of the whole pack with its rate search; each lossless preset
is packed once (pack verifies it by decoding).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.pipeline import pack

from common import SHARED, animations
from rate_distortion import measure

LOSSY = {"x265": "x265-crf", "av1": "av1-crf", "vp9": "vp9-crf", "svtav1": "svtav1-crf", "vvc": "vvc-crf"}
LOSSLESS = ["vp9-lossless"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / "pcow.npz")])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--frames", type=int, default=48, help="use only the first K frames (0 = all)")
    ap.add_argument("--bpv", nargs="*", type=float, default=[2, 4])
    ap.add_argument("--configs", nargs="*", default=list(LOSSY), choices=list(LOSSY))
    ap.add_argument("--lossless", nargs="*", default=LOSSLESS)
    ap.add_argument("--eval-frames", type=int, default=6)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    print(f"{'sequence':<10}{'preset':<14}{'target':>7}{'bpv':>8}{'bytes':>10}{'PSNR mean':>10}{'PSNR min':>9}"
          f"{'enc f/s':>9}{'dec f/s':>9}{'pack s':>8}  knob")
    with tempfile.TemporaryDirectory() as tmp:
        for name, anim in animations(args.inputs):
            if args.frames:
                anim = replace(anim, positions=anim.positions[:args.frames])
            # one chart of the input's own vertices for every run, so pack does not weld (weld_tolerance=None)
            chart = build_chart(anim, chart_grid(args.size), ChartOptions(), max_grid=args.size - 1)
            out = Path(tmp) / "x.mkv"
            jobs = [(p, None) for p in args.lossless] + [(LOSSY[c], b) for c in args.configs for b in args.bpv]
            for preset, target in jobs:
                t0 = time.perf_counter()
                r = pack(anim, out, preset=preset, size=args.size, chart=chart, weld_tolerance=None,
                         overrides={"bpv": target} if target else {})
                seconds = time.perf_counter() - t0
                m = measure(anim, out, args.eval_frames)
                options = r.sideband.codec.options
                row = {"sequence": name, "preset": preset, "target_bpv": target, "bpv": r.bpv, "bytes": r.bytes,
                       "encode_fps": anim.n_frames / r.seconds["encode"], "pack_seconds": seconds,
                       "seconds": r.seconds, **m, "options": options}
                rows.append(row)
                knob = " ".join(f"{k}={v}" for k, v in options.items() if k in ("crf", "qp", "lossless"))
                print(f"{name:<10}{preset:<14}{target or 0:>7g}{r.bpv:>8.3f}{r.bytes:>10}{m['psnr_mean']:>10.2f}"
                      f"{m['psnr_min']:>9.2f}{row['encode_fps']:>9.1f}{m['decode_fps']:>9.1f}{seconds:>8.1f}  {knob}",
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
