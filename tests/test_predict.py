"""Frame structure and affine prediction: I/P/B order, exact affine motion, closed-loop decoding."""

from __future__ import annotations

import numpy as np
import pytest

from geovideo_bridge.coding.predict import (apply_affine, choose_maps, dequantize_affine, fit_affine, gop_structure,
                                            predict, quantize_affine, to_unit)
from geovideo_bridge.coding.codec import RESIDUAL_OFFSET
from geovideo_bridge.coding.sequence import Plan, decode_sequence, encode_sequence
from geovideo_bridge.coding import CODECS, get_codec
from geovideo_bridge.container.sideband import (Codec, Coding, Image, Mesh, Quantization, Seams, Sideband,
                                                check)
from geovideo_bridge.pipeline.pack import coded_sideband


def smooth_codes(size: int, t: float = 0.0) -> np.ndarray:
    """A smooth geometry image in 16-bit code units (N, N, 3): a bent sheet."""
    r, c = np.meshgrid(np.linspace(-1, 1, size), np.linspace(-1, 1, size), indexing="ij")
    xyz = np.stack([c, r, 0.3 * np.sin(2 * c + t) * np.cos(r)], axis=-1)
    return np.rint((xyz * 0.4 + 0.5) * 65535)


@pytest.mark.parametrize("n,gop,b", [(10, 1, 0), (10, 4, 0), (17, 8, 1), (20, 16, 3), (5, 16, 2)])
def test_gop_structure_codes_every_frame_once_references_first(n, gop, b):
    specs = gop_structure(n, gop, b)
    assert sorted(s.index for s in specs) == list(range(n))
    seen = set()
    for s in specs:
        assert set(s.refs) <= seen, f"frame {s.index} refers to a frame not yet decoded"
        assert len(s.refs) == {"I": 0, "P": 1, "B": 2}[s.kind]
        assert all(next(x for x in specs if x.index == r).kind != "B" for r in s.refs)
        seen.add(s.index)
        if s.index % gop == 0:
            assert s.kind == "I"
        for r in s.refs:  # closed GOPs: no reference across an I-frame
            assert r // gop == s.index // gop
    if b and gop > b + 1:
        assert any(s.kind == "B" for s in specs)


def test_affine_motion_is_predicted_exactly():
    ref = smooth_codes(33)
    a = np.array([[0.9, 0.1, 0.0, 0.05], [-0.1, 0.95, 0.02, -0.03], [0.0, 0.05, 1.1, 0.01]])
    cur = apply_affine(a, ref)
    fitted = fit_affine(to_unit(ref), to_unit(cur))
    assert np.allclose(fitted, a, atol=1e-9)
    q = quantize_affine(fitted, bits=11)
    assert max(abs(x) for x in q) <= 1023
    residual = cur - apply_affine(dequantize_affine(q, bits=11), ref)
    # 11-bit coefficients: the residual is a small fraction of the motion itself
    assert np.abs(residual).max() < 0.05 * np.abs(cur - ref).max()
    residual16 = cur - apply_affine(dequantize_affine(quantize_affine(fitted, bits=20), bits=20), ref)
    assert np.abs(residual16).max() < np.abs(residual).max() / 100


def test_b_prediction_weights_the_nearer_reference():
    from geovideo_bridge.coding.predict import FrameSpec

    ref0, ref4 = smooth_codes(17, 0.0), smooth_codes(17, 1.0)
    identity = quantize_affine(np.c_[np.eye(3), np.zeros(3)], bits=16)
    spec = FrameSpec(1, "B", (0, 4))
    pred = predict(spec, {0: ref0, 4: ref4}, [identity, identity], 16)
    assert np.allclose(pred, 0.75 * ref0 + 0.25 * ref4, atol=2.0)  # 16-bit coefficients: ~1 code


def test_closed_loop_lossless_stream_round_trip(video_codes, tmp_path):
    """FFV1 residual track: decoding gives back every frame exactly, in display order."""
    frames = [smooth_codes(33, 0.2 * t) for t in range(11)]
    codec = get_codec("ffv1")
    plan = Plan(gop=8, bframes=1, lossless=True)
    coded = encode_sequence(lambda t: frames[t], len(frames), 33, 30.0, codec, plan, tmp_path / "t.mkv")
    n = len(frames)
    base = Sideband(codec=Codec(name="ffv1", lossless=True, preset="ffv1-affine"), image=Image(size=33),
                    quantization=Quantization(bits=16, bbox_min=(0.0,) * 3, bbox_max=(1.0,) * 3), fps=30.0,
                    frames=n, frame_types="I" * n, mesh=Mesh(vertices=1, faces=1), seams=Seams(groups=()),
                    cut_nodes=(), coding=Coding(order=tuple(range(n)), affine_bits=11, references=((),) * n,
                                                transforms=((),) * n))
    sideband = check(coded_sideband(base, coded, plan), "t.mkv", CODECS)
    types = sideband.frame_types
    assert types[0] == "I" and "P" in types and "B" in types
    stored = ((lambda f=f, i=i: f.astype(np.float64) - (0 if types[i] == "I" else RESIDUAL_OFFSET))
              for i, f in zip(sideband.coding.order, video_codes(codec, tmp_path / "t.mkv", 33)))
    out = list(decode_sequence(stored, sideband, "t.mkv"))
    assert [t for t, _ in out] == list(range(len(frames)))
    for t, rec in out:
        assert np.array_equal(rec, frames[t]), f"frame {t}"


def test_maps_come_from_the_reconstruction():
    """choose_maps fits against the reference *reconstruction*, not the original."""
    from geovideo_bridge.coding.predict import FrameSpec

    cur = smooth_codes(17, 0.5)
    good, off = smooth_codes(17, 0.4), smooth_codes(17, 0.4) + 500.0
    m_good = choose_maps(FrameSpec(1, "P", (0,)), {0: good}, cur, 11)
    m_off = choose_maps(FrameSpec(1, "P", (0,)), {0: off}, cur, 11)
    assert m_good != m_off


def test_maps_per_chart_predict_every_pixel_as_chart_by_chart():
    """apply_maps with one map per chart (every pixel at once, its chart's coefficients gathered)
    gives bit for bit what apply_affine gives on each chart's rectangle, gutters taking their
    source pixel's prediction: files coded before decode to the same bits."""
    from geovideo_bridge.coding.predict import apply_affine, apply_maps, chart_regions

    rng = np.random.default_rng(3)
    size = 33
    regions = chart_regions(size, np.array([[0, 0, 17], [16, 16, 17], [0, 20, 9]]))
    ref = rng.uniform(0, 65535, (size, size, 3)).round()
    maps = [np.eye(3, 4) + rng.normal(0, 0.02, (3, 4)) for _ in regions.rects]
    by_chart = np.empty_like(ref)
    for m, (r, c, s) in zip(maps, regions.rects.tolist()):
        by_chart[r:r + s, c:c + s] = apply_affine(m, ref[r:r + s, c:c + s])
    expected = by_chart.reshape(-1, 3)[regions.source].reshape(ref.shape)
    assert np.array_equal(apply_maps(maps, ref, regions), expected)
    assert not np.array_equal(apply_maps(maps[::-1], ref, regions), expected)  # the maps go to their charts
