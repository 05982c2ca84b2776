"""Make real input chartable: weld split vertices, repair non-manifold connectivity, find the parts.

prepare(anim, weld_tolerance=DEFAULT_TOLERANCE) -> Prepared
choose_size(n_vertices, n_parts=1) -> (size, reason)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..animation import Animation
from ..errors import GvbError
from ..formats.validate import check_faces, check_positions
from .manifold import Repair, repair_connectivity
from .parts import Parts, mesh_parts
from .size import SIZES, choose_size
from .weld import DEFAULT_TOLERANCE, Weld, weld

__all__ = ["DEFAULT_TOLERANCE", "SIZES", "Parts", "Prepared", "Repair", "Weld", "choose_size", "mesh_parts", "prepare",
           "repair_connectivity", "weld"]


@dataclass(frozen=True)
class Prepared:
    """An input made chartable, and how to get back to the input's own layout.

    anim:         the welded, repaired animation (faces_uv still index the input's uv).
    vertex_map:   (V_in,) int32 vertex of `anim` for each input vertex, -1 for a vertex in no face:
                  anim.positions[:, vertex_map[v]] equals the input's vertex v within `tolerance`.
    face_map:     (F,) int64 input face of each face of `anim`.
    source_vertex: (V,) int64 input vertex each vertex of `anim` takes its positions and colour from
                  (a weld cluster's first vertex; the copies a repair makes share their source's).
    tolerance:    the absolute weld tolerance used (model units), None when not welded.
    n_welded:     distinct surface vertices (welded, in some face; copies made by the repair not
                  counted): the vertex count for bits per vertex.
    parts:        the connected parts of `anim` (in frame 0).
    log:          one line per step that changed something, then the parts line.
    """

    anim: Animation
    vertex_map: np.ndarray
    face_map: np.ndarray
    source_vertex: np.ndarray
    tolerance: float | None
    n_welded: int
    parts: Parts
    log: list[str]


def prepare(anim: Animation, weld_tolerance: float | None = DEFAULT_TOLERANCE) -> Prepared:
    """Weld anim (weld_tolerance relative to the bounding-box diagonal; None: no weld), repair its
    connectivity and find its parts. GvbError (one line naming anim.source) for what cannot be coded:
    no faces, NaN or inf positions, or no face left after the repair."""
    check_faces(anim.faces, anim.n_vertices, anim.source)
    check_positions(anim.positions, anim.source)
    log = []
    if weld_tolerance is None:
        identity = np.arange(anim.n_vertices)
        welded, to_welded, rep, kept, tol = anim, identity.astype(np.int32), identity, np.arange(anim.n_faces), None
    else:
        w = weld(anim, weld_tolerance)
        welded, to_welded, rep, kept, tol = w.anim, w.source_to_welded, w.representative, w.kept_faces, w.tolerance
        log.append(w.describe())
    r = repair_connectivity(welded.faces, welded.n_vertices)
    log.extend(r.describe())
    if not len(r.faces):
        raise GvbError(f"no faces left once the {anim.n_faces} faces that repeat a vertex or another face "
                       "are dropped", anim.source)
    identity = len(r.source_vertex) == welded.n_vertices and bool((r.source_vertex == np.arange(welded.n_vertices)).all())
    repaired = dataclasses.replace(  # the positions not copied when every vertex stays where it was
        welded, faces=r.faces, positions=welded.positions if identity else welded.positions[:, r.source_vertex],
        faces_uv=None if welded.faces_uv is None else welded.faces_uv[r.kept_faces],
        face_materials=None if welded.face_materials is None else welded.face_materials[r.kept_faces],
        colors=None if welded.colors is None else welded.colors[r.source_vertex])
    parts = mesh_parts(repaired.faces, repaired.positions[0])
    log.append(parts.describe())
    return Prepared(anim=repaired, vertex_map=r.vertex_map[to_welded], face_map=kept[r.kept_faces],
                    source_vertex=rep[r.source_vertex], tolerance=tol,
                    n_welded=int((r.vertex_map >= 0).sum()), parts=parts, log=log)
