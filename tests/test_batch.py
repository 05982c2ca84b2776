"""`gvb batch` on Dask: one .mkv per input byte-identical to single `gvb pack` runs, one chart per
connectivity, a failed input reported in summary.csv without stopping the others (exit 1)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from distributed import LocalCluster  # noqa: E402

from geovideo_bridge.batch import output_name  # noqa: E402
from geovideo_bridge.cli import main  # noqa: E402
from geovideo_bridge.samples import bending_torus, deforming_sphere  # noqa: E402

PACK = ["--size", "65", "-p", "wavelet", "--bpv", "4", "--gop", "4"]


def write_npz(path: Path, anim, positions=None) -> str:
    np.savez(path, positions=anim.positions if positions is None else positions, faces=anim.faces)
    return str(path)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, str]:
    """Two spheres with one connectivity and different motion, a torus, a file that is no npz."""
    d = tmp_path_factory.mktemp("inputs")
    sphere = deforming_sphere(frames=8)
    bad = d / "broken.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    return {"walk": write_npz(d / "walk.npz", sphere),
            "run": write_npz(d / "run.npz", sphere, 1.5 * sphere.positions[::-1, :, [1, 2, 0]]),
            "torus": write_npz(d / "torus.npz", bending_torus(frames=6)),
            "broken": str(bad)}


def summary(folder: Path) -> dict[str, dict]:
    with open(folder / "summary.csv", newline="") as f:
        return {row["name"]: row for row in csv.DictReader(f)}


@pytest.fixture(scope="module")
def batched(inputs, tmp_path_factory):
    """gvb batch of every input on a local cluster of 2 worker processes: (exit status, stderr, DIR)."""
    out = tmp_path_factory.mktemp("batch") / "out"
    capture = pytest.MonkeyPatch()
    lines = []
    capture.setattr("geovideo_bridge.cli._say", lambda quiet: lines.append)
    try:
        status = main(["batch", *inputs.values(), "-o", str(out), "--workers", "2", *PACK])
    finally:
        capture.undo()
    return status, lines, out


def test_every_input_has_a_row_and_the_broken_one_failed(batched, inputs):
    status, lines, out = batched
    rows = summary(out)
    assert status == 1
    assert list(rows) == list(inputs)
    assert rows["broken"]["status"] == "failed"
    assert rows["broken"]["message"].startswith(f"{inputs['broken']}: cannot read npz file")
    for name in ("walk", "run", "torus"):
        assert rows[name]["status"] == "ok", rows[name]
        assert int(rows[name]["bytes"]) == (out / f"{name}.mkv").stat().st_size
    assert rows["walk"]["frames"] == "8" and rows["torus"]["frames"] == "6"
    assert not (out / "broken.mkv").exists()
    assert sum(line.startswith("[") for line in lines) == 4  # one line per finished input


def test_one_chart_per_connectivity(batched, inputs):
    _, lines, out = batched
    rows = summary(out)
    charts = sorted(p.name for p in (out / ".charts").iterdir())
    assert len(charts) == 2
    assert rows["walk"]["chart"] == rows["run"]["chart"] != rows["torus"]["chart"]
    made = [line for line in lines if line.startswith("chart ")]
    assert len(made) == 2 and made[0].endswith(f"computed from {inputs['walk']}")  # the first in input order


def test_outputs_equal_single_packs(batched, inputs, tmp_path):
    _, _, out = batched
    rows = summary(out)
    for name in ("walk", "run", "torus"):
        single = tmp_path / f"{name}.mkv"
        assert main(["pack", inputs[name], "-o", str(single), "--chart", str(out / rows[name]["chart"]), *PACK,
                     "-q"]) == 0
        assert single.read_bytes() == (out / f"{name}.mkv").read_bytes(), name
    # the first input of a connectivity: as `gvb pack` without a chart, which builds the same one
    assert main(["pack", inputs["walk"], "-o", str(tmp_path / "plain.mkv"), *PACK, "-q"]) == 0
    assert (tmp_path / "plain.mkv").read_bytes() == (out / "walk.mkv").read_bytes()


def test_an_existing_cluster_and_one_chart_for_all(batched, inputs, tmp_path):
    """--scheduler: the tasks run on a cluster started elsewhere; --chart: the torus cannot use the
    spheres' chart and fails alone."""
    _, _, out = batched
    chart = out / summary(out)["walk"]["chart"]
    names = ("walk", "run", "torus")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        status = main(["batch", *(inputs[n] for n in names), "-o", str(tmp_path), "--chart", str(chart),
                       "--scheduler", cluster.scheduler_address, *PACK, "-q"])
    rows = summary(tmp_path)
    assert status == 1
    assert [rows[n]["status"] for n in names] == ["ok", "ok", "failed"]
    assert "chart was computed for another mesh" in rows["torus"]["message"]
    assert (tmp_path / "run.mkv").read_bytes() == (out / "run.mkv").read_bytes()
    assert not list(tmp_path.glob(".gvb-*")) and not (tmp_path / ".charts").exists()


def test_refusals_before_any_cluster_starts(batched, inputs, tmp_path, capsys):
    _, _, out = batched
    other = tmp_path / "walk.npz"
    other.write_bytes(Path(inputs["walk"]).read_bytes())
    assert main(["batch", inputs["walk"], str(other), "-o", str(tmp_path / "o"), *PACK]) == 2
    assert "would both be written to" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # a refused batch makes no folder
    assert main(["batch", inputs["walk"], "-o", str(other), *PACK]) == 2
    assert "walk.npz: is not a folder" in capsys.readouterr().err
    assert main(["batch", inputs["walk"], "-o", str(out), *PACK]) == 2
    assert "already exists (use --force to overwrite)" in capsys.readouterr().err
    assert main(["batch", inputs["walk"], "-o", str(tmp_path / "o"), "-p", "no-such-preset"]) == 2


def test_without_a_size_each_input_gets_the_one_pack_chooses(inputs, tmp_path):
    """No --size: the sizes are chosen per input, as gvb pack chooses them (the early check of the
    size is skipped, not run on None)."""
    coding = ["-p", "wavelet", "--bpv", "4", "--gop", "4", "-q"]
    assert main(["batch", inputs["torus"], "-o", str(tmp_path / "b"), "--workers", "1", *coding]) == 0
    assert main(["pack", inputs["torus"], "-o", str(tmp_path / "torus.mkv"), *coding]) == 0
    assert (tmp_path / "b" / "torus.mkv").read_bytes() == (tmp_path / "torus.mkv").read_bytes()


def test_a_file_that_missed_its_target_rate_says_so(inputs, tmp_path):
    """An ok row whose --bpv its preset cannot reach (the sideband alone is more) says by how much."""
    from geovideo_bridge.batch import BatchOptions, Outcome, pack_input, rate_missed

    opts = BatchOptions(preset="wavelet", size=65, overrides={"bpv": 0.05, "gop": 4})
    row = pack_input(inputs["torus"], opts, Outcome(value=""), str(tmp_path / "torus.mkv"))
    assert row.status == "ok" and row.bpv > 0.05 * 1.05
    assert row.message == rate_missed(row.bpv, 0.05) and "off --bpv 0.05: the closest this preset gets" in row.message
    assert row.message in row.line()
    assert rate_missed(4.1, 4.0) == "" and rate_missed(4.1, None) == ""


@pytest.mark.parametrize("path, name", [("a/walk.npz", "walk"), ("frames/", "frames"),
                                        ("frames/walk_*.obj", "walk"), ("frames/*.obj", "frames")])
def test_output_names(path, name):
    assert output_name(path) == name
