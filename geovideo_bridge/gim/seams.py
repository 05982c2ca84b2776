"""Seam mates: the boundary pixels that sample the same surface point, and the cut-nodes."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..chart.boundary import perimeter_pixels
from ..chart.chart import Chart, side_scale


def segment_pixels(chart: Chart, size: int, s: int, reverse: bool = False) -> np.ndarray:
    """Flat pixel ids (length * scale + 1,) of segment s of chart drawn at side `size`, from its
    first vertex to its last (reverse: from the last)."""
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
