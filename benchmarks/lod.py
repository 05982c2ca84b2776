"""What a level of detail decoded from the coarse bands alone gives, against the level-0 image decimated.

    python benchmarks/lod.py FILE.mkv INPUT [--levels 1 2] [--frames 6]

For a packed file and its input sequence: at each level, the mesh that `gvb unpack --level L` gives
now (the wavelet coder stops before its L finest levels of bands, frames predicted at the level's
size, seams closed with the level's mates) and the one it gave before (the level-0 decode, every
2^L-th pixel, seams closed with the full-resolution mates), both against the input: symmetric
surface PSNR (dB) and Hausdorff distance (% of the bounding-box diagonal) on evenly spaced frames
(compare/measure.py, the project's measure), and how far the two meshes' vertices are apart
(RMS and max, % of the diagonal). Level 0 for reference. --decode-only: instead, the CPU
milliseconds per frame of the frame codec's decode_level alone at each level (one thread, every
stored frame, median of 3 passes; for the wavelet coder: entropy decoding, inverse transform down
to the level and the sampling). The speed of whole commands: benchmarks/decode_profile.py --levels.
"""

from __future__ import annotations

import argparse

import numpy as np

from geovideo_bridge.compare.measure import eval_frames, frame_errors
from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim.seams import closed_vertices
from geovideo_bridge.pipeline.unpack import decode_codes, file_grid_mesh, levels_of, open_packed, unpack


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file")
    ap.add_argument("input")
    ap.add_argument("--levels", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--frames", type=int, default=6, help="evaluated frames, evenly spaced")
    ap.add_argument("--decode-only", action="store_true", help="time the codec's decode at each level instead")
    args = ap.parse_args()
    if args.decode_only:
        return decode_times(args.file, [0] + args.levels)
    anim = load_animation(args.input)
    file, sb = open_packed(args.file)
    frames = eval_frames(sb.frames, args.frames)
    q = sb.quantization
    full = dict(decode_codes(file, sb, frames))
    diag = float(np.linalg.norm(np.ptp(anim.positions[frames[0]], axis=0)))
    print(f"{args.file} ({sb.codec.preset}, {sb.frames} frames, {sb.image.size}), frames {frames}, "
          f"types {''.join(sb.frame_types[t] for t in frames)}")
    for level in [0] + [k for k in args.levels if 0 < k <= levels_of(sb)]:
        grid = file_grid_mesh(sb, level)
        old_of = closed_vertices(sb.seams.groups, grid.vertex_pixels, q.bbox_min, q.bbox_max, q.bits)
        old = [old_of(full[t]) for t in frames]
        new = list(unpack(args.file, level=level, frames=frames).positions)
        e_old = frame_errors(anim, frames, [(v, grid.faces) for v in old])
        e_new = frame_errors(anim, frames, [(v, grid.faces) for v in new])
        gap = np.concatenate([np.linalg.norm(a - b, axis=1) for a, b in zip(old, new)]) / diag * 100
        print(f"  level {level} ({grid.vertex_pixels.size} vertices): PSNR dB before {np.mean(e_old['psnr']):6.2f} "
              f"now {np.mean(e_new['psnr']):6.2f} (per frame {' '.join(f'{a:.2f}/{b:.2f}' for a, b in zip(e_old['psnr'], e_new['psnr']))}); "
              f"Hausdorff % before {max(e_old['hausdorff_pct']):.3f} now {max(e_new['hausdorff_pct']):.3f}; "
              f"now - before: rms {np.sqrt(np.mean(gap ** 2)):.4f} %, max {gap.max():.4f} % of the diagonal")
    return 0


def decode_times(path: str, levels: list[int]) -> int:
    """Print the CPU ms per frame of decode_level at each level (see the module docstring)."""
    import statistics
    import time

    from geovideo_bridge.coding import codec_of

    from geovideo_bridge.coding.temporal import decode_segment

    file, sb = open_packed(path)
    codec = codec_of(sb.codec, path)
    blocks = [(f, b) for f, b in zip(sb.coding.order, file.track.blocks(0, None)) if b]
    if sb.temporal is not None:  # one block a segment: its mean and bases (the frames' sums not counted)
        ends = dict(zip(sb.temporal.segments, list(sb.temporal.segments[1:]) + [sb.frames]))
        ks = dict(zip(sb.temporal.segments, sb.temporal.components))
        decode = lambda f, b, level: decode_segment(b, codec, sb.image.size, ends[f] - f, ks[f], path, level)
    else:
        decode = lambda f, b, level: codec.decode_level(b, sb.image.size, sb.frame_types[f] != "I", level, path)
    row = []
    for level in levels:
        passes = []
        for _ in range(3):
            t0 = time.process_time()
            for f, block in blocks:
                decode(f, block, level)
            passes.append((time.process_time() - t0) / sb.frames * 1e3)
        row.append(f"level {level} {statistics.median(passes):.2f} ms")
    print(f"{path} ({sb.codec.preset}, {len(blocks)} blocks): decode per frame, CPU: {', '.join(row)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
