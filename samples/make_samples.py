"""Regenerate the procedural samples in this folder: python samples/make_samples.py

sphere.npz (closed, genus 0), torus.npz (closed, genus 1), sheet.npz (open, one boundary loop);
each holds positions (T x V x 3 float32), faces (F x 3 int32) and fps, as the project's npz reader expects.
textured-sheet.glb: the waving sheet with texture coordinates, a texture and vertex colours, as an
animated GLB (morph targets), for the texture path (`gvb pack samples/textured-sheet.glb ...`).
"""

from pathlib import Path

import numpy as np

from geovideo_bridge.formats import write_animation
from geovideo_bridge.samples import SAMPLES, textured_sheet

if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    for name, make in SAMPLES.items():
        anim = make()
        np.savez_compressed(here / f"{name}.npz", positions=anim.positions.astype(np.float32),
                            faces=anim.faces.astype(np.int32), fps=np.float32(anim.fps))
        print(f"{name}.npz: {anim.n_frames} frames, {anim.n_vertices} vertices, {anim.n_faces} faces")
    anim = textured_sheet(frames=8)
    write_animation(here / "textured-sheet.glb", anim.faces, anim.positions, anim.uv, anim.faces_uv, "glb",
                    anim.fps, texture=anim.texture, colors=anim.colors)
    print(f"textured-sheet.glb: {anim.n_frames} frames, {anim.n_vertices} vertices, texture {anim.texture.shape}")
