"""The sideband: what a decoder needs besides the track to rebuild the meshes. Format versions 2,
3 (3 = 2 with one affine map per chart: ``coding.affine`` "chart", or a temporal transform) and 4
(a mixed file: ``temporal.modes``, segments of the transform and of I/P/B frames); version 1 is still read.
A file is written as the oldest version that holds it (``written_version``), so a file with one
map per frame is the version-2 file it always was.

Defined once, by the frozen dataclasses below (``Sideband`` and its parts): each field's metadata
says how it is read and checked (``_json``), or, for the bulky arrays, how it is stored (``_packed``).
The writer (``encode_sideband``), the reader (``decode_sideband``) and the validator (``check``)
all walk that one definition. On disk, version 2 is

- a JSON header (attachment ``gvb-sideband.json``): sorted keys, compact, ASCII, e.g.
  ``{"codec": {...}, "coding": {"affine_bits": 11}, "format": "geovideo-bridge", "fps": 30.0,
  "frames": 16, "image": {"size": 65}, "mesh": {...}, "quantization": {...}, "version": 2}``;
- the arrays (attachment ``gvb-sideband.bin``): one zlib stream (level 9) of int32 values, stored
  as their 4 little-endian byte planes (every value's lowest byte first, then every second byte,
  ...), in the order of the packed fields: frame types (0 I, 1 P, 2 B); seam groups and
  cut-nodes, each as a count, the group lengths, then the groups' j-th pixels for j = 0, 1, ...
  as differences of border places (0 at pixel (0, 0), clockwise); coding order as order[k] - k;
  references as frame - reference; affine maps minus the identity, coefficient by coefficient
  (version 3 with ``coding.affine`` "chart": for every reference the frame's map and one per
  chart of the atlas, the charts' minus the frame's, zigzag-coded, by coefficient, slot and map).

Reading runs before any image or mesh array is allocated, so a hostile or damaged file cannot make
gvb allocate frames x size x size memory it should not: what a file may ask for is bounded by
``Limits`` (image side, frame count), and the arrays are inflated only up to the size the header's
frames and image side allow. Every pixel index is checked against the image, every seam and
cut-node pixel against its border (so seam groups hold at most 4 (N - 1) pixels), every frame index
against the frames. Errors are one line, ``<path>: sideband: <field path> ...``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import zlib
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Collection

import numpy as np

from ..errors import GvbError
from ..gim.gridmesh import chart_labels
from .limits import Limits, current_limits, limits_in_effect  # noqa: F401 (limits_in_effect: read here by callers)

FORMAT_NAME = "geovideo-bridge"
FORMAT_VERSION = 4  # the newest version this gvb reads and writes
BASE_VERSION = 2  # what a file is written as unless one of its fields needs a newer version
AFFINE_KINDS = ("frame", "chart")  # one affine map per frame, or one per chart (version 3)
FRAME_TYPES = ("I", "P", "B")
MAX_BITS = 16
AFFINE_BOUND = 2.0  # affine coefficients are quantized over [-2, 2] (coding/predict.py); not stored
STREAM_RESIDUAL_OFFSET = 32768  # a stream track stores P/B residuals + this (coding/sequence.py); not stored
ARRAYS_NAME, ARRAYS_MIME = "gvb-sideband.bin", "application/octet-stream"
_REFERENCE_COUNT = {"I": 0, "P": 1, "B": 2}  # references a frame of each type has


class _Bad(Exception):
    pass


# ---------------------------------------------------------------- checks of single JSON values


def _get(d: dict, key: str, where: str):
    if key not in d:
        raise _Bad(f"{where + '.' if where else ''}{key} is missing")
    return d[key]


def _obj(d: dict, key: str, where: str = "") -> dict:
    v = _get(d, key, where)
    if not isinstance(v, dict):
        raise _Bad(f"{where + '.' if where else ''}{key} must be an object")
    return v


def _int(v, name: str, lo: int, hi: int | None = None, hint: str = "") -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Bad(f"{name} = {v!r} must be an integer")
    if v < lo or (hi is not None and v > hi):
        raise _Bad((f"{name} = {v} must be in [{lo}, {hi}]" if hi is not None else f"{name} = {v} must be >= {lo}")
                   + hint)
    return v


def _number(v, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _Bad(f"{name} = {v!r} must be a finite number")
    return float(v)


def _str(v, name: str) -> str:
    if not isinstance(v, str):
        raise _Bad(f"{name} = {v!r} must be a string")
    return v


def _list(v, name: str, min_len: int = 0) -> list | tuple:
    if not isinstance(v, (list, tuple)):
        raise _Bad(f"{name} must be a list")
    if len(v) < min_len:
        raise _Bad(f"{name} has {len(v)} entries, needs at least {min_len}")
    return v


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class _Context:
    """What a read or a check knows: the limits, the codec names, the version being read, the
    values read so far by field path ("image.size"), and (version 2) the arrays not yet read."""

    def __init__(self, limits: Limits, codecs: Collection[str], version: int = FORMAT_VERSION,
                 arrays: "_Cursor | None" = None):
        self.limits, self.codecs, self.version, self.arrays = limits, codecs, version, arrays
        self.values: dict[str, Any] = {}


Read = Callable[[Any, str, _Context], Any]


def _json(read: Read, since: int = 1, needs: Callable[[Any], int] | None = None, **kw):
    """A field stored in the JSON header from format version `since` on: read(value, field path,
    context). A field with a default may be missing (and reads as its default in older versions);
    a file whose field differs from its default is written as version `since` at least (or
    needs(value), where a value's parts came in later versions)."""
    return field(metadata={"read": read, "since": since, **({"needs": needs} if needs else {})}, **kw)


def _nested(cls, **kw):
    return field(metadata={"nested": cls}, **kw)


# ---------------------------------------------------------------- the arrays of version 2


class _Cursor:
    """Reads int64 values (decoded from the int32 arrays) in order; one-line errors past the end."""

    def __init__(self, values: np.ndarray):
        self.values, self.at = values, 0

    def take(self, count: int, name: str) -> np.ndarray:
        if count > len(self.values) - self.at:
            raise _Bad(f"{name}: the arrays end after {len(self.values)} values, {name} needs "
                       f"{count} more at value {self.at}")
        self.at += count
        return self.values[self.at - count:self.at]


@dataclass(frozen=True)
class _Packed:
    """A field stored in the arrays (version 2) and as a JSON list (version 1).

    encode(value, sideband) -> int values; decode(cursor, field path, context) -> value;
    v1(JSON value, field path, context) -> value, checked only for shape (the rest is in ``_relations``).
    """

    encode: Callable[[Any, "Sideband"], list[int] | np.ndarray]
    decode: Callable[[_Cursor, str, _Context], Any]
    v1: Read


def _packed(codec: _Packed, **kw):
    return field(metadata={"packed": codec}, **kw)


def _full_image(size: int) -> np.ndarray:
    """The one chart [row 0, column 0, side N] of a file without an atlas, as (1, 3) int64."""
    return np.array([[0, 0, size]], dtype=np.int64)


def _border_offsets(rects: np.ndarray) -> np.ndarray:
    """(K + 1,) int64 first border place of each chart and the total: chart k's 4 (s_k - 1) border
    pixels are places offsets[k] .. offsets[k + 1] - 1."""
    return np.concatenate([[0], np.cumsum(4 * (rects[:, 2] - 1))]).astype(np.int64)


def _border_position(pixels: np.ndarray, size: int, rects: np.ndarray | None = None) -> np.ndarray:
    """Flat pixel ids on the borders of the charts rects (K, 3) (default: the whole N x N image)
    -> their place, 0 .. (total border) - 1: chart by chart, each clockwise from its corner (0, 0)
    along its top row."""
    rects = _full_image(size) if rects is None else rects
    pixels = np.asarray(pixels, dtype=np.int64)
    k = chart_labels(size, rects).ravel()[pixels] if len(rects) > 1 else np.zeros(len(pixels), dtype=np.int64)
    r0, c0, m = rects[k, 0], rects[k, 1], rects[k, 2] - 1
    r, c = np.divmod(pixels, size)
    r, c = r - r0, c - c0
    return _border_offsets(rects)[k] + np.select([r == 0, c == m, r == m], [c, m + r, 3 * m - c], 4 * m - r)


def _border_pixel(places: np.ndarray, size: int, rects: np.ndarray | None = None) -> np.ndarray:
    """The inverse of _border_position (places within 0 .. total border - 1)."""
    rects = _full_image(size) if rects is None else rects
    offsets = _border_offsets(rects)
    places = np.asarray(places, dtype=np.int64)
    k = np.searchsorted(offsets, places, side="right") - 1
    m, i = rects[k, 2] - 1, places - offsets[k]
    r = np.select([i <= m, i <= 2 * m, i <= 3 * m], [0, i - m, m], 4 * m - i)
    c = np.select([i <= m, i <= 2 * m, i <= 3 * m], [i, m, 3 * m - i], 0)
    return (r + rects[k, 0]) * size + c + rects[k, 1]


def _encode_groups(groups, size: int, rects: np.ndarray | None = None) -> np.ndarray:
    """[count, lengths..., then for j = 0, 1, ...: the j-th border places of the groups that long, as
    differences]."""
    lengths = np.array([len(g) for g in groups], dtype=np.int64)
    out = [np.array([len(groups)]), lengths]
    for j in range(int(lengths.max(initial=0))):
        places = _border_position([g[j] for g in groups if len(g) > j], size, rects)
        out.append(np.diff(places, prepend=0))
    return np.concatenate(out)


def _decode_groups(cursor: _Cursor, name: str, size: int, rects: np.ndarray | None = None) -> list[tuple[int, ...]]:
    rects = _full_image(size) if rects is None else rects
    border = int(_border_offsets(rects)[-1])
    where = f"the {size}x{size} image's border" if len(rects) == 1 else f"the {len(rects)} charts' borders"
    count = int(cursor.take(1, name)[0])
    if not 0 <= count <= border:
        raise _Bad(f"{name} has {count} entries, {where} only {border} pixels")
    lengths = cursor.take(count, name)
    if len(lengths) and (lengths.min() < 0 or lengths.sum() > border):
        raise _Bad(f"{name} hold {int(lengths.sum())} pixels (lengths {int(lengths.min())} .. "
                   f"{int(lengths.max())}), {where} only {border}")
    groups: list[list[int]] = [[] for _ in range(count)]
    for j in range(int(lengths.max(initial=0))):
        members = np.flatnonzero(lengths > j)
        places = np.cumsum(cursor.take(len(members), name))
        bad = np.flatnonzero((places < 0) | (places >= border))
        if len(bad):
            g = int(members[bad[0]])
            raise _Bad(f"{name}[{g}][{j}] is at border place {int(places[bad[0]])}, outside 0..{border - 1}")
        for g, p in zip(members.tolist(), _border_pixel(places, size, rects).tolist()):
            groups[g].append(p)
    return [tuple(g) for g in groups]


def _v1_lists(v, name: str, min_len: int = 0) -> tuple:
    """A JSON list of lists -> a tuple of tuples (the elements are checked in ``_relations``)."""
    return tuple(tuple(_list(x, f"{name}[{i}]")) for i, x in enumerate(_list(v, name, min_len)))


def _decode_types(cursor: _Cursor, name: str, ctx: _Context) -> str:
    codes = cursor.take(ctx.values["frames"], name)
    bad = np.flatnonzero((codes < 0) | (codes > 2))
    if len(bad):
        raise _Bad(f"{name}[{bad[0]}] = {codes[bad[0]]} is not one of 0 (I), 1 (P), 2 (B)")
    return "".join(FRAME_TYPES[k] for k in codes.tolist())


def _types_from_list(v, name: str, ctx: _Context) -> str:
    types, frames = _list(v, name), ctx.values["frames"]
    if len(types) != frames:
        raise _Bad(f"{name} has {len(types)} entries, frames = {frames}")
    for i, t in enumerate(types):
        if t not in FRAME_TYPES:
            raise _Bad(f"{name}[{i}] = {t!r} is not one of {', '.join(FRAME_TYPES)}")
    return "".join(types)


def _decode_order(cursor: _Cursor, name: str, ctx: _Context) -> tuple[int, ...]:
    n = ctx.values["frames"]
    return tuple((cursor.take(n, name) + np.arange(n)).tolist())


def _reference_counts(ctx: _Context) -> list[int]:
    return [_REFERENCE_COUNT[t] for t in ctx.values["frame_types"]]


def _decode_references(cursor: _Cursor, name: str, ctx: _Context) -> tuple[tuple[int, ...], ...]:
    counts = _reference_counts(ctx)
    frame = np.repeat(np.arange(len(counts)), counts)
    refs = (frame - cursor.take(len(frame), name)).tolist()
    starts = np.cumsum([0, *counts]).tolist()
    return tuple(tuple(refs[a:b]) for a, b in zip(starts, starts[1:]))


def _identity(bits: int) -> np.ndarray:
    """The identity map [I | 0] quantized like the maps (12 coefficients): what the arrays store them
    relative to, so that near-identity maps give small numbers."""
    out = np.zeros(12, dtype=np.int64)
    out[[0, 5, 10]] = np.rint(((1 << (bits - 1)) - 1) / AFFINE_BOUND)
    return out


def _maps_per_reference(ctx: _Context) -> int:
    """Affine maps per reference of a predicted frame: 1, or with coding.affine "chart" the frame's
    and one per chart."""
    if ctx.values["coding.affine"] != "chart":
        return 1
    return 1 + (1 if ctx.values.get("atlas") is None else len(ctx.values["atlas"].charts))


def _zigzag(v: np.ndarray) -> np.ndarray:
    """Signed -> non-negative integers, small magnitudes to small values (0, -1, 1, -2 -> 0, 1, 2, 3):
    the upper byte planes of small maps stay zero."""
    return np.where(v >= 0, 2 * v, -2 * v - 1)


def _unzigzag(z: np.ndarray) -> np.ndarray:
    return (z >> 1) ^ -(z & 1)


def _encode_transforms(transforms, sb: "Sideband") -> np.ndarray:
    """Maps minus the identity, coefficient by coefficient; with one map per chart (version 3), per
    reference the frame's map minus the identity and each chart's minus the frame's, as zigzag
    values, by coefficient, then slot (frame, chart 1, ...), then reference (one series over time)."""
    maps = np.array([v for t in transforms for v in t], dtype=np.int64).reshape(-1, 12)
    if sb.coding.affine != "chart":
        return (maps - _identity(sb.coding.affine_bits)).T.ravel()
    slots = maps.reshape(-1, 1 + len(chart_rects(sb)), 12)
    delta = np.concatenate([slots[:, :1] - _identity(sb.coding.affine_bits), slots[:, 1:] - slots[:, :1]], axis=1)
    return _zigzag(delta.transpose(2, 1, 0)).ravel()


def _decode_transforms(cursor: _Cursor, name: str, ctx: _Context) -> tuple[tuple[int, ...], ...]:
    slots = _maps_per_reference(ctx)
    counts = np.array(_reference_counts(ctx), dtype=np.int64) * slots
    total = int(counts.sum())
    values = cursor.take(12 * total, name)
    identity = _identity(ctx.values["coding.affine_bits"])
    if ctx.values["coding.affine"] == "chart":
        delta = _unzigzag(values).reshape(12, slots, total // slots).transpose(2, 1, 0)
        frame = delta[:, :1] + identity
        maps = np.concatenate([frame, delta[:, 1:] + frame], axis=1).reshape(total, 12)
    else:
        maps = values.reshape(12, total).T + identity
    flat = maps.ravel().tolist()
    starts = np.cumsum([0, *counts]).tolist()
    return tuple(tuple(flat[12 * a:12 * b]) for a, b in zip(starts, starts[1:]))


def _v1_cut_nodes(v, name: str, ctx: _Context) -> tuple:
    nodes = []
    for c, node in enumerate(_list(v, name)):
        where = f"{name}[{c}]"
        if not isinstance(node, dict):
            raise _Bad(f"{where} must be an object")
        _int(_get(node, "vertex", where), f"{where}.vertex", 0, ctx.values["mesh.vertices"] - 1)
        nodes.append(CutNode(pixels=tuple(_list(_get(node, "pixels", where), f"{where}.pixels"))))
    return tuple(nodes)


_TYPES = _Packed(encode=lambda types, sb: [FRAME_TYPES.index(t) for t in types], decode=_decode_types,
                v1=_types_from_list)
_ORDER = _Packed(encode=lambda order, sb: np.subtract(order, np.arange(len(order))), decode=_decode_order,
                v1=lambda v, name, ctx: tuple(_list(v, name)))
_REFERENCES = _Packed(encode=lambda refs, sb: [f - r for f, rs in enumerate(refs) for r in rs], decode=_decode_references,
                     v1=lambda v, name, ctx: _v1_lists(v, name))
_TRANSFORMS = _Packed(encode=_encode_transforms, decode=_decode_transforms, v1=lambda v, name, ctx: _v1_lists(v, name))
def _rects_read(ctx: _Context) -> np.ndarray | None:
    """The chart rectangles (K, 3) of the atlas read so far, None without one."""
    atlas = ctx.values.get("atlas")
    return None if atlas is None else atlas.rects


_SEAM_GROUPS = _Packed(encode=lambda groups, sb: _encode_groups(groups, sb.image.size, chart_rects(sb)),
                      decode=lambda cur, name, ctx: tuple(_decode_groups(cur, name, ctx.values["image.size"],
                                                                         _rects_read(ctx))),
                      v1=lambda v, name, ctx: _v1_lists(v, name))
_CUT_NODES = _Packed(encode=lambda nodes, sb: _encode_groups([n.pixels for n in nodes], sb.image.size, chart_rects(sb)),
                    decode=lambda cur, name, ctx: tuple(CutNode(pixels=p) for p in
                                                        _decode_groups(cur, name, ctx.values["image.size"],
                                                                       _rects_read(ctx))),
                    v1=_v1_cut_nodes)


# ---------------------------------------------------------------- readers of the JSON fields


def _codec_name(v, name: str, ctx: _Context) -> str:
    if _str(v, name) not in ctx.codecs:
        raise _Bad(f"{name} = {v[:40]!r} is not a codec this gvb knows ({', '.join(sorted(ctx.codecs))})")
    return v


def _flag(v, name: str, ctx: _Context) -> bool:
    if not isinstance(v, bool):
        raise _Bad(f"{name} = {v!r} must be true or false")
    return v


def _object(v, name: str, ctx: _Context) -> dict:
    if not isinstance(v, dict):
        raise _Bad(f"{name} must be an object")
    return v


def _image_size(v, name: str, ctx: _Context) -> int:
    size = _int(v, name, 3, ctx.limits.max_image_size, " (raise the limit with --max-image-size)")
    if (size - 1) & (size - 2):
        raise _Bad(f"{name} = {size} must be 2^k+1 (3, 5, 9, ..., 2049, 4097, ...)")
    return size


def _box_corner(v, name: str, ctx: _Context) -> tuple[float, float, float]:
    if len(_list(v, name)) != 3:
        raise _Bad(f"{name} has {len(v)} entries, needs 3")
    return tuple(_number(x, f"{name}[{i}]") for i, x in enumerate(v))


def _fps(v, name: str, ctx: _Context) -> float:
    if _number(v, name) <= 0:
        raise _Bad(f"{name} = {v} must be > 0")
    return float(v)


def _whole(lo: int, hi: int | None = None) -> Read:
    return lambda v, name, ctx: _int(v, name, lo, hi)


# The chart summary is informative only (gvb info); these keys are printed as numbers.
_CHART_NUMBERS = ("mean_l2_stretch", "max_l2_stretch")
_STRETCH_NUMBERS = ("mean", "worst")


def _chart(chart, name: str, ctx: _Context) -> dict:
    _object(chart, name, ctx)
    for key in _CHART_NUMBERS:
        if key in chart:
            _number(chart[key], f"{name}.{key}")
    if "stretch_all_frames" in chart:
        every = _object(chart["stretch_all_frames"], f"{name}.stretch_all_frames", ctx)
        for key in _STRETCH_NUMBERS:
            if key in every:
                _number(every[key], f"{name}.stretch_all_frames.{key}")
    return chart


def _attachments(att, name: str, ctx: _Context) -> dict[str, str]:
    """Role -> file name of a Matroska attachment; version 1 wrote {role: {"name": ..., ...}}."""
    _object(att, name, ctx)
    if ctx.version == 1:
        for role, entry in att.items():
            _object(entry, f"{name}.{role}", ctx)
        return {role: _str(_get(entry, "name", f"{name}.{role}"), f"{name}.{role}.name") for role, entry in att.items()}
    return {role: _str(entry, f"{name}.{role}") for role, entry in att.items()}


# ---------------------------------------------------------------- the definition


@dataclass(frozen=True, kw_only=True)
class Codec:
    """name: a codec of the registry; lossless, preset, options: how it was coded (gvb info, compare);
    auto: what a mode-choosing preset (wavelet-auto, pipeline/auto.py) chose and why (informative;
    an older reader skips it)."""

    name: str = _json(_codec_name)
    lossless: bool = _json(_flag)
    preset: str = _json(lambda v, name, ctx: _str(v, name))
    options: dict = _json(_object, default_factory=dict)
    auto: dict = _json(_object, default_factory=dict, since=2)


@dataclass(frozen=True, kw_only=True)
class Image:
    """size: N, the side of the square geometry images (2^k + 1)."""

    size: int = _json(_image_size)


@dataclass(frozen=True, kw_only=True)
class Quantization:
    """Codes 0 .. 2^bits - 1 span the box [bbox_min, bbox_max] (model units, per axis)."""

    bits: int = _json(_whole(1, MAX_BITS))
    bbox_min: tuple[float, float, float] = _json(_box_corner)
    bbox_max: tuple[float, float, float] = _json(_box_corner)


def _stored_vertices(v, name: str, ctx: _Context) -> int:
    return _int(v, name, ctx.values["mesh.vertices"])


@dataclass(frozen=True, kw_only=True)
class Mesh:
    """The input mesh: vertices per frame (the bpv denominator) and faces (gvb info).
    stored_vertices: the vertices the input stored before split vertices were welded into
    ``vertices`` (>= vertices; None: the same; version 2 only, written when it differs)."""

    vertices: int = _json(_whole(1))
    faces: int = _json(_whole(1))
    stored_vertices: int | None = _json(_stored_vertices, default=None, since=2)

    def __post_init__(self):
        if self.stored_vertices is None:
            object.__setattr__(self, "stored_vertices", self.vertices)


@dataclass(frozen=True, kw_only=True)
class ChartRect:
    """One chart of an atlas: its square, pixels [row, row + side) x [col, col + side) of the image;
    grid: its boundary grid (side - 1 = grid x 2^levels); vertices: the mesh vertices it holds (gvb info)."""

    row: int
    col: int
    side: int
    grid: int
    vertices: int


@dataclass(frozen=True, kw_only=True)
class AtlasLayout:
    """Several charts packed into one image (gim/atlas.py), with `levels` levels of detail: every
    chart's offset and side - 1 are multiples of 2^levels, charts do not overlap, every seam group
    and cut-node lies on one chart's border. A file without one (version 1, or one chart filling
    the image) reads as the one chart [0, 0, N]."""

    levels: int
    charts: tuple[ChartRect, ...]

    @property
    def rects(self) -> np.ndarray:
        """(K, 3) int64 (row, col, side) of every chart."""
        return np.array([[c.row, c.col, c.side] for c in self.charts], dtype=np.int64).reshape(-1, 3)


_CHART_KEYS = ("row", "col", "side", "grid", "vertices")


def _atlas(v, name: str, ctx: _Context) -> AtlasLayout:
    """An atlas: levels L within the image's, >= 1 charts, each aligned to 2^L, inside the image,
    none overlapping another."""
    _object(v, name, ctx)
    size = ctx.values["image.size"]
    top = (size - 1).bit_length() - 1
    levels = _int(_get(v, "levels", name), f"{name}.levels", 0, top)
    unit = 1 << levels
    raw = _list(_get(v, "charts", name), f"{name}.charts", 1)
    if len(raw) > ((size - 1) // unit + 1) ** 2:
        raise _Bad(f"{name}.charts has {len(raw)} charts, more than a {size}x{size} image holds")
    charts = []
    for i, c in enumerate(raw):
        where = f"{name}.charts[{i}]"
        _object(c, where, ctx)
        row, col, side, grid, verts = (_int(_get(c, key, where), f"{where}.{key}", 0) for key in _CHART_KEYS)
        if row % unit or col % unit or (side - 1) % unit or side <= unit:
            raise _Bad(f"{where} (row {row}, column {col}, side {side}) is not aligned to the {unit}-pixel grid "
                       f"of {levels} levels of detail")
        if row + side > size or col + side > size:
            raise _Bad(f"{where} (row {row}, column {col}, side {side}) is outside the {size}x{size} image")
        if grid * unit != side - 1:
            raise _Bad(f"{where}.grid = {grid} does not give side {side} at {levels} levels ({grid} x {unit} + 1)")
        charts.append(ChartRect(row=row, col=col, side=side, grid=grid, vertices=verts))
    cells = np.zeros(((size - 1) // unit + 1,) * 2, dtype=np.uint8)  # the pixels on the 2^L grid
    for i, c in enumerate(charts):
        r, c, s = c.row // unit, c.col // unit, (c.side - 1) // unit + 1
        cells[r:r + s, c:c + s] += 1
        if cells[r:r + s, c:c + s].max() > 1:
            raise _Bad(f"{name}.charts[{i}] overlaps an earlier chart")
    return AtlasLayout(levels=levels, charts=tuple(charts))


def _chart_parts(v, name: str, ctx: _Context) -> tuple[int, ...]:
    """The part of every chart of the atlas (charts of one part may share seam groups)."""
    atlas = ctx.values.get("atlas")
    n = 0 if atlas is None else len(atlas.charts)
    raw = _list(v, name)
    if len(raw) != n:
        raise _Bad(f"{name} has {len(raw)} entries for the atlas's {n} charts")
    return tuple(_int(x, f"{name}[{i}]", 0, max(n - 1, 0)) for i, x in enumerate(raw))


def chart_rects(sb: "Sideband") -> np.ndarray:
    """(K, 3) int64 (row, col, side) of every chart of a sideband: its atlas, or [[0, 0, N]]."""
    return _full_image(sb.image.size) if sb.atlas is None else sb.atlas.rects


@dataclass(frozen=True, kw_only=True)
class Seams:
    """groups: flat pixel ids on the image border that hold one surface point (seam mates)."""

    groups: tuple[tuple[int, ...], ...] = _packed(_SEAM_GROUPS)


@dataclass(frozen=True, kw_only=True)
class CutNode:
    """pixels: the border pixels (flat ids) of one cut-node; they fix the levels of detail."""

    pixels: tuple[int, ...]


def _affine_kind(v, name: str, ctx: _Context) -> str:
    if v not in AFFINE_KINDS:
        raise _Bad(f"{name} = {v!r} is not one of {', '.join(map(repr, AFFINE_KINDS))}")
    return v


@dataclass(frozen=True, kw_only=True)
class Coding:
    """Frames in coding (= track) order; per display frame its references and quantized affine maps
    (``affine_bits`` bits over +-AFFINE_BOUND): 12 per reference, or with affine "chart" (version
    3) 12 x (1 + K) per reference, reference by reference: the frame's map, then the map of each
    of the atlas's K charts (the frame's again where a chart has none of its own)."""

    order: tuple[int, ...] = _packed(_ORDER)
    affine_bits: int = _json(_whole(2, 30))
    affine: str = _json(_affine_kind, default="frame", since=3)
    references: tuple[tuple[int, ...], ...] = _packed(_REFERENCES)
    transforms: tuple[tuple[int, ...], ...] = _packed(_TRANSFORMS)


TEMPORAL_TRANSFORMS = ("pca",)
SEGMENT_MODES = ("transform", "frames")  # a segment of a mixed file: the transform, or I/P/B frames (version 4)


@dataclass(frozen=True, kw_only=True)
class Temporal:
    """A temporal transform over the frames (coding/temporal.py) instead of affine prediction:
    the frames are cut into segments starting at ``segments`` (the first is 0; each at most
    ``segment`` frames long); segment i holds a mean image and ``components[i]`` basis images,
    coded by the frame codec, and its frames' coefficients, all in the block of its first frame
    (the other frames' blocks are empty); its frames are I-frames with no references.

    ``modes`` (a mixed file, version 4; empty: every segment "transform"): per segment "transform"
    or "frames", a segment of closed GOPs of I/P/B frames (coding/sequence.py) whose frames refer
    only to frames of the segment, its first an I-frame, stored in the track as one run (its
    positions in coding order are its own frames'); components 0."""

    transform: str
    segment: int
    segments: tuple[int, ...]
    components: tuple[int, ...]
    modes: tuple[str, ...] = ()

    def mode(self, i: int) -> str:
        """Segment i's mode: "transform" or "frames"."""
        return self.modes[i] if self.modes else "transform"

    def spans(self, frames: int) -> list[tuple[int, int, str]]:
        """(first, stop, mode) of every segment of a sequence of ``frames`` frames."""
        starts = list(self.segments)
        return [(a, b, self.mode(i)) for i, (a, b) in enumerate(zip(starts, starts[1:] + [frames]))]


def _temporal_version(t: "Temporal | None") -> int:
    """The format version a temporal part needs: 4 for a mixed file's segment modes, else 3."""
    return 4 if t is not None and t.modes else 3


def _temporal(v, name: str, ctx: _Context) -> Temporal:
    """A temporal part: a known transform, segments starting at 0, increasing, inside the frames,
    none longer than ``segment``, and per segment a component count below its length."""
    _object(v, name, ctx)
    transform = _str(_get(v, "transform", name), f"{name}.transform")
    if transform not in TEMPORAL_TRANSFORMS:
        raise _Bad(f"{name}.transform = {transform[:40]!r} is not one of {', '.join(TEMPORAL_TRANSFORMS)}")
    frames = ctx.values["frames"]
    segment = _int(_get(v, "segment", name), f"{name}.segment", 1, frames)
    starts = _list(_get(v, "segments", name), f"{name}.segments", 1)
    if len(starts) > frames:
        raise _Bad(f"{name}.segments has {len(starts)} entries, more than the {frames} frames")
    starts = [_int(x, f"{name}.segments[{i}]", 0, frames - 1) for i, x in enumerate(starts)]
    ends = starts[1:] + [frames]
    if starts[0] != 0 or any(b - a < 1 or b - a > segment for a, b in zip(starts, ends)):
        raise _Bad(f"{name}.segments must start at 0 and increase by 1..{segment} frames up to {frames}")
    ks = _list(_get(v, "components", name), f"{name}.components")
    if len(ks) != len(starts):
        raise _Bad(f"{name}.components has {len(ks)} entries, segments {len(starts)}")
    ks = [_int(k, f"{name}.components[{i}]", 0, b - a) for i, (k, a, b) in enumerate(zip(ks, starts, ends))]
    modes = ()
    if ctx.version >= 4 and "modes" in v:
        modes = _list(v["modes"], f"{name}.modes")
        if len(modes) != len(starts):
            raise _Bad(f"{name}.modes has {len(modes)} entries, segments {len(starts)}")
        for i, m in enumerate(modes):
            if m not in SEGMENT_MODES:
                raise _Bad(f"{name}.modes[{i}] = {str(m)[:40]!r} is not one of {', '.join(SEGMENT_MODES)}")
            if m == "frames" and ks[i]:
                raise _Bad(f"{name}.components[{i}] = {ks[i]}: a segment of frames has no basis images")
        modes = tuple(modes) if "frames" in modes else ()
    return Temporal(transform=transform, segment=segment, segments=tuple(starts), components=tuple(ks), modes=modes)


def _frames(v, name: str, ctx: _Context) -> int:
    return _int(v, name, 1, ctx.limits.max_frames, " (raise the limit with --max-frames)")


@dataclass(frozen=True, kw_only=True)
class Sideband:
    """A geometry video's sideband. frame_types: one letter (I, P, B) per display frame.
    atlas: the charts' places (several charts in one image; None: one chart filling the image).
    chart_parts: the part of every chart where a part has several charts (their seam groups may
    span them: the seams between the charts of one part); empty: every chart its own part.
    temporal: the temporal transform the frames are coded with (None: each frame on its own or
    affine-predicted, as frame_types and coding say).
    chart: the chart summary (informative: gvb info); attachments: role -> attachment file name.
    version: the format version it was read from (not compared, not written: files get
    written_version's)."""

    codec: Codec = _nested(Codec)
    image: Image = _nested(Image)
    quantization: Quantization = _nested(Quantization)
    fps: float = _json(_fps)
    frames: int = _json(_frames)
    frame_types: str = _packed(_TYPES)
    mesh: Mesh = _nested(Mesh)
    atlas: AtlasLayout | None = _json(_atlas, default=None, since=2)
    chart_parts: tuple[int, ...] = _json(_chart_parts, default=(), since=3)
    seams: Seams = _nested(Seams)
    cut_nodes: tuple[CutNode, ...] = _packed(_CUT_NODES)
    chart: dict = _json(_chart, default_factory=dict)
    attachments: dict = _json(_attachments, default_factory=dict)
    coding: Coding = _nested(Coding)
    temporal: Temporal | None = _json(_temporal, default=None, since=3, needs=_temporal_version)
    version: int = field(default=FORMAT_VERSION, compare=False)

    @classmethod
    def from_v1(cls, sideband: dict, path, codecs: Collection[str], limits: Limits | None = None) -> "Sideband":
        """The typed sideband of a version-1 JSON object, checked as strictly as version 1 always was."""
        return _bad_to_error(lambda: _from_v1(sideband, _Context(limits or current_limits(), codecs, 1)), path)


# Version-1 keys that version 2 dropped: still checked when reading version 1, then forgotten.
_V1_ONLY: dict[type, dict[str, tuple[bool, Read]]] = {
    Codec: {"pix_fmt": (True, lambda v, name, ctx: _str(v, name)),
            "depth": (False, _whole(1, MAX_BITS))},
    Image: {"padding": (True, lambda v, name, ctx: _int(v, name, 0, (ctx.values["image.size"] - 1) // 2))},
    Coding: {"affine_bound": (True, lambda v, name, ctx: _v1_affine_bound(v, name)),
             "residual_offset": (True, lambda v, name, ctx: _v1_residual_offset(v, name))},
}


def _v1_affine_bound(v, name: str) -> None:
    if _number(v, name) <= 0:
        raise _Bad(f"{name} must be > 0")
    if v != AFFINE_BOUND:  # the decoder always dequantized over +-2: any other bound decodes wrong
        raise _Bad(f"{name} = {v} is not supported: this gvb decodes affine maps over +-{AFFINE_BOUND:g} only")


def _v1_residual_offset(v, name: str) -> None:
    # 0 (frame codecs, whose blocks carry their own offset) or 32768 (stream tracks) is what was written
    if _int(v, name, 0, 1 << 16) not in (0, STREAM_RESIDUAL_OFFSET):
        raise _Bad(f"{name} = {v} must be 0 or {STREAM_RESIDUAL_OFFSET}")


# ---------------------------------------------------------------- reading, checking, writing


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def _default(f: dataclasses.Field):
    return f.default if f.default_factory is dataclasses.MISSING else f.default_factory()


def _has_json(cls) -> bool:
    return any("packed" not in f.metadata for f in fields(cls) if f.init and f.name != "version")


def _read(cls, obj: dict, where: str, ctx: _Context):
    """An instance of the dataclass cls from its JSON object obj (field paths start with where)."""
    values = {}
    for f in fields(cls):
        if f.name == "version" and cls is Sideband:
            continue
        name, meta = where + f.name, f.metadata
        if "nested" in meta:
            sub = meta["nested"]
            inner = _obj(obj, f.name, where.rstrip(".")) if ctx.version == 1 or _has_json(sub) else {}
            value = _read(sub, inner, name + ".", ctx)
        elif "packed" in meta and ctx.version >= 2:  # no arrays: only the header is being checked
            value = None if ctx.arrays is None else meta["packed"].decode(ctx.arrays, name, ctx)
        elif _has_default(f) and (f.name not in obj or ctx.version < meta["since"]):
            value = _default(f)
        else:
            raw = _get(obj, f.name, where.rstrip("."))
            value = meta["packed"].v1(raw, name, ctx) if "packed" in meta else meta["read"](raw, name, ctx)
        ctx.values[name] = values[f.name] = value
    if ctx.version == 1:
        for key, (required, read) in _V1_ONLY.get(cls, {}).items():
            if required or key in obj:
                read(_get(obj, key, where.rstrip(".")), where + key, ctx)
    return cls(**values)


def _header_fields(obj: dict, ctx: _Context) -> int:
    """The format version of a header object, after checking its format name and version."""
    if not isinstance(obj, dict):
        raise _Bad("must be a JSON object")
    if _get(obj, "format", "") != FORMAT_NAME:
        raise _Bad(f"format = {obj['format']!r}, expected {FORMAT_NAME!r}")
    version = _int(_get(obj, "version", ""), "version", 1)
    if version > FORMAT_VERSION:
        raise _Bad(f"file format version {version} is newer than this gvb ({FORMAT_VERSION}); "
                   "upgrade geovideo-bridge")
    return version


def _from_v1(obj: dict, ctx: _Context) -> Sideband:
    _header_fields(obj, ctx)
    sb = _read(Sideband, obj, "", ctx)
    _relations(sb)
    return dataclasses.replace(sb, version=1)


def _border_pixels(v, name: str, size: int, rects: np.ndarray, min_len: int, seen: set, other: str,
                   parts: tuple[int, ...], chart_image: np.ndarray | None) -> None:
    """A list of distinct flat pixel ids on the borders of the charts of one part (rects (K, 3);
    parts: the part of each chart, empty: each chart its own; one chart: the image's border), none
    of them in ``seen`` (the pixels of the ``other`` lists before it; updated). chart_image: the
    rects' gim.gridmesh.chart_labels, flattened (None for one chart): the chart of each pixel,
    made once for all the lists (a lookup a pixel took 1.5 s for 41 charts' 4339 border pixels)."""
    mine: set = set()
    home = None
    for i, p in enumerate(_list(v, name, min_len)):
        if not _is_int(p):
            raise _Bad(f"{name}[{i}] = {p!r} must be an integer pixel index")
        if not 0 <= p < size * size:
            raise _Bad(f"{name}[{i}] = {p} is outside the {size}x{size} image")
        r, c = divmod(p, size)
        k = 0 if len(rects) == 1 else int(chart_image[p])
        if k < 0:
            raise _Bad(f"{name}[{i}] = {p} (row {r}, column {c}) is in no chart")
        if home is not None and k != home and not (parts and parts[k] == parts[home]):
            raise _Bad(f"{name}[{i}] = {p} is in chart {k}, the {other}'s first pixel in chart {home}")
        home = k
        r0, c0, s = rects[k].tolist()
        if r not in (r0, r0 + s - 1) and c not in (c0, c0 + s - 1):
            where = "the image border" if len(rects) == 1 else f"the border of chart {k}"
            raise _Bad(f"{name}[{i}] = {p} (row {r}, column {c}) is not on {where}")
        if p in mine:
            raise _Bad(f"{name} repeats a pixel ({p})")
        if p in seen:
            raise _Bad(f"{name}[{i}] = {p} is also in an earlier {other}")
        mine.add(p)
    seen |= mine


def _relations(sb: Sideband) -> None:
    """The checks that involve several fields: the box, seams and cut-nodes on one chart's border
    and disjoint (cut-nodes of an atlas on its 2^L grid), the coding order and references."""
    lo, hi = sb.quantization.bbox_min, sb.quantization.bbox_max
    for i in range(3):
        if lo[i] > hi[i]:
            raise _Bad(f"quantization.bbox_min[{i}] = {lo[i]} > bbox_max[{i}] = {hi[i]}")
        if not math.isfinite(hi[i] - lo[i]):
            raise _Bad(f"quantization box side {i} ({lo[i]} .. {hi[i]}) is too large for float64")
    size, rects = sb.image.size, chart_rects(sb)
    charts = chart_labels(size, rects).ravel() if len(rects) > 1 else None
    seen: set = set()
    for g, group in enumerate(sb.seams.groups):
        _border_pixels(group, f"seams.groups[{g}]", size, rects, 2, seen, "seam group", sb.chart_parts, charts)
    seen = set()
    unit = 1 if sb.atlas is None else 1 << sb.atlas.levels
    for c, node in enumerate(sb.cut_nodes):
        _border_pixels(node.pixels, f"cut_nodes[{c}].pixels", size, rects, 1, seen, "cut-node", (), charts)
        off = [p for p in node.pixels if (p // size) % unit or (p % size) % unit]
        if off:
            raise _Bad(f"cut_nodes[{c}].pixels: {off[0]} is off the {unit}-pixel grid of atlas.levels = "
                       f"{sb.atlas.levels}")
    _check_coding(sb.coding, sb.frame_types, 1 + len(rects) if sb.coding.affine == "chart" else 1)
    if sb.temporal is not None:
        _check_segments(sb)


def _check_segments(sb: Sideband) -> None:
    """A temporal transform's segments: a transform segment's frames are I-frames with no
    references; a segment of frames (a mixed file) is one run of the coding order, starting with
    an I-frame, whose frames refer only to its own."""
    order = sb.coding.order
    for i, (a, b, mode) in enumerate(sb.temporal.spans(sb.frames)):
        if mode == "transform":
            if sb.frame_types[a:b] != "I" * (b - a):
                raise _Bad(f"a temporal transform's frames must all be I-frames (no references; segment {i})")
            if tuple(order[a:b]) != tuple(range(a, b)):
                raise _Bad(f"coding.order: the frames of transform segment {i} must be stored in display order")
            continue
        if sorted(order[a:b]) != list(range(a, b)) or sb.frame_types[order[a]] != "I":
            raise _Bad(f"coding.order: segment {i} (frames {a}..{b - 1}) must be stored as one run from an I-frame")
        if any(not a <= r < b for f in range(a, b) for r in sb.coding.references[f]):
            raise _Bad(f"coding.references: a frame of segment {i} refers to a frame outside it")


def _check_coding(c: Coding, types: str, per_reference: int = 1) -> None:
    """Coding order, references and affine maps (per_reference maps for each reference): every
    index in range, references decoded first."""
    n = len(types)
    if len(c.order) != n or sorted(x if _is_int(x) else -1 for x in c.order) != list(range(n)):
        raise _Bad(f"coding.order must list each of the {n} frames once")
    if len(c.references) != n or len(c.transforms) != n:
        raise _Bad(f"coding.references and coding.transforms need {n} entries each")
    position = {f: k for k, f in enumerate(c.order)}
    top = (1 << (c.affine_bits - 1)) - 1
    for f in range(n):
        r, need = c.references[f], _REFERENCE_COUNT[types[f]]
        if len(r) != need:
            raise _Bad(f"coding.references[{f}] has {len(r)} frames, a {types[f]}-frame needs {need}")
        for x in r:
            if not _is_int(x) or not 0 <= x < n:
                raise _Bad(f"coding.references[{f}] = {list(r)!r} names a frame outside 0..{n - 1}")
            if position[x] >= position[f]:
                raise _Bad(f"coding.references[{f}]: frame {x} is decoded after frame {f}")
            if types[x] == "B":
                raise _Bad(f"coding.references[{f}]: frame {x} is a B-frame, which nothing may reference")
        m = c.transforms[f]
        if len(m) != 12 * need * per_reference or any(not _is_int(v) or abs(v) > top for v in m):
            raise _Bad(f"coding.transforms[{f}] must hold {12 * need * per_reference} integers within +-{top}")


def _bad_to_error(run: Callable[[], Any], path):
    try:
        return run()
    except _Bad as bad:
        raise GvbError(f"sideband: {bad}", path) from None


def parse_header(data: bytes, path) -> dict:
    """The JSON object in the header's bytes; one-line GvbError for text that is not one."""
    try:
        side = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise GvbError("sideband attachment is not UTF-8 text", path) from None
    except json.JSONDecodeError as err:
        raise GvbError(f"sideband attachment is not valid JSON ({err.msg} at line {err.lineno} "
                       f"column {err.colno})", path) from None
    except RecursionError:
        raise GvbError("sideband attachment is nested too deeply", path) from None
    except ValueError as err:  # e.g. an integer of more digits than Python converts
        raise GvbError(f"sideband attachment is not readable JSON ({str(err).split(':')[0]})", path) from None
    if not isinstance(side, dict):
        raise GvbError("sideband attachment is not a JSON object", path)
    return side


def _max_values(frames: int, border: int, maps: int = 1) -> int:
    """The most int32 values the arrays of a valid sideband with this header hold: per frame a type,
    a place in the order, up to 2 references with `maps` maps of 12 coefficients each; seams and
    cut-nodes (counts, lengths, pixels) cover the charts' `border` pixels (4 (N - 1) for one chart)
    at most once each."""
    return (4 + 24 * maps) * frames + 2 + 4 * border


def _inflate(data: bytes, frames: int, size: int, rects: np.ndarray, maps: int = 1) -> _Cursor:
    """The arrays' int32 values, inflated no further than a valid sideband of this header needs."""
    most = 4 * _max_values(frames, int(_border_offsets(rects)[-1]), maps)
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(data, most + 1)
    except zlib.error as err:
        raise _Bad(f"arrays are damaged ({err})") from None
    if len(raw) > most or inflate.unconsumed_tail:
        raise _Bad(f"arrays hold more than the {most} bytes {frames} frames of {size}x{size} can need")
    if not inflate.eof:
        raise _Bad("arrays are truncated")
    if inflate.unused_data:
        raise _Bad(f"arrays have {len(inflate.unused_data)} bytes after their end")
    if len(raw) % 4:
        raise _Bad(f"arrays hold {len(raw)} bytes, not a whole number of 4-byte values")
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(4, -1)
    return _Cursor(np.ascontiguousarray(planes.T).view("<i4").ravel().astype(np.int64))


def _from_v2(obj: dict, arrays: bytes | None, ctx: _Context) -> Sideband:
    if arrays is None:
        raise _Bad(f"version {ctx.version} keeps its arrays in a {ARRAYS_NAME} attachment, which is missing")
    # the header's image side and frame count bound the arrays: read (and check) them first
    size = _image_size(_get(_obj(obj, "image"), "size", "image"), "image.size", ctx)
    frames = _frames(_get(obj, "frames", ""), "frames", ctx)
    ctx.values["image.size"] = size
    rects = _full_image(size) if "atlas" not in obj else _atlas(obj["atlas"], "atlas", ctx).rects
    coding = _obj(obj, "coding")
    per_chart = ctx.version >= 3 and _affine_kind(coding.get("affine", "frame"), "coding.affine", ctx) == "chart"
    if per_chart and len(rects) * frames > ctx.limits.max_frames:  # the maps are bounded as frames are
        raise _Bad(f"coding.affine: one map per chart for {len(rects)} charts x {frames} frames is more than "
                   f"{ctx.limits.max_frames} chart-frames (raise the limit with --max-frames)")
    ctx.arrays = _inflate(arrays, frames, size, rects, 1 + len(rects) if per_chart else 1)
    sb = _read(Sideband, obj, "", ctx)
    left = len(ctx.arrays.values) - ctx.arrays.at
    if left:
        raise _Bad(f"arrays have {left} values after their last field")
    _relations(sb)
    return dataclasses.replace(sb, version=ctx.version)


def decode_sideband(header: bytes | dict, arrays: bytes | None, path, codecs: Collection[str],
                    limits: Limits | None = None) -> Sideband:
    """The checked, typed sideband of a file: its JSON header (bytes, or already parsed) and, from
    version 2 on, its arrays attachment (None when the file has none).

    codecs: the codec names this gvb knows. limits: what the file may ask for (None: those of the
    innermost ``limits_in_effect``, else the defaults). Raises GvbError ``"<path>: sideband: ..."``;
    unknown extra JSON keys are ignored, so files of this version with more optional keys still open.
    """
    obj = parse_header(header, path) if isinstance(header, (bytes, bytearray)) else header
    ctx = _Context(limits or current_limits(), codecs)

    def run() -> Sideband:
        ctx.version = _header_fields(obj, ctx)
        return _from_v1(obj, ctx) if ctx.version == 1 else _from_v2(obj, arrays, ctx)

    return _bad_to_error(run, path)


def check(sb: Sideband, path, codecs: Collection[str], limits: Limits | None = None) -> Sideband:
    """``sb`` when it is a valid sideband that reads back as written (GvbError ``"<path>: sideband:
    ..."`` otherwise), as a copy with the version it is written as (written_version) where its own
    differs: what a writer calls before encode_sideband."""
    ctx = _Context(limits or current_limits(), codecs)

    def header_and_relations() -> None:  # first: the arrays can only hold valid types, border pixels, maps
        _read(Sideband, json.loads(_dumps(_write(sb, sb), FORMAT_VERSION)), "", ctx)
        _types_from_list(list(sb.frame_types), "frame_types", ctx)
        _relations(sb)

    _bad_to_error(header_and_relations, path)
    back = decode_sideband(*encode_sideband(sb, path), path, codecs, limits)
    changed = next((f.name for f in fields(sb) if f.compare and getattr(back, f.name) != getattr(sb, f.name)), None)
    if changed is not None:
        raise GvbError(f"sideband: {changed} does not read back as written (JSON keeps no tuples or "
                       "non-string keys)", path)
    version = written_version(sb)
    return sb if sb.version == version else dataclasses.replace(sb, version=version)


def written_version(sb: Sideband) -> int:
    """The format version sb is written as: the oldest that holds every field that differs from its
    default (BASE_VERSION for a file with one affine map per frame, as every file before version 3)."""

    def newest(obj) -> int:
        version = BASE_VERSION
        for f in fields(obj):
            v = getattr(obj, f.name)
            if "nested" in f.metadata:
                version = max(version, newest(v))
            elif "since" in f.metadata and _has_default(f) and v != _default(f):
                version = max(version, f.metadata.get("needs", lambda _: f.metadata["since"])(v))
        return version

    return newest(sb)


def _write(obj, sb: Sideband, packed: list | None = None) -> dict:
    """The JSON object of the dataclass instance obj; packed fields' values go to ``packed`` (if given)."""
    out = {}
    for f in fields(obj):
        if f.name == "version" and obj is sb:
            continue
        v, meta = getattr(obj, f.name), f.metadata
        if "nested" in meta:
            inner = _write(v, sb, packed)
            if _has_json(meta["nested"]):
                out[f.name] = inner
        elif "packed" in meta:
            if packed is not None:
                packed.append(np.asarray(meta["packed"].encode(v, sb), dtype=np.int64))
        elif not _has_default(f) or v != getattr(dataclasses.replace(obj, **{f.name: _default(f)}), f.name):
            out[f.name] = _plain(v)  # what reading gives when the key is missing is not written
    return out


def _text(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")


def _dumps(obj: dict, version: int) -> bytes:
    """The header: deterministic JSON (sorted keys, compact separators, ASCII, no NaN or infinity)."""
    try:
        return _text({"format": FORMAT_NAME, "version": version, **obj})
    except (TypeError, ValueError) as err:
        raise _Bad(f"cannot be stored as JSON ({err})") from None


def json_bytes(obj: dict, path=None) -> bytes:
    """Any object as deterministic JSON text, as the header is written; GvbError naming path for
    what JSON cannot hold."""
    try:
        return _text(obj)
    except (TypeError, ValueError) as err:
        raise GvbError(f"sideband cannot be stored as JSON ({err})", path) from None


def _plain(v):
    if dataclasses.is_dataclass(v):  # a field at its default is left out (Temporal.modes of a file not mixed)
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v)
                if not (_has_default(f) and getattr(v, f.name) == _default(f))}
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return [_plain(x) for x in v] if isinstance(v, (tuple, list)) else v


def to_json(sb: Sideband, only: tuple[str, ...] | None = None) -> dict:
    """The whole sideband as one plain JSON object, the arrays as lists (OUT.gvb.json, gvb info
    --json): "format", "version" (the one it was read from) and every field of the dataclasses by
    name, e.g. {"frame_types": "IPPB...", "seams": {"groups": [[...], ...]}, "cut_nodes":
    [{"pixels": [...]}, ...], "coding": {"order": [...], ...}, ...}. `gvb mux` reads it back
    (container/sideband_json.py from_json). only: just these top-level fields, the same values (gvb
    info's few: not every frame's maps, 1.2 s of copying for 41 charts over 400 frames)."""
    if only is None:
        out = _plain(dataclasses.asdict(sb))
    else:
        out = {name: _plain(dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
               for name in only for v in (getattr(sb, name),)}
    if sb.temporal is not None and not sb.temporal.modes and "temporal" in out:
        del out["temporal"]["modes"]  # a file that is not mixed: its JSON as before version 4
    return {"format": FORMAT_NAME, **out}


def encode_sideband(sb: Sideband, path=None) -> tuple[bytes, bytes]:
    """(JSON header, arrays) of a valid sideband (see check), as version 2 stores them; the same
    bytes for the same sideband. GvbError naming path for a chart or options value JSON cannot hold."""
    packed: list[np.ndarray] = []
    header = _bad_to_error(lambda: _dumps(_write(sb, sb, packed), written_version(sb)), path)
    values = np.concatenate(packed)
    if len(values) and (values.min() < -(1 << 31) or values.max() >= 1 << 31):
        raise GvbError("sideband: arrays do not fit 32-bit integers (more than 2^31 frames?)", path)
    planes = values.astype("<i4").view(np.uint8).reshape(-1, 4).T
    return header, zlib.compress(np.ascontiguousarray(planes).tobytes(), 9)


def encoded_size(sb: Sideband) -> int:
    """Bytes the sideband takes in a version-2 file: JSON header plus arrays (the Matroska
    attachment elements around them add about 60 bytes each)."""
    return sum(len(part) for part in encode_sideband(sb))
