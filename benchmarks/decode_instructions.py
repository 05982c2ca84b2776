"""Instructions per frame of a frame codec's decode, counted by valgrind (a count that another
process's load does not change), for one or more checkouts.

    python benchmarks/decode_instructions.py FILE.mkv --tree /path/to/old --tree . [--levels 0 1 2] [--frames 50]

For each tree and level: `valgrind --tool=callgrind` runs a fresh interpreter (one thread) that
opens the file and decodes its first --frames stored blocks with the codec's decode_level (the
wavelet coder: entropy decoding, inverse transform down to the level, the sampling); the same run
decoding no block is subtracted (interpreter, imports, opening the file), and the difference is
divided by the number of blocks. Needs valgrind on PATH; slow (about 50x).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

CHILD = """
import sys
from geovideo_bridge.coding import codec_of
from geovideo_bridge.pipeline.unpack import open_packed
path, level, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
file, sb = open_packed(path)
codec = codec_of(sb.codec, path)
stored = [(f, b) for f, b in zip(sb.coding.order, file.track.blocks(0, None)) if b][:count]
for f, b in stored:
    codec.decode_level(b, sb.image.size, sb.frame_types[f] != "I", level, path)
"""


def instructions(tree: Path, path: str, level: int, count: int) -> int:
    """Instructions valgrind counts for the child decoding `count` blocks at `level` with tree."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, "-P",
                           "-c", CHILD, path, str(level), str(count)], env=env, capture_output=True, text=True,
                          check=True)
    return int(re.search(r"Collected : (\d+)", proc.stderr).group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file")
    ap.add_argument("--tree", action="append", type=Path, help="checkout to measure (default: this one)")
    ap.add_argument("--levels", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=50, help="stored blocks decoded")
    args = ap.parse_args()
    trees = [t.resolve() for t in args.tree or [Path(__file__).resolve().parents[1]]]
    print(f"# {args.file}: decode_level of the first {args.frames} blocks, million instructions per block")
    base = {t: instructions(t, args.file, 0, 0) for t in trees}
    for level in args.levels:
        row = []
        for i, t in enumerate(trees):
            per = (instructions(t, args.file, level, args.frames) - base[t]) / args.frames / 1e6
            ratio = "" if i == 0 else f" {per / first:.2f}x"
            if i == 0:
                first = per
            row.append(f"[{i}] {per:6.2f}{ratio}")
        print(f"  level {level}  " + "  ".join(row))
    print("# trees: " + ", ".join(f"[{i}] {t}" for i, t in enumerate(trees)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
