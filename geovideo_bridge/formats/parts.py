"""Several meshes of one file (glTF primitives and nodes, USD prims) merged into one mesh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Part:
    """One mesh before merging.

    faces (F, 3) int64 into its own vertices; positions (T, V, 3) float64;
    uv (U, 2) float64 (OBJ convention, v up) with faces_uv (F, 3) int64, or None;
    colors (V, 3 or 4) float64 in [0, 1], or None;
    texture: a hashable key naming the part's texture image (None when untextured);
    material: a hashable key naming the part's material (None when it has none).
    A merged Part whose faces use several (material, texture) pairs has them in `groups` and each
    face's index into them in face_groups (F,) int64; its texture and material are then None.
    """

    faces: np.ndarray
    positions: np.ndarray
    uv: np.ndarray | None = None
    faces_uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    texture: object = None
    material: object = None
    groups: tuple = ()
    face_groups: np.ndarray | None = None


def _face_pairs(part: Part) -> tuple[tuple, np.ndarray]:
    """(the part's (material, texture) pairs, each face's index into them (F,))."""
    if part.face_groups is not None:
        return part.groups, part.face_groups
    return ((part.material, part.texture),), np.zeros(len(part.faces), np.int64)


def merge_parts(parts: list[Part]) -> Part:
    """One Part from several: vertices concatenated in order, face indices offset.

    uv is kept when every part has it. The merged texture and material keys are the parts' when
    they all have the same; parts with uv and different (material, texture) pairs (their own, or
    their faces' groups) give groups and face_groups (the pairs in order of first use). colors are kept when every part has them (RGB parts get
    alpha 1 when others are RGBA).
    """
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [p.positions.shape[1] for p in parts])
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    positions = np.concatenate([p.positions for p in parts], axis=1)
    local = [_face_pairs(p) for p in parts]
    pairs = list(dict.fromkeys(pair for own, _ in local for pair in own))
    uv = faces_uv = texture = material = face_groups = None
    groups: tuple = ()
    if all(p.uv is not None for p in parts):
        uv_offsets = np.cumsum([0] + [len(p.uv) for p in parts])
        uv = np.concatenate([p.uv for p in parts])
        faces_uv = np.concatenate([p.faces_uv + o for p, o in zip(parts, uv_offsets)])
        if len(pairs) == 1:
            material, texture = pairs[0]
        else:
            groups = tuple(pairs)
            face_groups = np.concatenate([np.array([pairs.index(pair) for pair in own], np.int64)[index]
                                          for own, index in local])
    colors = None
    if all(p.colors is not None for p in parts):
        width = max(p.colors.shape[1] for p in parts)
        colors = np.concatenate([np.pad(p.colors, ((0, 0), (0, width - p.colors.shape[1])),
                                        constant_values=1.0) for p in parts])
    return Part(faces, positions, uv, faces_uv, colors, texture, material, groups, face_groups)
