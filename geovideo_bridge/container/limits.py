"""What a file may ask the decoder to allocate (``Limits``), and the limits in effect for reading
(a context variable): apart from the sideband's parser, so that gvb's command line can read its
defaults without importing numpy."""

from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Iterator

from ..errors import GvbError


@dataclass(frozen=True)
class Limits:
    """The most a file may ask the decoder to allocate: image side N (N x N x 3 samples a frame)
    and frame count."""

    max_image_size: int = 2049
    max_frames: int = 1_000_000

    def __post_init__(self):
        for name in ("max_image_size", "max_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise GvbError(f"limit {name} = {v!r} must be a whole number >= 1")


_LIMITS: ContextVar[Limits] = ContextVar("gvb_sideband_limits", default=Limits())


@contextmanager
def limits_in_effect(limits: Limits | None) -> Iterator[None]:
    """Within the block, reading without explicit limits uses ``limits`` (None: the defaults)."""
    token = _LIMITS.set(limits or Limits())
    try:
        yield
    finally:
        _LIMITS.reset(token)


def current_limits() -> Limits:
    """The limits of the innermost ``limits_in_effect`` (the defaults outside any)."""
    return _LIMITS.get()
