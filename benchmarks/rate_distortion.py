"""Rate-distortion and speed of every coding path on the same chart (paper section 5.4).

    python benchmarks/rate_distortion.py                      # pcow and horse-gallop at 257
    python benchmarks/rate_distortion.py --frames 48 --bpv 1 2 4 8 --configs wavelet-i wavelet-p

For each sequence the chart is computed once (global cut, stretch-minimized). Each lossy
configuration is packed at every target rate with --bpv (the pipeline searches the codec's
quality knob), unpacked and measured: file bytes and bpv (all bytes), mean and worst-frame PSNR
of the symmetric RMS surface distance to the original mesh (pymeshlab both ways, % of the
bounding-box diagonal), encode frames/s of the final coding pass (container included; the
per-file setup and the rate search's extra passes are not counted) and unpack frames/s. Every lossless preset is packed once (pack verifies it by decoding).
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
from geovideo_bridge.compare.measure import eval_frames
from geovideo_bridge.pipeline import pack, unpack

from common import SHARED, animations, frame_errors_of
LOSSY = {  # name: (preset, overrides)
    "wavelet-i": ("wavelet", {"gop": 1}),
    "wavelet-p": ("wavelet", {"gop": 16, "bframes": 0}),
    "wavelet-pb": ("wavelet", {"gop": 16, "bframes": 1}),
    "x265": ("x265-crf", {}),
    "av1": ("av1-crf", {}),
    "j2k": ("j2k-lossy", {}),
}
LOSSLESS = ["ffv1-lossless", "ffv1-affine", "x265-lossless", "av1-lossless", "j2k-lossless", "exr-half", "exr-float"]


def measure(anim, path: Path, n_eval: int) -> dict:
    t0 = time.perf_counter()
    dec = unpack(path)
    t_dec = time.perf_counter() - t0
    _, psnr = frame_errors_of(anim, dec.positions, dec.grid.faces, eval_frames(anim.n_frames, n_eval))
    return {"psnr_mean": float(psnr.mean()), "psnr_min": float(psnr.min()), "decode_fps": anim.n_frames / t_dec}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / "pcow.npz"), str(SHARED / "horse-gallop")])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--frames", type=int, default=0, help="use only the first K frames (0 = all)")
    ap.add_argument("--bpv", nargs="*", type=float, default=[1, 2, 4, 8])
    ap.add_argument("--configs", nargs="*", default=list(LOSSY), choices=list(LOSSY))
    ap.add_argument("--lossless", nargs="*", default=LOSSLESS)
    ap.add_argument("--eval-frames", type=int, default=8)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    print(f"{'sequence':<13}{'config':<15}{'target':>7}{'bpv':>8}{'bytes':>10}{'PSNR mean':>10}{'PSNR min':>9}"
          f"{'enc f/s':>9}{'dec f/s':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, anim in animations(args.inputs):
            if args.frames:
                anim = replace(anim, positions=anim.positions[:args.frames])
            # one chart of the input's own vertices for every run, so pack does not weld (weld_tolerance=None)
            chart = build_chart(anim, chart_grid(args.size), ChartOptions(), max_grid=args.size - 1)
            out = Path(tmp) / "x.mkv"
            jobs = [(p, p, {}, None) for p in args.lossless] + [
                (c, LOSSY[c][0], LOSSY[c][1], b) for c in args.configs for b in args.bpv]
            for label, preset, overrides, target in jobs:
                ov = dict(overrides, **({"bpv": target} if target else {}))
                t0 = time.perf_counter()
                r = pack(anim, out, preset=preset, size=args.size, chart=chart, weld_tolerance=None, overrides=ov)
                m = measure(anim, out, args.eval_frames)
                row = {"sequence": name, "config": label, "preset": preset, "target_bpv": target, "bpv": r.bpv,
                       "bytes": r.bytes, "encode_fps": anim.n_frames / r.seconds["encode"],  # the final pass
                       "pack_seconds": time.perf_counter() - t0, "seconds": r.seconds, **m,
                       "frame_types": r.sideband.frame_types[:32],
                       "options": r.sideband.codec.options}
                rows.append(row)
                print(f"{name:<13}{label:<15}{target or 0:>7g}{r.bpv:>8.3f}{r.bytes:>10}{m['psnr_mean']:>10.2f}"
                      f"{m['psnr_min']:>9.2f}{row['encode_fps']:>9.1f}{m['decode_fps']:>9.1f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
