"""Instructions per frame of the wavelet coding pass that `pack -p wavelet` runs, counted by valgrind
(a count that another process's load does not change), for one or more checkouts.

    python benchmarks/encode_instructions.py INPUT CHART --tree /path/to/old --tree . [--step 340.4] [--frames 32]

The codes of every frame (sampling and quantization at --size) are made once, here, and saved; for
each tree `valgrind --tool=callgrind` runs a fresh interpreter (one thread, no fork) that codes them
as pack's passes do (closed GOPs of 16, affine P-frames, encode_sequence): the first --frames frames
at full size and --step (a final pass's or a sample probe's work), and every frame of the rate
search's proxy (every 4th pixel, step 64: the first probe's setting). The same run coding no frame is
subtracted (interpreter, imports, loading the codes) and the difference divided by the frames. The
blocks' hash is printed: it must be the same for every tree. Needs valgrind on PATH; slow (about 50x).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = """
import hashlib, sys
import numpy as np
import geovideo_bridge.forked as forked
forked.ENABLED = False
from geovideo_bridge.coding import get_codec, sequence
codes = np.load(sys.argv[1], mmap_mode="r")[:int(sys.argv[2])]
if sys.argv[4] == "proxy":
    codes = np.ascontiguousarray(codes[:, ::4, ::4])
plan = sequence.Plan(gop=16, options={"step": float(sys.argv[3])})
if len(codes):
    coded = sequence.encode_sequence(lambda i: codes[i].astype(np.float64), len(codes), codes.shape[1], 30.0,
                                     get_codec("wavelet"), plan)
    print(hashlib.sha256(b"".join(coded.track)).hexdigest()[:12])
"""


def counted(tree: Path, codes: str, frames: int, step: float, kind: str) -> tuple[int, str]:
    """(instructions, blocks' hash) of the child coding `frames` frames with tree."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, "-P",
                           "-c", CHILD, codes, str(frames), str(step), kind], env=env, capture_output=True,
                          text=True, check=True)
    return int(re.search(r"Collected : (\d+)", proc.stderr).group(1)), proc.stdout.strip()


def save_codes(input_path: str, chart: str, size: int, out: str) -> int:
    """Save the uint16 codes (T, N, N, 3) of every frame, as pack makes them; returns T."""
    import importlib

    from geovideo_bridge.chart.io import load_chart
    from geovideo_bridge.formats import load_animation
    from geovideo_bridge.gim.atlas import atlas_sampling_matrix, single_atlas
    from geovideo_bridge.gim.quantize import sequence_bbox
    from geovideo_bridge.repair import DEFAULT_TOLERANCE, prepare

    pack = importlib.import_module("geovideo_bridge.pipeline.pack")
    prep = prepare(load_animation(input_path), DEFAULT_TOLERANCE)
    atlas = single_atlas(load_chart(chart, prep.anim), size)
    lo, hi = sequence_bbox(prep.anim.positions)
    codes = pack.sequence_codes(atlas_sampling_matrix(atlas, prep.anim.n_vertices), prep.anim.positions, size, lo,
                                hi, 16)
    np.save(out, np.asarray(codes))
    return len(codes)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input")
    ap.add_argument("chart")
    ap.add_argument("--tree", action="append", type=Path, help="checkout to measure (default: this one)")
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--step", type=float, default=340.4, help="the wavelet step at full size")
    ap.add_argument("--frames", type=int, default=32, help="frames coded at full size")
    args = ap.parse_args()
    trees = [t.resolve() for t in args.tree or [Path(__file__).resolve().parents[1]]]
    with tempfile.TemporaryDirectory() as tmp:
        codes = f"{tmp}/codes.npy"
        n = save_codes(args.input, args.chart, args.size, codes)
        print(f"# {args.input} at {args.size}: million instructions per frame coded (one thread), blocks' hash")
        base = {t: counted(t, codes, 0, 64.0, "full")[0] for t in trees}
        for label, frames, step, kind in ((f"{args.size}, step {args.step:g}", min(args.frames, n), args.step, "full"),
                                          (f"proxy {(args.size - 1) // 4 + 1}, step 64", n, 64.0, "proxy")):
            cells, first = [], None
            for t in trees:
                total, digest = counted(t, codes, frames, step, kind)
                per = (total - base[t]) / frames / 1e6
                first = per if first is None else first
                cells.append(f"[{len(cells)}] {per:7.2f} ({digest})" + ("" if len(cells) == 0 else f" {per / first:.2f}x"))
            print(f"{label:<22} {frames:4d} frames  " + "  ".join(cells), flush=True)
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
