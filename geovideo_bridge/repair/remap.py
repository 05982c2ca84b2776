"""A chart made on one version of an input used on another: the input as it came, welded, or welded
at another tolerance. Where the two meshes have the same faces up to the order of their vertices
(pcow: the weld merges one pair of vertices and the repair splits it back, so the vertices are
renumbered), the chart's vertices are renumbered onto the other mesh's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from ..chart.chart import Chart


def vertex_remap(faces_a: np.ndarray, face_map_a: np.ndarray, n_a: int,
                 faces_b: np.ndarray, face_map_b: np.ndarray, n_b: int) -> np.ndarray | None:
    """(n_a,) int64 vertex of mesh B for each vertex of mesh A (-1 for a vertex of A in no face), when
    A and B are one mesh up to vertex order; else None.

    Both are made from one input: faces_x (F_x, 3), face_map_x (F_x,) the input face of each face,
    corner by corner as the input's. They are one mesh when they keep the same input faces and their
    corners pair each used vertex of A with one vertex of B and the reverse, every vertex of B used.
    """
    if len(face_map_a) != len(face_map_b):
        return None
    order_a, order_b = np.argsort(face_map_a, kind="stable"), np.argsort(face_map_b, kind="stable")
    if not np.array_equal(face_map_a[order_a], face_map_b[order_b]):
        return None
    pairs = np.unique(np.stack([faces_a[order_a].ravel(), faces_b[order_b].ravel()], axis=1), axis=0)
    one_to_one = len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1])) == n_b
    if not one_to_one:
        return None
    remap = np.full(n_a, -1, np.int64)
    remap[pairs[:, 0]] = pairs[:, 1]
    return remap


def chart_onto(chart: Chart, remap: np.ndarray, n_vertices: int) -> Chart:
    """The chart of mesh A as a chart of mesh B (n_vertices vertices): its lift columns and its
    segments' vertices renumbered by remap (vertex_remap's)."""
    used = np.flatnonzero(remap >= 0)
    move = sp.csr_matrix((np.ones(len(used)), (used, remap[used])), shape=(len(remap), n_vertices))
    segments = [dataclasses.replace(s, vertices=remap[s.vertices]) for s in chart.segments]
    return dataclasses.replace(chart, lift=(chart.lift @ move).tocsr(), segments=segments)
