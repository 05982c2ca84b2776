"""Regenerate the procedural samples in this folder: python samples/make_samples.py

sphere.npz (closed, genus 0), torus.npz (closed, genus 1), sheet.npz (open, one boundary loop);
each holds positions (T x V x 3 float32), faces (F x 3 int32) and fps, as the project's npz reader expects.
"""

from pathlib import Path

import numpy as np

from geovideo_bridge.samples import SAMPLES

if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    for name, make in SAMPLES.items():
        anim = make()
        np.savez_compressed(here / f"{name}.npz", positions=anim.positions.astype(np.float32),
                            faces=anim.faces.astype(np.int32), fps=np.float32(anim.fps))
        print(f"{name}.npz: {anim.n_frames} frames, {anim.n_vertices} vertices, {anim.n_faces} faces")
