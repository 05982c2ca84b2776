"""Multi-part inputs through `gvb pack` / `gvb unpack` (issue 12): weld, atlas, image size, codecs.

    PYTHONPATH=$PWD python benchmarks/multipart.py [--frames 8] [--lossy-frames 64]

1. chickenCrossing (41 parts) at 257, ffv1-lossless: worst and mean remeshing PSNR over the
   evaluated frames (compare.measure: symmetric RMS surface distance against the input, PSNR on
   the bounding-box diagonal), packing efficiency, levels, chart time, and every closed part's grid
   mesh watertight at every level.
2. The three glTF samples with default options (weld, size chosen by gvb): size, parts, bytes,
   bits per welded vertex, PSNR.
3. chickenCrossing (the first --lossy-frames frames) with wavelet-pb at 1, 2 and 4 bpv: PSNR and
   bytes; with every closed part checked watertight at every level after lossy decoding.
4. Affine prediction, per frame or per chart: the energy of the residual image (chart pixels) of
   each frame predicted from the previous one's 16-bit codes, open loop, by one least-squares 3x4
   affine map for the whole image, or one per chart. This measures what per-chart maps could
   gain; pack codes with the per-frame map (see the closing note of issue 12's branch).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import SHARED

from geovideo_bridge.compare.measure import eval_frames, frame_errors, summarize
from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim.gridmesh import atlas_grid_mesh, chart_labels
from geovideo_bridge.pipeline import file_info, pack, read_header, unpack


def watertight(path: Path, closed: int) -> bool:
    """Every level's grid mesh of the file has `closed` pieces whose edges are each in two faces."""
    from geovideo_bridge.repair import mesh_parts

    sb = read_header(path)
    info = file_info(path)
    rects = np.array([[0, 0, sb.image.size]]) if sb.atlas is None else sb.atlas.rects
    for level in range(info["atlas"]["levels"] + 1):
        mesh = atlas_grid_mesh(sb.image.size, rects, sb.seams.groups, 1 << level)
        parts = mesh_parts(mesh.faces, np.zeros((len(mesh.vertex_pixels), 3)))
        e = np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1)
        _, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
        bad = np.bincount(np.tile(parts.labels, 3), counts[inv.ravel()] != 2, minlength=parts.count)
        if int((bad == 0).sum()) < closed:
            return False
    return True


def measure(anim, path: Path, frames: list[int]) -> dict:
    d = unpack(path, frames=frames)
    return summarize(frames, frame_errors(anim, frames, ((d.positions[i], d.faces) for i in range(len(frames)))))


def affine_energy(path: Path) -> tuple[float, float]:
    """(residual energy per chart pixel with one affine map per frame, with one per chart), open loop."""
    from geovideo_bridge.pipeline import decode_codes

    sb = read_header(path)
    n = sb.image.size
    rects = np.array([[0, 0, n]]) if sb.atlas is None else sb.atlas.rects
    labels = chart_labels(n, rects).ravel()
    inside = labels >= 0
    prev, e_frame, e_chart, count = None, 0.0, 0.0, 0
    for _, codes in decode_codes(path, sb):
        cur = codes.reshape(-1, 3)
        if prev is not None:
            x = np.column_stack([prev, np.ones(len(prev))])
            m, *_ = np.linalg.lstsq(x[inside], cur[inside], rcond=None)
            e_frame += float(((x[inside] @ m - cur[inside]) ** 2).sum())
            for k in range(len(rects)):
                sel = labels == k
                mk, *_ = np.linalg.lstsq(x[sel], cur[sel], rcond=None)
                e_chart += float(((x[sel] @ mk - cur[sel]) ** 2).sum())
            count += int(inside.sum())
        prev = cur
    return e_frame / count, e_chart / count


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8, help="evaluated frames per input")
    ap.add_argument("--lossy-frames", type=int, default=64, help="frames of chickenCrossing for the lossy runs")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="gvb-multipart-"))
    chicken = SHARED / "chickenCrossing.npz"
    if chicken.exists():
        anim = load_animation(chicken)
        frames = eval_frames(anim.n_frames, args.frames)
        path = work / "chicken.mkv"
        r = pack(anim, path, preset="ffv1-lossless", size=257)
        s = measure(anim, path, frames)
        info = file_info(path)
        closed = int(r.prepared.parts.closed.sum())
        print(f"chickenCrossing 257 ffv1-lossless: {info['atlas']['charts']} charts, packing "
              f"{100 * info['atlas']['packing_efficiency']:.1f} %, L = {info['atlas']['levels']}, chart "
              f"{r.seconds['chart']:.1f} s; {r.bytes} bytes, {r.bpv:.2f} bpv; PSNR worst {s['psnr_worst']:.1f} dB "
              f"(frame {s['worst_frame']}), mean {s['psnr_mean']:.1f} over {len(frames)} frames; "
              f"{closed} closed parts watertight at every level: {'yes' if watertight(path, closed) else 'NO'}")
        sys.stdout.flush()
    for name in ("RiggedFigure", "AnimatedMorphSphere", "MorphStressTest"):
        src = SHARED / "gltf" / f"{name}.gltf"
        if not src.exists():
            continue
        anim = load_animation(src)
        frames = eval_frames(anim.n_frames, args.frames)
        path = work / f"{name}.mkv"
        t0 = time.perf_counter()
        r = pack(anim, path)
        s = measure(anim, path, frames)
        print(f"{name}: {anim.n_vertices} stored / {r.sideband.mesh.vertices} welded vertices, "
              f"{r.prepared.parts.count} parts, size {r.sideband.image.size}, {r.bytes} bytes, "
              f"{r.bpv:.2f} bpv ({file_info(path)['bpv_stored']:.2f} per stored vertex), PSNR worst "
              f"{s['psnr_worst']:.1f} dB mean {s['psnr_mean']:.1f}; {time.perf_counter() - t0:.1f} s")
        sys.stdout.flush()
    if chicken.exists():
        full = load_animation(chicken)
        from dataclasses import replace

        anim = replace(full, positions=full.positions[:args.lossy_frames])
        frames = eval_frames(anim.n_frames, args.frames)
        closed = None
        for bpv in (1, 2, 4):
            path = work / f"chicken-{bpv}.mkv"
            r = pack(anim, path, preset="wavelet-pb", size=257, overrides={"bpv": bpv})
            closed = int(r.prepared.parts.closed.sum())
            s = measure(anim, path, frames)
            e_frame, e_chart = affine_energy(path)
            print(f"chickenCrossing[:{anim.n_frames}] wavelet-pb @ {bpv} bpv: {r.bytes} bytes, {r.bpv:.2f} bpv, "
                  f"PSNR worst {s['psnr_worst']:.1f} dB mean {s['psnr_mean']:.1f}; watertight "
                  f"{'yes' if watertight(path, closed) else 'NO'}; open-loop affine residual energy per chart "
                  f"pixel: per frame {e_frame:.3g}, per chart {e_chart:.3g} ({e_chart / e_frame:.3f}x)")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
