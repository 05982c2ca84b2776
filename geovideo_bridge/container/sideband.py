"""Schema of the JSON sideband (format version 1) and its validation.

``validate`` walks only the parsed JSON: it runs before any image or mesh array is allocated, so a
hostile or damaged file cannot make gvb allocate frames x size x size memory it should not. What
a file may ask for is bounded by ``Limits`` (image side, frame count); a user raises them for an
unusual file (``gvb unpack --max-image-size``), for one call or for a ``limits_in_effect`` block.
Every pixel index is checked against the image, every seam and cut-node pixel against its
perimeter (so seam groups hold at most 4 (N - 1) pixels), every frame index against the frames.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Collection, Iterator

from ..errors import GvbError

FORMAT_NAME = "geovideo-bridge"
FORMAT_VERSION = 1
FRAME_TYPES = ("I", "P", "B")
MAX_BITS = 16


@dataclass(frozen=True)
class Limits:
    """The most a file may ask the decoder to allocate: image side N (N x N x 3 samples a frame)
    and frame count."""

    max_image_size: int = 2049
    max_frames: int = 1_000_000

    def __post_init__(self):
        for name in ("max_image_size", "max_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise GvbError(f"limit {name} = {v!r} must be a whole number >= 1")


_LIMITS: ContextVar[Limits] = ContextVar("gvb_sideband_limits", default=Limits())


@contextmanager
def limits_in_effect(limits: Limits | None) -> Iterator[None]:
    """Within the block, ``validate`` without explicit limits uses ``limits`` (None: the defaults)."""
    token = _LIMITS.set(limits or Limits())
    try:
        yield
    finally:
        _LIMITS.reset(token)


class _Bad(Exception):
    pass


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


def _list(v, name: str, min_len: int = 0) -> list:
    if not isinstance(v, list):
        raise _Bad(f"{name} must be a list")
    if len(v) < min_len:
        raise _Bad(f"{name} has {len(v)} entries, needs at least {min_len}")
    return v


def _border_pixels(v, name: str, size: int, min_len: int, seen: set, other: str) -> None:
    """A list of distinct flat pixel ids on the image's perimeter, none of them in ``seen`` (the
    pixels of the ``other`` lists before it; updated)."""
    mine: set = set()
    for i, p in enumerate(_list(v, name, min_len)):
        if isinstance(p, bool) or not isinstance(p, int):
            raise _Bad(f"{name}[{i}] = {p!r} must be an integer pixel index")
        if not 0 <= p < size * size:
            raise _Bad(f"{name}[{i}] = {p} is outside the {size}x{size} image")
        r, c = divmod(p, size)
        if r not in (0, size - 1) and c not in (0, size - 1):
            raise _Bad(f"{name}[{i}] = {p} (row {r}, column {c}) is not on the image border")
        if p in mine:
            raise _Bad(f"{name} repeats a pixel ({p})")
        if p in seen:
            raise _Bad(f"{name}[{i}] = {p} is also in an earlier {other}")
        mine.add(p)
    seen |= mine


def _check(s: dict, limits: Limits, codecs: Collection[str]) -> None:
    if not isinstance(s, dict):
        raise _Bad("must be a JSON object")
    if _get(s, "format", "") != FORMAT_NAME:
        raise _Bad(f"format = {s['format']!r}, expected {FORMAT_NAME!r}")
    version = _int(_get(s, "version", ""), "version", 1)
    if version > FORMAT_VERSION:
        raise _Bad(f"file format version {version} is newer than this gvb ({FORMAT_VERSION}); "
                   "upgrade geovideo-bridge")

    codec = _obj(s, "codec")
    for key in ("name", "pix_fmt", "preset"):
        _str(_get(codec, key, "codec"), f"codec.{key}")
    if codec["name"] not in codecs:
        raise _Bad(f"codec.name = {codec['name'][:40]!r} is not a codec this gvb knows "
                   f"({', '.join(sorted(codecs))})")
    if not isinstance(_get(codec, "lossless", "codec"), bool):
        raise _Bad(f"codec.lossless = {codec['lossless']!r} must be true or false")
    if "depth" in codec:
        _int(codec["depth"], "codec.depth", 1, MAX_BITS)
    if "options" in codec and not isinstance(codec["options"], dict):
        raise _Bad("codec.options must be an object")

    image = _obj(s, "image")
    top = limits.max_image_size
    size = _int(_get(image, "size", "image"), "image.size", 3, top,
                " (raise the limit with --max-image-size)")
    if (size - 1) & (size - 2):
        raise _Bad(f"image.size = {size} must be 2^k+1 (3, 5, 9, ..., 2049, 4097, ...)")
    _int(_get(image, "padding", "image"), "image.padding", 0, (size - 1) // 2)

    q = _obj(s, "quantization")
    _int(_get(q, "bits", "quantization"), "quantization.bits", 1, MAX_BITS)
    lo, hi = (_list(_get(q, k, "quantization"), f"quantization.{k}") for k in ("bbox_min", "bbox_max"))
    for k, v in (("bbox_min", lo), ("bbox_max", hi)):
        if len(v) != 3:
            raise _Bad(f"quantization.{k} has {len(v)} entries, needs 3")
        for i, x in enumerate(v):
            _number(x, f"quantization.{k}[{i}]")
    for i in range(3):
        if lo[i] > hi[i]:
            raise _Bad(f"quantization.bbox_min[{i}] = {lo[i]} > bbox_max[{i}] = {hi[i]}")
        if not math.isfinite(float(hi[i]) - float(lo[i])):
            raise _Bad(f"quantization box side {i} ({lo[i]} .. {hi[i]}) is too large for float64")

    if _number(_get(s, "fps", ""), "fps") <= 0:
        raise _Bad(f"fps = {s['fps']} must be > 0")
    frames = _int(_get(s, "frames", ""), "frames", 1, limits.max_frames, " (raise the limit with --max-frames)")
    types = _list(_get(s, "frame_types", ""), "frame_types")
    if len(types) != frames:
        raise _Bad(f"frame_types has {len(types)} entries, frames = {frames}")
    for i, t in enumerate(types):
        if t not in FRAME_TYPES:
            raise _Bad(f"frame_types[{i}] = {t!r} is not one of {', '.join(FRAME_TYPES)}")

    mesh = _obj(s, "mesh")
    vertices = _int(_get(mesh, "vertices", "mesh"), "mesh.vertices", 1)
    _int(_get(mesh, "faces", "mesh"), "mesh.faces", 1)

    seen: set = set()
    for g, group in enumerate(_list(_get(_obj(s, "seams"), "groups", "seams"), "seams.groups")):
        _border_pixels(group, f"seams.groups[{g}]", size, 2, seen, "seam group")

    seen = set()
    for c, node in enumerate(_list(_get(s, "cut_nodes", ""), "cut_nodes")):
        name = f"cut_nodes[{c}]"
        if not isinstance(node, dict):
            raise _Bad(f"{name} must be an object")
        _int(_get(node, "vertex", name), f"{name}.vertex", 0, vertices - 1)
        _border_pixels(_get(node, "pixels", name), f"{name}.pixels", size, 1, seen, "cut-node")

    if "chart" in s:
        _check_chart(s["chart"])
    if "attachments" in s:
        _check_attachments(s["attachments"])
    _check_coding(_obj(s, "coding"), types)


# The chart summary is informative only; these keys are printed as numbers by `gvb info`.
_CHART_NUMBERS = ("mean_l2_stretch", "max_l2_stretch")
_STRETCH_NUMBERS = ("mean", "worst")


def _check_chart(chart) -> None:
    if not isinstance(chart, dict):
        raise _Bad("chart must be an object")
    for key in _CHART_NUMBERS:
        if key in chart:
            _number(chart[key], f"chart.{key}")
    if "stretch_all_frames" in chart:
        every = chart["stretch_all_frames"]
        if not isinstance(every, dict):
            raise _Bad("chart.stretch_all_frames must be an object")
        for key in _STRETCH_NUMBERS:
            if key in every:
                _number(every[key], f"chart.stretch_all_frames.{key}")


def _check_attachments(att) -> None:
    """``{role: {"name": file name of a Matroska attachment, ...}}``."""
    if not isinstance(att, dict):
        raise _Bad("attachments must be an object")
    for role, entry in att.items():
        if not isinstance(entry, dict):
            raise _Bad(f"attachments.{role} must be an object")
        _str(_get(entry, "name", f"attachments.{role}"), f"attachments.{role}.name")


def _check_coding(c: dict, types: list) -> None:
    """Coding order, references and affine maps: every index in range, references decoded first."""
    n = len(types)
    order = _list(_get(c, "order", "coding"), "coding.order")
    if len(order) != n or sorted(x if isinstance(x, int) and not isinstance(x, bool) else -1 for x in order) != list(range(n)):
        raise _Bad(f"coding.order must list each of the {n} frames once")
    bits = _int(_get(c, "affine_bits", "coding"), "coding.affine_bits", 2, 30)
    if _number(_get(c, "affine_bound", "coding"), "coding.affine_bound") <= 0:
        raise _Bad("coding.affine_bound must be > 0")
    _int(_get(c, "residual_offset", "coding"), "coding.residual_offset", 0, 1 << 16)
    refs = _list(_get(c, "references", "coding"), "coding.references")
    maps = _list(_get(c, "transforms", "coding"), "coding.transforms")
    if len(refs) != n or len(maps) != n:
        raise _Bad(f"coding.references and coding.transforms need {n} entries each")
    position = {f: k for k, f in enumerate(order)}
    top = (1 << (bits - 1)) - 1
    for f in range(n):
        r = _list(refs[f], f"coding.references[{f}]")
        need = {"I": 0, "P": 1, "B": 2}[types[f]]
        if len(r) != need:
            raise _Bad(f"coding.references[{f}] has {len(r)} frames, a {types[f]}-frame needs {need}")
        for x in r:
            if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < n:
                raise _Bad(f"coding.references[{f}] = {r!r} names a frame outside 0..{n - 1}")
            if position[x] >= position[f]:
                raise _Bad(f"coding.references[{f}]: frame {x} is decoded after frame {f}")
            if types[x] == "B":
                raise _Bad(f"coding.references[{f}]: frame {x} is a B-frame, which nothing may reference")
        m = _list(maps[f], f"coding.transforms[{f}]")
        if len(m) != 12 * need or any(isinstance(v, bool) or not isinstance(v, int) or abs(v) > top for v in m):
            raise _Bad(f"coding.transforms[{f}] must hold {12 * need} integers within +-{top}")


def validate(sideband: dict, path, limits: Limits | None = None, *, codecs: Collection[str]) -> dict:
    """Check ``sideband`` against the version-1 schema and return it unchanged. codecs: the codec
    names a file may name (the registry, coding.CODECS).

    limits: what the file may ask for (None: those of the innermost ``limits_in_effect``, else
    the defaults). Raises GvbError ``"<path>: sideband: <first problem>"``; unknown extra keys
    are ignored, so files of this version with more optional keys still open.
    """
    try:
        _check(sideband, limits or _LIMITS.get(), codecs)
    except _Bad as bad:
        raise GvbError(f"sideband: {bad}", path) from None
    return sideband
