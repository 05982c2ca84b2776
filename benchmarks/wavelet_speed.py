"""Speed and rate-distortion of the built-in wavelet frame codec (geovideo_bridge.coding.wavelet).

    python benchmarks/wavelet_speed.py                 # synthetic 257 x 257 images
    python benchmarks/wavelet_speed.py --jp2           # ... and JPEG 2000 (OpenCV) at equal bytes
    python benchmarks/wavelet_speed.py --mesh /work/shared/data/pcow.npz --jp2

Images (16-bit codes, float):
  I   a bumpy torus sampled on the N x N grid (smooth, like a geometry image), or with --mesh the
      first frame of a real animation, charted and sampled by the project's own pipeline;
  P   a residual like a P-frame's: the next frame minus the coded previous frame (closed loop at
      the same step), i.e. motion not captured by prediction plus the previous frame's coding error.

Speed: frames/s of encode_frame, encode_frame_with_reconstruction (what closed-loop coding uses)
and decode_frame, the median over --repeat runs. Quality: PSNR in code units (peak 65535) and bits
per pixel (per N x N pixel position, all three channels together).

JPEG 2000: cv2.imencode(".jp2") of each channel as a uint16 image (residuals offset by 32768),
IMWRITE_JPEG2000_COMPRESSION_X1000 = c; the wavelet coder is then run at the step that makes at
most the same number of bytes (step_at_most, a bisection of the step) and both PSNRs are printed.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from geovideo_bridge.coding import wavelet as W
from geovideo_bridge.samples import torus_geometry_image


def mesh_codes(path: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames 0 and 1 of a real animation as geometry images (the pipeline's chart and sampling)."""
    from geovideo_bridge.chart.chart import ChartOptions, build_chart
    from geovideo_bridge.chart.grid import chart_grid
    from geovideo_bridge.formats import load_animation
    from geovideo_bridge.gim.quantize import quantize, sequence_bbox
    from geovideo_bridge.gim.sampling import sampling_matrix

    anim = load_animation(path)
    chart = build_chart(anim, chart_grid(n, None), ChartOptions(), max_grid=n - 1)
    S = sampling_matrix(chart, anim.n_vertices, n)
    lo, hi = sequence_bbox(anim.positions)
    return tuple(quantize((S @ anim.positions[t]).reshape(n, n, 3), lo, hi, 16).astype(np.float64)
                 for t in (0, 1))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(65535.0 ** 2 / mse)


def rate(f, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1.0 / statistics.median(times)


def residual(frame0: np.ndarray, frame1: np.ndarray, step: float) -> np.ndarray:
    """Rounded to integers, so that JPEG 2000 (which needs integers) codes the same image."""
    return np.rint(frame1 - W.encode_frame_with_reconstruction(frame0, step)[1])


def step_at_most(img: np.ndarray, target_bytes: int, opts: dict) -> float:
    """The smallest step (best quality) whose block has at most target_bytes: 14 bisections of
    log(step) over the codec's quality range (bytes fall monotonically as the step grows)."""
    lo, hi = math.log(W.CODEC.quality.low), math.log(W.CODEC.quality.high)
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if len(W.encode_frame(img, math.exp(mid), opts)) <= target_bytes:
            hi = mid
        else:
            lo = mid
    return math.exp(hi)


def jp2(img: np.ndarray, c: int, offset: float) -> tuple[int, np.ndarray]:
    import cv2

    total, rec = 0, np.empty_like(img)
    for ch in range(3):
        plane = np.clip(np.rint(img[:, :, ch] + offset), 0, 65535).astype(np.uint16)
        ok, buf = cv2.imencode(".jp2", plane, [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000, c])
        assert ok
        total += len(buf)
        rec[:, :, ch] = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float64) - offset
    return total, rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--steps", type=float, nargs="+", default=[1024, 256, 64, 16, 4, 1])
    ap.add_argument("--mesh", help="an animation file or folder (e.g. /work/shared/data/pcow.npz)")
    ap.add_argument("--jp2", action="store_true", help="compare with OpenCV's JPEG 2000 at equal bytes")
    ap.add_argument("--wavelet", default="bior4.4")
    args = ap.parse_args()
    n = args.size
    opts = {"wavelet": args.wavelet}
    if args.mesh:
        f0, f1 = mesh_codes(args.mesh, n)
        source = f"{args.mesh} frames 0-1"
    else:
        f0, f1 = torus_geometry_image(n), torus_geometry_image(n, 0.05)
        source = "synthetic bumpy torus"
    print(f"wavelet codec, {n} x {n} x 3, {source}, wavelet {args.wavelet}, levels {W.default_levels(n)}")
    print(f"{'image':5} {'step':>7} {'bytes':>7} {'bpp':>7} {'PSNR dB':>8} {'enc f/s':>8} "
          f"{'enc+rec f/s':>11} {'dec f/s':>8}")
    for kind in ("I", "P"):
        for step in args.steps:
            img = f0 if kind == "I" else residual(f0, f1, step)
            data, rec = W.encode_frame_with_reconstruction(img, step, opts)
            enc = rate(lambda: W.encode_frame(img, step, opts), args.repeat)
            encr = rate(lambda: W.encode_frame_with_reconstruction(img, step, opts), args.repeat)
            dec = rate(lambda: W.decode_frame(data, n), args.repeat)
            print(f"{kind:5} {step:7g} {len(data):7d} {8 * len(data) / n / n:7.3f} {psnr(rec, img):8.2f} "
                  f"{enc:8.0f} {encr:11.0f} {dec:8.0f}")
    if not args.jp2:
        return
    print("\nJPEG 2000 (OpenCV, per channel, uint16) vs wavelet at equal bytes")
    print(f"{'image':5} {'c':>5} {'j2k bytes':>9} {'j2k dB':>7} {'wav bytes':>9} {'wav dB':>7} {'gain dB':>7}")
    for kind in ("I", "P"):
        img = f0 if kind == "I" else residual(f0, f1, 16.0)
        offset = 0.0 if kind == "I" else 32768.0
        for c in (1, 2, 3, 5, 8, 12, 20, 35, 60, 100, 200):
            jb, jrec = jp2(img, c, offset)
            jq = psnr(jrec, np.clip(np.rint(img + offset), 0, 65535) - offset)
            if not np.isfinite(jq):
                break
            step = step_at_most(img, jb, opts)
            data, rec = W.encode_frame_with_reconstruction(img, step, opts)
            wq = psnr(rec, img)
            print(f"{kind:5} {c:5d} {jb:9d} {jq:7.2f} {len(data):9d} {wq:7.2f} {wq - jq:7.2f}")


if __name__ == "__main__":
    main()
