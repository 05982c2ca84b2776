"""The chart: cut, square boundary and interior parametrization, computed once for a sequence."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..animation import Animation
from ..errors import GvbError
from .boundary import (Segment, keep_loops_open, lay_out, perimeter_to_uv, smallest_grid, split_segments,
                       vertex_perimeter_positions)
from .cut import check_disk, edge_id_matrix, grow_cut, initial_cut, lookup_edges
from .cutmesh import open_along_cut
from .floater import mean_value_weights, solve_fixed_boundary
from .grid import check_size
from .stretch import face_stretch, mean_l2_stretch, signed_areas
from .stretch_param import stretch_minimize
from .topology import boundary_loops, check_chartable, edge_topology


@dataclass
class Chart:
    """A square parametrization of the whole sequence, independent of the image size.

    grid:     G, the boundary grid: cut-nodes and corners sit on integer positions of a G x G
              square, so the chart serves every image of side N with (N - 1) a multiple of G.
    faces:    (Fc, 3) int64 triangles of the cut mesh (with any split triangles).
    lift:     (Vc, V) csr: cut-mesh vertex positions = lift @ original positions (V, 3) of a frame.
    uv:       (Vc, 2) float64 in grid units, u along columns and v along rows, in [0, G].
    loop:     (B,) cut-mesh vertex ids of the boundary, counter-clockwise from corner (0, 0).
    segments: the boundary segments with their perimeter layout in grid units.
    info:     figures for reports (cut steps, stretch); they go into the sideband.
    seconds:  how long the cut and the parametrization took (kept out of files: packing is deterministic).
    """

    grid: int
    faces: np.ndarray
    lift: sp.csr_matrix
    uv: np.ndarray
    loop: np.ndarray
    segments: list[Segment]
    info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ChartOptions:
    """How to cut and parametrize (paper sections 4.1 and 4.2).

    cut:         "global" (stretch averaged over frames), "frame" (grow on cut_frame only) or
                 "minimal" (a topologically sufficient cut, no growth).
    cut_frames:  at most this many evenly spaced frames judge the global cut.
    param:       "stretch" (iteratively reweighted, stretch-minimizing) or "floater".
    param_frame: the reference frame of the interior parametrization (with param_frames above 1,
                 of its starting Floater weights only).
    param_frames: K; above 1 the interior map minimizes stretch into all K evenly spaced frames at
                 once (the paper's 3N-dimensional signal, section 4.2), not into param_frame alone.
                 None (auto): param_frame alone, unless that map stretches some frame more than
                 AUTO_STRETCH_RATIO times the reference frame; then AUTO_PARAM_FRAMES frames.
    iterations:  at most this many reweighted solves of the stretch minimization.
    rotations:   boundary shifts tried to place the square's corners well (1: no search).
    """

    cut: str = "global"
    cut_frame: int = 0
    cut_frames: int = 8
    param: str = "stretch"
    param_frame: int = 0
    param_frames: int | None = None
    iterations: int = 10
    rotations: int = 4


def pixel_scale(chart: Chart, size: int) -> int:
    """Pixels per grid unit of the chart at image side N; GvbError when N - 1 is not a multiple of G."""
    check_size(size)
    return side_scale(chart, size)


def side_scale(chart: Chart, side: int) -> int:
    """Pixels per grid unit of the chart drawn as a square of `side` pixels (any side with side - 1 a
    multiple of G: the atlas places charts of many sides); GvbError otherwise."""
    if (side - 1) % chart.grid:
        raise GvbError(f"this chart has a {chart.grid}-unit boundary grid and cannot be sampled at size {side}; "
                       f"use a size of k * {chart.grid} + 1")
    return (side - 1) // chart.grid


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


def square_mesh(cut_faces: np.ndarray, source: np.ndarray, loop: np.ndarray, pos: np.ndarray, grid: int,
                n_vertices: int) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray, np.ndarray, int]:
    """Make the cut mesh ready for a map onto the G x G square.

    Every corner of the square becomes a vertex (the boundary edge it falls on is split), and every
    interior edge joining two boundary vertices (a chord, which would lie flat on a side) is split
    at its midpoint. cut_faces (Fc, 3) over cut-mesh vertices with original source (Vc,);
    loop (B,) and pos (B,) perimeter positions in grid units.
    Returns (faces, lift (Vc', V) csr, loop (B',), pos (B',), number of vertices added).
    """
    order = np.argsort(pos, kind="stable")
    loop_l, pos_l = loop[order].tolist(), pos[order].tolist()
    parents = []  # (a, b, lam): a new vertex between cut-mesh vertices a and b
    n_c = len(source)
    for corner in (grid, 2 * grid, 3 * grid, 4 * grid):
        i = int(np.searchsorted(np.asarray(pos_l), corner - 1e-9))
        if i < len(pos_l) and abs(pos_l[i] - corner) < 1e-9 or (corner == 4 * grid and abs(pos_l[0]) < 1e-9):
            continue
        a, b = loop_l[i - 1], loop_l[i % len(loop_l)]
        nxt = pos_l[i] if i < len(pos_l) else pos_l[0] + 4 * grid
        lam = (corner - pos_l[i - 1]) / (nxt - pos_l[i - 1])
        m = n_c + len(parents)
        parents.append((a, b, lam))
        cut_faces = split_edge(cut_faces, a, b, m)
        loop_l.insert(i, m)
        pos_l.insert(i, float(corner % (4 * grid)))
    loop, pos = np.asarray(loop_l, dtype=np.int64), np.asarray(pos_l)
    on_loop = np.zeros(n_c + len(parents), dtype=bool)
    on_loop[loop] = True
    loop_edges = {tuple(sorted(e)) for e in zip(loop.tolist(), np.roll(loop, -1).tolist())}
    for a, b in edge_topology(cut_faces).edges.tolist():
        if on_loop[a] and on_loop[b] and (a, b) not in loop_edges:
            parents.append((a, b, 0.5))
            cut_faces = split_edge(cut_faces, a, b, n_c + len(parents) - 1)
    lift = sp.csr_matrix((np.ones(n_c), (np.arange(n_c), source)), shape=(n_c, n_vertices))
    rows = sp.lil_matrix((len(parents), n_vertices))
    for k, (a, b, lam) in enumerate(parents):  # parents may be new vertices themselves
        ra = lift[a] if a < n_c else rows[a - n_c].tocsr()
        rb = lift[b] if b < n_c else rows[b - n_c].tocsr()
        rows[k] = (1 - lam) * ra + lam * rb
    return cut_faces, sp.vstack([lift, rows.tocsr()]).tocsr(), loop, pos, len(parents)


def parametrize(verts: np.ndarray, faces: np.ndarray, loop: np.ndarray, boundary_uv: np.ndarray, method: str,
                iterations: int, weight_verts: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Interior map with the boundary fixed: (uv (V, 2), mean L2 stretch of each iterate).

    verts (V, D): the signal whose stretch is minimized (see param_signal); weight_verts (V, 3):
    the positions of Floater's starting weights, the reference frame's (with several frames, the
    frames' mean can be a much worse start: pcow's Floater map stretches 41.6 from it, 6.4 from
    frame 0)."""
    weights = mean_value_weights(weight_verts, faces)
    if method == "stretch":
        return stretch_minimize(verts, faces, weights, loop, boundary_uv, iterations)
    uv = solve_fixed_boundary(weights, loop, boundary_uv)
    return uv, [float(mean_l2_stretch(uv, verts, faces))]


def best_rotation(cut_faces: np.ndarray, source: np.ndarray, loop: np.ndarray, pos: np.ndarray, grid: int,
                  anim: Animation, options: ChartOptions) -> int:
    """The shift of the boundary along the perimeter (grid units, 0 <= r < G) whose map stretches least.

    Shifting by whole grid units keeps cut-nodes on the grid and moves where the square's
    corners fall; a shift by G only turns the map by 90 degrees, so shifts below G suffice.
    Each candidate is judged by a short stretch minimization (2 reweighted solves).
    """
    candidates = np.unique(np.linspace(0, grid, options.rotations, endpoint=False).astype(int))
    scores = []
    for r in candidates:
        faces, lift, lp, ps, _ = square_mesh(cut_faces, source, loop, (pos + r) % (4 * grid), grid, anim.n_vertices)
        verts = param_signal(lift, anim.positions, param_frames(anim.n_frames, options))
        _, history = parametrize(verts, faces, lp, perimeter_to_uv(ps, grid), "stretch", 2,
                                 lift @ anim.positions[options.param_frame])
        scores.append(min(history))
    return int(candidates[int(np.argmin(scores))])


# Auto param_frames, calibrated on the shared sequences (worst-frame / reference-frame mean L2 stretch
# of the one-frame map, 16 frames): AnimatedMorphSphere 4.86 (8 frames: own-mesh KG 2.2 % -> 0.89 %);
# face-poses 2.36, horse-gallop 2.01 (8 frames: -0.3 dB), pcow 1.27 (-1.0 dB), crane 1.06, RiggedFigure
# 1.00 keep one frame.
AUTO_STRETCH_RATIO = 3.0
AUTO_PARAM_FRAMES = 8
AUTO_JUDGED_FRAMES = 16


def param_frames(n_frames: int, options: ChartOptions) -> np.ndarray:
    """Indices of the frames the interior map is judged on: [param_frame], or param_frames evenly spaced."""
    if options.param_frames in (None, 1):
        return np.array([options.param_frame])
    k = min(n_frames, options.param_frames)
    return np.unique(np.linspace(0, n_frames - 1, k).round().astype(int))


def param_signal(lift: sp.csr_matrix, positions: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """The signal a chart's interior map is judged on: lift (Vc, V), positions (T, V, 3), frames (K,).

    Returns (Vc, 3K): the K frames' cut-mesh positions side by side, scaled by 1/sqrt(K) so that each
    face's metric tensor is the frames' mean (one frame: its positions as they are).
    """
    if len(frames) == 1:
        return lift @ positions[frames[0]]
    each = np.stack([lift @ positions[f] for f in frames], axis=1)  # (Vc, K, 3)
    return each.reshape(len(each), -1) / np.sqrt(len(frames))


def cut_frames(n_frames: int, options: ChartOptions) -> np.ndarray:
    """Indices of the frames that judge the cut growth."""
    if options.cut == "frame":
        return np.array([options.cut_frame])
    k = max(1, min(n_frames, options.cut_frames))
    return np.unique(np.linspace(0, n_frames - 1, k).round().astype(int))


def check_options(options: ChartOptions, n_frames: int) -> None:
    if options.cut not in ("global", "frame", "minimal"):
        raise GvbError(f"--cut must be global, frame or minimal, not {options.cut!r}")
    if options.param not in ("stretch", "floater"):
        raise GvbError(f"--param must be stretch or floater, not {options.param!r}")
    for name, frame in (("--cut-frame", options.cut_frame), ("--param-frame", options.param_frame)):
        if not 0 <= frame < n_frames:
            raise GvbError(f"{name} {frame} is outside the animation's frames 0..{n_frames - 1}")
    if options.cut_frames < 1:
        raise GvbError("--cut-frames must be at least 1")
    if options.param_frames is not None and options.param_frames < 1:
        raise GvbError("--param-frames must be at least 1")


@dataclass
class ChartCut:
    """The grid-independent half of a chart: the cut, the opened mesh and its boundary segments.

    cut_faces: (Fc, 3) cut-mesh triangles over cut-mesh vertices with original ids source (Vc,);
    loop:      (B,) cut-mesh boundary loop, starting at a cut-node;
    segments:  the boundary segments (not yet laid out on a grid);
    info:      the cut's figures for Chart.info; seconds: its time;
    faces:     (F, 3) the oriented faces that were cut; cut: (E,) bool the cut edges over their
               edge_topology (open_cut opens them again with more segment nodes).
    """

    cut_faces: np.ndarray
    source: np.ndarray
    loop: np.ndarray
    segments: list[Segment]
    info: dict
    seconds: float
    faces: np.ndarray | None = None
    cut: np.ndarray | None = None

    def min_grid(self) -> int:
        """The smallest grid G whose perimeter 4G holds every segment's minimum length (at least 2)."""
        return max(2, -(-sum(s.min_length for s in self.segments) // 4))


def cut_chart(anim: Animation, options: ChartOptions = ChartOptions(),
              progress: Callable[[str], None] | None = None) -> ChartCut:
    """Cut anim into a disk and split its boundary into segments (paper section 4.1); no grid yet."""
    check_options(options, anim.n_frames)
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    faces = check_chartable(anim.faces, anim.n_vertices, anim.source)
    topo = edge_topology(faces)
    lengths = proxy_edge_lengths(anim.positions, topo.edges)
    cut = initial_cut(faces, topo, anim.positions[options.cut_frame], anim.source)
    steps, judges = 0, np.array([], dtype=int)
    if options.cut != "minimal":
        judges = cut_frames(anim.n_frames, options)
        grown = grow_cut(faces, topo, cut, anim.positions[judges], lengths, anim.source,
                         progress=lambda k, m: say(f"cut growth step {k}: mean stretch {m:.3g}"))
        cut, steps = grown.cut, grown.steps
    t_cut = time.perf_counter() - t0
    info = {"cut": options.cut, "cut_frames": judges.tolist(), "cut_steps": steps, "cut_edges": int(cut.sum())}
    return open_cut(anim, faces, cut, info, t_cut)


def open_cut(anim: Animation, faces: np.ndarray, cut: np.ndarray, info: dict, seconds: float,
             nodes: np.ndarray | None = None) -> ChartCut:
    """The ChartCut of faces (F, 3) (oriented, chartable) opened along cut (E,) bool over
    edge_topology(faces).edges; nodes: (n,) more vertex ids that must start a boundary segment
    (where another chart's seam meets this one's border)."""
    topo = edge_topology(faces)
    cut_faces, source = open_along_cut(faces, topo, cut)
    loop = check_disk(cut_faces, anim.source)
    open_edges = cut | (topo.edge_faces == 1)
    valence = np.bincount(topo.edges[open_edges].ravel(), minlength=anim.n_vertices)
    is_node = (valence > 0) & (valence != 2)
    if nodes is not None:
        is_node[np.asarray(nodes, dtype=np.int64)] = True
    loop_orig = source[loop]
    if not is_node[loop_orig].any():
        is_node[loop_orig[0]] = True  # a disk without cuts: start anywhere
    loop = np.roll(loop, -int(np.argmax(is_node[loop_orig])))
    loop_orig = source[loop]
    ids = edge_id_matrix(topo, anim.n_vertices)
    lengths = proxy_edge_lengths(anim.positions, topo.edges)

    def is_border(a, b):
        return topo.edge_faces[lookup_edges(ids, a, b)] == 1

    def edge_length(a, b):
        return lengths[lookup_edges(ids, a, b)]

    segments = split_segments(loop_orig, is_node, is_border, edge_length)
    keep_loops_open(segments, {int(v): k for k, lp in enumerate(boundary_loops(faces)) for v in lp})
    info = {**info, "segments": len(segments), "cut_nodes": int(is_node.sum())}
    return ChartCut(cut_faces=cut_faces, source=source, loop=loop, segments=segments, info=info,
                    seconds=seconds, faces=faces, cut=cut)


def build_chart(anim: Animation, grid: int = 64, options: ChartOptions = ChartOptions(), max_grid: int | None = None,
                progress: Callable[[str], None] | None = None) -> Chart:
    """Cut anim into a disk, lay its boundary on a G x G grid and parametrize the interior.

    grid: G, see Chart; when the cut has too many segments for G, G doubles up to max_grid
    (default G) before a GvbError names the size needed.
    """
    return chart_on_grid(anim, cut_chart(anim, options, progress), grid, options, max_grid)


def chart_on_grid(anim: Animation, cut: ChartCut, grid: int, options: ChartOptions = ChartOptions(),
                  max_grid: int | None = None, rotation: int | None = None) -> Chart:
    """Lay cut's boundary on a G x G grid and parametrize the interior (cut is not changed, so one
    cut serves several grids). G doubles up to max_grid (default G) while the segments do not fit.
    rotation: the boundary shift in grid units (0 <= r < G) instead of best_rotation's search."""
    t1 = time.perf_counter()
    asked, asked_rotation = grid, rotation
    segments = [dataclasses.replace(seg) for seg in cut.segments]
    cut_faces, source, loop = cut.cut_faces, cut.source, cut.loop
    requested, top = grid, max(grid, max_grid or grid)
    while not lay_out(segments, grid):
        if grid * 2 > top:
            need = smallest_grid(segments)
            raise GvbError(f"the cut has {len(segments)} boundary segments, too many for the perimeter of this "
                           f"image; use --size {need * (top // requested) + 1} or larger (or --size {need + 1} "
                           "with --lod-levels 0)", anim.source)
        grid *= 2
    pos = vertex_perimeter_positions(segments, len(loop))
    shift = rotation is not None or options.rotations > 1
    if rotation is None:
        rotation = best_rotation(cut_faces, source, loop, pos, grid, anim, options) if options.rotations > 1 else 0
    if shift:
        for seg in segments:
            seg.start = (seg.start + rotation) % (4 * grid)
        pos = (pos + rotation) % (4 * grid)
    cut_faces, lift, loop, pos, n_split = square_mesh(cut_faces, source, loop, pos, grid, anim.n_vertices)
    judges = param_frames(anim.n_frames, options)
    verts = param_signal(lift, anim.positions, judges)
    uv, history = parametrize(verts, cut_faces, loop, perimeter_to_uv(pos, grid), options.param, options.iterations,
                              lift @ anim.positions[options.param_frame])
    area = signed_areas(uv, cut_faces)
    if not (area > 0).all():
        raise GvbError(f"internal error: the parametrization flipped {int((area <= 0).sum())} of "
                       f"{len(area)} triangles", anim.source)
    t_param = time.perf_counter() - t1
    chart = Chart(grid=grid, faces=cut_faces, lift=lift, uv=uv, loop=loop, segments=segments,
                  seconds={"cut": cut.seconds, "param": t_param})
    chart.info = {
        **cut.info,
        "param": options.param,
        "param_frame": options.param_frame,
        **({"param_frames": judges.tolist()} if len(judges) > 1 else {}),  # absent: files as before
        "param_history": [round(h, 6) for h in history],
        "grid": grid,
        "boundary_rotation": rotation,
        "split_vertices": n_split,
        **stretch_summary(chart, anim.positions[[options.param_frame]])[0],
    }
    ratio = frames_stretch_ratio(chart, anim, options) if options.param_frames is None else 1.0
    if ratio > AUTO_STRETCH_RATIO:
        several = dataclasses.replace(options, param_frames=AUTO_PARAM_FRAMES)
        chart = chart_on_grid(anim, cut, asked, several, max_grid, asked_rotation)
        chart.info["param_frames_why"] = (f"the one-frame map stretched a frame {ratio:.2f}x its reference "
                                          f"frame (> {AUTO_STRETCH_RATIO})")
    return chart


def frames_stretch_ratio(chart: Chart, anim: Animation, options: ChartOptions) -> float:
    """The worst of AUTO_JUDGED_FRAMES evenly spaced frames' mean L2 stretch over the reference
    frame's, for chart's map (1: every frame as stretched as the reference)."""
    frames = np.unique(np.linspace(0, anim.n_frames - 1, AUTO_JUDGED_FRAMES).round().astype(int))
    ref = chart.info["mean_l2_stretch"]
    worst = max(s["mean_l2_stretch"] for s in stretch_summary(chart, anim.positions[frames]))
    return float(worst / ref) if ref > 0 and np.isfinite(worst) else 1.0


def stretch_summary(chart: Chart, frames: np.ndarray) -> list[dict]:
    """Per frame of frames (K, V, 3): mean L2 stretch (1 = isometry up to scale) and the worst face's
    L2 and L-infinity stretch on the same scale."""
    out = []
    for positions in frames:
        verts = chart.lift @ positions
        l2, linf, area3 = face_stretch(chart.uv, verts, chart.faces)
        scale = np.sqrt(np.abs(signed_areas(chart.uv, chart.faces)).sum() / area3.sum())
        out.append({"mean_l2_stretch": float(mean_l2_stretch(chart.uv, verts, chart.faces)),
                    "max_l2_stretch": float(l2.max() * scale), "max_linf_stretch": float(linf.max() * scale)})
    return out
