"""Does the affine P-residual pay, coded by the temporal transform instead of the frames (issue 13)?
Geometry-image domain, one segment (the whole sequence), the coder's own pieces (coding/temporal.py).

    python benchmarks/temporal_residual.py                                  # crane and pcow at 257
    python benchmarks/temporal_residual.py --size 129 --inputs ../shared/data/pcow.npz

Per input the frames x_t (codes (N, N, 3), as pack makes them) are coded by temporal.encode_segment
at the wavelet steps of temporal_align.STEPS, four ways:

- "frame": the frames as they are (wavelet-pca today);
- "align": the coder's align (x_t = B_t(y_t), the transform codes y_t; temporal_align.coded);
- "resid-mean": the residual z_t = x_t - B_t(r^) of each frame after the affine prediction from the
  segment's reference r (its Procrustes mean, temporal.alignment_maps' B_t), r coded once by the
  wavelet coder at the same step (closed loop: the prediction is from the decoded r^); decoded as
  B_t(r^) + z^_t;
- "resid-prev": the residual z_t = x_t - P_t(x_{t-1}) after the affine prediction from the previous
  frame (P_t the quantized least-squares map of x_{t-1} to x_t; frame 0 from the coded first frame),
  open loop (the transform codes all the residuals at once, so the decoded previous frame is not
  known when they are formed); decoded as x^_t = P_t(x^_{t-1}) + z^_t, so the errors add up over time.

bytes = the segment's block, plus for the residual variants the reference image's block and the maps
(12 delta-coded streams, as the coder codes align's maps); PSNR over the chart pixels, peak 65535.
Then each variant's PSNR at "frame"'s bytes (linear in log bytes, temporal_align.at_bytes).
Results in benchmarks/results-temporal-residual.txt.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.predict import apply_affine, dequantize_affine, fit_affine, quantize_affine, to_unit
from geovideo_bridge.coding.symbols import best_order, encode_symbols, time_residuals
from geovideo_bridge.coding.temporal import (MAP_BITS, TemporalPlan, aligned_frames, alignment_maps, encode_segment,
                                             principal_components, subsampled)
from geovideo_bridge.gim.atlas import atlas_sampling_matrix, build_atlas
from geovideo_bridge.gim.gridmesh import chart_mask
from geovideo_bridge.gim.quantize import sequence_bbox
from geovideo_bridge.pipeline.pack import prepare_input, sequence_codes
from geovideo_bridge.repair import DEFAULT_TOLERANCE

from common import SHARED, animations
from temporal_align import STEPS, coded, print_against_frame, print_curve, rms

INPUTS = ("crane.npz", "pcow.npz")
VARIANTS = ("frame", "align", "resid-mean", "resid-prev")


def maps_bytes(maps: np.ndarray) -> int:
    """Bytes of quantized maps (T, 12) coded as the coder codes align's: an order and a stream each."""
    return 12 + sum(len(encode_symbols(time_residuals(maps[:, i], best_order(maps[:, i], (0, 1, 2)))))
                    for i in range(12))


def apply(q, image: np.ndarray) -> np.ndarray:
    """(N, N, 3) float64: the quantized map q (12,) applied to an image (N, N, 3) codes."""
    return apply_affine(dequantize_affine(q, MAP_BITS), np.asarray(image, np.float64))


def residual_coded(x: np.ndarray, mask: np.ndarray, size: int, step: float, how: str) -> tuple[float, float, int, float]:
    """(bytes, PSNR dB, k, CPU seconds) of the transform on the affine P-residuals of x (T, N, N, 3)
    float32 codes at a wavelet step; how: "resid-mean" or "resid-prev" (see above)."""
    t0 = time.process_time()
    codec, options = get_codec("wavelet"), {"step": step}
    flat = x.reshape(len(x), -1)
    if how == "resid-mean":
        maps = alignment_maps(flat, size)
        ref = aligned_frames(flat, maps).mean(axis=0, dtype=np.float64).reshape(x.shape[1:])
    else:
        ref, sub = x[0], subsampled(flat, size).reshape(len(x), -1, 3).astype(np.float64)
    ref_block, ref_hat = codec.encode(ref, False, options)
    if how == "resid-prev":
        prev = [subsampled(ref_hat.reshape(1, -1), size).reshape(-1, 3)] + list(sub[:-1])
        maps = np.array([quantize_affine(fit_affine(to_unit(p), to_unit(c)), MAP_BITS) for p, c in zip(prev, sub)])
    z = np.empty_like(x)
    for t, q in enumerate(maps):
        z[t] = x[t] - apply(q, ref_hat if how == "resid-mean" or t == 0 else x[t - 1])
    zf = z.reshape(len(x), -1)
    block, seg = encode_segment(zf, size, codec, options, TemporalPlan(), (None, *principal_components(zf, size)))
    recon = np.empty(x.shape)
    last = ref_hat
    for first in range(0, len(x), 16):
        for i, zhat in enumerate(seg.batch(first)):
            t = first + i
            recon[t] = apply(maps[t], ref_hat if how == "resid-mean" else last) + zhat
            last = recon[t]
    seconds = time.process_time() - t0
    nbytes = len(block) + len(ref_block) + maps_bytes(maps)
    return nbytes, 20 * math.log10(65535 / rms(recon, x, mask)), len(seg.bases), seconds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / n) for n in INPUTS])
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--frames", type=int, default=0, help="the first this many frames (0: all)")
    args = ap.parse_args()
    for name, anim in animations(args.inputs):
        prep = prepare_input(anim, DEFAULT_TOLERANCE, lambda m: None)
        atlas = build_atlas(prep.anim, prep.parts.labels, args.size)
        positions = prep.anim.positions[:args.frames or None]
        lo, hi = sequence_bbox(positions)
        x = np.asarray(sequence_codes(atlas_sampling_matrix(atlas, prep.anim.n_vertices), positions, args.size,
                                      lo, hi, 16), np.float32)
        mask = chart_mask(args.size, atlas.rects)
        vertices = prep.n_welded * len(x)
        print(f"{name}: {len(x)} frames, {args.size}x{args.size}, {int(mask.sum())} chart pixels, "
              f"{len(atlas.charts)} charts", flush=True)
        curves = {}
        for variant in VARIANTS:
            if variant in ("frame", "align"):
                maps = None if variant == "frame" else alignment_maps(x.reshape(len(x), -1), args.size)
                curves[variant] = [coded(x, maps, mask, args.size, s) for s in STEPS]
            else:
                curves[variant] = [residual_coded(x, mask, args.size, s, variant) for s in STEPS]
            print_curve(variant, curves[variant], vertices, 10)
        print_against_frame(curves)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
