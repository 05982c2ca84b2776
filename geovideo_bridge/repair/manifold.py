"""Repair connectivity a chart cannot take: degenerate and duplicate faces, non-manifold edges and vertices.

The repair works on corners (face, k). Two faces that share an edge are glued there: their corners
at the edge's two vertices are joined. An edge with two faces glues them; an edge with three or
more (non-manifold) glues one pair, consistently oriented and from one piece where it can, and
pairs its extra faces into sheets of their own. Each class of joined corners around a vertex (a
fan) becomes one output vertex, so a vertex with several fans (a bow-tie) is split per fan, and the
vertices of a non-manifold edge get one copy per sheet. Copies keep their source's positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..chart.topology import edge_topology


@dataclass(frozen=True)
class Repair:
    """What repair_connectivity() did to faces (F_in, 3) over V_in vertices.

    faces:         (F, 3) int64 over the repaired vertices.
    source_vertex: (V,) int64 input vertex of each repaired vertex (copies share its positions);
                   the first copies of the input vertices come first, in input order.
    vertex_map:    (V_in,) int32 repaired vertex of each input vertex (its first copy), -1 for
                   a vertex in no kept face; source_vertex[vertex_map[v]] == v.
    kept_faces:    (F,) int64 input face of each repaired face (input order kept).
    counts:        degenerate, duplicate (faces dropped), edges (non-manifold edges split),
                   sheet_faces (faces moved off them), edge_copies (vertex copies made on them),
                   vertices (other non-manifold vertices split), vertex_copies (their copies in
                   all), unreferenced (input vertices in no kept face).
    """

    faces: np.ndarray
    source_vertex: np.ndarray
    vertex_map: np.ndarray
    kept_faces: np.ndarray
    counts: dict

    def describe(self) -> list[str]:
        """One log line per kind of repair made (none when the input needed none)."""
        c, lines = self.counts, []
        if c["degenerate"]:
            lines.append(f"dropped {c['degenerate']} degenerate faces (a repeated vertex)")
        if c["duplicate"]:
            lines.append(f"dropped {c['duplicate']} duplicate faces (the same three vertices)")
        if c["edges"]:
            lines.append(f"split {c['edges']} non-manifold edges (3+ faces): {c['sheet_faces']} faces moved "
                         f"into their own sheets, {c['edge_copies']} vertex copies")
        if c["vertices"]:
            lines.append(f"split {c['vertices']} non-manifold vertices (several fans of faces) "
                         f"into {c['vertex_copies']}")
        if c["unreferenced"]:
            lines.append(f"dropped {c['unreferenced']} vertices that are in no face")
        return lines


def proper_faces(faces: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(kept (F',) int64 face indices in order, n_degenerate, n_duplicate) of faces (F, 3).

    Degenerate faces repeat a vertex; a duplicate has the vertex set of an earlier face.
    """
    proper = np.flatnonzero((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                            & (faces[:, 2] != faces[:, 0]))
    key = np.sort(faces[proper], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    kept = proper[np.sort(first)]
    return kept, len(faces) - len(proper), len(proper) - len(kept)


def _pick_pairs(slots: list[int], sign: np.ndarray, piece: np.ndarray) -> list[tuple[int, int]]:
    """Pair up the faces around one non-manifold edge, the kept pair first.

    slots: half-edge ids around the edge; sign: their direction (+1 / -1); piece: the face piece
    each belongs to (pieces joined through two-face edges only). Preferred: opposite directions
    (consistently oriented) in one piece, then opposite directions, then any two.
    """
    left, pairs = list(slots), []
    while len(left) >= 2:
        options = [(i, j) for n, i in enumerate(left) for j in left[n + 1:]]
        best = min(options, key=lambda ij: (sign[ij[0]] == sign[ij[1]], piece[ij[0]] != piece[ij[1]]))
        pairs.append(best)
        left = [s for s in left if s not in best]
    return pairs


def _gluing(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(glued (G, 2) pairs of half-edge ids, extra (K,) bool per face on a non-manifold edge, beyond the
    kept pair, n_nonmanifold_edges); half-edge h = 3 f + k is the edge of face f opposite corner k."""
    topo = edge_topology(faces)
    edge = topo.face_edges.ravel()
    nxt = faces[:, [1, 2, 0]].ravel()
    prv = faces[:, [2, 0, 1]].ravel()
    sign = np.where(nxt < prv, 1, -1)
    order = np.argsort(edge, kind="stable")
    start = np.searchsorted(edge[order], np.arange(len(topo.edges)))
    valence = topo.edge_faces
    two = np.flatnonzero(valence == 2)
    glued = [np.stack([order[start[two]], order[start[two] + 1]], axis=1)]
    extra = np.zeros(len(faces), dtype=bool)
    many = np.flatnonzero(valence > 2)
    if len(many):
        face_of = np.arange(3 * len(faces)) // 3
        g = sp.coo_matrix((np.ones(len(glued[0])), (face_of[glued[0][:, 0]], face_of[glued[0][:, 1]])),
                          shape=(len(faces), len(faces)))
        piece = connected_components(g, directed=False)[1][face_of]
        more = []
        for e in many:
            slots = order[start[e]:start[e] + valence[e]].tolist()
            pairs = _pick_pairs(slots, sign, piece)
            more.extend(pairs)
            extra[face_of[[s for s in slots if s not in pairs[0]]]] = True
        glued.append(np.asarray(more, dtype=np.int64).reshape(-1, 2))
    return np.concatenate(glued), extra, len(many)


def _corner_unions(faces: np.ndarray, glued: np.ndarray) -> np.ndarray:
    """(2G, 2) corner-id pairs (corner c = 3 f + k) joined by gluing half-edges (G, 2)."""
    h, g = glued[:, 0], glued[:, 1]
    f_next, f_prev = 3 * (h // 3) + (h + 1) % 3, 3 * (h // 3) + (h + 2) % 3
    g_next, g_prev = 3 * (g // 3) + (g + 1) % 3, 3 * (g // 3) + (g + 2) % 3
    flat = faces.ravel()
    same = flat[f_next] == flat[g_next]
    return np.concatenate([np.stack([f_next, np.where(same, g_next, g_prev)], axis=1),
                           np.stack([f_prev, np.where(same, g_prev, g_next)], axis=1)])


def _fans(faces: np.ndarray, unions: np.ndarray) -> np.ndarray:
    """(3F,) fan label of each corner: corners joined by unions (U, 2), numbered from 0."""
    n = faces.size
    g = sp.coo_matrix((np.ones(len(unions)), (unions[:, 0], unions[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def repair_connectivity(faces: np.ndarray, n_vertices: int) -> Repair:
    """Drop degenerate and duplicate faces, split non-manifold edges and vertices of faces (F, 3).

    An edge whose faces are still more than two after the fans are split (extra sheets that meet
    again around both ends) has those extra faces cut loose on every side.
    """
    kept, n_degenerate, n_duplicate = proper_faces(np.asarray(faces, dtype=np.int64))
    f = np.asarray(faces, dtype=np.int64)[kept]
    dropped = {"degenerate": n_degenerate, "duplicate": n_duplicate}
    if not len(f):
        return _result(f, np.zeros(0, dtype=np.int64), kept, n_vertices, dropped, np.zeros(0, dtype=bool), 0)
    glued, extra, n_edges = _gluing(f)
    fan = _fans(f, _corner_unions(f, glued))
    topo = edge_topology(fan.reshape(-1, 3))
    crowded = topo.edge_faces[topo.face_edges] > 2  # (F, 3)
    if crowded.any():  # rare: cut the extra faces on such edges loose on every side
        loose = extra & crowded.any(axis=1)
        fan = _fans(f, _corner_unions(f, glued[~loose[glued // 3].any(axis=1)]))
    return _result(f, fan, kept, n_vertices, dropped, extra, n_edges)


def _result(f: np.ndarray, fan: np.ndarray, kept: np.ndarray, n_vertices: int, dropped: dict,
            extra: np.ndarray, n_edges: int) -> Repair:
    """The Repair of kept faces f (F, 3) whose corners (3F,) are numbered by fan: one vertex per fan,
    first copies first (in input order), then the other copies by source vertex."""
    source_of_fan = np.zeros(fan.max() + 1 if len(fan) else 0, dtype=np.int64)
    source_of_fan[fan] = f.ravel()
    lowest = np.full(len(source_of_fan), f.size, dtype=np.int64)
    np.minimum.at(lowest, fan, np.arange(f.size))
    first_of_source = np.full(n_vertices, f.size, dtype=np.int64)
    np.minimum.at(first_of_source, source_of_fan, lowest)
    is_first = first_of_source[source_of_fan] == lowest
    order = np.lexsort((lowest, source_of_fan, ~is_first))
    new_id = np.empty(len(order), dtype=np.int64)
    new_id[order] = np.arange(len(order))
    source_vertex = source_of_fan[order]
    vertex_map = np.full(n_vertices, -1, dtype=np.int32)
    vertex_map[source_of_fan[is_first]] = new_id[is_first]
    copies = np.bincount(source_of_fan, minlength=n_vertices)
    on_edge = np.zeros(n_vertices, dtype=bool)
    if n_edges:
        src_topo = edge_topology(f)
        on_edge[src_topo.edges[src_topo.edge_faces > 2].ravel()] = True
    split = copies > 1
    counts = {**dropped, "edges": n_edges,
              "sheet_faces": int(extra.sum()), "edge_copies": int((copies[on_edge] - 1).sum()),
              "vertices": int((split & ~on_edge).sum()), "vertex_copies": int(copies[split & ~on_edge].sum()),
              "unreferenced": int((copies == 0).sum())}
    return Repair(faces=new_id[fan].reshape(-1, 3), source_vertex=source_vertex, vertex_map=vertex_map,
                  kept_faces=kept, counts=counts)
