"""The rate search: the codec's quality knob bisected until the whole file is the target size."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..coding import get_codec
from ..coding.codec import Quality
from ..coding.sequence import Plan
from ..errors import GvbError


def quality_knob(codec_name: str) -> Quality:
    """The codec option that trades bytes for error."""
    knob = get_codec(codec_name).quality
    if knob is None:
        raise GvbError(f"codec {codec_name} has no quality setting to reach a target rate (it is lossless)")
    return knob


def search_rate(write, plan: Plan, knob: Quality, target_bytes: float, settings: dict, say) -> Plan:
    """The plan whose quality knob makes the file closest to target_bytes (bisection, log scale if asked).

    Bytes fall monotonically as the knob moves away from its "better" end; stops within 2%.
    """
    lo, hi = float(knob.low), float(knob.high)
    log = knob.log
    f = (lambda x: np.log(x)) if log else (lambda x: x)
    g = (lambda y: float(np.exp(y))) if log else (lambda y: float(y))
    a, b = f(lo), f(hi)  # a gives more bytes when better == "low"
    if knob.better == "high":
        a, b = b, a
    best = None
    for _ in range(16):
        q = g((a + b) / 2)
        trial = replace(plan, options={**plan.options, knob.option: q})
        nbytes, _, _ = write(trial)
        say(f"rate search: {knob.option} = {q:.4g} gives {nbytes} bytes (target {target_bytes:.0f})")
        if best is None or abs(nbytes - target_bytes) < abs(best[0] - target_bytes):
            best = (nbytes, trial)
        if abs(nbytes - target_bytes) <= 0.02 * target_bytes:
            break
        if nbytes > target_bytes:
            a = f(q)
        else:
            b = f(q)
    if abs(best[0] - target_bytes) > 0.05 * target_bytes:
        say(f"rate search: the closest this codec gets is {best[0]} bytes, "
            f"{100 * (best[0] / target_bytes - 1):+.0f}% off the target")
    return best[1]
