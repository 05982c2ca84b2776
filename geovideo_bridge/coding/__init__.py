"""Geometry-video codecs, one module each, each one instance (``CODEC``) of one of the two
interfaces in coding/codec.py: ``FrameCodec`` (wavelet, j2k, exr: one block per image) or
``StreamCodec`` (ffv1, x265, av1, vp9, svtav1, vvc: ffmpeg codes the sequence; external: a track coded
elsewhere, only read). Adding a codec is a module and a
name here.
"""
from __future__ import annotations

import importlib

from ..errors import GvbError
from .codec import Codec

CODECS = ("ffv1", "x265", "av1", "vp9", "svtav1", "vvc", "j2k", "exr", "wavelet", "external")


def get_codec(name: str) -> Codec:
    """The codec registered under ``name``; GvbError listing the known names otherwise."""
    if name not in CODECS:
        raise GvbError(f"unknown codec {name!r} (known: {', '.join(sorted(CODECS))})")
    return importlib.import_module(f"{__name__}.{name}").CODEC


def codec_of(part, path=None) -> Codec:
    """The codec that reads a file, from its sideband's codec part (name, options)."""
    return get_codec(part.name).for_file(part.options, path)
