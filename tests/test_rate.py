"""The rate search: probes interpolated in log bytes land on the target in a few passes, stay
inside the shrinking bracket, and an integer knob stops when nothing is left between its values."""

from __future__ import annotations

import numpy as np
import pytest

from geovideo_bridge.coding.codec import Quality
from geovideo_bridge.coding.sequence import Plan
from geovideo_bridge.pipeline.rate import next_probe, search_rate


def searched(knob: Quality, size_of, target: float) -> tuple[float, list[float]]:
    """(the knob value chosen, every value tried) for a file whose size is size_of(knob value)."""
    tried = []

    def write(plan):
        q = plan.options[knob.option]
        tried.append(q)
        return int(size_of(q)), None, None

    plan = search_rate(write, Plan(), knob, target, {}, lambda msg: None)
    return plan.options[knob.option], tried


@pytest.mark.parametrize("exponent", [0.5, 0.8, 1.2])
def test_a_power_law_in_the_step_is_hit_in_a_few_passes(exponent):
    knob = Quality(option="step", low=2.0 ** -4, high=2.0 ** 16, better="low", log=True)
    size_of = lambda step: 4e7 * step ** -exponent  # noqa: E731
    target = 3e5
    step, tried = searched(knob, size_of, target)
    assert abs(size_of(step) / target - 1) <= 0.02
    assert len(tried) <= 4  # halving the bracket took 5, 6 and 9 passes here


def test_an_exponential_in_an_integer_knob_stops_when_values_repeat():
    knob = Quality(option="crf", low=0, high=51, better="low", integer=True)
    size_of = lambda crf: 1e6 * np.exp(-0.11 * crf)  # noqa: E731  (x265: about 12 % a step)
    crf, tried = searched(knob, size_of, 1.3e5)
    assert all(float(q).is_integer() for q in tried) and len(set(tried)) == len(tried)
    assert abs(size_of(crf) / 1.3e5 - 1) < 0.06  # the nearest integer


def test_probes_stay_inside_the_bracket_away_from_its_ends():
    for tried in ([], [(0.0, 10.0)], [(0.0, 10.0), (1.0, 12.0)], [(2.0, 9.0), (3.0, 8.0)]):
        x = next_probe(1.0, 5.0, tried, 11.0)
        assert 1.4 - 1e-12 <= x <= 4.6 + 1e-12
