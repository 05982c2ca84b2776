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


def next_probe(a: float, b: float, tried: list[tuple[float, float]], log_target: float) -> float:
    """The next knob value (in search units) inside the bracket (a, b): where the line through the
    two tried points nearest the target, log bytes against the knob, meets log_target (file size
    follows a power law of a quantizer step, near enough), kept at least a tenth of the bracket
    from its ends; the middle while fewer than two points are known. tried: (knob, log bytes)."""
    if len(tried) < 2:
        return (a + b) / 2
    (x0, y0), (x1, y1) = sorted(tried, key=lambda p: abs(p[1] - log_target))[:2]
    if y0 == y1 or x0 == x1:
        return (a + b) / 2
    x = x0 + (log_target - y0) * (x1 - x0) / (y1 - y0)
    lo, hi = min(a, b), max(a, b)
    margin = 0.1 * (hi - lo)
    return float(np.clip(x, lo + margin, hi - margin))


def search_rate(write, plan: Plan, knob: Quality, target_bytes: float, settings: dict, say) -> Plan:
    """The plan whose quality knob makes the file closest to target_bytes; stops within 2%.

    Bytes fall monotonically as the knob moves away from its "better" end, so the knob is kept in
    a bracket that shrinks with every pass (in log scale if the knob says so); each probe is
    interpolated from the passes so far (next_probe), which takes a few passes where halving the
    bracket took up to 16.
    """
    lo, hi = float(knob.low), float(knob.high)
    log = knob.log
    f = (lambda x: np.log(x)) if log else (lambda x: x)
    g = (lambda y: float(np.exp(y))) if log else (lambda y: float(y))
    a, b = f(lo), f(hi)  # a gives more bytes when better == "low"
    if knob.better == "high":
        a, b = b, a
    best, tried, seen = None, [], set()
    for _ in range(16):
        q = g(next_probe(a, b, tried, float(np.log(target_bytes))))
        if knob.integer:
            q = float(round(q))
            if q in seen:  # an integer knob has nothing left between the tried values
                break
            seen.add(q)
        trial = replace(plan, options={**plan.options, knob.option: q})
        nbytes, _, _ = write(trial)
        say(f"rate search: {knob.option} = {q:.4g} gives {nbytes} bytes (target {target_bytes:.0f})")
        tried.append((f(q), float(np.log(max(nbytes, 1)))))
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
