"""16-bit code units to a 12-bit codec's samples and back (x265 and AV1 code 12 bits at most).

Rescaling, not a bare shift::

    code12 = round(code16 * 4095 / 65535)      (to_12bit)
    code16 = round(code12 * 65535 / 4095)      (from_12bit)

The round trip has a maximum error of 8 code units (half a 12-bit step), a mean error of 0 and an
RMS error of 4.64, and keeps 0 and 65535 exact. (A plain ``(c + 8) >> 4`` then ``<< 4`` has the
same RMS error but is biased by +0.5 and is off by up to 15 at the top, where 65528..65535 all
clip to 4095 -> 65520; ``c >> 4`` then ``(c << 4) + 8`` loses both end points.) Codes quantized
at 12 bits survive exactly when passed up as ``from_12bit(codes12)``: ``to_12bit(from_12bit(c))
== c`` for every c in 0..4095.
"""
from __future__ import annotations

import numpy as np

from .codec import StreamCodec

BITS = 12
PIX_FMT = "yuv444p12le"   # planar 4:4:4, 12 bits in 2 bytes a sample
_MAX16 = 65535
_MAX12 = (1 << BITS) - 1


def to_12bit(codes16: np.ndarray) -> np.ndarray:
    """16-bit code units (any unsigned integer array) -> 12-bit codes round(c * 4095 / 65535), uint16."""
    c = np.asarray(codes16).astype(np.uint32)
    return ((c * _MAX12 + _MAX16 // 2) // _MAX16).astype(np.uint16)


def from_12bit(codes12: np.ndarray) -> np.ndarray:
    """12-bit codes -> 16-bit code units round(c * 65535 / 4095), uint16 (values > 4095 clip)."""
    c = np.minimum(np.asarray(codes12).astype(np.uint32, order="C"), _MAX12)
    return ((c * _MAX16 + _MAX12 // 2) // _MAX12).astype(np.uint16)


def round_to_depth(codes16: np.ndarray) -> np.ndarray:
    """What a lossless 12-bit encode gives back for 16-bit codes: from_12bit(to_12bit(codes)),
    in the dtype of ``codes16``."""
    return from_12bit(to_12bit(codes16)).astype(codes16.dtype)


class TwelveBitCodec(StreamCodec):
    """A 12-bit 4:4:4 stream codec (x265, AV1): 16-bit codes are rescaled to 12 bits and back."""

    pix_fmt = PIX_FMT
    depth = BITS
    lossless = True

    def from_samples(self, samples: np.ndarray) -> np.ndarray:
        return from_12bit(samples)

    def round_to_depth(self, codes: np.ndarray) -> np.ndarray:
        return round_to_depth(codes)
