"""The multi-chart atlas (gim/atlas.py) without any codec: remeshing error, watertightness, packing.

    PYTHONPATH=$PWD:/tmp/atlaspkgs python benchmarks/atlas.py [--frames 8]

Each input is welded and repaired (repair.prepare), charted part by part and packed into one image
(gim.atlas.build_atlas, timed). Every evaluated frame is sampled (image = S @ positions), quantized
to 16 bits with the sequence's one box and dequantized, the seams are closed (seams.seam_closer),
the atlas grid mesh reads its vertices, and compare.measure.frame_errors gives the symmetric RMS
surface distance against the prepared input (PSNR on the bounding-box diagonal). Every closed
part's grid mesh is checked watertight (each edge in exactly two faces) at every level. The packer
is also compared with rectpack's MaxRects (when installed) on the same chart weights.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import SHARED, animations, closed_parts_watertight

from geovideo_bridge.compare.measure import eval_frames, frame_errors
from geovideo_bridge.gim import atlas as at
from geovideo_bridge.gim.gridmesh import atlas_grid_mesh, packing_efficiency
from geovideo_bridge.gim.quantize import dequantize, quantize, sequence_bbox
from geovideo_bridge.gim.seams import seam_closer
from geovideo_bridge.repair import prepare

INPUTS = [("chickenCrossing.npz", 257), ("gltf/MorphStressTest.gltf", 129), ("gltf/MorphStressTest.gltf", 257)]


def rectpack_squares(sides: np.ndarray, bin_side: int):
    """pack_squares' contract with rectpack's MaxRects best-short-side-fit, largest first."""
    import rectpack

    packer = rectpack.newPacker(rotation=False, pack_algo=rectpack.MaxRectsBssf, sort_algo=rectpack.SORT_LSIDE)
    for k, s in enumerate(sides.tolist()):
        packer.add_rect(s, s, rid=k)
    packer.add_bin(bin_side, bin_side)
    packer.pack()
    out = np.zeros((len(sides), 2), dtype=np.int64)
    rects = packer.rect_list()
    if len(rects) < len(sides):
        return None
    for _, x, y, _, _, rid in rects:
        out[rid] = y, x
    return out


def packer_efficiency(atlas: at.Atlas, weights: np.ndarray, min_grids: np.ndarray, packer) -> float | None:
    """Packing efficiency of fit_grids with another square packer on the same inputs."""
    saved = at.pack_squares
    at.pack_squares = packer
    try:
        fitted = at.fit_grids(weights, min_grids, atlas.size, atlas.levels)
    finally:
        at.pack_squares = saved
    if fitted is None:
        return None
    unit = 1 << atlas.levels
    sides = fitted[0] * unit + 1
    return float((sides.astype(float) ** 2).sum() / atlas.size ** 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="frames compared per input (evenly spaced)")
    args = ap.parse_args()
    print(f"{'input':<18}{'N':>5}{'parts':>6}{'closed':>7}{'L':>3}{'sides':>9}{'eff %':>7}{'rectpack %':>11}"
          f"{'build s':>8}{'worst dB':>9}{'mean dB':>8}  watertight")
    for (rel, size), (name, anim) in zip(INPUTS, animations([str(SHARED / p) for p, _ in INPUTS])):
        prep = prepare(anim)
        a, parts = prep.anim, prep.parts
        t0 = time.perf_counter()
        atlas = at.build_atlas(a, parts.labels, size)
        build = time.perf_counter() - t0
        s = at.atlas_sampling_matrix(atlas, a.n_vertices)
        groups = at.atlas_seam_groups(atlas)
        mesh = atlas_grid_mesh(size, atlas.rects, groups)
        close = seam_closer(groups)
        lo, hi = sequence_bbox(a.positions)
        frames = eval_frames(a.n_frames, args.frames)
        meshes = []
        for t in frames:
            image = dequantize(quantize((s @ a.positions[t]).reshape(size, size, 3), lo, hi), lo, hi)
            meshes.append((close(image).reshape(-1, 3)[mesh.vertex_pixels], mesh.faces))
        psnr = np.array(frame_errors(a, frames, meshes)["psnr"])
        area = np.array([at.surface_area(c.chart.lift @ a.positions[0, c.vertices], c.chart.faces)
                         for c in atlas.charts])
        weights = area * np.array([c.chart.info["mean_l2_stretch"] for c in atlas.charts])
        min_grids = np.full(len(atlas.charts), at.MIN_COARSE_SIDE - 1)
        ours = packer_efficiency(atlas, weights, min_grids, at.pack_squares)
        try:
            other = packer_efficiency(atlas, weights, min_grids, rectpack_squares)
            versus = f"{100 * ours:.1f}/{100 * other:.1f}" if other is not None else "fails"
        except ImportError:
            versus = "n/a"
        sides = atlas.rects[:, 2]
        print(f"{name:<18}{size:>5}{parts.count:>6}{int(parts.closed.sum()):>7}{atlas.levels:>3}"
              f"{f'{sides.min()}-{sides.max()}':>9}{100 * packing_efficiency(size, atlas.rects):>7.1f}"
              f"{versus:>11}{build:>8.1f}{psnr.min():>9.1f}{psnr.mean():>8.1f}  "
              f"{'yes' if closed_parts_watertight(atlas, parts.closed) else 'NO'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
