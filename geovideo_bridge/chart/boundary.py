"""Lay the boundary of the cut mesh onto the square (paper section 3, "Boundary parametrization").

The boundary loop splits at cut-nodes (vertices where the cut graph does not simply pass
through) into segments. Every interior cut segment appears twice, in opposite directions; both
copies get the same integer length on a coarse G x G grid, so that at image side
N = G * 2^L + 1 cut-nodes stay on the grid after L decimations. Positions along the perimeter are
measured in grid units from the corner (0, 0), counter-clockwise: u along the first side, then v.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass
class Segment:
    """One run of the boundary loop between two cut-nodes.

    loop_start: index in the loop of its first vertex; n_edges: loop edges it spans.
    vertices:   (n_edges + 1,) original vertex ids along it.
    t:          (n_edges + 1,) arc-length fraction of each vertex, 0 to 1.
    kind:       "cut" (a cut path, seen twice) or "border" (a boundary loop of the input).
    mate:       index of the other copy of a cut segment, -1 for border segments.
    min_length: fewest grid units it may get (3 where fewer would close a loop; see keep_loops_open).
    fixed:      when > 0, the length it must get (a seam shared with another chart, gim/atlas.py).
    start, length: perimeter position and length in grid units (set by lay_out).
    """

    loop_start: int
    n_edges: int
    vertices: np.ndarray
    t: np.ndarray
    kind: str
    mate: int = -1
    length3d: float = 0.0
    start: int = 0
    length: int = 0
    min_length: int = 1
    fixed: int = 0


def split_segments(loop_orig: np.ndarray, is_node: np.ndarray, is_border_edge, edge_length) -> list[Segment]:
    """Segments of the boundary loop.

    loop_orig: (B,) original vertex ids around the loop, starting at a cut-node.
    is_node: (V,) bool; is_border_edge(a, b) / edge_length(a, b): vectorized edge queries.
    """
    n = len(loop_orig)
    starts = np.flatnonzero(is_node[loop_orig])
    if len(starts) == 0 or starts[0] != 0:
        raise ValueError("the loop must start at a cut-node")
    ends = np.append(starts[1:], n)
    segments = []
    index_of = {}
    for s, e in zip(starts, ends):
        idx = np.arange(s, e + 1) % n
        verts = loop_orig[idx]
        lengths = edge_length(verts[:-1], verts[1:])
        total = float(lengths.sum())
        t = np.concatenate([[0.0], np.cumsum(lengths)]) / (total if total > 0 else 1.0)
        t[-1] = 1.0
        kind = "border" if is_border_edge(verts[:1], verts[1:2])[0] else "cut"
        seg = Segment(loop_start=int(s), n_edges=int(e - s), vertices=verts, t=t, kind=kind, length3d=total)
        if kind == "cut":
            key = tuple(verts.tolist())
            mate = index_of.pop(key[::-1], None)
            if mate is None:
                index_of[key] = len(segments)
            else:
                seg.mate = mate
                segments[mate].mate = len(segments)
        segments.append(seg)
    if index_of:
        raise ValueError(f"{len(index_of)} cut segments have no mate on the boundary")
    return segments


def keep_loops_open(segments: list[Segment], loop_of_vertex: dict[int, int]) -> None:
    """Raise min_length so no loop of the boundary can collapse when seam mates are welded.

    A segment that starts and ends at the same cut-node, and each boundary loop of the input
    (all its border segments together), need 3 units: with fewer, the welded loop has no area
    and the hole (or handle) closes. loop_of_vertex maps a boundary vertex to its input loop.
    """
    for seg in segments:
        if seg.vertices[0] == seg.vertices[-1]:
            seg.min_length = max(seg.min_length, 3)
    by_loop: dict[int, list[Segment]] = {}
    for seg in segments:
        if seg.kind == "border":
            by_loop.setdefault(loop_of_vertex[int(seg.vertices[1])], []).append(seg)
    for members in by_loop.values():
        k = 0
        while sum(m.min_length for m in members) < 3:
            members[k % len(members)].min_length += 1
            k += 1
    for seg in segments:
        if seg.mate >= 0:
            seg.min_length = segments[seg.mate].min_length = max(seg.min_length, segments[seg.mate].min_length)


def allocate_lengths(segments: list[Segment], total_units: int) -> list[int]:
    """Integer lengths in grid units, proportional to 3D length, at least each min_length, mates
    equal, each fixed segment its fixed length, summing to total_units.

    Raises ValueError when the perimeter cannot give every segment its minimum.
    """
    fixed = np.array([s.fixed for s in segments], dtype=np.int64)
    low = np.where(fixed > 0, fixed, [s.min_length for s in segments]).astype(np.int64)
    if low.sum() > total_units:
        raise ValueError("perimeter too short")
    lengths = np.array([max(s.length3d, 1e-12) for s in segments])
    free = fixed == 0
    target = np.where(free, lengths / max(lengths[free].sum(), 1e-300) * (total_units - fixed.sum()), fixed)
    units = np.maximum(low, np.floor(target)).astype(np.int64)
    for s, seg in enumerate(segments):  # mates: the same length
        if seg.mate >= 0:
            units[s] = units[seg.mate] = max(units[s], units[seg.mate])
    cost = np.array([2 if seg.mate >= 0 else 1 for seg in segments])
    while units.sum() != total_units:
        excess = units.sum() - total_units
        if excess > 0:
            slack = np.where((units > low) & free, units - target, -np.inf)
            if excess == 1 and np.isfinite(np.where(cost == 1, slack, -np.inf)).any():
                slack = np.where(cost == 1, slack, -np.inf)  # an odd excess is best taken off a border
            s = int(np.argmax(slack))
            if not np.isfinite(slack[s]):
                raise ValueError("perimeter too short")
        else:
            need = np.where(free, target - units, -np.inf)
            if excess == -1:
                need = np.where(cost == 1, need, -np.inf)
            s = int(np.argmax(need))
            if not np.isfinite(need[s]):
                raise ValueError("perimeter cannot be filled")
        step = 1 if excess < 0 else -1
        units[s] += step
        if segments[s].mate >= 0:
            units[segments[s].mate] += step
    return units.tolist()


def perimeter_to_uv(p: np.ndarray, side: int) -> np.ndarray:
    """Coordinates (n, 2) as (u = column, v = row) of perimeter positions p (n,) on a square of this side."""
    p = np.asarray(p, dtype=np.float64) % (4 * side)
    k = np.minimum((p // side).astype(np.int64), 3)
    r = p - k * side
    u = np.choose(k, [r, np.full_like(r, side), side - r, np.zeros_like(r)])
    v = np.choose(k, [np.zeros_like(r), r, np.full_like(r, side), side - r])
    return np.stack([u, v], axis=1)


def perimeter_pixels(size: int) -> np.ndarray:
    """Flat pixel ids (4(N-1),) = row * N + column of perimeter positions 0, 1, ... of an N x N image."""
    uv = perimeter_to_uv(np.arange(4 * (size - 1)), size - 1).round().astype(np.int64)
    return uv[:, 1] * size + uv[:, 0]


def lay_out(segments: list[Segment], grid: int) -> bool:
    """Give each segment its perimeter start and length in units of a G x G grid.

    Returns False (and changes nothing) when the 4G units of the perimeter cannot give every
    segment at least one.
    """
    try:
        units = allocate_lengths(segments, 4 * grid)
    except ValueError:
        return False
    pos = 0
    for seg, u in zip(segments, units):
        seg.start, seg.length = pos, u
        pos += u
    return True


def smallest_grid(segments: list[Segment]) -> int:
    """The smallest power-of-two grid G whose perimeter 4G holds every segment's minimum length."""
    need = sum(s.min_length for s in segments)
    return max(2, 1 << int(np.ceil(np.log2(max(1.0, need / 4)))))


def vertex_perimeter_positions(segments: list[Segment], n_loop: int) -> np.ndarray:
    """Perimeter position (B,) in grid units of every loop vertex, from the segments' layout."""
    pos = np.zeros(n_loop)
    for seg in segments:
        idx = (seg.loop_start + np.arange(seg.n_edges)) % n_loop
        pos[idx] = seg.start + seg.length * seg.t[:-1]
    return pos
