"""Open a mesh along a set of cut edges: every cut edge becomes two boundary edges."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .topology import EdgeTopology


def open_along_cut(faces: np.ndarray, topo: EdgeTopology, cut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split vertices along the cut edges.

    faces: (F, 3) int64 manifold, consistently oriented.
    topo:  edge_topology(faces).
    cut:   (E,) bool, the interior edges to cut (boundary edges are open already).
    Returns (cut_faces (F, 3) int64 over the new vertices, source (Vc,) int64 original vertex of
    each new vertex). Corners of faces that meet across an uncut interior edge share a vertex.
    """
    n_faces = len(faces)
    entries = np.argsort(topo.face_edges.ravel(), kind="stable")  # (3F,) face*3 + local edge k
    edge_of_entry = topo.face_edges.ravel()[entries]
    # interior, uncut edges: consecutive entries of the same edge form a face pair
    first = np.flatnonzero((edge_of_entry[:-1] == edge_of_entry[1:]))
    keep = ~cut[edge_of_entry[first]]
    e1, e2 = entries[first[keep]], entries[first[keep] + 1]
    f1, k1 = e1 // 3, e1 % 3
    f2, k2 = e2 // 3, e2 % 3
    rows, cols = [], []
    for s in (1, 2):  # both endpoints of the shared edge
        c1 = 3 * f1 + (k1 + s) % 3
        v1 = faces[f1, (k1 + s) % 3]
        # the same vertex in the other face: one of its two corners on that edge
        ca, cb = 3 * f2 + (k2 + 1) % 3, 3 * f2 + (k2 + 2) % 3
        c2 = np.where(faces[f2, (k2 + 1) % 3] == v1, ca, cb)
        rows.append(c1)
        cols.append(c2)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * n_faces, 3 * n_faces))
    _, label = connected_components(graph, directed=False)
    # number new vertices in order of their first corner, so the result is deterministic
    _, first_corner, relabel = np.unique(label, return_index=True, return_inverse=True)
    order = np.argsort(first_corner, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new_ids = rank[relabel]
    source = faces.ravel()[first_corner[order]]
    return new_ids.reshape(n_faces, 3).astype(np.int64), source.astype(np.int64)
