"""The two codec interfaces: a frame codec codes one image at a time into a block, a stream codec
codes a whole sequence into a video track that ffmpeg decodes.

Images are in 16-bit code units (quantized coordinates, 0..65535; residuals of predicted frames
signed) as float64 (N, N, 3) on the frame codec side and uint16 (N, N, 3) on the stream codec side.
Each codec owns its rules (an offset for unsigned residuals, its bit depth, a scale), so the
sequence coder and the pipeline never ask which codec they hold.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

# residuals stored as unsigned 16-bit samples carry +32768 (a stream track, JPEG 2000 blocks)
RESIDUAL_OFFSET = 32768


@dataclass(frozen=True)
class Quality:
    """The option that trades bytes for error, for a rate search: ``option`` goes from ``low`` to
    ``high``; ``better`` names the end that gives more bytes ("low" or "high"); ``log``: bisect
    log(value); ``integer``: the codec rounds a real value to the nearest integer; ``slope``: a
    first guess of d log(bytes) / d knob (per unit of log(value) for a log knob), which aims the
    search's second probe (None: the middle of the bracket)."""

    option: str
    low: float
    high: float
    better: str
    log: bool = False
    integer: bool = False
    slope: float | None = None


class Codec(ABC):
    """What both kinds share. ``codec_id``: the Matroska CodecID of its track; ``lossless``: it can
    be exact (up to ``depth``); ``quality``: its rate knob (None: the size follows from its
    options); ``depth``: bits per sample it keeps of the 16-bit code units; ``pix_fmt``: the
    ffmpeg pixel format of a stream codec's samples (None for a frame codec)."""

    name: str
    codec_id: str
    lossless: bool
    quality: Quality | None = None
    depth: int = 16
    pix_fmt: str | None = None

    def round_to_depth(self, codes: np.ndarray) -> np.ndarray:
        """What a lossless encode gives back for 16-bit codes (the codes themselves at 16 bits)."""
        return codes

    def picture(self, size: int) -> tuple[int, int]:
        """(width, height) of the track's pictures for size x size images (size x size unless a
        stream codec lays the channels out in its own picture, coding/tiled.py)."""
        return size, size

    def for_file(self, options: dict, path=None) -> "Codec":
        """The codec that reads a file whose sideband gives these codec options (itself, but for a
        codec that is bound to each file's track: coding/external.py)."""
        return self


class FrameCodec(Codec):
    """One self-contained block per image, in a block track."""

    @abstractmethod
    def encode(self, payload: np.ndarray, is_residual: bool, options: dict,
               reconstruct: bool = True) -> tuple[bytes, np.ndarray | None]:
        """(block, reconstruction) for a float64 (N, N, 3) payload in code units (signed when
        is_residual); the reconstruction is exactly what ``decode`` gives for the block (None
        when not reconstruct: no frame refers to this one)."""

    @abstractmethod
    def decode(self, data: bytes, size: int, is_residual: bool, path=None) -> np.ndarray:
        """The float64 (size, size, 3) payload of a block, in code units; GvbError (naming path)
        for a damaged one."""

    def decode_level(self, data: bytes, size: int, is_residual: bool, level: int, path=None) -> np.ndarray:
        """The payload (n, n, 3) at level of detail L, n = (size - 1) / 2^L + 1: every 2^L-th row
        and column of decode's (a codec that can stop before its finest bands gives its own
        approximation of them)."""
        step = 1 << level
        return self.decode(data, size, is_residual, path)[::step, ::step]

    def decode_into(self, data: bytes, size: int, is_residual: bool, level: int, out: np.ndarray, path=None) -> None:
        """decode_level's payload written into out, channel planes (3, n, n), float64 (float32:
        the payload rounded once, as the temporal transform keeps its bases) (a codec that can
        synthesize into them needs no copy)."""
        payload = self.decode(data, size, is_residual, path) if level == 0 else \
            self.decode_level(data, size, is_residual, level, path)
        np.copyto(out, payload.transpose(2, 0, 1))

    def decode_stack_into(self, blocks: list[bytes], size: int, residuals: list[bool], level: int, out: np.ndarray,
                          path=None) -> None:
        """decode_into of each block into out[b], out (B, 3, n, n) float64 (a codec may decode
        them together: the same values)."""
        for data, is_residual, planes in zip(blocks, residuals, out):
            self.decode_into(data, size, is_residual, level, planes, path)


class StreamCodec(Codec):
    """A whole sequence coded by ffmpeg into a video track of ``pix_fmt`` samples at ``depth``
    bits: planar 4:4:4, plane k = channel k, or (a 4:2:0 ``pix_fmt``) the three channels tiled in
    the luma plane of a ``picture(size)`` picture (coding/tiled.py)."""

    pix_fmt: str

    @abstractmethod
    def encode(self, frames: Iterable[np.ndarray], size: int, fps: float, out_path, options: dict | None) -> None:
        """Code ``frames`` (uint16 (size, size, 3) code units, streamed) into a video-only
        Matroska file at ``out_path`` (atomically)."""

    def from_samples(self, samples: np.ndarray, size: int | None = None) -> np.ndarray:
        """uint16 (N, N, 3) code units of decoded uint16 samples at the codec's depth: (N, N, 3)
        planes, or a tiled picture's luma plane (``VideoTrack.samples``); size: N, which a tiled
        layout needs (None: the picture's own tile side)."""
        return samples

    def sample_codes(self) -> np.ndarray | None:
        """uint16 (65536,): the code unit each sample value stands for, when from_samples maps
        planar 4:4:4 samples one by one (a table lookup then decodes them: gim/lookup.py); None
        for a codec whose samples need more (a tiled picture, reordered planes)."""
        return None
