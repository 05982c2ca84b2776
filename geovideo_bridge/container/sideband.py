"""Schema of the JSON sideband (format version 1) and its validation.

``validate`` walks only the parsed JSON: it runs before any image or mesh array is allocated, so a
hostile or damaged file cannot make gvb allocate frames x size x size memory it should not.
"""
from __future__ import annotations

import math

from ..errors import GvbError

FORMAT_NAME = "geovideo-bridge"
FORMAT_VERSION = 1
FRAME_TYPES = ("I", "P", "B")  # "P" and "B" join when an inter-frame codec does
MAX_SIZE, MAX_FRAMES, MAX_BITS = 8193, 1_000_000, 16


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


def _int(v, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Bad(f"{name} = {v!r} must be an integer")
    if v < lo or (hi is not None and v > hi):
        raise _Bad(f"{name} = {v} must be in [{lo}, {hi}]" if hi is not None else f"{name} = {v} must be >= {lo}")
    return v


def _float(v, name: str) -> float:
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


def _pixels(v, name: str, size: int, min_len: int) -> None:
    n = size * size
    for i, p in enumerate(_list(v, name, min_len)):
        if isinstance(p, bool) or not isinstance(p, int):
            raise _Bad(f"{name}[{i}] = {p!r} must be an integer pixel index")
        if not 0 <= p < n:
            raise _Bad(f"{name}[{i}] = {p} is outside the {size}x{size} image")


def _check(s: dict) -> None:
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
    if not isinstance(_get(codec, "lossless", "codec"), bool):
        raise _Bad(f"codec.lossless = {codec['lossless']!r} must be true or false")

    image = _obj(s, "image")
    size = _int(_get(image, "size", "image"), "image.size", 3, MAX_SIZE)
    if (size - 1) & (size - 2):
        raise _Bad(f"image.size = {size} must be 2^k+1 (3, 5, 9, ..., {MAX_SIZE})")
    _int(_get(image, "padding", "image"), "image.padding", 0, (size - 1) // 2)

    q = _obj(s, "quantization")
    _int(_get(q, "bits", "quantization"), "quantization.bits", 1, MAX_BITS)
    lo, hi = (_list(_get(q, k, "quantization"), f"quantization.{k}") for k in ("bbox_min", "bbox_max"))
    for k, v in (("bbox_min", lo), ("bbox_max", hi)):
        if len(v) != 3:
            raise _Bad(f"quantization.{k} has {len(v)} entries, needs 3")
        for i, x in enumerate(v):
            _float(x, f"quantization.{k}[{i}]")
    for i in range(3):
        if lo[i] > hi[i]:
            raise _Bad(f"quantization.bbox_min[{i}] = {lo[i]} > bbox_max[{i}] = {hi[i]}")

    if _float(_get(s, "fps", ""), "fps") <= 0:
        raise _Bad(f"fps = {s['fps']} must be > 0")
    frames = _int(_get(s, "frames", ""), "frames", 1, MAX_FRAMES)
    types = _list(_get(s, "frame_types", ""), "frame_types")
    if len(types) != frames:
        raise _Bad(f"frame_types has {len(types)} entries, frames = {frames}")
    for i, t in enumerate(types):
        if t not in FRAME_TYPES:
            raise _Bad(f"frame_types[{i}] = {t!r} is not one of {', '.join(FRAME_TYPES)}")

    mesh = _obj(s, "mesh")
    vertices = _int(_get(mesh, "vertices", "mesh"), "mesh.vertices", 1)
    _int(_get(mesh, "faces", "mesh"), "mesh.faces", 1)

    groups = _list(_get(_obj(s, "seams"), "groups", "seams"), "seams.groups")
    for g, group in enumerate(groups):
        name = f"seams.groups[{g}]"
        _pixels(group, name, size, 2)
        if len(set(group)) != len(group):
            raise _Bad(f"{name} repeats a pixel")

    for c, node in enumerate(_list(_get(s, "cut_nodes", ""), "cut_nodes")):
        name = f"cut_nodes[{c}]"
        if not isinstance(node, dict):
            raise _Bad(f"{name} must be an object")
        _int(_get(node, "vertex", name), f"{name}.vertex", 0, vertices - 1)
        _pixels(_get(node, "pixels", name), f"{name}.pixels", size, 1)

    if "chart" in s and not isinstance(s["chart"], dict):
        raise _Bad("chart must be an object")
    _check_coding(_obj(s, "coding"), types)


def _check_coding(c: dict, types: list) -> None:
    """Coding order, references and affine maps: every index in range, references decoded first."""
    n = len(types)
    order = _list(_get(c, "order", "coding"), "coding.order")
    if len(order) != n or sorted(x if isinstance(x, int) and not isinstance(x, bool) else -1 for x in order) != list(range(n)):
        raise _Bad(f"coding.order must list each of the {n} frames once")
    bits = _int(_get(c, "affine_bits", "coding"), "coding.affine_bits", 2, 30)
    if _float(_get(c, "affine_bound", "coding"), "coding.affine_bound") <= 0:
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


def validate(sideband: dict, path) -> dict:
    """Check ``sideband`` against the version-1 schema and return it unchanged.

    Raises GvbError ``"<path>: sideband: <first problem>"``; unknown extra keys are ignored.
    """
    try:
        _check(sideband)
    except _Bad as bad:
        raise GvbError(f"sideband: {bad}", path) from None
    return sideband
