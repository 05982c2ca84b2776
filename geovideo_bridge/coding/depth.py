"""16-bit code units to a codec's 12- or 10-bit samples and back (x265, AV1 and VP9 code 12 bits
at most; SVT-AV1 and VVenC 10).

Rescaling, not a bare shift (b = 12 or 10, M = 2^b - 1)::

    code_b = round(code16 * M / 65535)      (to_bits; to_12bit, to_10bit)
    code16 = round(code_b * 65535 / M)      (from_bits; from_12bit, from_10bit)

The round trip has a maximum error of 8 code units (half a 12-bit step), a mean error of 0 and an
RMS error of 4.64, and keeps 0 and 65535 exact. (A plain ``(c + 8) >> 4`` then ``<< 4`` has the
same RMS error but is biased by +0.5 and is off by up to 15 at the top, where 65528..65535 all
clip to 4095 -> 65520; ``c >> 4`` then ``(c << 4) + 8`` loses both end points.) Codes quantized
at 12 bits survive exactly when passed up as ``from_12bit(codes12)``: ``to_12bit(from_12bit(c))
== c`` for every c in 0..4095. At 10 bits the same holds with a maximum error of 32 code units
(half a 10-bit step) and ``to_10bit(from_10bit(c)) == c`` for every c in 0..1023.
"""
from __future__ import annotations

import numpy as np

from .codec import StreamCodec

BITS = 12
PIX_FMT = "yuv444p12le"   # planar 4:4:4, 12 bits in 2 bytes a sample
_MAX16 = 65535


def to_bits(codes16: np.ndarray, bits: int) -> np.ndarray:
    """16-bit code units (any unsigned integer array) -> b-bit codes round(c * M / 65535), uint16."""
    top = (1 << bits) - 1
    c = np.asarray(codes16).astype(np.uint32)
    return ((c * top + _MAX16 // 2) // _MAX16).astype(np.uint16)


def from_bits(codes: np.ndarray, bits: int) -> np.ndarray:
    """b-bit codes -> 16-bit code units round(c * 65535 / M), uint16 (values > M clip)."""
    top = (1 << bits) - 1
    c = np.minimum(np.asarray(codes).astype(np.uint32, order="C"), top)
    return ((c * _MAX16 + top // 2) // top).astype(np.uint16)


def to_12bit(codes16: np.ndarray) -> np.ndarray:
    """16-bit code units -> 12-bit codes round(c * 4095 / 65535), uint16."""
    return to_bits(codes16, 12)


def from_12bit(codes12: np.ndarray) -> np.ndarray:
    """12-bit codes -> 16-bit code units round(c * 65535 / 4095), uint16 (values > 4095 clip)."""
    return from_bits(codes12, 12)


def to_10bit(codes16: np.ndarray) -> np.ndarray:
    """16-bit code units -> 10-bit codes round(c * 1023 / 65535), uint16."""
    return to_bits(codes16, 10)


def from_10bit(codes10: np.ndarray) -> np.ndarray:
    """10-bit codes -> 16-bit code units round(c * 65535 / 1023), uint16 (values > 1023 clip)."""
    return from_bits(codes10, 10)


def round_to_depth(codes16: np.ndarray, bits: int = BITS) -> np.ndarray:
    """What a lossless b-bit encode gives back for 16-bit codes: from_bits(to_bits(codes)), in the
    dtype of ``codes16``."""
    return from_bits(to_bits(codes16, bits), bits).astype(codes16.dtype)


class TwelveBitCodec(StreamCodec):
    """A 12-bit 4:4:4 stream codec (x265, AV1): 16-bit codes are rescaled to 12 bits and back."""

    pix_fmt = PIX_FMT
    depth = BITS
    lossless = True

    def from_samples(self, samples: np.ndarray, size: int | None = None) -> np.ndarray:
        return from_12bit(samples)

    def sample_codes(self) -> np.ndarray:
        return from_12bit(np.arange(1 << 16, dtype=np.uint16))

    def round_to_depth(self, codes: np.ndarray) -> np.ndarray:
        return round_to_depth(codes)
