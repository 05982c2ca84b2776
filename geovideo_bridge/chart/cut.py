"""Cut a surface into a topological disk, then grow the cut where the map stretches most.

Paper section 3 ("Cutting") and 4.1: start from a topologically sufficient cut; repeatedly map
the cut mesh onto a circle with Floater's weights, find the vertex of the face with the worst
(normalized, frame-averaged) undersampling, add the shortest path from it to the cut, and stop
when the mean stretch no longer improves.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..errors import GvbError
from .cutmesh import open_along_cut
from .floater import circle_boundary, mean_value_weights, solve_fixed_boundary
from .stretch import face_stretch, normalized_l2, signed_areas
from .topology import EdgeTopology, boundary_loops, euler_genus, vertex_adjacency


@dataclass
class CutResult:
    """A cut graph that opens the surface into a disk.

    cut:    (E,) bool over topo.edges, the interior edges that are cut (boundary edges are open anyway).
    steps:  number of shortest paths added by the growth.
    history: mean L2 stretch of the circle map after each accepted cut, first entry the initial cut.
    """

    cut: np.ndarray
    steps: int
    history: list[float] = field(default_factory=list)


def edge_id_matrix(topo: EdgeTopology, n_vertices: int) -> sp.csr_matrix:
    """(V, V) csr whose entry (a, b) is 1 + the id of edge ab (0 where there is no edge)."""
    return vertex_adjacency(topo.edges, n_vertices, np.arange(1, len(topo.edges) + 1, dtype=np.float64))


def lookup_edges(ids: sp.csr_matrix, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Edge ids (n,) of the vertex pairs (a[i], b[i]); -1 where no edge joins them."""
    return np.asarray(ids[a, b]).ravel().astype(np.int64) - 1


def initial_cut(faces: np.ndarray, topo: EdgeTopology, verts: np.ndarray, path: object) -> np.ndarray:
    """A topologically sufficient cut, (E,) bool over interior edges.

    Closed genus 0: two edges meeting at the vertex farthest from the centroid (an extremity,
    where cuts tend to go anyway). A disk: no cut. Otherwise libigl's cut_to_disk (Gu et al.),
    which joins existing boundary loops and cuts every handle.
    """
    n_v = len(verts)
    genus, n_loops = euler_genus(faces)
    cut = np.zeros(len(topo.edges), dtype=bool)
    if genus == 0 and n_loops == 1:
        return cut
    ids = edge_id_matrix(topo, n_v)
    if genus == 0 and n_loops == 0:
        used = np.unique(faces)
        centre = verts[used].mean(axis=0)
        tip = int(used[np.argmax(np.linalg.norm(verts[used] - centre, axis=1))])
        ring = ids[tip].indices
        d = verts[ring] - verts[tip]
        d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-300
        cos = d @ d.T
        i, j = np.unravel_index(np.argmin(cos), cos.shape)  # the widest angle at the tip
        cut[lookup_edges(ids, np.array([tip, tip]), ring[[i, j]])] = True
        return cut
    import igl

    for chain in igl.cut_to_disk(np.ascontiguousarray(faces, dtype=np.int64)):
        chain = np.asarray(chain, dtype=np.int64)
        e = lookup_edges(ids, chain[:-1], chain[1:])
        if (e < 0).any():
            raise GvbError("the cut graph from cut_to_disk is not made of mesh edges", path)
        cut[e] = True
    cut &= topo.edge_faces == 2
    return cut


def check_disk(cut_faces: np.ndarray, path: object) -> np.ndarray:
    """The single boundary loop (B,) of a cut mesh, or GvbError if it is not a topological disk."""
    genus, n_loops = euler_genus(cut_faces)
    if genus != 0 or n_loops != 1:
        raise GvbError(f"the surface cannot be cut into a disk (after cutting: genus {genus}, "
                       f"{n_loops} boundary loops)", path)
    return boundary_loops(cut_faces)[0]


def circle_map_quality(faces: np.ndarray, topo: EdgeTopology, cut: np.ndarray, frames: np.ndarray,
                       path: object, check: bool = True) -> tuple[float, np.ndarray]:
    """Mean L2 stretch and per-face undersampling of the Floater circle map of each frame.

    frames: (K, V, 3) the frames that judge the cut (one for a single-frame cut).
    check: verify that the cut opens a disk (growth adds tree paths to a disk, which stays one).
    Returns (mean over frames of the area-weighted L2 stretch, (F,) L-infinity stretch normalized
    by each frame's largest finite value and averaged over frames).
    """
    cut_faces, source = open_along_cut(faces, topo, cut)
    loop = check_disk(cut_faces, path) if check else boundary_loops(cut_faces)[0]

    def one_frame(verts: np.ndarray) -> tuple[float, np.ndarray]:
        v = verts[source]
        uv = solve_fixed_boundary(mean_value_weights(v, cut_faces), loop, circle_boundary(v, loop))
        l2, linf, area3 = face_stretch(uv, v, cut_faces)
        finite = np.isfinite(linf)
        top = linf[finite].max() if finite.any() else 1.0
        m = float(normalized_l2(l2, area3, np.abs(signed_areas(uv, cut_faces))))
        return (m if np.isfinite(m) else np.inf), np.where(finite, linf / top, 1.0)

    with ThreadPoolExecutor(2) as pool:  # the sparse factorizations release the GIL: both cores help
        results = list(pool.map(one_frame, frames))
    means = [m for m, _ in results]
    return float(np.mean(means)), np.mean([s for _, s in results], axis=0)


def grow_cut(faces: np.ndarray, topo: EdgeTopology, cut: np.ndarray, frames: np.ndarray,
             edge_lengths: np.ndarray, path: object, max_steps: int = 64, patience: int = 1,
             progress: Callable[[int, float], None] | None = None) -> CutResult:
    """Greedy cut growth (paper section 3, "Cutting").

    faces (F, 3); cut (E,) initial cut; frames (K, V, 3) whose stretch is averaged;
    edge_lengths (E,) lengths of the proxy mesh used for shortest paths.
    The paper stops at the first path that does not lower the mean L2 stretch; a single bad
    path can stall it at the minimal cut, so up to `patience` paths in a row may fail to improve
    before it stops. Returns the best cut seen, never one worse than the initial cut.
    """
    n_v = frames.shape[1]
    ids = edge_id_matrix(topo, n_v)
    graph = vertex_adjacency(topo.edges, n_v, np.maximum(edge_lengths, 1e-12))
    quality, scores = circle_map_quality(faces, topo, cut, frames, path)
    best_cut, best, history, steps, failures = cut, quality, [quality], 0, 0
    for k in range(max_steps):
        on_cut = np.zeros(n_v, dtype=bool)
        on_cut[topo.edges[cut | (topo.edge_faces == 1)].ravel()] = True
        dist, pred, _ = dijkstra(graph, indices=np.flatnonzero(on_cut), min_only=True, return_predecessors=True)
        start = -1
        for f in np.argsort(-scores, kind="stable"):
            corner = faces[f]
            if dist[corner].max() > 0:
                start = int(corner[np.argmax(dist[corner])])
                break
        if start < 0:
            break
        chain = [start]
        while not on_cut[chain[-1]]:
            chain.append(int(pred[chain[-1]]))
        cut = cut.copy()
        cut[lookup_edges(ids, np.array(chain[:-1]), np.array(chain[1:]))] = True
        quality, scores = circle_map_quality(faces, topo, cut, frames, path, check=False)
        if quality < best:
            best_cut, best, steps, failures = cut, quality, k + 1, 0
            history.append(best)
            if progress:
                progress(steps, best)
        else:
            failures += 1
            if failures > patience:
                break
    return CutResult(cut=best_cut, steps=steps, history=history)
