"""One affine map per chart (issue 12): exact per-chart motion, gutters that copy their chart pixel,
bit-exact closed-loop decoding, the sideband's version 3, and pack's choice between one map per
frame and one per chart (made visible in gvb info and the log)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import trimesh

from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS, get_codec
from geovideo_bridge.coding.predict import (FrameSpec, apply_affine, chart_regions, choose_maps, dequantize_affine,
                                            predict)
from geovideo_bridge.coding.sequence import Plan, decode_sequence, encode_sequence
from geovideo_bridge.container.sideband import (Codec, Coding, Image, Limits, Mesh, Quantization, Seams, Sideband, check,
                                                decode_sideband, encode_sideband, written_version)
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim.gridmesh import chart_mask
from geovideo_bridge.gim.levels import level_groups
from geovideo_bridge.pipeline import file_info, pack, read_header, unpack
from geovideo_bridge.pipeline.pack import coded_sideband
from geovideo_bridge.samples import deforming_sphere, moving_parts

RECTS = np.array([[0, 0, 17], [0, 20, 13], [20, 0, 9]])  # three charts in a 33 x 33 image, gutters between
SIZE = 33


def moving_charts(t: int) -> np.ndarray:
    """A 33 x 33 image (codes) whose three charts each move by their own affine map over time; its
    gutters copy their nearest chart pixel, as gim/atlas.py fills them."""
    regions = chart_regions(SIZE, RECTS)
    r, c = np.meshgrid(np.linspace(-1, 1, SIZE), np.linspace(-1, 1, SIZE), indexing="ij")
    out = np.zeros((SIZE, SIZE, 3))
    for k, (r0, c0, s) in enumerate(RECTS.tolist()):
        rr, cc = r[r0:r0 + s, c0:c0 + s], c[r0:r0 + s, c0:c0 + s]
        angle = 0.05 * t * (k + 1) * (-1) ** k
        x, y = np.cos(angle) * cc - np.sin(angle) * rr, np.sin(angle) * cc + np.cos(angle) * rr
        z = 0.2 * np.sin(3 * cc) * np.cos(2 * rr)
        out[r0:r0 + s, c0:c0 + s] = np.stack([x, y, z], axis=-1) * 0.3 + [0.01 * t * k, -0.02 * t, 0.0]
    return np.rint((out.reshape(-1, 3)[regions.source].reshape(out.shape) * 0.5 + 0.5) * 65535)


def test_per_chart_maps_predict_each_charts_own_motion_and_gutters_copy_their_chart_pixel():
    regions = chart_regions(SIZE, RECTS)
    ref, cur = moving_charts(0), moving_charts(3)
    spec = FrameSpec(1, "P", (0,))
    errors = {}
    for name, reg in (("frame", None), ("chart", regions)):
        maps = choose_maps(spec, {0: ref}, cur, 16, reg)
        assert len(maps[0]) == 12 * (1 if reg is None else 4)  # the frame's map, then one per chart
        pred = predict(spec, {0: ref}, maps, 16, reg)
        errors[name] = np.abs(cur - pred)[chart_mask(SIZE, RECTS)].max()
        if reg is not None:  # every gutter pixel is predicted as the chart pixel it copies
            flat = pred.reshape(-1, 3)
            assert np.array_equal(flat, flat[regions.source])
            for k, (r, c, s) in enumerate(RECTS.tolist()):  # chart k: its own map on its own pixels
                own = apply_affine(dequantize_affine(maps[0][12 * (k + 1):12 * (k + 2)], 16), ref[r:r + s, c:c + s])
                assert maps[0][12 * (k + 1):12 * (k + 2)] != maps[0][:12]  # each chart pays for its own
                assert np.array_equal(pred[r:r + s, c:c + s], own)
    assert errors["chart"] < 2 and errors["frame"] > 50 * errors["chart"]


def sideband_of(coded, plan: Plan, n: int) -> Sideband:
    from geovideo_bridge.container.sideband import AtlasLayout, ChartRect

    atlas = AtlasLayout(levels=2, charts=tuple(ChartRect(row=r, col=c, side=s, grid=(s - 1) // 4, vertices=1)
                                               for r, c, s in RECTS.tolist()))
    base = Sideband(codec=Codec(name="ffv1", lossless=True, preset="ffv1-affine"), image=Image(size=SIZE),
                    quantization=Quantization(bits=16, bbox_min=(0.0,) * 3, bbox_max=(1.0,) * 3), fps=30.0,
                    frames=n, frame_types="I" * n, mesh=Mesh(vertices=3, faces=1), atlas=atlas, seams=Seams(groups=()),
                    cut_nodes=(), coding=Coding(order=tuple(range(n)), affine_bits=11, references=((),) * n,
                                                transforms=((),) * n))
    return check(coded_sideband(base, coded, plan), "t.mkv", CODECS)


@pytest.mark.parametrize("codec", ["ffv1", "wavelet"])
def test_per_chart_prediction_decodes_to_the_encoders_reconstruction_bit_for_bit(tmp_path, codec):
    frames = [moving_charts(t) for t in range(9)]
    regions = chart_regions(SIZE, RECTS)
    plan = Plan(gop=8, bframes=1, lossless=codec == "ffv1", affine="chart",
                options={} if codec == "ffv1" else {"step": 64.0})
    recon: dict[int, np.ndarray] = {}
    coded = encode_sequence(lambda t: frames[t], len(frames), SIZE, 30.0, get_codec(codec), plan, tmp_path / "t.mkv",
                            recon_out=recon, regions=regions)
    assert all(len(coded.maps[s.index]) == 12 * 4 * len(s.refs) for s in coded.specs)
    sb = sideband_of(coded, plan, len(frames))
    back = decode_sideband(*encode_sideband(sb), "t.mkv", CODECS)
    assert back == sb and back.version == 3 and written_version(sb) == 3
    if codec == "ffv1":
        stored = iter(open_gvb_frames(tmp_path / "t.mkv", coded))
    else:
        stored = ((lambda b=b, s=s: get_codec(codec).decode(b, SIZE, s.kind != "I", "t")) for b, s in
                  zip(coded.track, coded.specs))
    for t, rec in decode_sequence(stored, back, "t.mkv"):
        assert np.array_equal(rec, recon[t]), t
        if codec == "ffv1":
            assert np.array_equal(rec, frames[t])
    with pytest.raises(ValueError, match="needs the charts"):
        encode_sequence(lambda t: frames[t], 2, SIZE, 30.0, get_codec(codec), plan, tmp_path / "u.mkv")


def open_gvb_frames(track, coded):
    """Loaders of the stored frames of a lossless FFV1 residual track, in coding order."""
    import av

    from geovideo_bridge.coding.codec import RESIDUAL_OFFSET

    codec = get_codec("ffv1")
    with av.open(str(track)) as box:
        planes = [f.to_ndarray() for f in box.decode(video=0)]
    return [(lambda x=x, s=s: codec.from_samples(np.asarray(x), SIZE).astype(np.float64)
             - (0 if s.kind == "I" else RESIDUAL_OFFSET)) for x, s in zip(planes, coded.specs)]


def test_per_chart_transforms_are_checked():
    frames = [moving_charts(t) for t in range(3)]
    plan = Plan(gop=4, lossless=True, affine="chart")
    coded = encode_sequence(lambda t: frames[t], 3, SIZE, 30.0, get_codec("wavelet"), plan, None,
                            regions=chart_regions(SIZE, RECTS))
    sb = sideband_of(coded, plan, 3)
    short = Coding(order=sb.coding.order, affine_bits=11, affine="chart", references=sb.coding.references,
                   transforms=tuple(m[:12] for m in sb.coding.transforms))
    import dataclasses

    with pytest.raises(GvbError, match=r"coding.transforms\[1\] must hold 48 integers"):
        check(dataclasses.replace(sb, coding=short), "t.mkv", CODECS)
    header, arrays = encode_sideband(sb)
    obj = json.loads(header)
    assert obj["version"] == 3 and obj["coding"]["affine"] == "chart"
    obj["coding"]["affine"] = "part"
    with pytest.raises(GvbError, match="coding.affine = 'part' is not one of 'frame', 'chart'"):
        decode_sideband(json.dumps(obj).encode(), arrays, "t.mkv", CODECS)
    with pytest.raises(GvbError, match="one map per chart for 3 charts x 3 frames is more than 8 chart-frames"):
        decode_sideband(header, arrays, "t.mkv", CODECS, Limits(max_frames=8))
    obj["coding"]["affine"], obj["version"] = "chart", 2  # a version-2 file has no per-chart maps: 2 P-frames x 36 left
    with pytest.raises(GvbError, match="arrays have 72 values after their last field"):
        decode_sideband(json.dumps(obj).encode(), arrays, "t.mkv", CODECS)


def two_parts(frames: int = 6):
    return moving_parts([trimesh.creation.icosphere(subdivisions=2),
                         trimesh.creation.torus(1.0, 0.33, major_sections=16, minor_sections=8)], frames=frames)


def test_pack_keeps_the_better_kind_and_says_so(tmp_path, capsys):
    anim = two_parts()
    said: list[str] = []
    auto = pack(anim, tmp_path / "auto.mkv", preset="ffv1-affine", size=65, say=said.append)
    forced = {k: pack(anim, tmp_path / f"{k}.mkv", preset="ffv1-affine", size=65, chart=auto.atlas,
                      overrides={"affine": k}) for k in ("frame", "chart")}
    line = next(m for m in said if m.startswith("affine:"))
    kind = min(forced, key=lambda k: forced[k].bytes)  # lossless: the fewer bytes win
    assert line.startswith(f"affine: per {kind} (") and f"per frame {forced['frame'].bytes} bytes" in line
    assert f"per chart (2 maps a frame) {forced['chart'].bytes} bytes" in line
    digest = {k: hashlib.sha256((tmp_path / f"{k}.mkv").read_bytes()).hexdigest() for k in ("auto", *forced)}
    assert digest["auto"] == digest[kind]
    assert file_info(tmp_path / "chart.mkv")["affine"] == "per chart" and read_header(tmp_path / "chart.mkv").version == 3
    assert file_info(tmp_path / "frame.mkv")["affine"] == "per frame" and read_header(tmp_path / "frame.mkv").version == 2
    assert main(["info", str(tmp_path / "chart.mkv")]) == 0
    assert "; affine: per chart" in capsys.readouterr().out
    # lossless (pack verified it by decoding) and the same meshes either way
    assert np.array_equal(unpack(tmp_path / "chart.mkv").positions, unpack(tmp_path / "frame.mkv").positions)


def test_one_part_or_no_affine_prediction_gives_todays_file(tmp_path):
    anim = deforming_sphere(frames=5, subdivisions=2)
    files = [pack(anim, tmp_path / f"{k}.mkv", preset="wavelet-pb", size=33, overrides={"affine": k} if k else {})
             for k in (None, "frame", "chart")]
    assert len({f.path.read_bytes() for f in files}) == 1  # one chart: no per-chart maps to try
    header = json.loads(open_gvb(files[0].path).sideband_parts()[0])
    assert header["version"] == 2 and header["coding"] == {"affine_bits": 11}
    x265 = pack(two_parts(3), tmp_path / "x.mkv", preset="x265-crf", size=65, overrides={"affine": "chart"})
    assert x265.sideband.coding.affine == "frame" and file_info(x265.path)["affine"] is None


def test_per_chart_lossy_lands_on_the_rate_and_keeps_seams_closed_and_parts_watertight(tmp_path):
    from test_multipart import pieces

    anim = two_parts(4)
    path = tmp_path / "x.mkv"
    r = pack(anim, path, preset="wavelet-pb", size=129, levels=2, overrides={"bpv": 40, "affine": "chart"})
    assert r.sideband.coding.affine == "chart" and abs(r.bpv / 40 - 1) <= 0.05
    sb = read_header(path)
    for level in range(3):
        d = unpack(path, level=level, keep_images=True)
        assert pieces(d.faces) == (2, 2), level
        for g in level_groups(sb.seams.groups, sb.image.size, level):  # in the level's image
            flat = d.images.reshape(4, -1, 3)[:, list(g)]
            assert np.array_equal(flat, np.repeat(flat[:, :1], len(g), axis=1))


def test_residual_frames_of_a_per_chart_file_mux_back_to_the_same_meshes(tmp_path):
    path = tmp_path / "x.mkv"
    pack(two_parts(5), path, preset="ffv1-affine", size=65, overrides={"affine": "chart"})
    assert main(["frames", str(path), "-o", str(tmp_path / "fr"), "--residual", "-q"]) == 0
    side = json.loads((tmp_path / "fr" / "sideband.json").read_text())
    assert side["coding"]["affine"] == "chart" and len(side["gvb_frames"]["affine_maps"]["1"][0]) == 3  # frame's, 2 charts
    out = tmp_path / "back.mkv"
    assert main(["mux", str(tmp_path / "fr"), "--sideband", str(tmp_path / "fr" / "sideband.json"), "-o", str(out)]) == 0
    assert read_header(out).coding.affine == "chart"
    assert np.array_equal(unpack(out).positions, unpack(path).positions)


def test_both_kinds_search_the_rate_on_the_sample_and_the_errors_are_the_decoded_files(tmp_path):
    """Lossy with --bpv and a sequence long enough for a rate sample: one map per frame and one per
    chart are each searched on the sample (no probe is a whole pass; each kind a final pass and at
    most one correction), the file lands within 5 %, and the error the log gives for the kind kept
    is that of the file itself, decoded."""
    from geovideo_bridge.pipeline.unpack import decode_codes, open_packed

    anim = two_parts(64)
    said: list[str] = []
    r = pack(anim, tmp_path / "s.mkv", preset="wavelet-pb", size=65, overrides={"bpv": 6.0}, say=said.append)
    assert abs(r.bpv / 6.0 - 1) <= 0.05
    assert not any(" gives " in m for m in said)  # whole-pass probes say "gives"
    assert sum(m.startswith("rate search: final pass at") for m in said) == 2
    assert sum(m.startswith("rate search: corrected to") for m in said) <= 2
    line = next(m for m in said if m.startswith("affine:"))
    kind = r.sideband.coding.affine
    shown = float(line.split(f"per {kind}")[-1].split("bytes, ")[1].split(" codes")[0].split("RMS error ")[-1])
    # the codes the file coded: pack's own (its sampling matrix and box), its error over the chart pixels
    from geovideo_bridge.gim.quantize import quantize
    sb = open_packed(r.path)[1]
    q = sb.quantization
    mask = chart_mask(sb.image.size, r.atlas.rects)
    sq = 0.0
    for t, recon in decode_codes(r.path, sb):
        codes = quantize((r.sampling @ r.prepared.anim.positions[t]).reshape(sb.image.size, sb.image.size, 3),
                         q.bbox_min, q.bbox_max, q.bits)
        sq += float(((recon - codes)[mask] ** 2).sum())
    assert abs(np.sqrt(sq / (3 * mask.sum() * anim.n_frames)) - shown) <= 0.005 * shown + 1e-3
