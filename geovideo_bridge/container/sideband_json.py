"""The readable sideband (``sideband.to_json``: `gvb frames`' sideband.json) read back into a
checked ``Sideband``, for `gvb mux`.

The dataclasses' type hints say what each value must be: nested parts are objects, tuples come
from JSON lists (``tuple[int, ...]`` any length, ``tuple[float, float, float]`` that many), dicts
stay as JSON gives them. Keys the dataclasses do not name are ignored; then ``sideband.check``
validates the whole (pixels on the border, coding order, ...), as for a sideband being written.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Collection

from ..errors import GvbError
from . import sideband as sb_module
from .sideband import FORMAT_NAME, Limits, Sideband, check


class _Bad(Exception):
    pass


def _value(v: Any, hint: Any, name: str) -> Any:
    """``v`` (parsed JSON) as the type ``hint``; _Bad naming the field path otherwise."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return _instance(hint, v, name)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        return _value(v, next(a for a in args if a is not type(None)), name)
    if origin is tuple:
        if not isinstance(v, list):
            raise _Bad(f"{name} must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(x, args[0], f"{name}[{i}]") for i, x in enumerate(v))
        if len(v) != len(args):
            raise _Bad(f"{name} has {len(v)} entries, needs {len(args)}")
        return tuple(_value(x, a, f"{name}[{i}]") for i, (x, a) in enumerate(zip(v, args)))
    if hint is dict or origin is dict:
        if not isinstance(v, dict):
            raise _Bad(f"{name} must be an object")
        return v
    if hint is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Bad(f"{name} = {v!r} must be a number")
        return float(v)
    if hint in (int, str, bool) and (type(v) is not hint):
        raise _Bad(f"{name} = {str(v)[:40]!r} must be {'an integer' if hint is int else 'a ' + hint.__name__}")
    return v


def _instance(cls, obj: Any, where: str):
    if not isinstance(obj, dict):
        raise _Bad(f"{where or 'the sideband'} must be an object")
    hints = typing.get_type_hints(cls, vars(sb_module))
    values = {}
    for f in dataclasses.fields(cls):
        if not f.init or (cls is Sideband and f.name == "version"):
            continue
        name = f"{where}.{f.name}" if where else f.name
        if f.name not in obj:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise _Bad(f"{name} is missing")
            continue
        values[f.name] = _value(obj[f.name], hints[f.name], name)
    return cls(**values)


def from_json(obj: dict | bytes, path, codecs: Collection[str], limits: Limits | None = None) -> Sideband:
    """The checked Sideband of a readable sideband (``to_json``'s object, or its JSON text);
    GvbError ``"<path>: sideband: ..."`` for anything that is not one."""
    if isinstance(obj, (bytes, bytearray)):
        obj = sb_module.parse_header(bytes(obj), path)
    try:
        if not isinstance(obj, dict) or obj.get("format") != FORMAT_NAME:
            raise _Bad(f"not a geovideo-bridge sideband (format must be {FORMAT_NAME!r})")
        sb = _instance(Sideband, obj, "")
    except _Bad as bad:
        raise GvbError(f"sideband: {bad}", path) from None
    except (TypeError, ValueError) as err:   # a dataclass refusing a value
        raise GvbError(f"sideband: {str(err).splitlines()[0]}", path) from None
    return check(sb, path, codecs, limits)


def read_json_file(path, codecs: Collection[str], limits: Limits | None = None) -> tuple[Sideband, dict]:
    """(the checked Sideband, the whole JSON object with any extra keys) of a sideband.json file."""
    try:
        data = open(path, "rb").read()
    except OSError as err:
        raise GvbError(f"cannot read ({err.strerror})", path) from None
    obj = sb_module.parse_header(data, path)
    return from_json(obj, path, codecs, limits), obj

