"""The chart: cut, square boundary and interior parametrization, computed once for a sequence."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..animation import Animation
from ..errors import GvbError
from .boundary import Segment, lay_out, perimeter_to_uv, split_segments, vertex_perimeter_positions
from .cut import check_disk, edge_id_matrix, grow_cut, initial_cut, lookup_edges
from .cutmesh import open_along_cut
from .floater import mean_value_weights, solve_fixed_boundary
from .stretch import face_stretch, mean_l2_stretch, signed_areas
from .topology import boundary_loops, check_chartable, edge_topology


@dataclass
class Chart:
    """A square parametrization of the whole sequence.

    size:     image side N (pixels), 2^k + 1.
    faces:    (Fc, 3) int64 triangles of the cut mesh (with any split triangles).
    lift:     (Vc, V) csr: cut-mesh vertex positions = lift @ original positions (T x V x 3 per frame).
    uv:       (Vc, 2) float64 pixel coordinates (u = column, v = row), in [0, N-1].
    loop:     (B,) cut-mesh vertex ids of the boundary, counter-clockwise from corner (0, 0).
    segments: the boundary segments with their perimeter layout.
    level:    L, cut-nodes lie on multiples of 2^L.
    info:     figures for reports (cut steps, timings, stretch).
    """

    size: int
    faces: np.ndarray
    lift: sp.csr_matrix
    uv: np.ndarray
    loop: np.ndarray
    segments: list[Segment]
    level: int
    info: dict = field(default_factory=dict)


def default_levels(size: int) -> int:
    """Decimation levels L such that the coarsest level is 65 pixels wide (0 for small images)."""
    return max(0, int(round(np.log2((size - 1) / 64))))


def check_size(size: int) -> None:
    side = size - 1
    if size < 9 or side & (side - 1):
        raise GvbError(f"--size must be 2^k + 1 and at least 9 (such as 65, 129, 257, 513), not {size}")


def proxy_edge_lengths(positions: np.ndarray, edges: np.ndarray, max_frames: int = 64) -> np.ndarray:
    """(E,) edge lengths averaged over (up to max_frames evenly spread) frames: the paper's proxy mesh."""
    pick = np.unique(np.linspace(0, len(positions) - 1, min(len(positions), max_frames)).astype(int))
    p = positions[pick]
    return np.linalg.norm(p[:, edges[:, 0]] - p[:, edges[:, 1]], axis=2).mean(axis=0)


def split_edge(faces: np.ndarray, a: int, b: int, m: int) -> np.ndarray:
    """Split edge ab at a new vertex m: every face (a, b, c) becomes (a, m, c) and (m, b, c)."""
    has = ((faces == a) | (faces == b)).sum(axis=1) == 2
    keep, out = faces[~has], []
    for f in faces[has]:
        k = int(np.flatnonzero((f != a) & (f != b))[0])
        c, x, y = f[k], f[(k + 1) % 3], f[(k + 2) % 3]  # face = (c, x, y) in cyclic order
        out += [[c, x, m], [c, m, y]]
    return np.concatenate([keep, np.asarray(out, dtype=np.int64).reshape(-1, 3)])


def build_chart(anim: Animation, size: int = 257, levels: int | None = None, cut_frame: int = 0,
                grow: bool = True, progress: Callable[[str], None] | None = None) -> Chart:
    """Cut, lay out and parametrize anim on an N x N square (N = size)."""
    check_size(size)
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    faces = check_chartable(anim.faces, anim.n_vertices, anim.source)
    topo = edge_topology(faces)
    ref = anim.positions[cut_frame]
    lengths = proxy_edge_lengths(anim.positions, topo.edges)
    cut = initial_cut(faces, topo, ref, anim.source)
    steps = 0
    if grow:
        grown = grow_cut(faces, topo, cut, anim.positions[cut_frame:cut_frame + 1], lengths, anim.source,
                         progress=lambda k, s: say(f"cut growth step {k}: mean stretch {s:.3g}"))
        cut, steps = grown.cut, grown.steps
    t_cut = time.perf_counter() - t0

    t1 = time.perf_counter()
    cut_faces, source = open_along_cut(faces, topo, cut)
    loop = check_disk(cut_faces, anim.source)
    open_edges = cut | (topo.edge_faces == 1)
    valence = np.bincount(topo.edges[open_edges].ravel(), minlength=anim.n_vertices)
    is_node = (valence > 0) & (valence != 2)
    loop_orig = source[loop]
    if not is_node[loop_orig].any():
        is_node[loop_orig[0]] = True  # a disk without cuts: start anywhere
    loop = np.roll(loop, -int(np.argmax(is_node[loop_orig])))
    loop_orig = source[loop]
    ids = edge_id_matrix(topo, anim.n_vertices)

    def is_border(a, b):
        return topo.edge_faces[lookup_edges(ids, a, b)] == 1

    def edge_length(a, b):
        return lengths[lookup_edges(ids, a, b)]

    segments = split_segments(loop_orig, is_node, is_border, edge_length)
    level = lay_out(segments, size, default_levels(size) if levels is None else levels, anim.source)
    side = size - 1
    pos = vertex_perimeter_positions(segments, len(loop))

    # corners of the square must be vertices: split the boundary edges they fall on
    parents = []  # (a, b, lam) for each new vertex, a and b cut-mesh ids
    n_c = len(source)
    loop_l, pos_l = loop.tolist(), pos.tolist()
    for corner in (side, 2 * side, 3 * side):
        i = int(np.searchsorted(np.asarray(pos_l), corner))
        if i < len(pos_l) and abs(pos_l[i] - corner) < 1e-9:
            pos_l[i] = float(corner)
            continue
        a, b = loop_l[i - 1], loop_l[i % len(loop_l)]
        nxt = pos_l[i] if i < len(pos_l) else 4 * side
        lam = (corner - pos_l[i - 1]) / (nxt - pos_l[i - 1])
        m = n_c + len(parents)
        parents.append((a, b, lam))
        cut_faces = split_edge(cut_faces, a, b, m)
        loop_l.insert(i, m)
        pos_l.insert(i, float(corner))
    loop, pos = np.asarray(loop_l, dtype=np.int64), np.asarray(pos_l)

    # interior edges joining two boundary vertices would lie flat on a side: split them
    on_loop = np.zeros(n_c + len(parents), dtype=bool)
    on_loop[loop] = True
    chords = [e for e in edge_topology(cut_faces).edges if on_loop[e].all()]
    loop_edges = {tuple(sorted(e)) for e in zip(loop_l, np.roll(loop, -1).tolist())}
    for a, b in chords:
        if (int(a), int(b)) in loop_edges:
            continue
        m = n_c + len(parents)
        parents.append((int(a), int(b), 0.5))
        cut_faces = split_edge(cut_faces, int(a), int(b), m)

    lift = sp.csr_matrix((np.ones(n_c), (np.arange(n_c), source)), shape=(n_c, anim.n_vertices))
    rows = [lift]
    for a, b, lam in parents:
        stacked = sp.vstack(rows).tocsr()
        rows.append((1 - lam) * stacked[a] + lam * stacked[b])
    lift = sp.vstack(rows).tocsr()

    verts = lift @ anim.positions[cut_frame]
    weights = mean_value_weights(verts, cut_faces)
    uv = solve_fixed_boundary(weights, loop, perimeter_to_uv(pos, side))
    _, linf, area3 = face_stretch(uv, verts, cut_faces)
    area = signed_areas(uv, cut_faces)
    if not (area > 0).all():
        raise GvbError(f"internal error: the parametrization flipped {int((area <= 0).sum())} of "
                       f"{len(area)} triangles", anim.source)
    t_param = time.perf_counter() - t1
    info = {
        "cut": "frame-growth" if grow else "minimal",
        "cut_frame": cut_frame,
        "cut_steps": steps,
        "cut_edges": int(cut.sum()),
        "segments": len(segments),
        "param": "floater",
        "lod_levels": level,
        "split_vertices": len(parents),
        "mean_l2_stretch": float(mean_l2_stretch(uv, verts, cut_faces)),
        "max_linf_stretch": float(linf.max() * np.sqrt(area.sum() / area3.sum())),
        "cut_seconds": round(t_cut, 4),
        "param_seconds": round(t_param, 4),
    }
    return Chart(size=size, faces=cut_faces, lift=lift, uv=uv, loop=loop, segments=segments, level=level, info=info)
