"""gvb view's page builder (no browser): the embedded frames are the decoded codes, levels and frame
selections, the size estimate, the command line's errors and --force."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim.quantize import quantize
from geovideo_bridge.pipeline import levels_of, pack, read_header, unpack
from geovideo_bridge.view import build_page, choose_level, page_estimate
from geovideo_bridge.view.player import META_ALLOWANCE, decode_frames, render

SPHERE = Path(__file__).resolve().parents[1] / "samples" / "sphere.npz"


@pytest.fixture(scope="module")
def sphere_mkv(tmp_path_factory) -> Path:
    """samples/sphere.npz (16 frames of 642 vertices) packed lossless at 65 x 65."""
    out = tmp_path_factory.mktemp("view") / "sphere.mkv"
    pack(load_animation(SPHERE), out, size=65)
    return out


def embedded(html: str) -> tuple[dict, str]:
    """(the page's metadata, the base64 text of its frames)."""
    meta = re.search(r'<script id="gvb-meta" type="application/json">(.*?)</script>', html, re.S).group(1)
    frames = re.search(r'<script id="gvb-frames" type="application/octet-stream">(.*?)</script>', html, re.S).group(1)
    return json.loads(meta), frames


@pytest.mark.parametrize("level, frames", [(0, None), (1, "2:10:2"), (2, "5")])
def test_embedded_frames_are_the_codes_of_the_decoded_images(sphere_mkv, level, frames):
    page = build_page(sphere_mkv, level=level, frames=frames)
    meta, text = embedded(page.html)
    decoded = unpack(sphere_mkv, frames=frames, keep_images=True)
    q = decoded.sideband.quantization
    step = 1 << level
    expected = quantize(decoded.images[:, ::step, ::step], q.bbox_min, q.bbox_max, q.bits)
    n = (65 - 1) // step + 1
    assert meta["size"] == page.size == n and meta["level"] == page.level == level
    codes = decode_frames(text, n)
    assert codes.shape == (len(decoded.frames), n, n, 3)
    np.testing.assert_array_equal(codes, expected)
    assert meta["frames"] == page.frames == decoded.frames
    assert meta["fps"] == pytest.approx(decoded.fps)
    assert meta["bbox_min"] == list(q.bbox_min) and meta["bbox_max"] == list(q.bbox_max) and meta["bits"] == 16
    assert meta["name"] == "sphere.mkv" and meta["bpv"] > 0


def test_frame_selections_and_their_rate(sphere_mkv):
    fps = read_header(sphere_mkv).fps
    page = build_page(sphere_mkv, frames="2:10:2")
    meta, _ = embedded(page.html)
    assert page.frames == [2, 4, 6, 8] and meta["fps"] == pytest.approx(fps / 2)
    assert build_page(sphere_mkv, frames="-3:").frames == [13, 14, 15]


def test_the_size_estimate_bounds_the_page_from_above_within_the_metadata_allowance(sphere_mkv):
    for level, frames in [(0, None), (1, "0:7"), (2, "3:16:4")]:
        page = build_page(sphere_mkv, level=level, frames=frames)
        estimate = page_estimate(page.frames, page.size, "sphere.mkv")
        assert page.bytes <= estimate <= page.bytes + META_ALLOWANCE
        # the frames take 4/3 of 6 bytes a pixel (base64 of uint16 X, Y, Z)
        assert len(embedded(page.html)[1]) == 4 * -(-len(page.frames) * page.size ** 2 * 6 // 3)


def test_the_automatic_level_is_the_finest_under_the_budget(sphere_mkv):
    sideband = read_header(sphere_mkv)
    frames = list(range(16))
    sizes = {level: page_estimate(frames, n, "sphere.mkv") for level, n in [(0, 65), (1, 33), (2, 17)]}
    assert choose_level(sideband, frames, "sphere.mkv") == 0  # 0.6 MB
    assert choose_level(sideband, frames, "sphere.mkv", budget=sizes[0] - 1) == 1
    assert choose_level(sideband, frames, "sphere.mkv", budget=sizes[1]) == 1
    assert choose_level(sideband, frames, "sphere.mkv", budget=sizes[1] - 1) == 2
    assert levels_of(sideband) == 4
    assert choose_level(sideband, frames, "sphere.mkv", budget=1000) == 4  # none fits: the coarsest (5 x 5)
    page = build_page(sphere_mkv, budget=sizes[0] - 1)
    assert page.level == 1 and page.bytes < sizes[0] - 1


def test_the_metadata_cannot_end_its_script_element():
    meta = {"name": "a</script><b>x.mkv", "size": 2, "level": 0, "frames": [0], "fps": 30.0, "bpv": 1.0,
            "bits": 16, "bbox_min": [0, 0, 0], "bbox_max": [1, 1, 1]}
    html = render(meta, np.zeros((1, 2, 2, 3), np.uint16))
    parsed, text = embedded(html)
    assert parsed["name"] == meta["name"]
    assert decode_frames(text, 2).shape == (1, 2, 2, 3)


def test_cli_writes_the_page_and_reports_its_size(sphere_mkv, tmp_path, capsys):
    out = tmp_path / "player.html"
    assert main(["view", str(sphere_mkv), "-o", str(out), "--level", "1", "--frames", "0:8"]) == 0
    said = capsys.readouterr().out
    assert re.search(r"player\.html: [\d.]+ MB, 8 frames at 33x33 \(level 1\)", said), said
    assert embedded(out.read_text())[0]["frames"] == list(range(8))
    assert [p.name for p in tmp_path.iterdir()] == ["player.html"]  # no temporary left behind


def test_cli_refuses_to_overwrite_without_force(sphere_mkv, tmp_path, capsys):
    out = tmp_path / "player.html"
    out.write_text("mine")
    assert main(["view", str(sphere_mkv), "-o", str(out)]) == 2
    assert "already exists (use --force" in capsys.readouterr().err
    assert out.read_text() == "mine"
    assert main(["view", str(sphere_mkv), "-o", str(out), "--force"]) == 0
    assert out.read_text().startswith("<!doctype html>")


@pytest.mark.parametrize("args, message", [
    (["--level", "9"], "level 9 is not available"),
    (["--frames", "40:50"], "frame 40 is out of range"),
])
def test_cli_bad_options_are_one_line_errors(sphere_mkv, tmp_path, capsys, args, message):
    out = tmp_path / "player.html"
    assert main(["view", str(sphere_mkv), "-o", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not list(tmp_path.iterdir())


def test_cli_a_file_that_is_not_a_gvb_file(tmp_path, capsys):
    out = tmp_path / "player.html"
    assert main(["view", str(SPHERE), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gvb: error: {SPHERE}:") and err.count("\n") == 1
    assert not out.exists()
