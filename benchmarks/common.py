"""What the benchmark scripts share: the data folder, the inputs that exist, and the error measure."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from geovideo_bridge.animation import Animation
from geovideo_bridge.formats import load_animation
from geovideo_bridge.metrics import surface_distance

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def animations(paths: list[str]) -> Iterator[tuple[str, Animation]]:
    """(name, animation) of every path that exists; the others are reported and skipped."""
    for p in paths:
        if not Path(p).exists():
            print(f"skip {p}: not found", file=sys.stderr)
            continue
        yield Path(p).stem, load_animation(p)


def eval_frames(n_frames: int, k: int) -> np.ndarray:
    """k evenly spaced frame indices (all frames for k <= 0)."""
    if k <= 0:
        return np.arange(n_frames)
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, k)).round().astype(int))


def frame_errors(anim: Animation, positions, faces: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(RMS % of the diagonal, PSNR dB) per frame of positions[t] (M, 3) with faces against the original:
    symmetric RMS surface distance, pymeshlab both ways, 100k samples."""
    errs = [surface_distance(anim.positions[t], anim.faces, positions[t], faces, samples=100_000) for t in frames]
    return np.array([100 * e["rms_rel"] for e in errs]), np.array([e["psnr"] for e in errs])
