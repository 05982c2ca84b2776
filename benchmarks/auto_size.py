"""Calibration of the automatic image size: worst-frame remeshing PSNR per image size.

    PYTHONPATH=$PWD python benchmarks/auto_size.py [--sizes 65 129 257] [--frames 6]

Each input is welded and repaired (geovideo_bridge.repair.prepare), packed losslessly (ffv1-lossless)
at each size, unpacked, and compared with the prepared input (symmetric RMS surface distance,
benchmarks/common.frame_errors_of, on evenly spaced frames). Prints one row per input: vertices,
samples per vertex and worst-frame PSNR at each size, and the size repair.choose_size picks.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from common import SHARED, animations, frame_errors_of

from geovideo_bridge.compare.measure import eval_frames
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.repair import choose_size, prepare

INPUTS = ["gltf/RiggedFigure.gltf", "gltf/AnimatedMorphSphere.gltf", "pcow.npz", "horse-gallop", "crane.npz"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[65, 129, 257])
    ap.add_argument("--frames", type=int, default=6, help="frames compared per input (evenly spaced)")
    args = ap.parse_args()
    head = f"{'input':<22}{'welded v':>9}" + "".join(f"{f'{n}: s/v  dB':>16}" for n in args.sizes) + "  chosen"
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        for name, anim in animations([str(SHARED / p) for p in INPUTS]):
            prep = prepare(anim)
            a = prep.anim
            frames = eval_frames(a.n_frames, args.frames)
            row = f"{name:<22}{prep.n_welded:>9}"
            for n in args.sizes:
                out = Path(tmp) / f"{name}-{n}.mkv"
                pack(a, out, preset="ffv1-lossless", size=n)
                d = unpack(out, frames=[int(t) for t in frames])
                decoded = dict(zip(d.frames, d.positions))  # display index -> (M, 3)
                _, psnr = frame_errors_of(a, decoded, d.faces, frames)
                row += f"{n * n / prep.n_welded:>10.1f}{psnr.min():>6.1f}"
            print(row + f"  {choose_size(prep.n_welded, prep.parts.count)[0]}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
