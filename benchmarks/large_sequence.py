"""Peak memory of `gvb pack` and `gvb unpack` on long sequences at 257 x 257 (issue 7, item 6).

Frames are streamed through the codec one at a time, so the peak should barely grow with the
frame count: this packs and unpacks the same procedural animation at two lengths and reports
each command's peak resident memory (its own and its children's, ffmpeg included) and time.

    python benchmarks/large_sequence.py                    # 100 and 1000 frames, ffv1-lossless
    python benchmarks/large_sequence.py --frames 100 1000 --preset wavelet --format pc2
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from geovideo_bridge.formats import write_animation
from geovideo_bridge.samples import deforming_sphere


def run(cmd: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS in MiB of the command and the children it waited for)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}")
    return time.perf_counter() - t0, usage.ru_maxrss / 1024  # Linux reports KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--preset", default="ffv1-lossless")
    ap.add_argument("--format", default="pc2", help="unpack output format (streamed: obj, ply, pc2)")
    args = ap.parse_args()
    gvb = [sys.executable, "-m", "geovideo_bridge.cli"]
    print(f"preset {args.preset}, {args.size}x{args.size}, unpack to {args.format}")
    print(f"{'frames':>6} {'vertices':>8} {'input MiB':>9} {'pack s':>7} {'pack MiB':>8} {'unpack s':>8} "
          f"{'unpack MiB':>10} {'one decoded frame MiB':>21}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.frames:
            anim = deforming_sphere(frames=n, subdivisions=4)
            src = Path(tmp) / f"in{n}.npz"
            write_animation(src, anim.faces, anim.positions, None, None, "npz", anim.fps)
            mkv = Path(tmp) / f"seq{n}.mkv"
            t_pack, m_pack = run(gvb + ["pack", str(src), "-o", str(mkv), "-p", args.preset, "--size",
                                        str(args.size), "-q"])
            out = Path(tmp) / f"out{n}"
            t_unpack, m_unpack = run(gvb + ["unpack", str(mkv), "-o", str(out), "--format", args.format, "-q"])
            frame = args.size ** 2 * 3 * 8 / 2**20
            print(f"{n:>6} {anim.n_vertices:>8} {anim.positions.nbytes / 2**20:>9.1f} {t_pack:>7.1f} "
                  f"{m_pack:>8.0f} {t_unpack:>8.1f} {m_unpack:>10.0f} {frame:>21.2f}", flush=True)


if __name__ == "__main__":
    main()
