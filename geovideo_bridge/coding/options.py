"""Checking a codec's options table (from a preset or the command line): one-line GvbErrors."""
from __future__ import annotations

import math
import numbers

import numpy as np

from ..errors import GvbError


def check_bool(name: str, value, path) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise GvbError(f"option {name} = {value!r} must be true or false", path)
    return bool(value)


def check_int(name: str, value, lo: int, hi: int | None, path) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise GvbError(f"option {name} = {value!r} must be an integer", path)
    if value < lo or (hi is not None and value > hi):
        span = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise GvbError(f"option {name} = {value!r} is out of range ({span})", path)
    return int(value)


def check_number(name: str, value, lo: float, hi: float, path) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
            or not math.isfinite(value):
        raise GvbError(f"option {name} = {value!r} must be a number", path)
    if not lo <= value <= hi:
        raise GvbError(f"option {name} = {value!r} is out of range ({lo}..{hi})", path)
    return float(value)


def check_rounded(name: str, value, lo: int, hi: int, path) -> int:
    """An integer option that may come as a real number (a rate search bisects in floats):
    rounded to the nearest integer, then range-checked."""
    value = check_number(name, value, lo, hi, path)
    return int(math.floor(value + 0.5))


def merge_options(codec: str, defaults: dict, options: dict | None, path) -> dict:
    """``defaults`` updated with ``options``; GvbError for a name not in ``defaults``."""
    if options is not None and not isinstance(options, dict):
        raise GvbError(f"{codec} options must be a table, not {type(options).__name__}", path)
    opts = dict(defaults)
    for key, value in (options or {}).items():
        if key not in defaults:
            raise GvbError(f"unknown {codec} option {key!r} (known: {', '.join(defaults)})", path)
        opts[key] = value
    return opts


def crf_options(codec: str, defaults: dict, options: dict | None, path, all_intra_lossless: bool) -> dict:
    """The options of a libaom/libvpx-style encoder: ``lossless``, ``crf`` (0..63, rounded; none
    when lossless), ``cpu-used`` (0..8), ``keyint`` (>= 1 or None: the encoder's own). With
    all_intra_lossless, lossless also means keyint 1 (a larger keyint is refused)."""
    explicit = set(options or {})
    opts = merge_options(codec, defaults, options, path)
    opts["lossless"] = check_bool("lossless", opts["lossless"], path)
    opts["cpu-used"] = check_int("cpu-used", opts["cpu-used"], 0, 8, path)
    if opts["lossless"]:
        if "crf" in explicit:
            raise GvbError("option crf cannot be used with lossless", path)
        if all_intra_lossless:
            if opts["keyint"] not in (None, 1):
                raise GvbError(f"lossless {codec} is all-intra: keyint must be 1 (or left out)", path)
            opts["keyint"] = 1
        opts["crf"] = None
    else:
        opts["crf"] = check_rounded("crf", opts["crf"], 0, 63, path)
    if opts["keyint"] is not None:
        opts["keyint"] = check_int("keyint", opts["keyint"], 1, None, path)
    return opts
