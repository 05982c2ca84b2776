"""What random access, temporal and spatial scalability and original connectivity cost (issue 6).

For each input and preset: pack once (with --keep-connectivity), then time a full decode, a short
frame range, --skip-b and every level of detail, and count the bytes each read from the file
(all in this run, so the ratios compare like with like). Also the KG error of the original
connectivity and what storing it adds to the file.

    python benchmarks/access.py                          # pcow and horse-gallop from ../shared/data
    python benchmarks/access.py samples/sphere.npz --size 65
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

from common import SHARED, animations

from geovideo_bridge.container import ebml
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline import file_info, pack, unpack

COUNT = [0]


class CountingFile(io.FileIO):
    """A file that adds the bytes read to COUNT (the readers' one opening point is wrapped)."""

    def read(self, n=-1):
        data = super().read(n)
        COUNT[0] += len(data)
        return data

    def readinto(self, b):
        n = super().readinto(b) or 0
        COUNT[0] += n
        return n


def timed(call) -> tuple[float, int, object]:
    """(seconds, bytes read through the wrapped openers, result)."""
    COUNT[0] = 0
    t0 = time.perf_counter()
    out = call()
    return time.perf_counter() - t0, COUNT[0], out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="*", default=[str(SHARED / "pcow.npz"), str(SHARED / "horse-gallop")])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--presets", default="wavelet-pb,ffv1-affine,x265-crf")
    args = ap.parse_args()
    ebml.open_input = lambda p: CountingFile(p, "r")
    with tempfile.TemporaryDirectory() as tmp:
        for name, anim in animations(args.inputs):
            for preset in args.presets.split(","):
                path = Path(tmp) / f"{name}-{preset}.mkv"
                plain = pack(anim, Path(tmp) / "plain.mkv", preset=preset, size=args.size)
                packed = pack(anim, path, preset=preset, size=args.size, chart=None, keep_connectivity=True)
                n = anim.n_frames
                a = n // 2
                print(f"\n{name} ({n} frames, {anim.n_vertices} vertices), {preset} at {args.size}: "
                      f"{packed.bytes} bytes, {packed.bpv:.2f} bpv with the connectivity "
                      f"(+{packed.bytes - plain.bytes} bytes, +{packed.bpv - plain.bpv:.2f} bpv), "
                      f"types {packed.sideband.frame_types[:24]}...")
                cases = [("all frames (range 0:n-1)", f"0:{n - 1}", False, 0),
                         (f"--frames {a}:{a + 2}", f"{a}:{a + 2}", False, 0),
                         ("--skip-b", None, True, 0)]
                cases += [(f"--level {c['level']}", None, False, c["level"]) for c in file_info(path)["levels"][1:3]]
                base = None
                for label, frames, skip_b, level in cases:
                    s, nbytes, dec = timed(lambda: unpack(path, frames=frames, skip_b=skip_b, level=level))
                    nbytes = nbytes or path.stat().st_size  # a whole-track decode: the ffmpeg binary reads it all
                    base = base or (s, nbytes)
                    print(f"  {label:<26} {len(dec.frames):>4} frames  {dec.positions.shape[1]:>6} vertices  "
                          f"{s:6.2f} s ({s / base[0]:.2f}x)  read {nbytes / 2**20:7.2f} MiB "
                          f"({nbytes / max(base[1], 1):.2f}x)")
                s, _, dec = timed(lambda: unpack(path, original_connectivity=True))
                print(f"  original connectivity: KG error {kg_error(anim.positions, dec.positions):.4f} "
                      f"({s:.2f} s to decode)")


if __name__ == "__main__":
    main()
