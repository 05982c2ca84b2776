"""Weld vertices that coincide in every frame (exporters split vertices on UV and normal seams).

The default tolerance, 1e-6 of the sequence's bounding-box diagonal, was measured on the real
sequences in ../shared/data: split copies in the glTF samples are exact (distance 0) and float32
storage moves a copy by at most ~1e-7 of the diagonal, while chickenCrossing has distinct
vertices of one face only 5.3e-6 of the diagonal apart in every frame (1e-5 would collapse it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..animation import Animation

DEFAULT_TOLERANCE = 1e-6  # relative to the bounding-box diagonal of the whole sequence
_FRAMES = 4  # frames per step of drift(): small chunks keep the gathers in cache


@dataclass(frozen=True)
class Weld:
    """The result of weld().

    anim:             the welded animation (faces re-indexed, collapsed faces dropped, positions
                      and colours of each cluster's representative, faces_uv still into anim.uv).
    source_to_welded: (V_in,) int32, welded vertex of each input vertex:
                      anim.positions[:, source_to_welded] equals the input within `tolerance`.
    kept_faces:       (F_out,) int64, the input face of each welded face.
    representative:   (V_out,) int64, the input vertex each welded vertex takes its data from
                      (the lowest-numbered of its cluster).
    tolerance:        the absolute tolerance used, model units.
    n_collapsed:      input faces dropped because welding made them repeat a vertex.
    """

    anim: Animation
    source_to_welded: np.ndarray
    kept_faces: np.ndarray
    representative: np.ndarray
    tolerance: float
    n_collapsed: int

    @property
    def n_merged(self) -> int:
        """How many input vertices went away (input vertices minus welded vertices)."""
        return len(self.source_to_welded) - self.anim.n_vertices

    def describe(self) -> str:
        """One log line: counts and the absolute tolerance."""
        line = (f"welded {len(self.source_to_welded)} vertices into {self.anim.n_vertices} "
                f"(tolerance {self.tolerance:.3g})")
        if self.n_collapsed:
            line += f"; dropped {self.n_collapsed} collapsed faces"
        return line


def absolute_tolerance(positions: np.ndarray, relative: float) -> float:
    """relative x the bounding-box diagonal of positions (T, V, 3) over all frames, model units."""
    flat = positions.reshape(positions.shape[0], -1)  # per-column extremes first: contiguous, fast
    lo = flat.min(axis=0).reshape(-1, 3).min(axis=0)
    hi = flat.max(axis=0).reshape(-1, 3).max(axis=0)
    return float(relative * np.linalg.norm(hi - lo))


def drift(positions: np.ndarray, a: np.ndarray | None, b: np.ndarray) -> np.ndarray:
    """(P,) the largest distance over frames between vertices a[k] and b[k]; positions (T, V, 3).

    a=None means every vertex in order (a = arange(V)), without a gather.
    """
    out = np.zeros(len(b))
    for s in range(0, positions.shape[0], _FRAMES):
        p = positions[s:s + _FRAMES]
        d = (p if a is None else np.take(p, a, axis=1)) - np.take(p, b, axis=1)
        d *= d
        np.maximum(out, (d[..., 0] + d[..., 1] + d[..., 2]).max(axis=0), out=out)
    return np.sqrt(out)


def first_members(pairs: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64: the lowest-numbered node in each node's component of the graph with edges pairs (P, 2)."""
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    labels = connected_components(g, directed=False)[1]
    first = np.full(labels.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n))
    return first[labels]


def close_pairs(points: np.ndarray, tolerance: float) -> np.ndarray:
    """(P, 2) int64 pairs i < j of points (V, 3) at most tolerance apart: scipy's k-d tree
    query_pairs, or at once none where no two points are within twice the tolerance (checked on
    the pairs that close along x after one sort, up to 8 a point; no tree built, scipy.spatial not
    imported: 0.1 s that an input without split vertices need not wait for)."""
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    reach = 2 * tolerance
    ends = np.searchsorted(xs, xs + reach, side="right")  # x-neighbours of sorted point i: i + 1 .. ends[i] - 1
    counts = ends - np.arange(1, len(xs) + 1)
    if counts.sum() <= 8 * len(xs):
        first = np.repeat(np.arange(len(xs)), counts)
        second = first + 1 + (np.arange(len(first)) - np.repeat(np.cumsum(counts) - counts, counts))
        d = points[order[first]] - points[order[second]]
        if not (np.einsum("ij,ij->i", d, d) <= reach * reach).any():
            return np.empty((0, 2), np.int64)
    from scipy.spatial import cKDTree

    return cKDTree(points).query_pairs(tolerance, output_type="ndarray").astype(np.int64)


def weld_clusters(positions: np.ndarray, tolerance: float) -> np.ndarray:
    """(V,) int64 cluster of each vertex of positions (T, V, 3), numbered in order of first member.

    Candidates are frame-0 neighbours within tolerance (k-d tree), joined into components; every
    member must then stay within tolerance of its component's first (lowest-numbered) vertex in
    every frame. Members that drift away lose their links to the members that do not, and the
    components are recomputed (and checked again) until none drifts.
    """
    n = positions.shape[1]
    pairs = close_pairs(positions[0], tolerance)
    first = first_members(pairs, n)
    far = drift(positions, None, first) > tolerance
    while True:
        cut = far[pairs[:, 0]] != far[pairs[:, 1]]
        if not cut.any():
            break
        pairs = pairs[~cut]
        check = np.flatnonzero(np.isin(first, first[far]))  # the components that were cut
        first = first_members(pairs, n)
        far = np.zeros(n, dtype=bool)
        far[check] = drift(positions, check, first[check]) > tolerance
    return np.unique(first, return_inverse=True)[1].ravel().astype(np.int64)


def weld(anim: Animation, relative: float = DEFAULT_TOLERANCE) -> Weld:
    """Merge the vertices of anim that lie within relative x diagonal of each other in every frame.

    The representative of a cluster is its lowest-numbered input vertex; welded vertices keep
    the input's order of representatives.
    """
    tol = absolute_tolerance(anim.positions, relative)
    labels = weld_clusters(anim.positions, tol)
    n_out = int(labels.max()) + 1 if len(labels) else 0
    rep = np.full(n_out, anim.n_vertices, dtype=np.int64)
    np.minimum.at(rep, labels, np.arange(anim.n_vertices))
    faces = labels[anim.faces]
    keep = np.flatnonzero((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                          & (faces[:, 2] != faces[:, 0]))
    same = n_out == anim.n_vertices  # nothing merged: rep is every vertex in order, the positions stay as they are
    welded = dataclasses.replace(
        anim, faces=faces[keep], positions=anim.positions if same else anim.positions[:, rep],
        faces_uv=None if anim.faces_uv is None else anim.faces_uv[keep],
        face_materials=None if anim.face_materials is None else anim.face_materials[keep],
        colors=None if anim.colors is None else anim.colors[rep])
    return Weld(anim=welded, source_to_welded=labels.astype(np.int32), kept_faces=keep,
                representative=rep, tolerance=tol, n_collapsed=len(anim.faces) - len(keep))
