"""Geometry-video codecs, one module each, behind two small interfaces (adding a codec is a module).

Stream codecs (CODEC["kind"] == "stream": ffv1, x265, av1), coded by ffmpeg as a video track:
    encode(frames, size, fps, out_path, options) -> None   # frames: uint16 (size, size, 3) each
    decode(path, size) -> Iterator[np.ndarray]              # yields uint16 (size, size, 3)
Frame codecs (CODEC["kind"] == "frame": wavelet, j2k, exr), one block per frame in a block track:
    encode_frame(image, options) -> bytes                   # image (size, size, 3), CODEC["input"] type
    decode_frame(data, size, path=None) -> np.ndarray       # GvbError for a damaged block
Lossy codecs name their quality knob in QUALITY = {option, low, high, better, log}; codecs with
fewer bits than the samples expose round_to_depth(codes).
"""
from __future__ import annotations

import importlib
from types import ModuleType

from ..errors import GvbError

CODECS = {name: f"geovideo_bridge.coding.{name}" for name in ("ffv1", "x265", "av1", "j2k", "exr", "wavelet")}


def get_codec(name: str) -> ModuleType:
    """The codec module registered under ``name``; GvbError listing the known names otherwise."""
    if name not in CODECS:
        raise GvbError(f"unknown codec {name!r} (known: {', '.join(sorted(CODECS))})")
    return importlib.import_module(CODECS[name])
