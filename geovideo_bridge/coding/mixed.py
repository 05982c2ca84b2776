"""A mixed file: each temporal segment coded either by the temporal transform (coding/temporal.py)
or as closed GOPs of I/P/B frames with affine prediction (coding/sequence.py), with one frame codec
at one step (a preset's ``[mix]`` table, e.g. wavelet-mix).

Every segment is coded both ways and the cheaper kept. D is the squared error of the encoder's
own reconstruction against the segment's codes (code units^2, summed over the image's samples), R
its bits (the blocks, and for P/B frames their affine maps as the sideband packs them, estimated by
zlib), lambda = ``weight`` x step^2 (the frames path's measured dD/dR, 0.25-0.50 step^2 on crane and
pcow; benchmarks/results-mixed-segments.txt). Rules (``[mix] rule``):

- "matched" (the default): the frames at the step; the transform at ``transform_step`` x step, then
  again where its error would meet the frames' (D ~ step^ALPHA), the try nearer in error kept; then
  the smaller D + lambda R. The per-frame error stays continuous where the mode changes.
- "rd": the transform at ``transform_step`` x step (where its own dD/dR, 5.5-5.8 step^2, meets the
  frames'), the smaller D + lambda R (jumps of 2.8-3.3 dB where the mode changes).
- "bytes": both at the step, the fewer bits (the transform's error is 3.4-10x the frames' there: 8 dB jumps).

The segments are coded on this process and a forked child (forked.fork_map). The sideband's
``temporal.modes`` says which way each segment went (version 4).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import GvbError
from ..forked import fork_map
from . import temporal
from .predict import FrameSpec

RULES = ("matched", "rd", "bytes")
ALPHA = 1.5  # the transform's error grows about as step^ALPHA (crane, pcow: 1.4-1.5)
TRANSFORM, FRAMES = "transform", "frames"


@dataclass(frozen=True)
class MixPlan:
    """How segments are chosen: ``rule`` "matched", "rd" or "bytes" (the module docstring), lambda
    = ``weight`` x step^2, the transform's first try at ``transform_step`` x step."""

    rule: str = "matched"
    weight: float = 0.3
    transform_step: float = 0.25


def mix_plan(table: dict | None) -> MixPlan | None:
    """The MixPlan of a preset's [mix] table; None for none; GvbError for an unknown key or value."""
    if not table:
        return None
    extra = sorted(set(table) - {"rule", "weight", "transform_step"})
    if extra:
        raise GvbError(f"mix option {extra[0]!r} is unknown (known: rule, transform_step, weight)")
    plan = MixPlan(**table)
    if plan.rule not in RULES:
        raise GvbError(f"mix rule {plan.rule!r} is unknown (known: {', '.join(RULES)})")
    for name in ("weight", "transform_step"):
        v = getattr(plan, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1e6:
            raise GvbError(f"mix option {name} = {v!r} must be a number > 0")
    return plan


@dataclass
class MixedCoded(temporal.TemporalCoded):
    """TemporalCoded with every segment's mode ("transform" or "frames"), the frames in coding
    order (FrameSpec, display indices), each predicted frame's quantized maps, and per segment
    (D code units^2, bits) of both ways: {mode: (D, bits)}."""

    modes: list[str] = field(default_factory=list)
    specs: list[FrameSpec] = field(default_factory=list)
    maps: dict[int, list[int]] = field(default_factory=dict)
    costs: list[dict] = field(default_factory=list)


def map_bits(maps: dict[int, list[int]]) -> int:
    """Bits the affine maps of a run of frames take in the sideband, about: zlib of their int32 values."""
    values = [q for m in maps.values() for q in m]
    return 8 * len(zlib.compress(np.asarray(values, "<i4").tobytes(), 9)) if values else 0


def squared_error(codes_of: Callable[[int], np.ndarray], recon: dict[int, np.ndarray]) -> float:
    """Sum over frames {t: (N, N, 3) codes} of the squared difference to codes_of(t)."""
    return float(sum(((image - codes_of(t)) ** 2).sum() for t, image in recon.items()))


def encode(codes_of: Callable[[int], np.ndarray], n_frames: int, size: int, codec, options: dict,
           plan: temporal.TemporalPlan, mix: MixPlan, encode_frames: Callable, lossless: bool = False,
           progress: Callable[[int, int], None] | None = None,
           recon_out: dict[int, np.ndarray] | None = None) -> MixedCoded:
    """Code frames codes_of(t) (N, N, 3), t = 0..T-1, segment by segment, each the cheaper way (see
    the module docstring). encode_frames(codes_of, n_frames, recon_out) -> sequence.Coded codes a
    run of frames as closed GOPs (display indices from 0). recon_out, if given, receives the
    decoder's reconstruction of every frame."""
    if lossless:
        raise GvbError("a mixed file's transform segments are lossy: use a lossless preset such as "
                       "ffv1-lossless for exact coding")
    if codec.quality is None or codec.quality.option != "step":
        raise GvbError(f"a mixed file codes both ways at one quantizer step: {codec.name} has none (use wavelet)")
    starts = temporal.segment_starts(n_frames, size, plan.segment)
    spans = list(zip(starts, starts[1:] + [n_frames]))
    step = float(options.get("step", 16.0))  # the rate search's, or the preset's (the coder's default 16)
    lam = mix.weight * step ** 2
    keep = recon_out is not None

    def segment(span: tuple[int, int]) -> tuple:
        a, b = span
        local = (lambda t: codes_of(a + t))
        ways = (False, True) if plan.align == "auto" else (plan.align,)
        x = temporal.frame_matrix(codes_of, range(a, b))

        def transform(t_step: float) -> tuple:
            """(block, its D, its reconstruction {t: codes}, k) of the segment's transform at t_step."""
            block, seg = temporal.smallest_block(x, codes_of, a, b, size, codec, {**options, "step": t_step}, plan,
                                                 ways)
            recon = dict(seg.frames(range(b - a)))
            return block, squared_error(local, recon), recon, len(seg.bases)

        f_recon: dict[int, np.ndarray] = {}
        frames = encode_frames(local, b - a, f_recon)
        d_frames = squared_error(local, f_recon)
        if mix.rule == "bytes":
            tried = [transform(step)]
        else:  # the transform where its error meets the frames' (D ~ step^ALPHA between two tries)
            tried = [transform(mix.transform_step * step)]
            if mix.rule == "matched" and d_frames > 0 and tried[0][1] > 0:
                ratio = (d_frames / tried[0][1]) ** (1 / ALPHA)
                tried.append(transform(mix.transform_step * step * float(np.clip(ratio, 0.25, 4.0))))
        block, d_t, t_recon, k = min(tried, key=lambda got: abs(np.log(max(got[1], 1e-9) / max(d_frames, 1e-9))))
        cost = {TRANSFORM: (d_t, 8 * len(block)),
                FRAMES: (d_frames, 8 * sum(map(len, frames.track)) + map_bits(frames.maps))}
        score = {m: (bits if mix.rule == "bytes" else d + lam * bits) for m, (d, bits) in cost.items()}
        mode = TRANSFORM if score[TRANSFORM] <= score[FRAMES] else FRAMES
        if mode == TRANSFORM:
            out = (mode, [block] + [b""] * (b - a - 1), [FrameSpec(a + t, "I") for t in range(b - a)], {},
                   k, t_recon)
        else:
            specs = [FrameSpec(a + s.index, s.kind, tuple(a + r for r in s.refs)) for s in frames.specs]
            maps = {a + t: m for t, m in frames.maps.items() if m}
            out = (mode, list(frames.track), specs, maps, 0, f_recon)
        return (*out[:5], {a + t: image for t, image in out[5].items()} if keep else None, cost)

    def moved(count: int) -> None:
        if progress:
            progress(spans[count - 1][1] if count else 0, n_frames)

    coded = MixedCoded(blocks=[], keys=[], starts=starts, components=[],
                       segment=temporal.segment_length(n_frames, size, plan.segment))
    for mode, blocks, specs, maps, k, recon, cost in fork_map(segment, spans, moved):
        coded.modes.append(mode)
        coded.blocks += blocks
        coded.keys += [s.kind == "I" if mode == FRAMES else i == 0 for i, s in enumerate(specs)]
        coded.specs += specs
        coded.maps.update(maps)
        coded.components.append(k)
        coded.costs.append(cost)
        if keep:
            recon_out.update(recon)
    return coded
