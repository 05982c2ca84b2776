"""Frames that arrive one at a time: what a long unpack hands to the writers instead of a (T, N, 3) array.

Frame-by-frame writers (OBJ and PLY sequences, PC2) index it in order, so memory stays at one
frame whatever the length; writers that need every frame at once (npz, GLB, USD) turn it into an
array with np.asarray.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterator

if TYPE_CHECKING:
    import numpy as np


class FrameStream:
    """T frames of (N, 3) positions, read in order: frames[t] for t = 0, 1, ... (frame 0 and the
    latest frame may be read again). shape and ndim describe it like the (T, N, 3) array it stands for."""

    ndim = 3

    def __init__(self, frames: Iterator[np.ndarray], n_frames: int, n_vertices: int):
        self._frames = iter(frames)
        self.shape = (int(n_frames), int(n_vertices), 3)
        self._first = self._last = None
        self._at = -1

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, t: int) -> np.ndarray:
        if t == 0 and self._first is not None:
            return self._first
        if t == self._at:
            return self._last
        if t != self._at + 1 or not 0 <= t < self.shape[0]:
            raise IndexError(f"frame {t} requested after frame {self._at}: a FrameStream is read in order")
        import numpy as np

        frame = np.asarray(next(self._frames))
        if frame.shape != self.shape[1:]:
            raise ValueError(f"frame {t} has shape {frame.shape}, expected {self.shape[1:]}")
        self._at, self._last = t, frame
        if t == 0:
            self._first = frame
        return frame

    def __iter__(self) -> Iterator[np.ndarray]:
        for t in range(self.shape[0]):
            yield self[t]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        import numpy as np

        out = np.stack(list(self))
        return out if dtype is None else out.astype(dtype)
