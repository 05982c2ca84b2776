"""One affine map per frame or one per chart (issue 12, item 2's prediction), coded and measured.

    PYTHONPATH=$PWD python benchmarks/chart_affine.py [--frames 64] [--eval 8] [--bpv 1,2,4] [--only chicken]
                                                      [--no-lossless]

For chickenCrossing (the first --frames frames, 41 parts, at 257) and MorphStressTest (9 parts, at
the size gvb chooses), each of ffv1-affine (lossless) and wavelet-pb at every --bpv is packed three
times in the same run: with --affine frame, with --affine chart, and with the default (auto: both
coded, the better kept). Per run: bytes, bits per welded vertex (and how far from the target),
worst and mean remeshing PSNR over --eval evenly spaced frames (compare.measure: symmetric RMS
surface distance to the input, on the bounding-box diagonal), every closed part's grid mesh
watertight at every level of detail after decoding, seams closed (every seam group's pixels hold
one position in every decoded frame), and the pack time. Auto must give the very file of the kind
it says it chose. x265-crf is not run: lossy stream codecs use their own inter prediction, no
affine maps (coding/sequence.py predicts), so the kind of map does not apply to them.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from common import SHARED
from multipart import watertight

from geovideo_bridge.compare.measure import eval_frames, frame_errors, summarize
from geovideo_bridge.formats import load_animation
from geovideo_bridge.pipeline import file_info, pack, read_header, unpack


def seams_closed(path: Path) -> bool:
    """Every seam group's pixels hold one position in every decoded frame (level 0)."""
    sb = read_header(path)
    d = unpack(path, keep_images=True)
    flat = d.images.reshape(len(d.frames), -1, 3)
    return all(np.array_equal(flat[:, list(g)], np.repeat(flat[:, g[:1]], len(g), axis=1)) for g in sb.seams.groups)


def run(anim, atlas, path: Path, preset: str, bpv: float | None, affine: str | None, frames: list[int],
        size: int) -> dict:
    said: list[str] = []
    overrides = {k: v for k, v in (("bpv", bpv), ("affine", affine)) if v is not None}
    t0 = time.perf_counter()
    r = pack(anim, path, preset=preset, size=size, chart=atlas, overrides=overrides, say=said.append)
    seconds = time.perf_counter() - t0
    d = unpack(path, frames=frames)
    s = summarize(frames, frame_errors(anim, frames, ((d.positions[i], d.faces) for i in range(len(frames)))))
    closed = int(r.prepared.parts.closed.sum())
    return {"bytes": r.bytes, "bpv": r.bpv, "worst": s["psnr_worst"], "mean": s["psnr_mean"], "seconds": seconds,
            "affine": file_info(path)["affine"], "sha": hashlib.sha256(path.read_bytes()).hexdigest(),
            "watertight": watertight(path, closed), "seams": seams_closed(path), "closed": closed,
            "why": next((m for m in said if m.startswith("affine:")), ""), "atlas": r.atlas}


def line(name: str, kind: str, bpv: float | None, x: dict) -> str:
    off = "" if bpv is None else f" ({100 * (x['bpv'] / bpv - 1):+.1f} % off)"
    return (f"  {kind:<9} {x['bytes']:>9} bytes {x['bpv']:8.3f} bpv{off}; PSNR worst {x['worst']:.2f} dB, mean "
            f"{x['mean']:.2f}; {x['closed']} closed parts watertight at every level: "
            f"{'yes' if x['watertight'] else 'NO'}; seams closed: {'yes' if x['seams'] else 'NO'}; {x['seconds']:.0f} s")


def bench(name: str, anim, size: int | None, bpvs: list[float], n_eval: int, work: Path, lossless: bool) -> None:
    frames = eval_frames(anim.n_frames, n_eval)
    atlas = None
    for preset, bpv in [("ffv1-affine", None)] * lossless + [("wavelet-pb", b) for b in bpvs]:
        runs = {}
        for kind in ("frame", "chart", None):  # per frame, per chart, auto
            x = run(anim, atlas, work / f"{name}-{kind}.mkv", preset, bpv, kind, frames, size)
            atlas, size = x["atlas"], x["atlas"].size  # the atlas of the first run, reused
            runs[kind or "auto"] = x
        f, c, a = runs["frame"], runs["chart"], runs["auto"]
        same = "frame" if a["sha"] == f["sha"] else "chart" if a["sha"] == c["sha"] else "NEITHER"
        print(f"{name} [{anim.n_frames} frames, {len(atlas.charts)} charts, {size}x{size}] {preset}"
              f"{'' if bpv is None else f' @ {bpv:g} bpv'}: per chart / per frame bytes {c['bytes'] / f['bytes']:.3f}x, "
              f"PSNR worst {c['worst'] - f['worst']:+.2f} dB, mean {c['mean'] - f['mean']:+.2f} dB; auto chose "
              f"{a['affine']} (file identical to the forced per-{same} file)")
        for kind, x in runs.items():
            print(line(name, kind, bpv, x))
        print(f"  auto's log: {a['why']}")
        sys.stdout.flush()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=64, help="first frames of chickenCrossing")
    ap.add_argument("--eval", type=int, default=8, help="evaluated frames per run")
    ap.add_argument("--bpv", default="1,2,4", help="wavelet-pb target rates (none: only ffv1-affine)")
    ap.add_argument("--no-lossless", dest="lossless", action="store_false", help="no ffv1-affine runs")
    ap.add_argument("--only", choices=("chicken", "morph"), help="one input only")
    args = ap.parse_args()
    bpvs = [] if args.bpv == "none" else [float(b) for b in args.bpv.split(",")]
    work = Path(tempfile.mkdtemp(prefix="gvb-chart-affine-"))
    chicken, morph = SHARED / "chickenCrossing.npz", SHARED / "gltf" / "MorphStressTest.gltf"
    if chicken.exists() and args.only != "morph":
        full = load_animation(chicken)
        bench("chickenCrossing", replace(full, positions=full.positions[:args.frames]), 257, bpvs, args.eval, work,
              args.lossless)
    if morph.exists() and args.only != "chicken":
        bench("MorphStressTest", load_animation(morph), None, bpvs, args.eval, work, args.lossless)
    return 0


if __name__ == "__main__":
    sys.exit(main())
