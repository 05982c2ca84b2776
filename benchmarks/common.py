"""What the benchmark scripts share: the data folder, the inputs that exist, the arguments of the
scripts that run `gvb compare`, and the error measure."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from geovideo_bridge.animation import Animation
from geovideo_bridge.formats import load_animation
from geovideo_bridge.compare.measure import frame_errors

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def animations(paths: list[str]) -> Iterator[tuple[str, Animation]]:
    """(name, animation) of every path that exists; the others are reported and skipped."""
    for p in existing(paths):
        yield Path(p).stem, load_animation(p)


def existing(paths: list[str]) -> Iterator[str]:
    """The paths that exist; the others are reported and skipped."""
    for p in paths:
        if Path(p).exists():
            yield p
        else:
            print(f"skip {p}: not found", file=sys.stderr)


def compare_arguments(description: str, inputs: list[str], out: str) -> argparse.Namespace:
    """The arguments of a script that runs `gvb compare` on inputs: --inputs, --out (made), and more
    gvb compare options after --."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", nargs="*", default=inputs)
    ap.add_argument("--out", type=Path, default=Path(out), help="folder for the reports")
    ap.add_argument("extra", nargs="*", help="more gvb compare options, after --")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def compared(args: argparse.Namespace, options: list[str]) -> Iterator[tuple[str, dict, int]]:
    """For each input of args (compare_arguments) that exists: `gvb compare INPUT *options -o
    OUT/<name> --force -q *extra`, the command printed; yields (name, its results.json, exit status)."""
    import json

    from geovideo_bridge.cli import main as gvb

    for path in existing(args.inputs):
        name = Path(path).stem
        command = ["compare", path, *options, "-o", str(args.out / name), "--force", "-q", *args.extra]
        print("gvb " + " ".join(command), flush=True)
        status = gvb(command)
        yield name, json.loads((args.out / name / "results.json").read_text()), status


def frame_errors_of(anim: Animation, positions, faces: np.ndarray, frames: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(RMS % of the diagonal, PSNR dB) per evaluated frame t of positions[t] (M, 3) with faces against the
    original: the measure of `gvb compare` (compare/measure.py)."""
    e = frame_errors(anim, list(frames), ((positions[t], faces) for t in frames))
    return np.array(e["rms_pct"]), np.array(e["psnr"])


def closed_parts_watertight(atlas, closed: np.ndarray) -> bool:
    """True when every closed part (its charts together) meshes to a closed surface at every level."""
    from geovideo_bridge.gim import atlas as at
    from geovideo_bridge.gim.gridmesh import atlas_grid_mesh, chart_labels

    groups = at.atlas_seam_groups(atlas)
    labels = chart_labels(atlas.size, atlas.rects).ravel()
    part_of = np.array([c.part for c in atlas.charts])
    for level in range(atlas.levels + 1):
        mesh = atlas_grid_mesh(atlas.size, atlas.rects, groups, 1 << level)
        face_part = part_of[labels[mesh.vertex_pixels[mesh.faces[:, 0]]]]
        for p in np.flatnonzero(closed):
            f = mesh.faces[face_part == p]
            edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
            if not (np.unique(edges, axis=0, return_counts=True)[1] == 2).all():
                return False
    return True
