"""What a level of detail decoded from the coarse bands alone gives, against the level-0 image decimated.

    python benchmarks/lod.py FILE.mkv INPUT [--levels 1 2] [--frames 6]

For a packed file and its input sequence: at each level, the mesh that `gvb unpack --level L` gives
now (the wavelet coder stops before its L finest levels of bands, frames predicted at the level's
size, seams closed with the level's mates) and the one it gave before (the level-0 decode, every
2^L-th pixel, seams closed with the full-resolution mates), both against the input: symmetric
surface PSNR (dB) and Hausdorff distance (% of the bounding-box diagonal) on evenly spaced frames
(compare/measure.py, the project's measure), and how far the two meshes' vertices are apart
(RMS and max, % of the diagonal). Level 0 for reference. The speed of the same commands:
benchmarks/decode_profile.py --levels.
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
    args = ap.parse_args()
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


if __name__ == "__main__":
    raise SystemExit(main())
