"""Where `gvb pack -p PRESET --quality Q --chart C` spends its time, stage by stage, on one thread.

    python benchmarks/pack_stages.py INPUT CHART [--preset wavelet] [--quality 344] [--size 257]
    PYTHONPATH=/path/to/other/tree python -P benchmarks/pack_stages.py ...   # that tree's pack

Stages, in the order pack runs them: read the input, weld and repair, load the chart, the sampling
matrix, the chart summary (stretch of every frame, for the sideband), the codes of every frame
(sampling and quantization), then one coding pass (what every pass of a rate search costs) split
by wrapping the functions that do the work: affine prediction (fit and apply), the wavelet
transform forward (analysis) and inverse (the encoder's reconstruction, for closed-loop prediction),
context classes, zero-tree flags, the entropy coder's model fitting (Writer.group) and ANS coding
(Writer.payload), the rest of the wavelet encoder (its own quantization loop) as the remainder, and
the container (write_gvb). The pass runs on one thread (pack's GOP pool or fork replaced), so the CPU
seconds of each stage add up (process CPU time; a tree that forks, forked.py, runs every stage in this
process on one thread; an older tree makes the codes of every frame on two threads); the machine's other
load shows in wall time, not in CPU time.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CPU = defaultdict(float)


def timed(owner, name: str, label: str) -> None:
    """Wrap owner.name so that its CPU seconds add up under label."""
    fn = getattr(owner, name)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        t = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            CPU[label] += time.process_time() - t

    setattr(owner, name, wrapper)


def stage(label: str, fn, *args, **kwargs):
    t, w = time.process_time(), time.perf_counter()
    out = fn(*args, **kwargs)
    CPU[label] += time.process_time() - t
    print(f"  {label:<34} {CPU[label]:7.3f} s CPU  {time.perf_counter() - w:7.3f} s wall", flush=True)
    return out


class OneThread:
    """Stands in for ThreadPoolExecutor(2) in coding/sequence.py: map in the calling thread."""

    def __init__(self, *_):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *_):
        return False

    def map(self, fn, items):
        return map(fn, items)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input")
    ap.add_argument("chart")
    ap.add_argument("--preset", default="wavelet")
    ap.add_argument("--quality", type=float, default=344.0)
    ap.add_argument("--size", type=int, default=257)
    args = ap.parse_args()

    t0 = time.perf_counter()
    from geovideo_bridge.chart.io import load_chart
    from geovideo_bridge.coding import get_codec, predict, sequence, wavelet, wavelet_entropy, wavelet_transform
    from geovideo_bridge.formats import load_animation
    from geovideo_bridge.gim.atlas import atlas_sampling_matrix, single_atlas
    from geovideo_bridge.gim.quantize import sequence_bbox
    from geovideo_bridge.presets import load_preset
    from geovideo_bridge.repair import DEFAULT_TOLERANCE, prepare
    pack_module = importlib.import_module("geovideo_bridge.pipeline.pack")  # the package's `pack` is the function
    print(f"# {args.input}, preset {args.preset}, quality {args.quality:g}, size {args.size}; imports "
          f"{time.perf_counter() - t0:.2f} s wall")

    try:  # a tree that forks (forked.py): every stage in this process, on one thread, so its CPU time adds up
        forked = importlib.import_module("geovideo_bridge.forked")
        forked.ENABLED, forked.ThreadPoolExecutor = False, OneThread
    except ImportError:
        pass
    anim = stage("read input", load_animation, args.input)
    prep = stage("weld and repair", prepare, anim, DEFAULT_TOLERANCE)
    chart = stage("load chart", load_chart, args.chart, prep.anim)
    atlas = single_atlas(chart, args.size)
    sampling = stage("sampling matrix", atlas_sampling_matrix, atlas, prep.anim.n_vertices)
    stage("chart summary (stretch)", pack_module.chart_summary, atlas, prep.anim)
    lo, hi = sequence_bbox(prep.anim.positions)
    if hasattr(pack_module, "sequence_codes"):
        codes = stage("codes of every frame", pack_module.sequence_codes, sampling, prep.anim.positions, args.size,
                      lo, hi, 16)
    else:  # a tree from before sequence_codes: frame by frame, as its pack did in every pass
        from geovideo_bridge.gim.quantize import quantize

        codes = stage("codes of every frame", lambda: np.stack([
            quantize((sampling @ p).reshape(args.size, args.size, 3), lo, hi, 16) for p in prep.anim.positions]))

    settings = load_preset(args.preset)
    codec = get_codec(settings["codec"])
    plan = pack_module.coding_plan(settings, {"quality": args.quality})
    if hasattr(sequence, "ThreadPoolExecutor"):  # a tree whose GOPs go to a thread pool
        sequence.ThreadPoolExecutor = OneThread
    timed(sequence, "choose_maps", "pass: affine fit")
    timed(sequence, "predict", "pass: affine prediction")
    timed(wavelet_transform.Plan, "forward", "pass: wavelet forward")
    timed(wavelet_transform.Plan, "inverse", "pass: wavelet inverse (recon)")
    timed(wavelet, "context_classes", "pass: context classes")
    timed(wavelet, "any_child", "pass: zero-tree flags")
    timed(wavelet_entropy.Writer, "group", "pass: models (Writer.group)")
    timed(wavelet_entropy.Writer, "payload", "pass: ANS (Writer.payload)")
    timed(codec, "encode", "pass: codec.encode")
    n = anim.n_frames
    with tempfile.TemporaryDirectory() as tmp:
        coded = stage("one coding pass", sequence.encode_sequence, lambda t: codes[t].astype("float64"), n,
                      args.size, anim.fps, codec, plan, Path(tmp) / "track.mkv")
        sideband = pack_module.make_sideband(prep, atlas, settings, codec, lo, hi, 16)
        side = pack_module.coded_sideband(sideband, coded, plan)
        from geovideo_bridge.container.sideband import encode_sideband

        stage("container (write_gvb)", pack_module.write_gvb, Path(tmp) / "out.mkv", coded.track,
              encode_sideband(side, "x"), [], codec_id=codec.codec_id, size=args.size, fps=anim.fps,
              keyframes=coded.keyframes)
    parts = [k for k in CPU if k.startswith("pass: ") and k != "pass: codec.encode"]
    rest = CPU["pass: codec.encode"] - sum(CPU[k] for k in parts if k.startswith(("pass: wavelet", "pass: context",
                                                                                  "pass: zero", "pass: models",
                                                                                  "pass: ANS")))
    print(f"# the coding pass, {n} frames, CPU seconds (one thread) and ms a frame:")
    for k in parts:
        print(f"  {k:<34} {CPU[k]:7.3f} s  {1000 * CPU[k] / n:6.2f} ms")
    if codec.name == "wavelet":
        print(f"  {'pass: rest of the wavelet encoder':<34} {rest:7.3f} s  {1000 * rest / n:6.2f} ms")
    other = CPU["one coding pass"] - sum(CPU[k] for k in parts) - (rest if codec.name == "wavelet" else 0)
    print(f"  {'pass: the rest (sequence coder)':<34} {other:7.3f} s  {1000 * other / n:6.2f} ms")
    print(f"  {'pass: total':<34} {CPU['one coding pass']:7.3f} s  {n / CPU['one coding pass']:6.1f} frames/s "
          "on one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
