"""Seam mates: the boundary pixels that sample the same surface point, and the cut-nodes."""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..chart.boundary import perimeter_pixels

if TYPE_CHECKING:
    from ..chart.chart import Chart


def segment_pixels(chart: Chart, size: int, s: int, reverse: bool = False) -> np.ndarray:
    """Flat pixel ids (length * scale + 1,) of segment s of chart drawn at side `size`, from its
    first vertex to its last (reverse: from the last)."""
    from ..chart.chart import side_scale  # the chart stage: pack's, not unpack's (seam_closer)

    n_perim, scale = 4 * (size - 1), side_scale(chart, size)
    seg = chart.segments[s]
    k = np.arange(seg.length * scale + 1)
    at = (seg.start * scale + (seg.length * scale - k if reverse else k)) % n_perim
    return perimeter_pixels(size)[at]


def mate_pairs(chart: Chart, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel ids (a (P,), b (P,)) of the seam mates of chart at side `size`: pixel k of a cut
    segment mates with pixel length - k of the other copy."""
    a, b = [], []
    for s, seg in enumerate(chart.segments):
        if seg.mate > s:
            a.append(segment_pixels(chart, size, s))
            b.append(segment_pixels(chart, size, seg.mate, reverse=True))
    if not a:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(a), np.concatenate(b)


def pair_groups(a: np.ndarray, b: np.ndarray, n_pixels: int) -> list[list[int]]:
    """Groups of >= 2 pixel ids joined by the pairs (a[i], b[i]) (chains merge), sorted."""
    import scipy.sparse as sp  # scipy: pack's, not unpack's
    from scipy.sparse.csgraph import connected_components

    if not len(a):
        return []
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_pixels, n_pixels))
    _, label = connected_components(graph, directed=False)
    used = np.unique(np.concatenate([a, b]))
    order = used[np.argsort(label[used], kind="stable")]
    cuts = np.flatnonzero(np.diff(label[order])) + 1
    return sorted(sorted(g.tolist()) for g in np.split(order, cuts) if len(g) > 1)


def seam_groups(chart: Chart, size: int) -> list[list[int]]:
    """Groups of >= 2 flat pixel ids (row * N + column) that must hold the same position.

    Pixel k of a cut segment mates with pixel length - k of the other copy; chains of mates
    through cut-nodes merge into one group.
    """
    a, b = mate_pairs(chart, size)
    return pair_groups(a, b, size * size)


def cut_nodes(chart: Chart, size: int) -> list[dict]:
    """Each cut-node's original vertex id and the flat pixel ids where it sits on the perimeter."""
    from ..chart.chart import side_scale

    pix, scale = perimeter_pixels(size), side_scale(chart, size)
    nodes: dict[int, list[int]] = {}
    for seg in chart.segments:
        nodes.setdefault(int(seg.vertices[0]), []).append(int(pix[(seg.start * scale) % len(pix)]))
    return [{"vertex": v, "pixels": sorted(p)} for v, p in sorted(nodes.items())]


def seam_closer(groups: Sequence[Sequence[int]]):
    """A function setting every seam group of an image (N, N, 3) to the group's mean (a new float64
    array). The group index is built once, here, not for every frame."""
    if not groups:
        return lambda image: image.astype(np.float64, copy=True)
    members = np.concatenate([np.asarray(g, dtype=np.int64) for g in groups])
    label = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    count = np.bincount(label, minlength=len(groups))[:, None]

    def close(image: np.ndarray) -> np.ndarray:
        flat = image.reshape(-1, image.shape[-1]).astype(np.float64, copy=True)
        mean = np.stack([np.bincount(label, flat[members, c], len(groups)) for c in range(flat.shape[1])], 1)
        flat[members] = (mean / count)[label]
        return flat.reshape(image.shape)

    return close


def closed_vertices(groups: Sequence[Sequence[int]], pixels: np.ndarray, lo, hi, bits: int, dtype=np.float64):
    """Dequantization and seam closing in one step, on the pixels a mesh reads only.

    Returns a function: codes (N, N, 3) (any memory layout) -> (M, 3) positions of the flat pixel
    ids ``pixels`` (M,), bit for bit
    ``seam_closer(groups)(dequantize(clip(codes, 0, 2^bits - 1), lo, hi, bits)).reshape(-1, 3)[pixels]``:
    every step is elementwise, so it runs on the gathered pixels and the seam groups' members
    alone (the group sums add the members in the same order), one channel plane at a time.
    float64: a view of the channel planes; another dtype (float32: what an npz holds): a new
    C-ordered array, cast channel by channel (4x faster than casting the view)."""
    from .quantize import dequantize_terms

    pixels = np.asarray(pixels, dtype=np.intp)
    top = (1 << bits) - 1
    base, inv = dequantize_terms(lo, hi, bits)
    m = len(pixels)
    if groups:
        members, label, count, seam_rows, seam_group = seam_rows_of(groups, pixels)
        wanted = np.concatenate([pixels, members])
    else:
        wanted = pixels

    def vertices(codes: np.ndarray) -> np.ndarray:
        planes = gather_planes(codes, wanted)                                # (3, len(wanted)) float64
        np.clip(planes, 0, top, out=planes)
        for c in range(3):
            planes[c] *= inv[c]
            planes[c] += base[c]                                             # lo + code * inv
            if groups:
                mean = np.bincount(label, planes[c, m:], len(groups)) / count
                planes[c, seam_rows] = mean[seam_group]
        if np.dtype(dtype) == np.float64:
            return planes[:, :m].T
        out = np.empty((m, 3), dtype)
        for c in range(3):
            out[:, c] = planes[c, :m]
        return out

    return vertices


def seam_rows_of(groups: Sequence[Sequence[int]], pixels: np.ndarray):
    """Where a mesh's pixels meet the seam groups: (members (K,) flat pixel ids of every group in
    order, label (K,) each member's group, count (G,) members per group, seam_rows (S,) the rows of
    ``pixels`` (M,) that lie in a group, seam_group (S,) which group). A pixel in several groups takes
    the last, as seam_closer's assignment does."""
    members = np.concatenate([np.asarray(g, dtype=np.intp) for g in groups])
    label = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    count = np.bincount(label, minlength=len(groups))
    group_of = np.full(int(max(members.max(), pixels.max())) + 1, -1, dtype=np.intp)
    group_of[members] = label
    where = group_of[pixels]
    seam_rows = np.flatnonzero(where >= 0)
    return members, label, count, seam_rows, where[seam_rows]


def gather_planes(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """float64 (C, K): image (N, N, C) at flat pixel ids (K,) (intp), channel by channel, from
    channel planes in memory (a planar decoder's output) or interleaved channels alike."""
    planes = image.transpose(2, 0, 1)
    if planes.flags.c_contiguous:
        return np.take(planes.reshape(planes.shape[0], -1), pixels, axis=1).astype(np.float64, copy=False)
    flat = image.reshape(-1, image.shape[-1])  # a copy unless the pixels are contiguous
    return np.ascontiguousarray(np.take(flat, pixels, axis=0).T, dtype=np.float64)
