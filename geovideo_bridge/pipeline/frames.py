"""Frame selection: which display frames to decode, and at what rate."""

from __future__ import annotations

import numpy as np

from ..container.sideband import Sideband
from ..errors import GvbError


def parse_frames(spec, n_frames: int, path=None) -> list[int]:
    """Display indices from "A:B[:STEP]" (Python slice rules, B exclusive, parts optional), a single
    "K", a slice, an iterable of ints, or None (all frames). GvbError for what selects nothing."""
    if spec is None:
        return list(range(n_frames))
    if isinstance(spec, str):
        try:
            parts = [int(x) if x.strip() else None for x in spec.split(":")]
        except ValueError:
            raise GvbError(f"--frames {spec!r}: expected A:B[:STEP] with whole numbers", path) from None
        if len(parts) == 1:
            parts = [parts[0], None if parts[0] is None or parts[0] == -1 else parts[0] + 1]
        if len(parts) > 3 or (len(parts) == 3 and parts[2] is not None and parts[2] <= 0):
            raise GvbError(f"--frames {spec!r}: expected A:B[:STEP] with STEP > 0", path)
        for k in parts[:2]:
            if k is not None and not -n_frames <= k <= n_frames:
                raise GvbError(f"frame {k} is out of range (the file has frames 0..{n_frames - 1})", path)
        spec = slice(*parts)
    # decoded frames come out in display order, each once
    frames = sorted(set(range(n_frames)[spec] if isinstance(spec, slice) else (int(t) for t in spec)))
    if not frames:
        raise GvbError(f"the frame selection is empty (the file has frames 0..{n_frames - 1})", path)
    bad = [t for t in frames if not 0 <= t < n_frames]
    if bad:
        raise GvbError(f"frame {bad[0]} is out of range (the file has frames 0..{n_frames - 1})", path)
    return frames


def non_b_frames(sideband: Sideband) -> list[int]:
    """The I and P frames: decoding only them gives a lower frame rate (half with one B between anchors)."""
    return [t for t, kind in enumerate(sideband.frame_types) if kind != "B"]


def selected_rate(frames: list[int], fps: float) -> float:
    """The frame rate of sorted display indices: fps / STEP for every STEP-th frame, else fps."""
    steps = set(np.diff(frames).tolist())
    return fps / (steps.pop() if len(steps) == 1 else 1)


def select_frames(sideband: Sideband, frames=None, skip_b: bool = False, path=None) -> tuple[list[int], float]:
    """(display indices to decode, their frame rate) for a frame selection and/or --skip-b."""
    wanted = parse_frames(frames, sideband.frames, path)
    fps = selected_rate(wanted, sideband.fps)
    if skip_b:
        keep = set(non_b_frames(sideband))
        kept = [t for t in wanted if t in keep]
        if not kept:
            raise GvbError("the selected frames are all B-frames", path)
        fps *= len(kept) / len(wanted)
        wanted = kept
    return wanted, fps
