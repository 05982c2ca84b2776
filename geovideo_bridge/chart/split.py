"""Split one surface into several compact regions, each to be charted on its own square.

Multi-chart geometry images (Sander, Wood, Gortler, Snyder & Hoppe, SGP 2003, section 3) grow
charts from seeds over the dual graph and move each seed to its chart's centre a few times (Lloyd
iterations); a chart that one square would stretch too much becomes several. Here the distance is
geodesic on the proxy mesh (face centroid distances averaged over frames), so regions are compact
over the whole sequence. The regions are then cleaned so that each is one edge-connected manifold
piece (a vertex where a region meets itself only at a point goes to a neighbour).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from .topology import edge_topology


def dual_graph(faces: np.ndarray, frames: np.ndarray) -> sp.csr_matrix:
    """(F, F) symmetric csr: faces sharing an edge, weighted by the distance of their centroids
    averaged over frames (K, V, 3)."""
    topo = edge_topology(faces)
    owner = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(topo.face_edges.ravel(), kind="stable")
    e = topo.face_edges.ravel()[order]
    pair = np.flatnonzero(e[:-1] == e[1:])
    a, b = owner[order[pair]], owner[order[pair + 1]]
    centres = frames[:, faces].mean(axis=2)  # (K, F, 3)
    w = np.linalg.norm(centres[:, a] - centres[:, b], axis=2).mean(axis=0)
    g = sp.coo_matrix((np.maximum(w, 1e-12), (a, b)), shape=(len(faces),) * 2)
    return (g + g.T).tocsr()


def grow_regions(graph: sp.csr_matrix, k: int, rounds: int = 3) -> np.ndarray:
    """(F,) int64 labels 0..k-1 of k geodesic regions on the dual graph: seeds by farthest-point
    sampling, then `rounds` Lloyd moves of each seed to the face farthest inside its region."""
    n = graph.shape[0]
    seeds = [int(np.argmax(dijkstra(graph, indices=0)))]
    dist = dijkstra(graph, indices=seeds[0])
    while len(seeds) < k:
        seeds.append(int(np.argmax(dist)))
        dist = np.minimum(dist, dijkstra(graph, indices=seeds[-1]))
    labels = np.zeros(n, dtype=np.int64)
    for _ in range(rounds + 1):
        _, _, src = dijkstra(graph, indices=seeds, min_only=True, return_predecessors=True)
        index = np.zeros(n, dtype=np.int64)
        index[seeds] = np.arange(len(seeds))
        labels = index[src]
        g = graph.tocoo()
        inner = labels[g.row] == labels[g.col]
        edge_face = np.unique(g.row[~inner])
        within = sp.csr_matrix((g.data[inner], (g.row[inner], g.col[inner])), shape=graph.shape)
        depth = dijkstra(within, indices=edge_face, min_only=True) if len(edge_face) else np.zeros(n)
        depth[~np.isfinite(depth)] = 0
        seeds = [int(np.flatnonzero(labels == r)[np.argmax(depth[labels == r])]) for r in range(k)]
    return labels.astype(np.int64)


def clean_regions(faces: np.ndarray, labels: np.ndarray, graph: sp.csr_matrix, max_rounds: int = 20) -> np.ndarray:
    """labels (F,) changed so that every region is one edge-connected piece whose vertices each
    have one fan of the region's faces: a stray piece, or the smaller fans at a vertex, go to the
    neighbouring region they share most edges with. Regions may vanish (labels renumbered)."""
    labels = labels.copy()
    g = graph.tocoo()
    for _ in range(max_rounds):
        moved = False
        for r in np.unique(labels):
            mine = np.flatnonzero(labels == r)
            for piece in _stray_faces(faces, mine, g, labels):
                labels[piece] = _neighbour_label(piece, g, labels)
                moved = True
        if not moved:
            break
    _, labels = np.unique(labels, return_inverse=True)
    return labels.astype(np.int64)


def _stray_faces(faces: np.ndarray, mine: np.ndarray, g: sp.coo_matrix, labels: np.ndarray) -> list[np.ndarray]:
    """Face sets (ids into faces) of region `mine` to move: every edge-connected piece but the
    largest, then at each vertex with several fans every fan but the largest."""
    keep = np.isin(g.row, mine) & np.isin(g.col, mine)
    sub = sp.csr_matrix((np.ones(int(keep.sum())), (g.row[keep], g.col[keep])), shape=g.shape)
    n, comp = connected_components(sub[mine][:, mine], directed=False)
    if n > 1:
        big = np.argmax(np.bincount(comp))
        return [mine[comp == c] for c in range(n) if c != big]
    f = faces[mine]
    n_faces = np.bincount(f.ravel(), minlength=faces.max() + 1)
    pairs = keep & (g.row < g.col)
    a, b = faces[g.row[pairs]], faces[g.col[pairs]]
    shared = (a[:, :, None] == b[:, None, :]).any(axis=2)  # (P, 3) corners of a on the shared edge
    n_edges = np.bincount(a[shared], minlength=len(n_faces))
    bad = np.flatnonzero(n_faces - n_edges >= 2)
    if not len(bad):
        return []
    fan = mine[(f == bad[0]).any(axis=1)]
    m, fc = connected_components(sub[fan][:, fan], directed=False)
    big = np.argmax(np.bincount(fc))
    return [fan[fc == c] for c in range(m) if c != big]


def _neighbour_label(piece: np.ndarray, g: sp.coo_matrix, labels: np.ndarray) -> int:
    """The label other than the piece's own that most dual edges from the piece reach."""
    own = labels[piece[0]]
    out = np.isin(g.row, piece) & (labels[g.col] != own)
    if not out.any():
        return int(own)
    return int(np.bincount(labels[g.col[out]]).argmax())


def split_regions(faces: np.ndarray, frames: np.ndarray, k: int) -> np.ndarray:
    """(F,) int64 labels of at most k compact, clean regions of one connected surface (faces (F, 3),
    frames (K, V, 3) that judge distances)."""
    graph = dual_graph(faces, frames)
    return clean_regions(faces, grow_regions(graph, k), graph)
