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


def test_an_integer_knob_halves_the_bracket_where_the_line_falls_on_a_tried_value():
    """j2k-pca's compression ratio on a small sphere: the bytes jump between two probes (more bases
    above the jump), so the line through the two probes nearest the target, both below it, points
    at the probe above the bracket, already tried; the search stopped there, 21 % under the target."""
    knob = Quality(option="compression_x1000", low=1, high=1000, better="high", log=True, integer=True)
    # power laws through what it measured: 6 -> 1751, 11 -> 2017 bytes below the jump, 31 -> 4587, 32 -> 4693 above
    size_of = lambda c: 1751 * (c / 6) ** 0.2333 if c < 13 else 4587 * (c / 31) ** 0.7196  # noqa: E731
    c, tried = searched(knob, size_of, 2568.0)
    assert len(set(tried)) == len(tried) and abs(size_of(c) / 2568.0 - 1) < 0.05, tried


@pytest.mark.parametrize("floor", [4500.0, 3e6])
def test_a_target_out_of_reach_is_noticed_in_a_few_passes(floor):
    """A small input whose sideband alone outweighs the target (RiggedFigure at 4 bpv: the file
    stops shrinking at 4,528 bytes), or a target above what the best setting gives: the search
    stops once a probe sits at the knob's end or no longer changes the bytes (it took 15 passes)."""
    knob = Quality(option="step", low=2.0 ** -4, high=2.0 ** 16, better="low", log=True)
    size_of = lambda step: min(max(floor, 4e7 * step ** -1.0), 2.5e6)  # noqa: E731
    step, tried = searched(knob, size_of, 2470.0 if floor < 1e6 else floor)
    assert len(tried) <= 5
    assert size_of(step) == (floor if floor < 1e6 else 2.5e6)  # the closest the knob gets


def test_probes_stay_inside_the_bracket_away_from_its_ends():
    for tried in ([], [(0.0, 10.0)], [(0.0, 10.0), (1.0, 12.0)], [(2.0, 9.0), (3.0, 8.0)]):
        x = next_probe(1.0, 5.0, tried, 11.0)
        assert 1.04 - 1e-12 <= x <= 4.96 + 1e-12


def test_a_biased_estimate_takes_one_pass_and_one_correction():
    """The sample's estimate is 13 % high (its GOPs are busier than the sequence's): the final pass
    misses by that much, the correction scales the estimate and lands."""
    knob = Quality(option="step", low=2.0 ** -4, high=2.0 ** 16, better="low", log=True, slope=-0.75)
    size_of = lambda step: 4e7 * step ** -0.8  # noqa: E731
    passes = []

    def write(plan):
        passes.append(plan.options["step"])
        return int(size_of(plan.options["step"])), None, None

    estimate = lambda plan: 1.13 * size_of(plan.options["step"])  # noqa: E731
    plan = search_rate(write, Plan(), knob, 3e5, {}, lambda msg: None, estimate=estimate)
    assert len(passes) == 2 and plan.options["step"] == passes[-1]
    assert abs(size_of(plan.options["step"]) / 3e5 - 1) <= 0.01


def test_the_pass_closest_to_the_target_wins_over_a_worse_correction():
    knob = Quality(option="crf", low=0, high=63, better="low", integer=True)
    size_of = lambda crf: 1e6 * np.exp(-0.11 * crf)  # noqa: E731
    passes = []

    def write(plan):
        passes.append(plan.options["crf"])
        return int(size_of(plan.options["crf"])), None, None

    plan = search_rate(write, Plan(), knob, 1.3e5, {}, lambda msg: None, estimate=lambda p: size_of(p.options["crf"]))
    assert len(passes) == 1  # the estimate was right: the final pass lands, nothing to correct
    assert abs(size_of(plan.options["crf"]) / 1.3e5 - 1) < 0.06


@pytest.fixture(scope="module")
def long_sphere():
    """64 frames: enough GOPs of 16 for a rate sample of two (coding/sequence.rate_sample)."""
    from geovideo_bridge.chart.chart import ChartOptions, build_chart
    from geovideo_bridge.samples import deforming_sphere

    anim = deforming_sphere(frames=64, subdivisions=2)
    return anim, build_chart(anim, 64, ChartOptions())


@pytest.mark.parametrize("preset,target", [("wavelet", 24.0), ("wavelet-pb", 16.0), ("wavelet-i", 40.0),
                                           ("x265-crf", 3.0), ("vp9-crf", 3.0)])
def test_pack_lands_within_5_percent_from_a_sample(tmp_path, long_sphere, preset, target):
    """Whole GOPs (stream segments for x265 and VP9) are sampled, scaled by a proxy of the sequence
    at half the side (frame codecs; 33 x 33), one final pass, at most one more; the file lands within 5 % of
    --bpv and is the one the chosen knob gives."""
    from geovideo_bridge.coding.sequence import rate_sample
    from geovideo_bridge.pipeline import pack

    anim, chart = long_sphere
    log = []
    r = pack(anim, tmp_path / "x.mkv", preset=preset, size=65, chart=chart, overrides={"bpv": target},
             say=log.append)
    sampled = [line for line in log if "probes on a sample" in line]
    assert sampled and ("33x33 proxy" in sampled[0]) == preset.startswith("wavelet")
    passes = sum(1 for line in log if "final pass at" in line or "corrected to" in line)
    assert 1 <= passes <= 2 and sum("estimated at" in line for line in log) <= 6
    if preset.startswith("wavelet"):  # the proxy's share and overhead: the final pass lands, no correction
        assert passes == 1
    real = (tmp_path / "x.mkv").stat().st_size * 8 / (anim.n_vertices * anim.n_frames)
    assert abs(real / target - 1) <= 0.05, f"{preset}: {real:.3f} bpv for a target of {target}"
    assert any(line.startswith("time: setup") for line in log)
    again = pack(anim, tmp_path / "y.mkv", preset=preset, size=65, chart=chart,
                 overrides={"quality": r.sideband.codec.options[next(iter(
                     k for k in r.sideband.codec.options if k in ("step", "crf")))]})
    assert again.path.read_bytes() == r.path.read_bytes()


def test_rate_sample_takes_whole_gops_spread_over_the_sequence():
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.coding.sequence import rate_sample

    wavelet, x265 = get_codec("wavelet"), get_codec("x265")
    frames = rate_sample(204, wavelet, Plan(gop=16))
    assert frames == list(range(48, 64)) + list(range(144, 160))
    assert rate_sample(40, wavelet, Plan(gop=16)) is None  # two GOPs of 16 would be most of it
    every = rate_sample(204, wavelet, Plan(gop=1))
    assert len(every) == 26 and len(set(every)) == 26 and max(every) > 190
    assert rate_sample(204, x265, Plan(gop=16)) == list(range(48, 64)) + list(range(144, 160))


def test_a_sampled_gop_codes_as_in_the_whole_sequence_and_is_taken_as_it_is():
    """encode_sequence(frames=...) codes only the sample's GOPs; given back as reuse, the whole
    pass is block for block the pass coded from scratch."""
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.coding.sequence import encode_sequence, rate_sample
    from geovideo_bridge.samples import torus_geometry_image

    frames = [torus_geometry_image(33, phase=0.05 * t) for t in range(40)]
    codec, plan = get_codec("wavelet"), Plan(gop=8, bframes=1, options={"step": 30.0})
    sample = rate_sample(len(frames), codec, plan)
    part = encode_sequence(lambda t: frames[t], len(frames), 33, 30.0, codec, plan, frames=sample)
    assert sorted(s.index for s in part.specs) == sample and set(part.runs) == {sample[0], sample[8]}
    whole = encode_sequence(lambda t: frames[t], len(frames), 33, 30.0, codec, plan)
    calls = []
    again = encode_sequence(lambda t: calls.append(t) or frames[t], len(frames), 33, 30.0, codec, plan,
                            reuse=part.runs)
    assert again.track == whole.track and again.specs == whole.specs and again.maps == whole.maps
    assert not set(calls) & set(sample)
