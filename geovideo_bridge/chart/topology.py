"""Edges, boundary loops and the topology checks a chart needs (manifold, connected, orientable)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import GvbError


@dataclass(frozen=True)
class EdgeTopology:
    """Unique undirected edges of a triangle mesh.

    edges:       (E, 2) int64, vertex pairs with edges[:, 0] < edges[:, 1].
    face_edges:  (F, 3) int64, edge id of the edge opposite corner k of each face
                 (face_edges[f, k] joins faces[f, k+1] and faces[f, k+2]).
    edge_faces:  (E,) int64, number of faces using each edge (1 = boundary, 2 = interior).
    """

    edges: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray

    @property
    def boundary_edges(self) -> np.ndarray:
        """(B, 2) int64 vertex pairs of the edges used by one face only."""
        return self.edges[self.edge_faces == 1]


def unique_pairs(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """np.unique(pairs, axis=0, return_inverse, return_counts) for (n, 2) non-negative ints, via 1D keys (fast)."""
    width = int(pairs.max()) + 1 if len(pairs) else 1
    keys, inverse, counts = np.unique(pairs[:, 0].astype(np.int64) * width + pairs[:, 1], return_inverse=True,
                                      return_counts=True)
    return np.stack([keys // width, keys % width], axis=1), inverse.ravel(), counts


def edge_topology(faces: np.ndarray) -> EdgeTopology:
    """Unique edges, the face-to-edge map and edge valences of faces (F, 3)."""
    corner_edges = np.stack([faces[:, [1, 2]], faces[:, [2, 0]], faces[:, [0, 1]]], axis=1)  # (F,3,2)
    flat = np.sort(corner_edges.reshape(-1, 2), axis=1)
    edges, inverse, counts = unique_pairs(flat)
    return EdgeTopology(edges=edges, face_edges=inverse.reshape(-1, 3), edge_faces=counts)


def vertex_adjacency(edges: np.ndarray, n_vertices: int, weights: np.ndarray | None = None) -> sp.csr_matrix:
    """Symmetric (V, V) sparse adjacency of edges (E, 2), with optional edge weights (E,)."""
    w = np.ones(len(edges)) if weights is None else weights
    a = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices))
    return (a + a.T).tocsr()


def face_components(faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of edge-connected pieces of the surface and the (F,) piece label of each face."""
    topo = edge_topology(faces)
    e = np.repeat(np.arange(len(faces)), 3)
    pairs = sp.coo_matrix((np.ones(len(e)), (e, topo.face_edges.ravel())),
                          shape=(len(faces), len(topo.edges))).tocsr()
    face_graph = pairs @ pairs.T
    return connected_components(face_graph, directed=False)


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a manifold mesh, each an (n,) array of vertex ids in the faces' orientation.

    The loop runs along each boundary edge in the direction the edge has in its face, so the
    surface lies to the left of the loop (counter-clockwise around a disk).
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inverse, counts = unique_pairs(key)
    boundary = directed[counts[inverse] == 1]
    nxt = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist()))
    loops, seen = [], set()
    for start in boundary[:, 0].tolist():
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def check_chartable(faces: np.ndarray, n_vertices: int, path: object) -> np.ndarray:
    """Check that faces (F, 3) form one manifold, orientable piece; return them consistently oriented.

    Raises GvbError naming `path` for degenerate faces, non-manifold edges or vertices, several
    connected pieces, or a non-orientable surface.
    """
    if len(faces) == 0:
        raise GvbError("the mesh has no faces", path)
    bad = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    if bad.any():
        raise GvbError(f"{int(bad.sum())} faces repeat a vertex (first: face {int(np.argmax(bad))})", path)
    topo = edge_topology(faces)
    over = topo.edge_faces > 2
    if over.any():
        a, b = topo.edges[np.argmax(over)]
        raise GvbError(f"non-manifold mesh: {int(over.sum())} edges are shared by more than two faces "
                       f"(first: vertices {a}-{b})", path)
    n_pieces, _ = face_components(faces)
    if n_pieces > 1:
        raise GvbError(f"the surface has {n_pieces} separate connected pieces; a geometry video needs one "
                       "connected surface (multi-chart input is not supported yet)", path)
    import igl  # libigl: the well-kept implementations of these mesh queries

    oriented, _ = igl.bfs_orient(np.ascontiguousarray(faces, dtype=np.int64))
    oriented = np.asarray(oriented, dtype=np.int64)
    directed = np.concatenate([oriented[:, [0, 1]], oriented[:, [1, 2]], oriented[:, [2, 0]]])
    if len(unique_pairs(directed)[0]) != len(directed):
        raise GvbError("the surface is not orientable (like a Moebius strip); it cannot be cut into a disk", path)
    manifold_vertex = np.asarray(igl.is_vertex_manifold(oriented), dtype=bool).ravel()
    used = np.unique(oriented)
    if not manifold_vertex[used].all():
        v = int(used[np.argmin(manifold_vertex[used])])
        n_bad = int((~manifold_vertex[used]).sum())
        raise GvbError(f"non-manifold mesh: {n_bad} vertices join separate fans of faces (first: vertex {v})", path)
    return oriented


def euler_genus(faces: np.ndarray) -> tuple[int, int]:
    """(genus, number of boundary loops) of one connected manifold piece given by faces (F, 3)."""
    topo = edge_topology(faces)
    n_v = len(np.unique(faces))
    chi = n_v - len(topo.edges) + len(faces)
    n_loops = len(boundary_loops(faces))
    return (2 - chi - n_loops) // 2, n_loops
