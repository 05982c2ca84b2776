"""The atlas: one chart per connected part (or several, gim/partsplit.py), packed as squares into
one N x N geometry image.

Multi-chart geometry images (Sander, Wood, Gortler, Snyder & Hoppe, SGP 2003) pack charts into one
image and close the seams between them after decoding; here every chart is a square geometry
image of its own (cut, square boundary, stretch-minimized interior), placed at a pixel rectangle.
The atlas is the one owner of the map from chart units to image pixels:

    pixel (row, column) of chart i = (row_i, col_i) + chart.uv (u -> column, v -> row) * scale_i,
    scale_i = (side_i - 1) / chart.grid = 2^L.

Alignment: every chart's offset and (side - 1) are multiples of 2^L, so decimating the image by
2^l (l <= L) keeps every chart's corners and cut-nodes on pixels: each level of detail is again an
atlas of smaller charts, crack-free within each part. Charts are at least 4 * 2^L + 1 pixels wide
(5 at the coarsest level: a 3 x 3 grid cannot keep a closed surface's seams apart, see
levels.max_level), and at least 2 gutter pixels (outside every chart) separate two charts at
level 0; gutter pixels copy the nearest chart pixel, so lossy coding sees smooth content.

A single part gives an atlas of one chart filling the image: exactly the single-chart result,
unless one square stretches it so much that several charts measure better (gim/partsplit.py);
the seams between the charts of one part (links) pair their pixels like a cut's seam mates, join
the seam groups (closed after decoding) and are welded by the grid mesh, so a closed part decodes
watertight at every level.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..animation import Animation
from ..chart.boundary import lay_out
from ..chart.chart import Chart, ChartCut, ChartOptions, chart_on_grid, cut_chart, pixel_scale, side_scale
from ..chart.grid import chart_grid, check_size, default_lod_levels
from ..errors import GvbError
from .gridmesh import nearest_chart_pixel, to_image
from .original import vertex_places
from .partsplit import SPLIT_MIN_VERTICES, Split, link_lengths, plan_split, sub_animation
from .sampling import sampling_matrix
from .seams import cut_nodes, mate_pairs, pair_groups, segment_pixels

MIN_COARSE_SIDE = 5  # pixels of a chart at the coarsest level
MIN_GUTTER = 2  # pixels between two charts at level 0
PROVISIONAL_GRID = 8  # grid of the first parametrization, which only measures each part's stretch


@dataclass(frozen=True)
class AtlasChart:
    """One chart placed in the image.

    chart:    the part's chart (its lift is over the part's own vertices, 0..V_i - 1).
    vertices: (V_i,) int64 vertex id in the whole mesh of each of the part's vertices.
    row, col: pixel offset of the chart's corner (0, 0) in the N x N image.
    side:     s_i, the chart's square is pixels [row, row + s_i) x [col, col + s_i).
    part:     the connected part it belongs to (several charts of one part share seams).
    faces:    (F_i,) int64 ids of the mesh faces it holds (None: all faces, a single chart).
    """

    chart: Chart
    vertices: np.ndarray
    row: int
    col: int
    side: int
    part: int = 0
    faces: np.ndarray | None = None


@dataclass(frozen=True)
class Atlas:
    """Charts packed into one N x N image with L levels of detail (see the module's docstring).

    links: the seams between charts of one part, (chart a, segment i of a, chart b, segment j of
    b): segment i runs along the same surface edges as segment j, in the opposite direction, with
    the same length in grid units, so their pixels pair up like a cut's seam mates.
    """

    size: int
    levels: int
    charts: tuple[AtlasChart, ...]
    links: tuple[tuple[int, int, int, int], ...] = ()

    @property
    def rects(self) -> np.ndarray:
        """(K, 3) int64 (row, col, side) of every chart in pixels at level 0."""
        return np.array([[c.row, c.col, c.side] for c in self.charts], dtype=np.int64).reshape(-1, 3)


def fitting_grid(cut: ChartCut) -> int:
    """The smallest grid G whose perimeter lays out every segment of cut."""
    grid = cut.min_grid()
    while not lay_out([dataclasses.replace(s) for s in cut.segments], grid):
        grid += 1
    return grid


def gap_units(levels: int) -> int:
    """Units of 2^L pixels between the far side of one chart and the next chart's offset: the
    smallest number that leaves a gutter of MIN_GUTTER pixels (g 2^L - 1 >= 2)."""
    return -(-(MIN_GUTTER + 1) // (1 << levels))


def pack_squares(sides: np.ndarray, bin_side: int) -> np.ndarray | None:
    """Place squares of integer sides (K,) without overlap in a B x B bin, largest first.

    Greedy rules, tried in turn until one places every square: each square takes the free position
    that touches the most occupied cells and bin walls along its sides (the contact-point rule,
    first in row-major order among equals), or the first free position in row-major order, or the
    one that keeps the packed region's bounding square smallest. Returns (K, 2) int64 (row, col)
    or None.
    """
    for rule in ("contact", "rows", "square"):
        placed = _greedy_pack(np.asarray(sides, dtype=np.int64), bin_side, rule)
        if placed is not None:
            return placed
    return None


def _greedy_pack(sides: np.ndarray, bin_side: int, rule: str) -> np.ndarray | None:
    b = bin_side
    occupied = np.ones((b + 2, b + 2), dtype=np.int32)  # a wall of occupied cells around the bin
    occupied[1:-1, 1:-1] = 0
    out = np.zeros((len(sides), 2), dtype=np.int64)
    for k in np.lexsort((np.arange(len(sides)), -sides)):
        w = int(sides[k])
        if w > b:
            return None
        inner = occupied[1:-1, 1:-1]
        sat = np.zeros((b + 1, b + 1), dtype=np.int32)
        sat[1:, 1:] = inner.cumsum(0).cumsum(1)
        window = sat[w:, w:] - sat[:-w, w:] - sat[w:, :-w] + sat[:-w, :-w]
        free = np.argwhere(window == 0)  # row-major order
        if not len(free):
            return None
        r, c = free[:, 0], free[:, 1]
        if rule == "contact":
            run_r = np.concatenate([np.zeros((b + 2, 1), np.int32), occupied.cumsum(1)], axis=1)
            run_c = np.concatenate([np.zeros((1, b + 2), np.int32), occupied.cumsum(0)], axis=0)
            # padded coordinates: the square covers rows r + 1 .. r + w, columns c + 1 .. c + w
            touch = (run_r[r, c + 1 + w] - run_r[r, c + 1] + run_r[r + 1 + w, c + 1 + w] - run_r[r + 1 + w, c + 1]
                     + run_c[r + 1 + w, c] - run_c[r + 1, c] + run_c[r + 1 + w, c + 1 + w] - run_c[r + 1, c + 1 + w])
            pick = int(np.argmax(touch))
        elif rule == "rows":
            pick = 0
        else:
            pick = int(np.argmin(np.maximum(r, c) * b * 2 + r + c))
        out[k] = r[pick], c[pick]
        occupied[r[pick] + 1:r[pick] + 1 + w, c[pick] + 1:c[pick] + 1 + w] = 1
    return out


def fit_grids(weights: np.ndarray, min_grids: np.ndarray, size: int, levels: int
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """Grids G_i (K,) and unit offsets (K, 2) of the largest packing of charts at L levels.

    Chart i is G_i 2^L + 1 pixels wide, G_i = max(min_grids_i, floor(lam sqrt(weights_i))), with
    the one scale lam as large as fits (bisection), then charts grown one unit at a time, always the
    most undersized (G_i / sqrt(weights_i) smallest) that still fits. None when even the minimum grids do not fit.
    """
    unit, gap = 1 << levels, gap_units(levels)
    bin_side = (size - 1) // unit + gap
    root = np.sqrt(np.maximum(weights, 1e-300))

    def grids(lam: float) -> np.ndarray:
        return np.maximum(min_grids, np.floor(lam * root).astype(np.int64))

    best = pack_squares(min_grids + gap, bin_side)
    if best is None:
        return None
    best_g = min_grids.copy()
    lo, hi = 0.0, (bin_side - gap + 1) / root.max()
    for _ in range(40):
        mid = (lo + hi) / 2
        g = grids(mid)
        placed = pack_squares(g + gap, bin_side) if (g + gap).astype(float) @ (g + gap) <= bin_side ** 2 else None
        if placed is None:
            hi = mid
        else:
            lo, best, best_g = mid, placed, g
    frozen = np.zeros(len(best_g), dtype=bool)
    while not frozen.all():  # one unit to the most undersized chart that can still grow
        k = int(np.argmin(np.where(frozen, np.inf, (best_g + 1) / root)))
        g = best_g.copy()
        g[k] += 1
        placed = pack_squares(g + gap, bin_side)
        if placed is None:
            frozen[k] = True
        else:
            best, best_g = placed, g
    return best_g, best


def build_atlas(anim: Animation, labels: np.ndarray, size: int, options: ChartOptions = ChartOptions(),
                levels: int | None = None, progress: Callable[[str], None] | None = None, split: bool = True) -> Atlas:
    """Chart every part of anim and pack the charts into one N x N image.

    labels: (F,) int part of each face (0..P-1, e.g. repair.mesh_parts(...).labels). A part that
    one square stretches too much becomes several charts (gim/partsplit.py, measured; split=False
    turns it off). One part of one chart gives pipeline.pack's single chart (build_chart's grid
    rules). Several charts: each is cut once, parametrized at a provisional grid to measure its
    mean L2 stretch sigma_i (and choose its boundary rotation, kept as a fraction of the side for
    the final grid), and given image area in proportion to area_i * sigma_i (Sander et al.
    2001: that minimizes the summed squared sampling error); levels: L, default as many as keep
    every chart at least MIN_COARSE_SIDE pixels at the coarsest level, at most chart_grid's default.
    GvbError when the parts do not fit the image even at their minimum size.
    """
    check_size(size)
    say = progress or (lambda msg: None)
    labels = np.asarray(labels, dtype=np.int64)
    n_parts = int(labels.max()) + 1 if len(labels) else 0
    if n_parts <= 1:
        cut = cut_chart(anim, options, say)
        single = single_atlas(chart_on_grid(anim, cut, chart_grid(size, levels), options,
                                            max_grid=size - 1 if levels is None else None), size)
        plan = plan_split(anim, cut, single, levels, options, say) if split else None
        return single if plan is None else plan.atlas
    say(f"cutting {n_parts} parts")
    units, links = [], []
    for i in range(n_parts):
        face_ids = np.flatnonzero(labels == i)
        sub, vertices = sub_animation(anim, anim.faces[face_ids])
        cut = cut_chart(sub, options)
        plan = None
        if split and sub.n_vertices >= SPLIT_MIN_VERTICES:
            alone = single_atlas(chart_on_grid(sub, cut, chart_grid(size, levels), options,
                                               max_grid=size - 1 if levels is None else None), size)
            plan = plan_split(sub, cut, alone, levels, options, say)
        if plan is None:
            units.append(Unit(sub, vertices, face_ids, cut, i))
        else:
            more, more_links = split_units(plan, vertices, face_ids, i, len(units))
            units, links = units + more, links + more_links
    atlas = pack_units(units, links, size, levels, options, anim.source, say)
    if atlas is None:  # the seams of split parts do not fit this packing: every part one chart
        return build_atlas(anim, labels, size, options, levels, progress, split=False)
    return atlas


def pack_units(units: list["Unit"], links: list[tuple[int, int, int, int]], size: int, levels: int | None,
               options: ChartOptions, source=None, say: Callable[[str], None] = lambda msg: None) -> Atlas | None:
    """Parametrize every unit and pack the charts into the N x N image (build_atlas's rules); links
    between units get their lengths (partsplit.link_lengths). None when the links do not fit the
    charts' grids; GvbError when the charts do not fit the image."""
    min_grids = np.array([max(MIN_COARSE_SIDE - 1, fitting_grid(u.cut)) for u in units], dtype=np.int64)
    lv = atlas_levels(min_grids, size, levels, source)
    first = [chart_on_grid(u.sub, u.cut, int(max(g, PROVISIONAL_GRID)), options) for u, g in zip(units, min_grids)]
    frame = options.param_frame
    area = np.array([surface_area(u.sub.positions[frame], u.sub.faces) for u in units])
    weights = area * np.array([c.info["mean_l2_stretch"] for c in first])
    fitted = fit_grids(weights, min_grids, size, lv)
    if fitted is None:
        raise GvbError(f"{len(units)} charts do not fit a {size}x{size} image; use a larger --size", source)
    grids, offsets = fitted
    if not fix_links(units, links, grids):
        return None
    unit = 1 << lv
    say(f"packed {len(units)} charts with {lv} levels of detail")
    charts = []
    for i, (u, g) in enumerate(zip(units, grids)):
        turn = first[i].info["boundary_rotation"] * int(g) // first[i].grid  # the same fraction of a side
        linked = any(s.fixed for s in u.cut.segments)
        chart = (first[i] if first[i].grid == g and not linked
                 else chart_on_grid(u.sub, u.cut, int(g), options, rotation=turn))
        charts.append(AtlasChart(chart, u.vertices, int(offsets[i, 0]) * unit, int(offsets[i, 1]) * unit,
                                 int(g) * unit + 1, part=u.part, faces=u.faces))
    return Atlas(size=size, levels=lv, charts=tuple(charts), links=tuple(links))


@dataclass
class Unit:
    """What becomes one chart: sub (a sub-animation over its own vertices), vertices (V_i,) and
    faces (F_i,) its ids in the whole mesh, its cut, and the part it belongs to."""

    sub: Animation
    vertices: np.ndarray
    faces: np.ndarray
    cut: ChartCut
    part: int


def split_units(plan: Split, vertices: np.ndarray, face_ids: np.ndarray, part: int, first: int
                ) -> tuple[list[Unit], list[tuple[int, int, int, int]]]:
    """The units and links (chart indices from `first` on) of a part split by partsplit.plan_split;
    vertices (V_p,) and face_ids (F_p,) map the part's own ids to the whole mesh's."""
    units = [Unit(r.sub, vertices[r.vertices], face_ids[r.faces], r.cut, part) for r in plan.regions]
    links = [(first + a, i, first + b, j) for a, i, b, j in plan.links]
    return units, links


def fix_links(units: list[Unit], links: list[tuple[int, int, int, int]], grids: np.ndarray) -> bool:
    """Give both copies of every link its length in grid units (partsplit.link_lengths) for the
    charts' grids (K,); False when they cannot have one."""
    if not links:
        return True
    for s in (s for u in units for s in u.cut.segments):
        s.fixed = 0
    lengths = link_lengths([u.cut.segments for u in units], links, grids)
    if lengths is None:
        return False
    for (a, i, b, j), n in zip(links, lengths):
        units[a].cut.segments[i].fixed = units[b].cut.segments[j].fixed = int(n)
    return True


def single_atlas(chart: Chart, size: int) -> Atlas:
    """The atlas of one chart (over all lift.shape[1] vertices) filling the N x N image."""
    n_vertices = chart.lift.shape[1]
    return Atlas(size=size, levels=int(np.log2(pixel_scale(chart, size))),
                 charts=(AtlasChart(chart, np.arange(n_vertices, dtype=np.int64), 0, 0, size),))


def atlas_levels(min_grids: np.ndarray, size: int, levels: int | None, source) -> int:
    """L: the given levels, or the most (at most default_lod_levels) at which charts of min_grids (K,)
    units fit the N x N image; GvbError when they fit at none."""
    top = default_lod_levels(size) if levels is None else levels
    chart_grid(size, top)  # GvbError for more levels than the image has
    for lv in range(top, -1 if levels is None else top - 1, -1):
        bin_side = (size - 1) // (1 << lv) + gap_units(lv)
        if pack_squares(min_grids + gap_units(lv), bin_side) is not None:
            return lv
    raise GvbError(f"{len(min_grids)} parts do not fit a {size}x{size} image at {MIN_COARSE_SIDE}x{MIN_COARSE_SIDE} "
                   "pixels or more each; use a larger --size" + ("" if levels is None else " or fewer --lod-levels"),
                   source)


def surface_area(verts: np.ndarray, faces: np.ndarray) -> float:
    """Total area of faces (F, 3) over verts (V, 3), model units squared."""
    tri = verts[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def atlas_sampling_matrix(atlas: Atlas, n_vertices: int) -> sp.csr_matrix:
    """S (N*N, V): geometry image of a frame = S @ positions (V, 3). Each chart's own sampling
    matrix at its side, moved into its rectangle and onto the mesh's vertex ids; a gutter pixel
    takes the row of its nearest chart pixel."""
    n = atlas.size
    rows, cols, vals = [], [], []
    for c in atlas.charts:
        s = sampling_matrix(c.chart, len(c.vertices), c.side).tocoo()
        rows.append(to_image(s.row, c.side, c.row, c.col, n))
        cols.append(c.vertices[s.col])
        vals.append(s.data)
    placed = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(n * n, n_vertices))
    placed.sort_indices()
    nearest = nearest_chart_pixel(n, atlas.rects)
    if atlas.links:  # both copies of a link read the row of the group's first pixel: bit-identical samples
        read = np.arange(n * n)
        for g in atlas_seam_groups(atlas):
            read[g] = g[0]
        nearest = read[nearest]
    if np.array_equal(nearest, np.arange(n * n)):
        return placed
    return placed[nearest]


def atlas_seam_pairs(atlas: Atlas) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel ids (a (P,), b (P,)) of the N x N image that hold one surface point: every
    chart's seam mates, and the pixels of the two copies of every link."""
    a, b = [], []
    for c in atlas.charts:
        pa, pb = mate_pairs(c.chart, c.side)
        a.append(to_image(pa, c.side, c.row, c.col, atlas.size))
        b.append(to_image(pb, c.side, c.row, c.col, atlas.size))
    for ka, i, kb, j in atlas.links:
        ca, cb = atlas.charts[ka], atlas.charts[kb]
        a.append(to_image(segment_pixels(ca.chart, ca.side, i), ca.side, ca.row, ca.col, atlas.size))
        b.append(to_image(segment_pixels(cb.chart, cb.side, j, reverse=True), cb.side, cb.row, cb.col, atlas.size))
    return np.concatenate(a), np.concatenate(b)


def atlas_seam_groups(atlas: Atlas) -> list[list[int]]:
    """Every seam group of the image (atlas_seam_pairs joined into groups) as sorted flat pixel ids."""
    return pair_groups(*atlas_seam_pairs(atlas), atlas.size * atlas.size)


def atlas_cut_nodes(atlas: Atlas) -> list[dict]:
    """Every chart's cut-nodes (seams.cut_nodes): vertex ids of the whole mesh, pixels of the image."""
    nodes = []
    for c in atlas.charts:
        nodes += [{"vertex": int(c.vertices[node["vertex"]]),
                   "pixels": sorted(to_image(node["pixels"], c.side, c.row, c.col, atlas.size).tolist())}
                  for node in cut_nodes(c.chart, c.side)]
    return sorted(nodes, key=lambda node: node["vertex"])


def atlas_vertex_places(atlas: Atlas, n_vertices: int) -> np.ndarray:
    """(V, 2) float64 (column, row) pixel coordinates of every vertex of the mesh in the image
    (original.vertex_places of its part's chart, moved to the chart's rectangle)."""
    places = np.full((n_vertices, 2), np.nan)
    for c in atlas.charts:
        places[c.vertices] = vertex_places(c.chart, len(c.vertices), c.side) + [c.col, c.row]
    if np.isnan(places).any():
        raise ValueError(f"{int(np.isnan(places[:, 0]).sum())} vertices are in no chart")
    return places


def atlas_triangles(atlas: Atlas) -> tuple[np.ndarray, np.ndarray]:
    """The charts' triangles whose corners are all copies of mesh vertices (no split-triangle
    point): (welded (K, 3) int64 mesh vertex ids, places (K, 3, 2) float64 (column, row) pixels of
    each corner in the image, the copy that triangle uses: on a cut, not always the vertex's place)."""
    welded, places = [], []
    for c in atlas.charts:
        lift = c.chart.lift.tocsr()
        single = np.diff(lift.indptr) == 1  # a copy of one mesh vertex (as original.vertex_places)
        source = np.full(lift.shape[0], -1, dtype=np.int64)
        source[single] = lift.indices[lift.indptr[:-1][single]]
        faces = c.chart.faces[(source[c.chart.faces] >= 0).all(axis=1)]
        welded.append(c.vertices[source[faces]])
        places.append(c.chart.uv[faces] * side_scale(c.chart, c.side) + [c.col, c.row])
    return np.concatenate(welded), np.concatenate(places)


def vertex_error(atlas: Atlas, anim: Animation, frames: np.ndarray) -> float:
    """How well the atlas's geometry images give back the mesh: the worst over frames (K,) of the RMS
    distance between each vertex and the image bilinearly interpolated at its place
    (atlas_vertex_places), relative to the frame's bounding-box diagonal. A cheap stand-in for the
    remeshing error (16-bit quantization and the grid mesh's diagonal left out)."""
    n = atlas.size
    s = atlas_sampling_matrix(atlas, anim.n_vertices)
    places = atlas_vertex_places(atlas, anim.n_vertices)
    c0 = np.clip(np.floor(places).astype(np.int64), 0, n - 2)
    fu, fv = (places - c0).T
    base = c0[:, 1] * n + c0[:, 0]
    corners = [(base, (1 - fu) * (1 - fv)), (base + 1, fu * (1 - fv)), (base + n, (1 - fu) * fv), (base + n + 1, fu * fv)]
    worst = 0.0
    for t in frames:
        x = anim.positions[t]
        image = s @ x
        back = sum(w[:, None] * image[p] for p, w in corners)
        diag = np.linalg.norm(x.max(axis=0) - x.min(axis=0))
        worst = max(worst, float(np.sqrt(((back - x) ** 2).sum(axis=1).mean())) / diag)
    return worst


def atlas_sideband(atlas: Atlas) -> dict:
    """The sideband's description of the atlas: levels, and per chart its rectangle, grid and vertex count."""
    return {"levels": atlas.levels,
            "charts": [{"row": c.row, "col": c.col, "side": c.side, "grid": c.chart.grid,
                        "vertices": int(len(c.vertices))} for c in atlas.charts]}
