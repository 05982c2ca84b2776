"""Several charts for one part (gim/partsplit.py): remeshing PSNR and chart time, one chart per part
against the measured split decision, at the image size gvb chooses.

    PYTHONPATH=$PWD python benchmarks/multichart.py [--frames 8] [--only NAME ...]

Every sequence in ../shared/data and the procedural genus-1 walking figure with fingers
(samples.limbed_figure, 15.6k vertices) and a thin bending ring (samples.bending_torus,
thickness 0.12: a limb closed into a loop, 2560 vertices) is welded and repaired (repair.prepare); the size is
repair.choose_size's. For each, the atlas is built twice, interleaved: split=False (one chart per
part, as before) and split=True (a part that one square stretches too much may become several
charts, when that measures better). Each evaluated frame is sampled, quantized to 16 bits and
dequantized (exactly what an ffv1-lossless file decodes to: pack verifies the decode bit for bit),
the seams are closed, the grid mesh reads it, and compare.measure.frame_errors gives the symmetric
RMS surface distance against the prepared input (PSNR on the bounding-box diagonal): worst and
mean over the frames. Every closed part's mesh is checked watertight (each edge in two faces) at
every level of detail. Where the split keeps one chart per part the atlas is the same (checked)
and its PSNR is not measured twice (the surface sampling of the measure varies by a few 0.1 dB).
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
from geovideo_bridge.repair import choose_size, prepare
from geovideo_bridge.samples import bending_torus, limbed_figure

INPUTS = ["pcow.npz", "crane.npz", "horse-gallop", "face-poses.npz", "chickenCrossing.npz",
          "gltf/AnimatedMorphSphere.gltf", "gltf/MorphStressTest.gltf", "gltf/RiggedFigure.gltf"]


def lossless_psnr(atlas: at.Atlas, anim, frames: list[int]) -> np.ndarray:
    """PSNR (dB) per frame of the 16-bit, seam-closed atlas grid mesh against anim."""
    size = atlas.size
    s = at.atlas_sampling_matrix(atlas, anim.n_vertices)
    groups = at.atlas_seam_groups(atlas)
    mesh = atlas_grid_mesh(size, atlas.rects, groups)
    close = seam_closer(groups)
    lo, hi = sequence_bbox(anim.positions)
    meshes = []
    for t in frames:
        image = dequantize(quantize((s @ anim.positions[t]).reshape(size, size, 3), lo, hi), lo, hi)
        meshes.append((close(image).reshape(-1, 3)[mesh.vertex_pixels], mesh.faces))
    return np.array(frame_errors(anim, frames, meshes)["psnr"])


def same_atlas(x: at.Atlas, y: at.Atlas) -> bool:
    """Whether two atlases place the same charts (same rectangles, same parametrizations)."""
    return (np.array_equal(x.rects, y.rects) and x.links == y.links
            and all(np.array_equal(c.chart.uv, d.chart.uv) for c, d in zip(x.charts, y.charts)))


def inputs(only: list[str] | None):
    """(name, animation) of the shared sequences that exist, then the procedural figure."""
    yield from ((n, a) for n, a in animations([str(SHARED / p) for p in INPUTS]) if not only or n in only)
    if not only or "figure" in only:
        yield "figure", limbed_figure(frames=16, resolution=140)
    if not only or "ring" in only:
        yield "ring", bending_torus(frames=16, major=160, minor=16, thickness=0.12)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="frames compared per input (evenly spaced)")
    ap.add_argument("--only", nargs="*", help="input names (file stems, or figure) to run")
    args = ap.parse_args()
    print(f"{'input':<20}{'welded v':>9}{'N':>5}{'parts':>6}{'charts':>9} {'eff %':>10} {'chart s':>11}"
          f"{'worst dB':>14}{'mean dB':>14}  watertight   (each: one chart per part -> split)")
    for name, anim in inputs(args.only):
        prep = prepare(anim)
        a, parts = prep.anim, prep.parts
        size, _ = choose_size(prep.n_welded, parts.count)
        frames = [int(t) for t in eval_frames(a.n_frames, args.frames)]
        rows, before = [], None
        for split in (False, True):
            t0 = time.perf_counter()
            atlas = at.build_atlas(a, parts.labels, size, split=split)
            seconds = time.perf_counter() - t0
            if before is not None and same_atlas(before[0], atlas):
                psnr = before[1]  # the same charts give the same file: the PSNR is not measured twice
            else:
                psnr = lossless_psnr(atlas, a, frames)
            before = atlas, psnr
            rows.append((len(atlas.charts), 100 * packing_efficiency(size, atlas.rects), seconds, psnr.min(),
                         psnr.mean(), "yes" if closed_parts_watertight(atlas, parts.closed) else "NO"))
        (c0, e0, s0, w0, m0, ok0), (c1, e1, s1, w1, m1, ok1) = rows
        print(f"{name:<20}{prep.n_welded:>9}{size:>5}{parts.count:>6}{f'{c0}->{c1}':>9} {f'{e0:.0f}->{e1:.0f}':>10}"
              f" {f'{s0:.1f}->{s1:.1f}':>11}{f'{w0:.1f}->{w1:.1f}':>14}{f'{m0:.1f}->{m1:.1f}':>14}  {ok0}->{ok1}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
