"""gvb compare: the error measures on hand-checkable meshes, rate interpolation, one small end-to-end
report (bpv accounting, JSON = CSV, a failing preset), side-by-side jobs, renders."""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.cli import main
from geovideo_bridge.compare.claims import bpv_at, psnr_at
from geovideo_bridge.compare.driver import CompareOptions, compare, animation_frames
from geovideo_bridge.compare.measure import eval_frames, frame_errors, vertex_errors
from geovideo_bridge.compare.render import opengl_works, render, view_of
from geovideo_bridge.compare.runs import Context, Job, execute
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim.atlas import single_atlas
from geovideo_bridge.samples import deforming_sphere, waving_sheet

SIZE = 33
FRAMES = 6
RATES = (4.0, 16.0)
BAD_PRESET = 'codec = "x265"\nlossless = false\nbits = 16\n\n[x265]\npreset = "no-such-speed"\n'


# ---------------------------------------------------------------- measures

def flat_sheet(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A 1.6 x 1 plane at z = 0 (vertices (n n, 3), faces)."""
    anim = waving_sheet(frames=1, n=n)
    verts = anim.positions[0].copy()
    verts[:, 2] = 0
    return verts, anim.faces


def test_eval_frames_are_even_and_include_both_ends():
    assert eval_frames(100, 5) == [0, 25, 50, 74, 99]
    assert eval_frames(3, 8) == [0, 1, 2]
    assert eval_frames(10, 1) == [0]


def test_a_mesh_against_itself_is_at_distance_zero():
    anim = deforming_sphere(frames=2)
    e = frame_errors(anim, [1], [(anim.positions[1], anim.faces)])
    assert e["rms_pct"][0] < 1e-5 and e["hausdorff_pct"][0] < 1e-5
    assert e["psnr"][0] > 120


def test_a_plane_offset_along_its_normal_is_at_that_distance():
    verts, faces = flat_sheet()
    d = 0.01
    moved = verts + [0, 0, d]
    diag = math.hypot(1.6, 1.0)
    e = frame_errors(Animation(faces, verts[None]), [0], [(moved, faces)])
    assert e["rms_pct"][0] == pytest.approx(100 * d / diag, rel=1e-3)
    assert e["hausdorff_pct"][0] == pytest.approx(100 * d / diag, rel=1e-3)
    assert e["psnr"][0] == pytest.approx(20 * math.log10(diag / d), abs=0.01)
    assert vertex_errors(verts, faces, moved, faces) == pytest.approx(np.full(len(verts), d), rel=1e-4)


def test_the_surface_distance_is_the_same_at_every_call_and_close_to_meshlabs():
    """Seeded samples: a measurement does not depend on those made before it in the process (gvb
    compare's figures no longer change with --jobs); MeshLab's own Hausdorff sampling, whose
    generator goes on from call to call, agrees within its spread."""
    import pymeshlab

    from geovideo_bridge.metrics import surface_distance

    anim = deforming_sphere(frames=1)
    v, f = anim.positions[0], anim.faces
    w = v + np.random.default_rng(0).normal(scale=1e-3, size=v.shape)
    ours = [surface_distance(v, f, w, f)["rms"] for _ in range(3)]
    assert ours[0] == ours[1] == ours[2]
    theirs = []
    for _ in range(3):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
        ms.add_mesh(pymeshlab.Mesh(w, f.astype(np.int32)))
        theirs.append(ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleface=True,
                                                samplenum=20000)["RMS"])
    assert len(set(theirs)) > 1  # (why ours are seeded)
    from geovideo_bridge.metrics import one_sided_rms

    assert min(theirs) * 0.97 < one_sided_rms(v, f, w, f, 20000)[0] < max(theirs) * 1.03


def test_a_reconstruction_collapsed_onto_its_centre_is_a_radius_away():
    """No area to sample (frame_errors' collapsed_distance): the original's surface points to the
    one reconstructed point, about the radius, the same at every call."""
    anim = deforming_sphere(frames=1, subdivisions=3)
    v = anim.positions[0]
    centre = (v.max(0) + v.min(0)) / 2
    point = np.repeat(centre[None], len(v), axis=0)
    first = frame_errors(anim, [0], [(point, anim.faces)])
    again = frame_errors(anim, [0], [(point, anim.faces)])
    radius = np.linalg.norm(v - centre, axis=1)
    diag = np.linalg.norm(np.ptp(v, axis=0))
    assert first == again
    assert first["rms_pct"][0] == pytest.approx(100 * radius.mean() / diag, rel=0.05)


def test_a_scaled_sphere_is_about_the_radius_difference_away():
    anim = deforming_sphere(frames=1, subdivisions=4)
    v = anim.positions[0]
    centre = (v.max(0) + v.min(0)) / 2
    grown = centre + 1.02 * (v - centre)
    e = frame_errors(anim, [0], [(grown, anim.faces)])
    radius = np.linalg.norm(v - centre, axis=1)
    diag = np.linalg.norm(np.ptp(v, axis=0))
    # every vertex moves 2% of its distance from the centre, mostly along the normal
    assert e["rms_pct"][0] == pytest.approx(100 * 0.02 * np.sqrt(np.mean(radius ** 2)) / diag, rel=0.1)


def test_a_collapsed_reconstruction_is_measured_not_crashed():
    """A codec can flatten a frame to a point (x265 at its lowest rate did): pymeshlab cannot sample
    it, the fallback measures points. Collapsed to the centre of a 1.6 x 1 plane, the RMS distance
    is sqrt((1.6^2 + 1^2) / 12) = diagonal / sqrt(12)."""
    verts, faces = flat_sheet(24)
    centre = (verts.max(0) + verts.min(0)) / 2
    e = frame_errors(Animation(faces, verts[None]), [0], [(np.tile(centre, (len(verts), 1)), faces)])
    assert e["rms_pct"][0] == pytest.approx(100 / math.sqrt(12), rel=0.02)
    assert e["hausdorff_pct"][0] == pytest.approx(50, rel=1e-6)  # a corner is half the diagonal away


def test_rates_interpolate_in_log_bpv():
    curve = (np.array([1.0, 4.0]), np.array([40.0, 52.0]))
    assert psnr_at(curve, 2.0) == pytest.approx(46.0)
    assert bpv_at(curve, 46.0) == pytest.approx(2.0)
    assert psnr_at(curve, 8.0) is None and bpv_at(curve, 60.0) is None
    # the inverse follows the upper envelope: the dip at 2 bpv is dropped, 45 dB lies halfway (in log
    # bpv) between 40 dB at 1 bpv and 50 dB at 4 bpv
    wavy = (np.array([1.0, 2.0, 4.0]), np.array([40.0, 38.0, 50.0]))
    assert bpv_at(wavy, 45.0) == pytest.approx(2.0)
    assert bpv_at(wavy, 39.0) is None


def test_frames_option_takes_a_sub_range_and_divides_the_rate():
    anim = replace(deforming_sphere(frames=10), fps=30.0)
    part = animation_frames(anim, "2:10:2")
    assert part.n_frames == 4 and part.fps == 15.0
    np.testing.assert_array_equal(part.positions[1], anim.positions[4])
    with pytest.raises(GvbError, match="empty"):
        animation_frames(anim, "8:2")


# ---------------------------------------------------------------- one small report

@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """gvb compare on a 6-frame sphere at 33x33: wavelet at 4 and 16 bpv, a preset whose codec fails,
    the baselines (Draco at 8 and 10 bits), files kept."""
    tmp = tmp_path_factory.mktemp("compare")
    anim = deforming_sphere(frames=FRAMES)
    src = tmp / "sphere.npz"
    np.savez(src, positions=anim.positions, faces=anim.faces, fps=np.float64(anim.fps))
    bad = tmp / "broken.toml"
    bad.write_text(BAD_PRESET)
    out = tmp / "report"
    rc = main(["compare", str(src), "-p", f"wavelet,{bad}", "--bpv", ",".join(f"{r:g}" for r in RATES),
               "--size", str(SIZE), "--eval-frames", "3", "--draco-qbits", "8,10", "--keep-files", "-o", str(out),
               "-q"])
    assert rc == 0
    return out, anim


def test_report_writes_its_three_files_and_no_temporaries(report):
    out, _ = report
    names = {p.name for p in out.iterdir()}
    assert names == {"report.html", "results.json", "results.csv", "files"}
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4 and "<table" in html
    assert "src=\"http" not in html and "<link" not in html  # self-contained


def test_bpv_counts_every_byte_of_each_file(report):
    out, anim = report
    doc = json.loads((out / "results.json").read_text())
    videos = [r for r in doc["runs"] if r["kind"] == "video" and r["status"] == "ok"]
    assert {r["target_bpv"] for r in videos} == set(RATES)
    for r in videos:
        assert r["bytes"] == os.path.getsize(out / r["file"])
        assert r["bpv"] == pytest.approx(r["bytes"] * 8 / (anim.n_vertices * anim.n_frames))
    for r in doc["runs"]:
        if r["status"] == "ok":
            assert r["bpv"] == pytest.approx(r["bytes"] * 8 / (anim.n_vertices * anim.n_frames))
    uncoded = next(r for r in doc["runs"] if r["family"] == "uncoded 16-bit geometry video")
    assert uncoded["bytes"] > FRAMES * SIZE * SIZE * 3 * 2


def test_every_run_is_measured_on_the_same_frames(report):
    out, anim = report
    doc = json.loads((out / "results.json").read_text())
    frames = doc["settings"]["eval_frames"]
    assert frames == eval_frames(anim.n_frames, 3)
    ok = [r for r in doc["runs"] if r["status"] == "ok"]
    assert {r["family"] for r in ok} >= {"wavelet", "pca", "pca 16-bit, no entropy coding", "draco",
                                         "draco (connectivity once)", "raw float32",
                                         "uncoded 16-bit geometry video"}
    for r in ok:
        assert r["frames"] == frames and len(r["errors"]["psnr"]) == len(frames)
    wavelet = sorted((r for r in ok if r["family"] == "wavelet"), key=lambda r: r["bpv"])
    assert wavelet[1]["psnr_mean"] > wavelet[0]["psnr_mean"]  # more bits, less error


def test_the_kg_error_is_reported_where_the_connectivity_is_kept(report):
    out, _ = report
    doc = json.loads((out / "results.json").read_text())
    ok = {r["name"]: r for r in doc["runs"] if r["status"] == "ok"}
    assert all(r["kg"] is None for r in ok.values() if r["family"].startswith("draco"))  # it reorders
    assert next(r for r in ok.values() if r["family"] == "raw float32")["kg"] < 1e-4  # float32 rounding
    for family in ("pca", "pca 16-bit, no entropy coding"):
        pca = sorted((r for r in ok.values() if r["family"] == family), key=lambda r: r["bpv"])
        assert pca and pca[0]["kg"] >= pca[-1]["kg"] > 0
    wavelet = sorted((r for r in ok.values() if r["family"] == "wavelet"), key=lambda r: r["bpv"])
    assert wavelet[0]["kg"] > wavelet[1]["kg"] > 0  # more bits, less error


def test_json_and_csv_agree(report):
    out, _ = report
    doc = json.loads((out / "results.json").read_text())
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == [r["name"] for r in doc["runs"]]
    for line, run in zip(rows, doc["runs"]):
        for key, text in line.items():
            value = run.get(key)
            if key == "params":
                assert json.loads(text) == value
            elif value is None:
                assert text == ""
            elif isinstance(value, bool):
                assert text == str(value)
            elif isinstance(value, (int, float)):
                assert float(text) == pytest.approx(value, rel=1e-12)
            else:
                assert text == str(value)
    assert doc["machine"]["cpus"] and doc["versions"]["numpy"] and doc["command"].startswith("gvb compare ")


def test_a_failing_preset_is_reported_and_the_others_complete(report):
    out, _ = report
    doc = json.loads((out / "results.json").read_text())
    failed = [r for r in doc["runs"] if r["status"] == "failed"]
    assert [r["family"] for r in failed] == ["broken", "broken"]  # both rates
    assert all(r["error"].startswith("option preset = 'no-such-speed' is not one of") for r in failed)
    assert all(r["status"] == "ok" for r in doc["runs"] if r["family"] != "broken")
    html = (out / "report.html").read_text()
    assert "broken @ 4 bpv" in html and "no-such-speed" in html and "failed" in html


def test_claims_speak_in_words(report):
    out, _ = report
    doc = json.loads((out / "results.json").read_text())
    titles = [c["title"] for c in doc["claims"]]
    assert titles[:3] == ["P-frames at 4 bpv vs I-frames only at 8 bpv", "Best geometry video at 2 bpv vs careful PCA at 8 bpv",
                          "Best geometry video vs careful PCA at equal rate"]
    assert any(t.startswith("Bits vs draco") for t in titles)
    # no wavelet-i in this run: the P vs I claim cannot be checked, and says so
    assert doc["claims"][0]["holds"] is None and doc["claims"][0]["text"].startswith("not measured")


def test_an_existing_report_is_kept_without_force(report, capsys):
    out, _ = report
    before = (out / "report.html").read_bytes()
    assert main(["compare", "nowhere.npz", "-o", str(out), "-q"]) == 2
    assert "already exists (use --force" in capsys.readouterr().err
    assert (out / "report.html").read_bytes() == before


def test_bad_options_fail_before_any_work(tmp_path):
    anim = deforming_sphere(frames=4)
    for opts, message in [(CompareOptions(presets=("no-such-preset",)), "unknown preset"),
                          (CompareOptions(bpvs=(0.0,)), "--bpv"), (CompareOptions(frames="3:1"), "empty")]:
        with pytest.raises(GvbError, match=message):
            compare(anim, tmp_path / "out", replace(opts, size=SIZE))
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- weld options

@pytest.mark.parametrize("weld, tolerance, vertices", [([], 1e-6, 642), (["--weld-tolerance", "1e-4"], 1e-4, 642),
                                                       (["--no-weld"], None, 643)])
def test_weld_options_reach_the_chart_and_every_run(tmp_path, weld, tolerance, vertices):
    """A sphere with one vertex split in two: welded (by default, or at a given tolerance) every run
    counts 642 vertices; --no-weld charts and packs the 643 as they are."""
    anim = deforming_sphere(frames=4)
    faces = anim.faces.copy()
    faces[0, 0] = anim.n_vertices  # face 0's first corner on a copy of its vertex
    positions = np.concatenate([anim.positions, anim.positions[:, anim.faces[0, :1]]], axis=1)
    src = tmp_path / "split.npz"
    np.savez(src, positions=positions, faces=faces, fps=np.float64(anim.fps))
    out = tmp_path / "report"
    assert main(["compare", str(src), "-p", "ffv1-lossless", "--no-baselines", "--size", str(SIZE),
                 "--eval-frames", "2", "-o", str(out), "-q", *weld]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["settings"]["weld_tolerance"] == tolerance
    (run,) = doc["runs"]
    assert run["status"] == "ok" and run["bpv"] == pytest.approx(8 * run["bytes"] / (vertices * 4))


# ---------------------------------------------------------------- jobs side by side

def test_jobs_in_processes_give_the_same_files(tmp_path):
    anim = deforming_sphere(frames=4)
    chart = build_chart(anim, chart_grid(SIZE), ChartOptions(), max_grid=SIZE - 1)
    jobs = [Job("video", "wavelet", r) for r in RATES]
    runs = {}
    for workers in (1, 2):
        folder = tmp_path / f"w{workers}"
        folder.mkdir()
        ctx = Context(anim, single_atlas(chart, SIZE), SIZE, [0, 3], folder)
        done = []
        runs[workers] = execute(ctx, jobs, workers, progress=lambda k, n: done.append((k, n)))
        assert done[-1] == (2, 2)
    assert [r.name for r in runs[2]] == [r.name for r in runs[1]]  # job order, whatever finished first
    for a, b in zip(runs[1], runs[2]):
        assert a.ok and b.ok
        assert Path(a.file).read_bytes() == Path(b.file).read_bytes()
        # the same meshes; pymeshlab's random surface samples differ between processes (about 0.05 dB)
        assert a.errors["psnr"] == pytest.approx(b.errors["psnr"], abs=0.2)


# ---------------------------------------------------------------- pictures

@pytest.mark.parametrize("backend", ["matplotlib", "pyvista"])
def test_renders_show_the_mesh_in_its_colours(backend):
    if backend == "pyvista" and not opengl_works():
        pytest.skip("no offscreen OpenGL here")
    anim = deforming_sphere(frames=1, subdivisions=2)
    v = anim.positions[0]
    view = view_of(v)
    grey = render(v, anim.faces, view, size=(160, 120), backend=backend)
    hot = render(v, anim.faces, view, scalars=np.full(len(v), 1.0), cmap="viridis", clim=(1e-3, 1.0),
                 size=(160, 120), backend=backend)
    assert grey.shape == hot.shape == (120, 160, 3) and grey.dtype == np.uint8
    ink = np.any(grey < 250, axis=2)
    assert 0.05 < ink.mean() < 0.95  # the mesh is in the picture, not filling it
    yellow = (hot[..., 0] > 150) & (hot[..., 1] > 150) & (hot[..., 2] < 120)  # viridis' top is yellow
    assert yellow.sum() > 0.3 * ink.sum()


def test_pictures_show_a_codec_at_a_low_and_a_high_rate():
    from geovideo_bridge.compare.pictures import pictured_runs
    from geovideo_bridge.compare.runs import Run

    def run(family, bpv, psnr, target):
        return Run(name=f"{family} {bpv}", family=family, kind="video", codec=family, target_bpv=target, bpv=bpv,
                   bytes=1, n_frames=1, frames=[0], errors={"psnr": [psnr], "rms_pct": [0.1], "hausdorff_pct": [0.2]},
                   file="x.mkv")

    runs = [run("exr-half", 290.0, 74.0, None),  # one setting only, and the best PSNR of all
            run("wavelet", 1.0, 49.0, 1.0), run("wavelet", 8.0, 66.0, 8.0),
            run("x265-crf", 1.0, 46.0, 1.0), run("x265-crf", 8.0, 63.0, 8.0)]
    shown = pictured_runs(runs, 8.0)
    assert [r.name for r in shown] == ["wavelet 1.0", "wavelet 8.0"]


def claim_runs(family, kind, points):
    from geovideo_bridge.compare.runs import Run

    return [Run(name=f"{family} {bpv}", family=family, kind=kind, codec=family, bpv=bpv, bytes=1, n_frames=1,
                frames=[0], errors={"psnr": [psnr], "rms_pct": [0.1], "hausdorff_pct": [0.2]}) for bpv, psnr in points]


def test_pca_below_8_bpv_bounds_pca_at_8_bpv_from_above():
    from geovideo_bridge.compare.claims import video_vs_pca

    pca = claim_runs("pca", "baseline", [(2.9, 34.5), (4.0, 50.7)])  # not measured at 8 bpv
    found = video_vs_pca(claim_runs("wavelet", "video", [(1.0, 40.0), (3.0, 45.0)]) + pca)
    assert found["holds"] is False and "at 4.00 bpv, its highest rate" in found["text"] and "50.7 dB" in found["text"]
    better = video_vs_pca(claim_runs("wavelet", "video", [(1.0, 58.0), (3.0, 66.0)]) + pca)
    assert better["holds"] is None and "says nothing" in better["text"]


def test_equal_rate_claim_says_who_wins_and_by_how_much():
    from geovideo_bridge.compare.claims import video_vs_pca_equal_rate

    videos = claim_runs("wavelet", "video", [(0.5, 50.0), (1.0, 56.0), (2.0, 62.0)])
    pca = claim_runs("pca", "baseline", [(0.5, 52.0), (1.0, 55.0), (2.0, 66.0)])
    for r in pca:
        r.bytes, r.params = 1000, {"connectivity_bytes": 100}  # a tenth of the stream
    naive = claim_runs("pca 16-bit, no entropy coding", "baseline", [(0.5, 20.0), (2.0, 30.0)])
    found = video_vs_pca_equal_rate(videos + pca + naive)
    text = found["text"]
    assert found["holds"] is False and "wins at 1 of 3 rates" in text
    assert "at 0.50 bpv careful PCA 52.0 dB (0.05 bpv of it the faces), wavelet 50.0 dB (PCA wins by 2.0 dB" in text
    assert "at 1.00 bpv careful PCA 55.0 dB (0.10 bpv of it the faces), wavelet 56.0 dB (wavelet wins by 1.0" in text
    assert "without entropy coding 25.0 dB" in text  # interpolated in log bpv
    assert video_vs_pca_equal_rate(videos)["holds"] is None
    assert "(PCA not run)" in video_vs_pca_equal_rate(videos)["text"]  # --no-baselines
    failed = claim_runs("pca", "baseline", [(1.0, 55.0)])
    failed[0].status = "failed"
    assert "(PCA no successful runs)" in video_vs_pca_equal_rate(videos + failed)["text"]
