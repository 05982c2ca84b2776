"""Does affine alignment of each frame before the temporal transform (wavelet-pca) pay? Geometry-image
domain, one segment (the whole sequence), the coder's own pieces (coding/temporal.py).

    python benchmarks/temporal_align.py                              # crane, pcow, horse-gallop at 129
    python benchmarks/temporal_align.py --size 257 --frames 64 --inputs ../shared/data/crane.npz

Per input the frames x_t (codes (N, N, 3), as pack makes them) are coded as they are ("frame") or
aligned ("align", TemporalPlan.align: the transform codes y_t = B_t^-1(x_t), B_t the quantized
least-squares affine map of frame t to the segment's Procrustes mean, temporal.alignment_maps), or
aligned by a rotation and translation only ("rigid": least squares, Kabsch; the same 12 numbers).

1. Energy compaction: the rms error (code units, chart pixels, in the frames' own space x) of
   keeping the mean and k principal components, k = 1, 2, 4, 8, 16, 32 (no coding).
2. Rate-distortion: temporal.encode_segment at wavelet steps STEPS (the preset's keep and
   coef_step); bytes = the segment's block (the maps in it); image PSNR over the chart pixels, peak
   65535. Then "align"'s PSNR at "frame"'s bytes (linear in log bytes between the measured steps).
   Results in benchmarks/results-temporal-align.txt.

With --compare BPV,...: instead, on the mesh, `gvb compare INPUT -p wavelet-pca-align-off,
wavelet-pca-align-true,wavelet-pca-align-auto,wavelet-pb --bpv BPV,... --size N --eval-frames 4 --no-baselines`
(copies of the wavelet-pca preset with align = false, true and "auto", written to --out; --baselines NAME...:
those inputs run with the careful PCA and Draco at 8 and 10 bits instead of --no-baselines) and one line
per run: bpv, mean and worst PSNR (dB), k, encode seconds (rate search and final pass), decode seconds;
then each variant's PSNR over wavelet-pb's and its encode and decode time ratios, at the same target.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from geovideo_bridge.cli import main as gvb
from geovideo_bridge.coding import get_codec
from geovideo_bridge.coding.predict import apply_affine, dequantize_affine, fit_affine
from geovideo_bridge.coding.temporal import MAP_BITS, TemporalPlan, aligned_frames, alignment_maps, encode_segment
from geovideo_bridge.coding.temporal import principal_components
from geovideo_bridge.gim.atlas import atlas_sampling_matrix, build_atlas
from geovideo_bridge.gim.gridmesh import chart_mask
from geovideo_bridge.gim.quantize import sequence_bbox
from geovideo_bridge.pipeline.pack import prepare_input, sequence_codes
from geovideo_bridge.repair import DEFAULT_TOLERANCE

from common import SHARED, animations, existing

INPUTS = ("crane.npz", "pcow.npz", "horse-gallop")
KS = (1, 2, 4, 8, 16, 32)
STEPS = (256.0, 64.0, 16.0, 4.0)


def rigid(ref: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """(3, 4) the least-squares rotation and translation with cur ~ R ref + t (M, 3) (Kabsch)."""
    rc, cc = ref.mean(axis=0), cur.mean(axis=0)
    u, _, vt = np.linalg.svd((cur - cc).T @ (ref - rc))
    r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
    return np.concatenate([r, (cc - r @ rc)[:, None]], axis=1)


def unaligned(images: np.ndarray, maps: np.ndarray | None) -> np.ndarray:
    """(T, N, N, 3) the frames' own space of images (T, N, N, 3) (maps None: as they are)."""
    if maps is None:
        return images
    return np.stack([apply_affine(dequantize_affine(q, MAP_BITS), f.astype(np.float64)) for q, f in zip(maps, images)])


def rms(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a[:, mask] - b[:, mask]) ** 2)))


def compaction(x: np.ndarray, maps, mask: np.ndarray, size: int) -> list[float]:
    """rms error (code units) in x's space of mean + k components of the (aligned) frames, for k in KS."""
    flat = x.reshape(len(x), -1) if maps is None else aligned_frames(x.reshape(len(x), -1), maps)
    mean, _, u = principal_components(flat, size)
    centred = flat.astype(np.float64) - mean
    out = []
    for k in KS:
        k = min(k, len(x) - 1)
        basis = np.linalg.qr(centred.T @ u[:, :k])[0]       # (D, k) orthonormal
        approx = (mean + (centred @ basis) @ basis.T).reshape(x.shape)
        out.append(rms(unaligned(approx, maps), x, mask))
    return out


def coded(x: np.ndarray, maps, mask: np.ndarray, size: int, step: float) -> tuple[float, float, int, float]:
    """(bytes, PSNR dB, k, CPU seconds) of the temporal transform at a wavelet step, with the maps
    (T, 12) or none."""
    t0 = time.process_time()
    flat = x.reshape(len(x), -1)
    analysis = (maps, *principal_components(flat if maps is None else aligned_frames(flat, maps), size))
    block, seg = encode_segment(flat, size, get_codec("wavelet"), {"step": step}, TemporalPlan(), analysis)
    recon = np.concatenate([seg.batch(f) for f in range(0, len(x), 16)])
    seconds = time.process_time() - t0
    return len(block), 20 * math.log10(65535 / rms(recon, x, mask)), len(seg.bases), seconds


def print_curve(variant: str, runs: list[tuple], vertices: int, width: int) -> None:
    """One variant's coded runs (bytes, PSNR dB, k, seconds) at STEPS, a line."""
    print(f"  {variant:{width}s} coded: " + "; ".join(f"step {s:g}: {b / 1024:.1f} KiB = {8 * b / vertices:.3f} bpv "
                                                    f"{p:.2f} dB k={k} ({c:.0f} s)"
                                                    for s, (b, p, k, c) in zip(STEPS, runs)), flush=True)


def print_against_frame(curves: dict[str, list[tuple]]) -> None:
    """Every variant but "frame" against it at the frame's bytes (at_bytes), a line each."""
    for variant in [v for v in curves if v != "frame"]:
        line = []
        for b, p, _, _ in curves["frame"]:
            q = at_bytes([(r[0], r[1]) for r in curves[variant]], b)
            line.append(f"{b / 1024:.1f} KiB: {'outside' if q is None else f'{q - p:+.2f} dB'}")
        print(f"  {variant} vs frame at frame's bytes: " + "; ".join(line), flush=True)
    print()


def at_bytes(curve: list[tuple[float, float]], nbytes: float) -> float | None:
    """PSNR of a (bytes, PSNR) curve at nbytes, linear in log bytes; None outside it."""
    b, p = zip(*sorted(curve))
    if not b[0] <= nbytes <= b[-1]:
        return None
    return float(np.interp(math.log(nbytes), np.log(b), p))


def mesh_compare(inputs: list[str], size: int, bpvs: str, out: Path, baselines: list[str]) -> int:
    """gvb compare of wavelet-pca, its align = true and "auto" copies and wavelet-pb on each input
    (with the careful PCA and Draco at 8 and 10 bits for the inputs named in baselines); a line per
    run, then each variant's encode and decode time over wavelet-pb's at the same target."""
    out.mkdir(parents=True, exist_ok=True)
    text = (Path(__file__).resolve().parents[1] / "geovideo_bridge" / "presets" / "wavelet-pca.toml").read_text()
    presets = []
    for name, value in (("off", "false"), ("true", "true"), ("auto", '"auto"')):
        presets.append(out / f"wavelet-pca-align-{name}.toml")
        presets[-1].write_text(re.sub(r"\nalign = [^\n]*", "", text).replace("[temporal]\n", f"[temporal]\nalign = {value}\n"))
    status = 0
    for path in existing(inputs):
        name = Path(path).stem
        extra = ["--draco-qbits", "8,10"] if name in baselines else ["--no-baselines"]
        command = ["compare", path, "-p", ",".join([*map(str, presets), "wavelet-pb"]), "--bpv", bpvs, "--size", str(size),
                   "--eval-frames", "4", *extra, "-o", str(out / name), "--force", "-q"]
        print("gvb " + " ".join(command), flush=True)
        t0 = time.time()
        status |= gvb(command)
        doc = json.loads((out / name / "results.json").read_text())
        runs = [r for r in doc["runs"] if r["status"] == "ok"]
        print(f"{name}: {doc['input']['vertices']} vertices, {doc['input']['frames']} frames ({time.time() - t0:.0f} s)")
        for r in sorted(runs, key=lambda r: (r["family"], r["bpv"] or 0)):
            whole = (r.get("encode_s") or 0) + (r.get("search_s") or 0)
            print(f"  {r['name'][:34]:34s} {r['bpv']:6.3f} bpv {r['psnr_mean']:6.2f} dB (worst {r['psnr_worst']:6.2f}) "
                  f"k={r['params'].get('k')} encode {whole:.1f} s (final pass {r.get('encode_s') or 0:.1f}) "
                  f"decode {r.get('decode_s') or 0:.2f} s")
        pb = {r["target_bpv"]: r for r in runs if r["family"] == "wavelet-pb"}
        for r in sorted(runs, key=lambda r: (r["family"], r["target_bpv"] or 0)):
            w = pb.get(r.get("target_bpv"))
            if r["family"].startswith("wavelet-pca") and w is not None:
                print(f"  {r['family']:22s} @{r['target_bpv']:g}: {r['psnr_mean'] - w['psnr_mean']:+.2f} dB over wavelet-pb, "
                      f"encode x{(r['encode_s'] + r['search_s']) / max(w['encode_s'] + w['search_s'], 1e-9):.2f} "
                      f"(final pass x{r['encode_s'] / max(w['encode_s'], 1e-9):.2f}), "
                      f"decode x{r['decode_s'] / max(w['decode_s'], 1e-9):.2f}")
        print(flush=True)
    return status


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=[str(SHARED / n) for n in INPUTS])
    ap.add_argument("--size", type=int, default=129)
    ap.add_argument("--frames", type=int, default=0, help="the first this many frames (0: all)")
    ap.add_argument("--compare", help="BPV,...: gvb compare on the mesh instead (see above)")
    ap.add_argument("--out", type=Path, default=Path("temporal-align-results"), help="folder for --compare")
    ap.add_argument("--baselines", nargs="*", default=[], help="--compare: the inputs (by name) that also get the "
                    "careful PCA and Draco at 8 and 10 bits (the others run --no-baselines)")
    args = ap.parse_args()
    if args.compare:
        return mesh_compare(args.inputs, args.size, args.compare, args.out, args.baselines)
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
        for variant in ("frame", "align", "rigid"):
            maps = None if variant == "frame" else alignment_maps(x.reshape(len(x), -1), args.size,
                                                                  rigid if variant == "rigid" else fit_affine)
            print(f"  {variant:8s} {'':52s}" + " ".join(f"{e:7.1f}" for e in compaction(x, maps, mask, args.size)),
                  flush=True)
            curves[variant] = [coded(x, maps, mask, args.size, s) for s in STEPS]
        for variant, runs in curves.items():
            print_curve(variant, runs, vertices, 8)
        print_against_frame(curves)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
