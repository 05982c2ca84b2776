"""Does affine alignment of each frame before the temporal transform (wavelet-pca) pay? Geometry-image
domain, one segment (the whole sequence), the coder's own pieces (coding/temporal.py, coding/predict.py).

    python benchmarks/temporal_align.py                              # crane, pcow, horse-gallop at 129
    python benchmarks/temporal_align.py --size 257 --frames 64 --inputs ../shared/data/crane.npz

Per input the frames x_t (codes (N, N, 3), as pack makes them) are taken as they are ("frame") or
aligned: a least-squares affine map B_t (predict.fit_affine on the chart pixels, quantized to 12
numbers of 11 bits as the P-frame maps are) with x_t ~ B_t(ref), and the transform codes
y_t = B_t^-1(x_t); the decoder gives B_t(y^_t). ref is the first frame ("first") or the mean of the
frames aligned to the first, refined twice ("mean", a Procrustes mean).

1. Energy compaction: the rms error (code units, chart pixels, in the frames' own space x) of
   keeping the mean and k principal components, k = 1, 2, 4, 8, 16, 32 (no coding).
2. Rate-distortion: temporal.encode_segment at wavelet steps STEPS (the preset's keep and
   coef_step); bytes = the segment's block + (aligned) 12 x 11 bits a frame; image PSNR over the
   chart pixels, peak 65535. Then the aligned variants' PSNR at the plain transform's bytes
   (linear in log bytes between the measured steps). Results in benchmarks/results-temporal-align.txt.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.predict import dequantize_affine, fit_affine, quantize_affine, to_unit
from geovideo_bridge.coding.temporal import TemporalPlan, encode_segment, principal_components
from geovideo_bridge.gim.atlas import atlas_sampling_matrix, build_atlas, chart_mask
from geovideo_bridge.gim.quantize import sequence_bbox
from geovideo_bridge.pipeline.pack import prepare_input, sequence_codes
from geovideo_bridge.repair import DEFAULT_TOLERANCE

from common import SHARED, animations

INPUTS = ("crane.npz", "pcow.npz", "horse-gallop")
KS = (1, 2, 4, 8, 16, 32)
STEPS = (256.0, 64.0, 16.0, 4.0)
MAP_BYTES = 12 * 11 / 8
CENTRE = 32768.0


def inverse(a: np.ndarray) -> np.ndarray:
    """(3, 4) the inverse of the affine map a (3, 4) in unit coordinates."""
    m = np.linalg.inv(a[:, :3])
    return np.concatenate([m, -m @ a[:, 3:]], axis=1)


def apply(a: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """(..., 3) codes of the map a (3, 4) applied to codes (..., 3) (float64)."""
    return (to_unit(codes) @ a[:, :3].T + a[:, 3]) * CENTRE + CENTRE


def aligned(x: np.ndarray, mask: np.ndarray, ref: str) -> tuple[np.ndarray, np.ndarray]:
    """(y (T, N, N, 3) float32 aligned frames, maps (T, 3, 4) dequantized) of frames x (T, N, N, 3):
    x_t = maps_t(y_t); maps fitted on every other chart pixel to the first frame, then (ref "mean")
    twice to the mean of the aligned frames."""
    sub = mask[::2, ::2]
    target = x[0].astype(np.float64)
    for _ in range(1 if ref == "first" else 3):
        ref_u = to_unit(target[::2, ::2][sub])
        maps = np.array([dequantize_affine(quantize_affine(fit_affine(ref_u, to_unit(f[::2, ::2][sub].astype(np.float64)))))
                         for f in x])
        y = np.stack([apply(inverse(a), f.astype(np.float64)) for a, f in zip(maps, x)]).astype(np.float32)
        target = y.mean(axis=0, dtype=np.float64)
    return y, maps


def unaligned(images: np.ndarray, maps: np.ndarray | None) -> np.ndarray:
    """(T, N, N, 3) the frames' own space of images (T, N, N, 3) (maps None: as they are)."""
    return images if maps is None else np.stack([apply(a, f) for a, f in zip(maps, images)])


def rms(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a[:, mask] - b[:, mask]) ** 2)))


def compaction(y: np.ndarray, maps, x: np.ndarray, mask: np.ndarray, size: int) -> list[float]:
    """rms error (code units) in x's space of mean + k components of y, for k in KS."""
    flat = y.reshape(len(y), -1)
    mean, _, u = principal_components(flat, size)
    centred = flat.astype(np.float64) - mean
    out = []
    for k in KS:
        k = min(k, len(y) - 1)
        basis = np.linalg.qr(centred.T @ u[:, :k])[0]       # (D, k) orthonormal
        approx = (mean + (centred @ basis) @ basis.T).reshape(x.shape)
        out.append(rms(unaligned(approx, maps), x, mask))
    return out


def coded(y: np.ndarray, maps, x: np.ndarray, mask: np.ndarray, size: int, step: float) -> tuple[float, float, int, float]:
    """(bytes, PSNR dB, k, CPU seconds) of the temporal transform at a wavelet step."""
    t0 = time.process_time()
    block, seg = encode_segment(y.reshape(len(y), -1), size, get_codec("wavelet"), {"step": step}, TemporalPlan())
    recon = np.concatenate([seg.batch(f) for f in range(0, len(y), 16)])
    seconds = time.process_time() - t0
    nbytes = len(block) + (0 if maps is None else MAP_BYTES * len(y))
    return nbytes, 20 * math.log10(65535 / rms(unaligned(recon, maps), x, mask)), len(seg.bases), seconds


def at_bytes(curve: list[tuple[float, float]], nbytes: float) -> float | None:
    """PSNR of a (bytes, PSNR) curve at nbytes, linear in log bytes; None outside it."""
    b, p = zip(*sorted(curve))
    if not b[0] <= nbytes <= b[-1]:
        return None
    return float(np.interp(math.log(nbytes), np.log(b), p))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / n) for n in INPUTS])
    ap.add_argument("--size", type=int, default=129)
    ap.add_argument("--frames", type=int, default=0, help="the first this many frames (0: all)")
    args = ap.parse_args()
    for name, anim in animations(args.inputs):
        prep = prepare_input(anim, DEFAULT_TOLERANCE, lambda m: None)
        atlas = build_atlas(prep.anim, prep.parts.labels, args.size)
        positions = prep.anim.positions[:args.frames or None]
        lo, hi = sequence_bbox(positions)
        x = sequence_codes(atlas_sampling_matrix(atlas, prep.anim.n_vertices), positions, args.size, lo, hi, 16)
        x = np.asarray(x, np.float32)
        mask = chart_mask(args.size, atlas.rects)
        vertices = prep.n_welded * len(x)
        print(f"{name}: {len(x)} frames, {args.size}x{args.size}, {int(mask.sum())} chart pixels, "
              f"{len(atlas.charts)} charts", flush=True)
        print(f"  {'variant':8s} rms error (code units) of mean + k components, k = " + " ".join(f"{k:>7d}" for k in KS))
        curves = {}
        for variant in ("frame", "first", "mean"):
            y, maps = (x, None) if variant == "frame" else aligned(x, mask, variant)
            print(f"  {variant:8s} {'':52s}" + " ".join(f"{e:7.1f}" for e in compaction(y, maps, x, mask, args.size)),
                  flush=True)
            curves[variant] = [coded(y, maps, x, mask, args.size, s) for s in STEPS]
        for variant, runs in curves.items():
            print(f"  {variant:8s} coded: " + "; ".join(f"step {s:g}: {b / 1024:.1f} KiB = {8 * b / vertices:.3f} bpv "
                                                   f"{p:.2f} dB k={k} ({c:.0f} s)"
                                                   for s, (b, p, k, c) in zip(STEPS, runs)))
        for variant in ("first", "mean"):
            line = []
            for b, p, _, _ in curves["frame"]:
                q = at_bytes([(r[0], r[1]) for r in curves[variant]], b)
                line.append(f"{b / 1024:.1f} KiB: {'outside' if q is None else f'{q - p:+.2f} dB'}")
            print(f"  {variant} vs frame at frame's bytes: " + "; ".join(line), flush=True)
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
