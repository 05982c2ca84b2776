"""Geometry-video codecs. Each codec is a module with ``CODEC`` metadata and

    encode(frames, size, fps, out_path, options) -> None   # frames: uint16 (size, size, 3) each
    decode(path, size) -> Iterator[np.ndarray]              # yields uint16 (size, size, 3)
"""
from __future__ import annotations

import importlib
from types import ModuleType

from ..errors import GvbError

CODECS = {"ffv1": "geovideo_bridge.coding.ffv1"}


def get_codec(name: str) -> ModuleType:
    """The codec module registered under ``name``; GvbError listing the known names otherwise."""
    if name not in CODECS:
        raise GvbError(f"unknown codec {name!r} (known: {', '.join(sorted(CODECS))})")
    return importlib.import_module(CODECS[name])
