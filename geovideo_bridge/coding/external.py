"""A video track coded outside gvb (`gvb mux`): any codec ffmpeg decodes, read at its own depth.

gvb never encodes it; it only reads it. What the track holds comes from the file's sideband (codec
options written by `gvb mux`): ``pix_fmt``, the track's pixel format, and ``codec_id``, its
Matroska CodecID. The samples are read without colour conversion, as the planes of a planar
4:4:4 format of the same depth (RGB formats as GBR planes: packed RGB is only rearranged, which is
exact), and mapped to 16-bit code units as the 12-bit codecs do (coding/depth.py)::

    code16 = round(sample * 65535 / (2^depth - 1))

X, Y, Z are R, G, B of an RGB format and the three planes, in order, of a YUV one.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..errors import GvbError
from .codec import StreamCodec
from .depth import from_bits, to_bits


@dataclass(frozen=True)
class Source:
    """How a track's pixel format is read: ``read`` the planar little-endian format ffmpeg gives
    (exactly, no colour conversion), ``depth`` bits a sample, ``order`` the read planes that are
    X, Y, Z."""

    read: str
    depth: int
    order: tuple[int, int, int]


_YUV, _GBR = (0, 1, 2), (2, 0, 1)   # gbrp planes are G, B, R
SOURCES = {
    **{f"yuv444p{d}{e}": Source(f"yuv444p{d}le", d, _YUV) for d in (10, 12, 16) for e in ("le", "be")},
    **{f"gbrp{d}{e}": Source(f"gbrp{d}le", d, _GBR) for d in (10, 12, 16) for e in ("le", "be")},
    **{f"{rgb}{e}": Source("gbrp16le", 16, _GBR) for rgb in ("rgb48", "bgr48") for e in ("le", "be")},
}


def source_of(pix_fmt: str | None, path=None) -> Source:
    """How a track of ``pix_fmt`` is read; GvbError for a format that is not 4:4:4 / RGB at 10, 12
    or 16 bits."""
    if pix_fmt not in SOURCES:
        raise GvbError(f"the video is {pix_fmt}: gvb reads 4:4:4 or RGB samples of 10, 12 or 16 bits "
                       f"({', '.join(sorted(SOURCES))})", path)
    return SOURCES[pix_fmt]


class External(StreamCodec):
    """A track coded elsewhere; ``for_file`` binds it to one file's track (its pixel format and CodecID)."""

    name = "external"
    codec_id = ""          # bound per file
    pix_fmt = "gbrp16le"   # bound per file: what the track is read as
    lossless = False

    def __init__(self, source: Source | None = None, codec_id: str = ""):
        self.source = source or SOURCES["gbrp16le"]
        self.codec_id, self.pix_fmt, self.depth = codec_id, self.source.read, self.source.depth

    def for_file(self, options: dict, path=None) -> "External":
        """This codec reading a track of ``options["pix_fmt"]`` with CodecID ``options["codec_id"]``."""
        pix_fmt, codec_id = options.get("pix_fmt"), options.get("codec_id")
        if not isinstance(codec_id, str) or not codec_id:
            raise GvbError("sideband: codec.options.codec_id must name the track's CodecID", path)
        return External(source_of(pix_fmt, path), codec_id)

    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path, options: dict | None) -> None:
        raise GvbError("the external codec only reads tracks coded elsewhere (see gvb frames, gvb mux)", out_path)

    def from_samples(self, samples: np.ndarray, size: int | None = None) -> np.ndarray:
        planes = samples[..., list(self.source.order)]
        return planes if self.depth == 16 else from_bits(planes, self.depth)

    def round_to_depth(self, codes: np.ndarray) -> np.ndarray:
        return from_bits(to_bits(codes, self.depth), self.depth).astype(codes.dtype)


CODEC = External()
