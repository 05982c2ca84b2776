"""Several charts for one part when one square stretches it too much (multi-chart geometry images,
Sander et al. SGP 2003: their charts are grown from seeds and zippered after decoding).

A part is split into k compact regions (chart/split.py), each cut and parametrized on its own
square. Where two regions meet, each chart's boundary has a segment along the same edges (in
opposite directions, from the same nodes): a link. Both copies get the same even length in grid
units, so their pixels pair up exactly like a cut's seam mates and the seams close after decoding
(the pixel pairs join the sideband's seam groups; the grid mesh welds them into one surface).

The decision is measured, not guessed. Screening: every region chart's frame-averaged L2
stretch sigma_i is measured on a provisional grid, the charts are packed (fit_grids), and the
predicted remeshing error max_i (sigma_i^2 A_i / n_i)^p (n_i the chart's pixels, A_i its area,
p = ERROR_POWER: each halving of the sample spacing h gains 8-9 dB, repair/size.py, so error ~
h^1.4) is compared with one chart filling the image; the worst chart, not the area-weighted mean,
because it sets the part's error. The prediction only ranks: on the 3k-vertex figure at 129 it
gave 1.78, 1.91 and 2.51 x one chart's error where 1.13, 1.11 and 3.3 x were measured. So the
MEASURED best-ranked splits are built in full and compared with the one chart by the error of
the mesh's own vertices read back from the images (atlas.vertex_error); the split is kept only
when that is SPLIT_MARGIN lower.

Where it pays (benchmarks/multichart.py): a thin ring (tube 0.12 of the radius, 2560 vertices,
one chart's stretch 2.4) at 129 went from 62.5 to 71.3 dB worst frame as 9 charts. Where it does
not: on the walking figure (3k and 15.7k vertices, one chart's stretch 1.5-1.6) the best split
measured 1.16-1.26 x one chart's vertex error, at 5-6 x the chart time; the shared sequences'
charts are stretched as little on their reference frame (crane 1.38, pcow 1.55, horse 1.62).
Hence SPLIT_STRETCH; horse and face-poses, more stretched over all judged frames, are screened
and keep one chart (2.3-2.5 x the chart time).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..animation import Animation
from ..chart.boundary import Segment
from ..chart.chart import ChartCut, ChartOptions, chart_on_grid, cut_chart, cut_frames, open_cut, stretch_summary
from ..chart.split import split_regions
from ..chart.topology import edge_topology
from ..errors import GvbError

SPLIT_MIN_VERTICES = 1000  # smaller parts stay one chart (a chart's minimum size would dominate)
SPLIT_STRETCH = 1.8  # a chart stretched less than this stays one chart (see the module docstring)
SPLIT_COUNTS = (4, 8)  # region counts tried (2 or 3 squares pack into 48-68 % of the image: never better)
SPLIT_MARGIN = 0.05  # the split must measure at least this much less error
SCREEN_RATIO = 2.0  # splits predicted worse than this many times one chart's error are not measured
MEASURED = 1  # the best predicted splits that are built and measured
REFINE_STRETCH = 1.6  # a region stretched this many times the least stretched one is split again
REFINE_ROUNDS = 2
ERROR_POWER = 0.7
MEASURE_GRID = 8


@dataclass
class Region:
    """One chart of a part: sub (its sub-animation over its own vertices), vertices (V_r,) its vertex
    ids in the part, faces (F_r,) its face ids in the part, cut, and stretch sigma (frame-averaged)."""

    sub: Animation
    vertices: np.ndarray
    faces: np.ndarray
    cut: ChartCut
    stretch: float = 0.0


@dataclass
class Split:
    """A part's charts: regions, links (region a, segment i, region b, segment j), the predicted
    error ratio to one chart, and (once measured) the atlas of the part alone."""

    regions: list[Region]
    links: list[tuple[int, int, int, int]]
    ratio: float = np.inf
    atlas: object = None


def measure_options(options: ChartOptions) -> ChartOptions:
    """The options of the provisional charts that measure stretch: no boundary rotation search."""
    return dataclasses.replace(options, rotations=1)


def frames_mean_stretch(anim: Animation, cut: ChartCut, grid: int, options: ChartOptions) -> float:
    """Mean L2 stretch of cut parametrized on a provisional grid, averaged over the frames that
    judge the cut (chart.cut_frames)."""
    chart = chart_on_grid(anim, cut, grid, measure_options(options))
    judges = cut_frames(anim.n_frames, options)
    return float(np.mean([x["mean_l2_stretch"] for x in stretch_summary(chart, anim.positions[judges])]))


def area(anim: Animation, faces: np.ndarray, frame: int = 0) -> float:
    """Surface area of faces (F, 3) in one frame."""
    tri = anim.positions[frame][faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def predicted_error(stretch: np.ndarray, areas: np.ndarray, pixels: np.ndarray) -> float:
    """The module docstring's error model for charts (K,) of stretch, area and pixel count."""
    return float(((stretch ** 2 * areas / pixels) ** ERROR_POWER).max())


def sub_animation(anim: Animation, faces: np.ndarray) -> tuple[Animation, np.ndarray]:
    """(the sub-animation of faces (F_r, 3) over their own vertices, its vertex ids (V_r,) in anim)."""
    vertices, local = np.unique(faces, return_inverse=True)
    sub = dataclasses.replace(anim, faces=local.reshape(-1, 3).astype(np.int64), positions=anim.positions[:, vertices],
                              uv=None, faces_uv=None, texture=None, colors=None)
    return sub, vertices.astype(np.int64)


def region_cuts(anim: Animation, labels: np.ndarray, options: ChartOptions, cache: dict) -> list[Region] | None:
    """Cut every region of anim (labels (F,)) and open the cuts again so that every vertex where
    one region's border meets another's boundary structure (its cut-nodes, or a change of neighbour)
    starts a segment in both; None when a region cannot be charted. cache: face ids bytes -> the
    region's cut (the expensive part), kept across calls."""
    regions = []
    for r in range(int(labels.max()) + 1):
        face_ids = np.flatnonzero(labels == r)
        sub, vertices = sub_animation(anim, anim.faces[face_ids])
        key = face_ids.tobytes()
        if key not in cache:
            try:
                cache[key] = cut_chart(sub, options)
            except GvbError:  # a region the chart cannot take: no split of this count
                cache[key] = None
        if cache[key] is None:
            return None
        regions.append(Region(sub, vertices, face_ids, cache[key]))
    nodes = shared_nodes(anim, labels, regions)
    for reg in regions:
        local = np.flatnonzero(np.isin(reg.vertices, nodes))
        reg.cut = open_cut(reg.sub, reg.cut.faces, reg.cut.cut, reg.cut.info, reg.cut.seconds, nodes=local)
    return regions


def shared_nodes(anim: Animation, labels: np.ndarray, regions: list[Region]) -> np.ndarray:
    """Vertex ids of anim on the border between regions that must start a segment: every region's
    segment starts there, and the vertices where a region's border changes neighbour (or meets
    the part's own border)."""
    topo = edge_topology(anim.faces)
    owner = np.repeat(np.arange(len(anim.faces)), 3)
    order = np.argsort(topo.face_edges.ravel(), kind="stable")
    e = topo.face_edges.ravel()[order]
    faces_of = np.full((len(topo.edges), 2), -1)
    first = np.r_[True, e[1:] != e[:-1]]
    faces_of[e[first], 0] = owner[order[first]]
    faces_of[e[~first], 1] = owner[order[~first]]
    la = labels[faces_of[:, 0]]
    lb = np.where(faces_of[:, 1] >= 0, labels[faces_of[:, 1]], -1)
    between = la != lb  # region borders and the part's own border
    seam = between & (lb >= 0)
    on_seam = np.zeros(anim.n_vertices, dtype=bool)
    on_seam[topo.edges[seam].ravel()] = True
    # a vertex where the pairs of regions along the borders through it are not all the same
    pair_key = np.minimum(la, lb) * (labels.max() + 2) + np.maximum(la, lb)
    ends = topo.edges[between]
    keys = np.concatenate([pair_key[between], pair_key[between]])
    verts = np.concatenate([ends[:, 0], ends[:, 1]])
    o = np.lexsort((keys, verts))
    v, k = verts[o], keys[o]
    distinct = np.r_[True, (v[1:] != v[:-1]) | (k[1:] != k[:-1])]
    junction = np.bincount(v[distinct], minlength=anim.n_vertices) > 1
    starts = np.concatenate([reg.vertices[[int(s.vertices[0]) for s in reg.cut.segments]] for reg in regions])
    is_node = junction.copy()
    is_node[starts] = True
    return np.flatnonzero(is_node & on_seam)


def find_links(anim: Animation, regions: list[Region]) -> list[tuple[int, int, int, int]] | None:
    """The links between regions (region a, segment i, region b, segment j, a < b): border segments
    running along the same vertices of anim in opposite directions. None when a border segment
    between regions has no partner (the regions' nodes disagree)."""
    topo = edge_topology(anim.faces)
    interior = {tuple(x) for x in topo.edges[topo.edge_faces == 2].tolist()}
    open_keys: dict[tuple, tuple[int, int]] = {}
    links = []
    for r, reg in enumerate(regions):
        for i, seg in enumerate(reg.cut.segments):
            if seg.kind != "border":
                continue
            path = reg.vertices[seg.vertices].tolist()
            if tuple(sorted(path[:2])) not in interior:
                continue  # the part's own border
            partner = open_keys.pop(tuple(path[::-1]), None)
            if partner is None:
                open_keys[tuple(path)] = (r, i)
            else:
                links.append((*partner, r, i))
    return None if open_keys else links


def link_min_lengths(regions: list[Region], links: list[tuple[int, int, int, int]]) -> None:
    """Both copies of a link need the same, even minimum length (even lengths keep every chart's
    perimeter parity, see link_lengths)."""
    for a, i, b, j in links:
        sa, sb = regions[a].cut.segments[i], regions[b].cut.segments[j]
        m = max(2, sa.min_length, sb.min_length)
        sa.min_length = sb.min_length = m + m % 2


def link_lengths(segs: list[list[Segment]], links: list[tuple[int, int, int, int]], grids: np.ndarray
                 ) -> list[int] | None:
    """Even lengths (grid units) of the links for charts of grids G_r (R,): near each chart's share of
    its perimeter 4 G_r by 3D length, and leaving every chart room for its own segments' minimum.
    A chart with no segments of its own takes exactly 4 G_r over its links. segs: every chart's
    boundary segments. None when impossible."""
    perim = [sum(s.length3d for s in ss) for ss in segs]
    in_link = [set() for _ in segs]
    for a, i, b, j in links:
        in_link[a].add(i)
        in_link[b].add(j)
    lengths, mins = [], []
    for a, i, b, j in links:
        s = segs[a][i]
        target = 0.5 * (4 * grids[a] * s.length3d / max(perim[a], 1e-300) + 4 * grids[b] * s.length3d / max(perim[b], 1e-300))
        m = s.min_length
        lengths.append(max(m, 2 * int(round(target / 2))))
        mins.append(m)
    lengths, mins = np.array(lengths, dtype=np.int64), np.array(mins, dtype=np.int64)
    locked = np.zeros(len(links), dtype=bool)
    of_region = [[k for k, (a, _, b, _) in enumerate(links) if r in (a, b)] for r in range(len(segs))]
    for r in range(len(segs)):
        if len(in_link[r]) != len(segs[r]):
            continue
        ks = np.array(of_region[r])  # no own segments: the links fill the perimeter exactly
        if locked[ks].any():
            if locked[ks].all() and lengths[ks].sum() == 4 * grids[r]:
                continue
            return None
        spread = fill_even(lengths[ks], mins[ks], 4 * int(grids[r]))
        if spread is None:
            return None
        lengths[ks], locked[ks] = spread, True
    for r in range(len(segs)):
        ks = np.array(of_region[r], dtype=np.int64)
        own = sum(s.min_length for k, s in enumerate(segs[r]) if k not in in_link[r])
        while len(ks) and lengths[ks].sum() + own > 4 * grids[r]:
            slack = np.where(locked[ks] | (lengths[ks] - mins[ks] < 2), -1, lengths[ks] - mins[ks])
            if slack.max() < 0:
                return None
            lengths[ks[int(np.argmax(slack))]] -= 2
    return lengths.tolist()


def fill_even(lengths: np.ndarray, mins: np.ndarray, total: int) -> np.ndarray | None:
    """Even integers >= mins (n,) summing to total, near lengths scaled to total; None if impossible."""
    if mins.sum() > total or total % 2:
        return None
    out = np.maximum(mins, 2 * np.floor(lengths / lengths.sum() * total / 2).astype(np.int64))
    while out.sum() > total:
        k = np.argmax(np.where(out - mins >= 2, out, -1))
        out[k] -= 2
    while out.sum() < total:
        out[np.argmin(out / np.maximum(lengths, 1))] += 2
    return out


def try_split(anim: Animation, k: int, size: int, levels: int | None, options: ChartOptions,
              cache: dict) -> tuple[Split, float] | None:
    """(Split, predicted error) of k regions of anim packed alone in the N x N image, or None. A
    region stretched more than REFINE_STRETCH x the least stretched one is split in two again (at
    most REFINE_ROUNDS times). cache: face ids bytes -> ChartCut, shared by the tries."""
    from .atlas import MIN_COARSE_SIDE, atlas_levels, fit_grids, fitting_grid

    judges = cut_frames(anim.n_frames, options)
    labels = split_regions(anim.faces, anim.positions[judges], k)
    for refine in range(REFINE_ROUNDS + 1):
        if labels.max() < 1:
            return None
        regions = region_cuts(anim, labels, options, cache)
        links = None if regions is None else find_links(anim, regions)
        if links is None:
            return None
        link_min_lengths(regions, links)
        min_grids = np.array([max(MIN_COARSE_SIDE - 1, fitting_grid(r.cut)) for r in regions], dtype=np.int64)
        for reg, g in zip(regions, min_grids):
            key = ("stretch", reg.faces.tobytes())
            if key not in cache:
                cache[key] = frames_mean_stretch(reg.sub, reg.cut, int(max(g, MEASURE_GRID)), options)
            reg.stretch = cache[key]
        sigma = np.array([r.stretch for r in regions])
        worst = int(np.argmax(sigma))
        if refine == REFINE_ROUNDS or sigma[worst] < REFINE_STRETCH * sigma.min():
            break
        mine = labels == worst
        sub, _ = sub_animation(anim, anim.faces[mine])
        halves = split_regions(sub.faces, sub.positions[judges], 2)
        labels = labels.copy()
        labels[np.flatnonzero(mine)[halves == 1]] = labels.max() + 1
    try:
        lv = atlas_levels(min_grids, size, levels, anim.source)
    except GvbError:
        return None
    areas = np.array([area(anim, anim.faces[r.faces], options.param_frame) for r in regions])
    fitted = fit_grids(areas * sigma, min_grids, size, lv)
    if fitted is None or link_lengths([r.cut.segments for r in regions], links, fitted[0]) is None:
        return None
    pixels = (fitted[0] * (1 << lv) + 1).astype(float) ** 2
    return Split(regions, links), predicted_error(sigma, areas, pixels)


def plan_split(anim: Animation, cut: ChartCut, single, levels: int | None, options: ChartOptions,
               say=lambda msg: None) -> Split | None:
    """The split of one part (anim, its cut) into several charts whose measured vertex error
    (atlas.vertex_error, over the frames that judge the cut) beats one chart (`single`, the part's
    atlas of one chart filling the N x N image) by SPLIT_MARGIN; None otherwise, and for small or
    little-stretched parts. Split counts are screened by the predicted error; the MEASURED best
    predicted (below SCREEN_RATIO x one chart's) are built and measured. Returns the Split with
    its atlas (the part alone in the image)."""
    from .atlas import Unit, pack_units, vertex_error

    if anim.n_vertices < SPLIT_MIN_VERTICES:
        return None
    judges = cut_frames(anim.n_frames, options)
    chart = single.charts[0].chart
    sigma = float(np.mean([x["mean_l2_stretch"] for x in stretch_summary(chart, anim.positions[judges])]))
    if sigma < SPLIT_STRETCH:
        return None
    size = single.size
    one = predicted_error(np.array([sigma]), np.array([area(anim, anim.faces, options.param_frame)]),
                          np.array([float(size * size)]))
    screened, cache, worse, best_ratio = [], {}, 0, np.inf
    for k in SPLIT_COUNTS:
        tried = try_split(anim, k, size, levels, options, cache)
        if tried is not None:
            split, error = tried
            split.ratio = error / one
            screened.append(split)
            say(f"{len(split.regions)} charts: predicted remeshing error {split.ratio:.2f} x one chart's "
                f"(stretch {', '.join(f'{r.stretch:.2f}' for r in split.regions)} against {sigma:.2f})")
        if tried is None or split.ratio >= best_ratio:
            worse += 1
            if worse >= 2:
                break
        else:
            best_ratio, worse = split.ratio, 0
    chosen = sorted((s for s in screened if s.ratio < SCREEN_RATIO), key=lambda s: s.ratio)[:MEASURED]
    if not chosen:
        return None
    base = vertex_error(single, anim, judges)
    best, best_error = None, base * (1 - SPLIT_MARGIN)
    for split in chosen:
        units = [Unit(r.sub, r.vertices, r.faces, r.cut, 0) for r in split.regions]
        atlas = pack_units(units, split.links, size, levels, options, anim.source)
        if atlas is None:
            continue
        error = vertex_error(atlas, anim, judges)
        say(f"{len(units)} charts: measured vertex error {error / base:.2f} x one chart's")
        if error < best_error:
            best, best_error, split.atlas = split, error, atlas
    return best
