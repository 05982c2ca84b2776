"""The rate search: the codec's quality knob chosen so that the whole file is the target size.

Two ways, one search (``probe_knob``: the knob in a shrinking bracket, each probe interpolated in
log bytes from the ones so far):

- every probe a whole pass (``search_rate`` without ``estimate``);
- with ``estimate`` (pack: the bytes of a few whole GOPs or stream segments, scaled to the whole
  sequence), the probes run on the sample; then one final pass at the knob the sample chose, and
  at most one correction pass: the sample's model scaled to what the final pass measured (the
  share of the sequence's bytes a sample holds hardly moves with the knob).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..coding import get_codec
from ..coding.codec import Quality
from ..coding.sequence import Plan
from ..errors import GvbError

SETTLE = 0.02   # a probe this close to the target (relative) ends a search
LANDED = 0.03   # a final pass this close to the target needs no correction
PROMISE = 0.05  # --bpv lands this close to the target where the preset can reach it at all


def quality_knob(codec_name: str) -> Quality:
    """The codec option that trades bytes for error."""
    knob = get_codec(codec_name).quality
    if knob is None:
        raise GvbError(f"codec {codec_name} has no quality setting to reach a target rate (it is lossless)")
    return knob


def next_probe(a: float, b: float, tried: list[tuple[float, float]], log_target: float,
               slope: float | None = None) -> float:
    """The next knob value (in search units) inside the bracket (a, b): where the line through the
    two tried points nearest the target, log bytes against the knob, meets log_target (file size
    follows a power law of a quantizer step, near enough), kept at least a hundredth of the
    bracket from its ends; the middle while no point is known, and while one is, the middle or
    (given a slope guess, d log bytes / d knob) where the line of that slope through it meets
    log_target.
    tried: (knob, log bytes)."""
    if not tried or (len(tried) < 2 and slope is None):
        return (a + b) / 2
    lo, hi = min(a, b), max(a, b)
    if len(tried) == 1:
        (x0, y0), = tried
        x = x0 + (log_target - y0) / slope
    else:
        x = crossing(tried, log_target)
    if x is None:
        return (a + b) / 2
    margin = 0.01 * (hi - lo)
    return float(np.clip(x, lo + margin, hi - margin))


def crossing(tried: list[tuple[float, float]], log_target: float) -> float | None:
    """Where the line through the two points of tried (knob in search units, log bytes) nearest
    log_target meets it; None when they do not span a line."""
    (x0, y0), (x1, y1) = sorted(tried, key=lambda p: abs(p[1] - log_target))[:2]
    if y0 == y1 or x0 == x1:
        return None
    return x0 + (log_target - y0) * (x1 - x0) / (y1 - y0)


@dataclass(frozen=True)
class Units:
    """The knob in search units: log(value) for a log knob; ``a`` is the end that gives more bytes."""

    knob: Quality

    def to(self, q: float) -> float:
        return float(np.log(q)) if self.knob.log else float(q)

    def back(self, x: float) -> float:
        q = float(np.exp(x)) if self.knob.log else float(x)
        return float(round(q)) if self.knob.integer else q

    def ends(self) -> tuple[float, float]:
        a, b = self.to(self.knob.low), self.to(self.knob.high)
        return (b, a) if self.knob.better == "high" else (a, b)


def probe_knob(size_of: Callable[[Plan], float], plan: Plan, knob: Quality, target: float,
               say: Callable[[str], None], what: str = "gives") -> list[tuple[float, float, Plan]]:
    """Probe the knob until size_of(plan with it) is within SETTLE of target, 16 probes at most,
    an integer knob until nothing is left between the tried values; and not past a probe that
    shows the target out of reach: at the end of the knob's range (within a hundredth of it), or
    giving the bytes of the probe before it (within 0.1 %), and still on the same side of the target.

    Bytes fall monotonically as the knob moves away from its "better" end, so the knob is kept in
    a bracket that shrinks with every probe; each probe is interpolated from the ones so far
    (next_probe). Returns every probe (knob value, bytes, plan), in order.
    """
    units = Units(knob)
    a, b = units.ends()
    ends, reach = (a, b), 0.01 * abs(b - a)
    tried, out = [], []
    for _ in range(16):
        q = units.back(next_probe(a, b, tried, float(np.log(target)), knob.slope))
        if knob.integer and any(q == p[0] for p in out):  # the line fell on a tried value: halve the bracket
            q = units.back((a + b) / 2)
            if any(q == p[0] for p in out):  # nothing left between the tried values
                break
        trial = replace(plan, options={**plan.options, knob.option: q})
        nbytes = size_of(trial)
        say(f"rate search: {knob.option} = {q:.4g} {what} {nbytes:.0f} bytes (target {target:.0f})")
        out.append((q, nbytes, trial))
        tried.append((units.to(q), float(np.log(max(nbytes, 1)))))
        if abs(nbytes - target) <= SETTLE * target:
            break
        end = ends[1] if nbytes > target else ends[0]  # the end that moves the bytes toward the target
        flat = len(out) > 1 and abs(nbytes - out[-2][1]) <= 1e-3 * nbytes and (out[-2][1] > target) == (nbytes > target)
        if abs(units.to(q) - end) <= reach or flat:  # search_rate says how far off the closest probe is
            break
        if nbytes > target:
            a = units.to(q)
        else:
            b = units.to(q)
    return out


def closest(probes: list[tuple[float, float, Plan]], target: float) -> tuple[float, float, Plan]:
    return min(probes, key=lambda p: abs(p[1] - target))


def search_rate(write, plan: Plan, knob: Quality, target_bytes: float, settings: dict, say,
                estimate: Callable[[Plan], float] | None = None) -> Plan:
    """The plan whose quality knob makes the file closest to target_bytes.

    write(plan) -> (bytes, ...) codes the whole file; estimate(plan) -> bytes, if given, estimates
    them from a sample. Without estimate every probe is a pass (probe_knob). With it the probes
    run on the estimate, then one pass at the knob it chose (``final``); when that misses the
    target by more than LANDED, one more pass at the knob where the estimate, scaled to agree with
    the pass, meets the target. The plan returned is the one of the pass closest to the target
    (a caller that keeps each pass's file need not code it again). settings: unused (kept for
    callers).
    """
    if estimate is None:
        passes = [(q, nbytes, p) for q, nbytes, p in probe_knob(lambda p: write(p)[0], plan, knob, target_bytes, say)]
    else:
        sample = probe_knob(estimate, plan, knob, target_bytes, say, what="is estimated at")
        q1, est1, plan1 = closest(sample, target_bytes)
        b1 = write(plan1)[0]
        say(f"rate search: final pass at {knob.option} = {q1:.4g}: {b1} bytes "
            f"({100 * (b1 / target_bytes - 1):+.1f}% off the target)")
        passes = [(q1, b1, plan1)]
        q2 = corrected(sample, knob, q1, est1, b1, target_bytes)
        if abs(b1 - target_bytes) > LANDED * target_bytes and q2 is not None and q2 != q1:
            plan2 = replace(plan, options={**plan.options, knob.option: q2})
            b2 = write(plan2)[0]
            say(f"rate search: corrected to {knob.option} = {q2:.4g}: {b2} bytes "
                f"({100 * (b2 / target_bytes - 1):+.1f}% off the target)")
            passes.append((q2, b2, plan2))
    best = closest(passes, target_bytes)
    if abs(best[1] - target_bytes) > PROMISE * target_bytes:
        say(f"rate search: the closest this codec gets is {best[1]:.0f} bytes, "
            f"{100 * (best[1] / target_bytes - 1):+.0f}% off the target")
    return best[2]


def corrected(sample: list[tuple[float, float, Plan]], knob: Quality, q1: float, est1: float, b1: float,
              target: float) -> float | None:
    """The knob at which the sample's estimates, scaled by b1 / est1 (what the pass at q1 measured
    against its estimate), meet target: on the line through the two sample points nearest that
    (knob in search units, log bytes), inside the knob's range; None with fewer than two points."""
    units = Units(knob)
    points = [(units.to(q), float(np.log(max(est, 1)))) for q, est, _ in sample]
    if len(points) < 2:
        return None
    x = crossing(points, float(np.log(target * est1 / b1)))
    if x is None:
        return None
    lo, hi = sorted(units.ends())
    return units.back(float(np.clip(x, lo, hi)))
