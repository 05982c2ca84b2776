"""The connected parts of a mesh: sizes, areas, closed or open (for the log and for multi-chart packing)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..chart.topology import edge_topology, face_components


@dataclass(frozen=True)
class Parts:
    """P edge-connected parts of a mesh with F faces.

    labels:     (F,) int64 part of each face, parts numbered by their first face.
    n_vertices: (P,) int64 vertices used by each part.
    n_faces:    (P,) int64 faces of each part.
    area:       (P,) float64 surface area of each part in the given frame, model units squared.
    closed:     (P,) bool, True for a part without boundary edges.
    """

    labels: np.ndarray
    n_vertices: np.ndarray
    n_faces: np.ndarray
    area: np.ndarray
    closed: np.ndarray

    @property
    def count(self) -> int:
        return len(self.n_faces)

    def describe(self) -> str:
        """One log line, e.g. '1 part, closed' or '41 parts: 3 closed, 38 open'."""
        n_closed = int(self.closed.sum())
        if self.count == 1:
            return "1 part, " + ("closed" if n_closed else "open")
        kinds = [f"{k} {name}" for k, name in ((n_closed, "closed"), (self.count - n_closed, "open")) if k]
        return f"{self.count} parts: " + ", ".join(kinds)


def mesh_parts(faces: np.ndarray, vertices: np.ndarray) -> Parts:
    """The parts of faces (F, 3) (F >= 1) over vertices (V, 3), one frame's positions."""
    _, raw = face_components(faces)
    _, first, labels = np.unique(raw, return_index=True, return_inverse=True)
    labels = np.argsort(np.argsort(first))[labels.ravel()]  # number parts by their first face
    n = int(labels.max()) + 1
    # the distinct (part, vertex) pairs, as one int64 key each (faster than np.unique over rows)
    n_vertices = int(faces.max()) + 1
    used_part = np.unique(np.repeat(labels.astype(np.int64), 3) * n_vertices + faces.ravel()) // n_vertices
    tri = vertices[faces]
    face_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    topo = edge_topology(faces)
    open_face = (topo.edge_faces[topo.face_edges] == 1).any(axis=1)
    return Parts(labels=labels.astype(np.int64), n_vertices=np.bincount(used_part, minlength=n),
                 n_faces=np.bincount(labels, minlength=n), area=np.bincount(labels, face_area, minlength=n),
                 closed=np.bincount(labels, open_face, minlength=n) == 0)
