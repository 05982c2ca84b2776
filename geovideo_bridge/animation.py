"""The data model: an animated triangle mesh with fixed connectivity."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Material:
    """One material of a mesh with several: its name (or None), its base colour texture
    (H, W, 3 or 4) uint8, row 0 at the top, or None, and the encoded file it was read from."""

    name: str | None = None
    texture: np.ndarray | None = None
    texture_file: bytes | None = None


@dataclass(frozen=True)
class Animation:
    """T frames of V vertex positions sharing one triangle list.

    faces:     (F, 3) int64, 0-based vertex indices, the same in every frame.
    positions: (T, V, 3) float64, model units.
    fps:       frames per second of the timeline.
    source:    the path the animation was read from (used in error messages).
    frame_names: one label per frame (file names when read from files), or empty.

    Optional attributes that do not change over time (None when the input has none):
    uv:        (U, 2) float64 texture coordinates, OBJ convention (u right, v up, origin at the
               image's bottom-left corner).
    faces_uv:  (F, 3) int64 indices into uv, corner by corner like faces.
    texture:   (H, W, 3 or 4) uint8 image, row 0 at the top (as image files store it).
    colors:    (V, 3 or 4) float64 per-vertex colours in [0, 1].
    texture_file: the encoded image file (bytes) `texture` was decoded from, when the reader kept it.
    material:  the name of the input's material, when it has one.
    materials: when the input's faces use several materials (glTF primitives, OBJ usemtl groups):
               each one (name and texture); then texture, texture_file and material are None.
    face_materials: (F,) int64 index into materials of each face, with materials; else None.
    """

    faces: np.ndarray
    positions: np.ndarray
    fps: float = 30.0
    source: str = "<memory>"
    frame_names: tuple[str, ...] = field(default=())
    uv: np.ndarray | None = None
    faces_uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    colors: np.ndarray | None = None
    texture_file: bytes | None = None
    material: str | None = None
    materials: tuple[Material, ...] = ()
    face_materials: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def frame_label(self, t: int) -> str:
        """A human name for frame t: its file name when read from files, else 'frame t'."""
        if self.frame_names and t < len(self.frame_names):
            return self.frame_names[t]
        return f"frame {t}"
