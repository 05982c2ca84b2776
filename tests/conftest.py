"""Shared fixtures: small procedural animations, a session cache of packed files, the shared data folder."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from geovideo_bridge.animation import Animation
from geovideo_bridge.chart.chart import Chart, ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.cli import main
from geovideo_bridge.container.sideband import Sideband
from geovideo_bridge.container.track import check_track, open_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.pipeline import PackResult, pack
from geovideo_bridge.samples import bending_torus, deforming_sphere, waving_sheet

SAMPLE_FRAMES = 6
SAMPLE_FPS = 25.0  # not the default 30, so a test can tell the input's rate from a default
SAMPLE_NAMES = ("sphere", "torus", "sheet")
CLOSED = {"sphere": 0, "torus": 1}  # closed samples and their genus

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def video_codes():
    """decode(codec, path, size): the frames of a stream codec's video track (a video-only or a
    packed file) as uint16 (size, size, 3) code units, lazily; GvbError for another codec or size."""
    def decode(codec, path, size):
        track = open_gvb(path).track
        check_track(track, codec.codec_id, track.size, None, path)  # the CodecID; samples checks the size
        return (codec.from_samples(x) for x in track.samples(0, None, codec.pix_fmt, size))
    return decode


def make_sample(name: str, frames: int = SAMPLE_FRAMES) -> Animation:
    """One of the three procedural samples with few frames, at SAMPLE_FPS."""
    make = {"sphere": deforming_sphere, "torus": bending_torus, "sheet": waving_sheet}[name]
    return replace(make(frames=frames), fps=SAMPLE_FPS, source=f"sample:{name}")


@pytest.fixture(scope="session")
def sample_anims() -> dict[str, Animation]:
    """name -> Animation for sphere (genus 0, closed), torus (genus 1, closed), sheet (open)."""
    return {name: make_sample(name) for name in SAMPLE_NAMES}


@dataclass
class Packed:
    """A sample packed once per session: the input, the chart it was packed with, the result."""

    anim: Animation
    chart: Chart
    size: int
    result: PackResult

    @property
    def path(self) -> Path:
        return self.result.path

    @property
    def sideband(self) -> Sideband:
        return self.result.sideband


def chart_for(anim: Animation, size: int) -> Chart:
    """The chart pack() builds by default for an N x N image (N = size)."""
    return build_chart(anim, chart_grid(size), ChartOptions(), max_grid=size - 1)


@pytest.fixture(scope="session")
def make_chart():
    """make_chart(anim, size) -> the Chart pack() would build for anim at size x size."""
    return chart_for


@pytest.fixture(scope="session")
def packed(sample_anims, tmp_path_factory):
    """packed(name, size) -> Packed; each (name, size) is charted and packed once per session."""
    cache: dict[tuple[str, int], Packed] = {}
    folder = tmp_path_factory.mktemp("packed")

    def get(name: str, size: int = 129) -> Packed:
        key = (name, size)
        if key not in cache:
            anim = sample_anims[name]
            chart = chart_for(anim, size)
            result = pack(anim, folder / f"{name}-{size}.mkv", size=size, chart=chart)
            cache[key] = Packed(anim=anim, chart=chart, size=size, result=result)
        return cache[key]

    return get


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data next to the repository (real research meshes); skips the test if absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data not present")
    return SHARED_DATA


TINY_SIZE = 33
TINY_PRESETS = ("ffv1-lossless", "wavelet", "j2k-lossless", "exr-float")
DATA = Path(__file__).parent / "data"  # golden files and recorded sidebands


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> dict[str, Path]:
    """preset -> the deforming sphere (162 vertices, 4 frames) packed with it at 33 x 33 (one chart for all)."""
    folder = tmp_path_factory.mktemp("tiny")
    anim = deforming_sphere(frames=4, subdivisions=2)
    chart = build_chart(anim, chart_grid(TINY_SIZE), ChartOptions(), max_grid=TINY_SIZE - 1)
    return {p: pack(anim, folder / f"{p}.mkv", preset=p, size=TINY_SIZE, chart=chart).path for p in TINY_PRESETS}


def error_of(call, *args, **kwargs) -> str:
    """The message of the GvbError that call(*args, **kwargs) raises (the test fails if none)."""
    with pytest.raises(GvbError) as e:
        call(*args, **kwargs)
    return str(e.value)


def one_line_cli_error(capsys, *argv) -> str:
    """Run gvb in-process; the one stderr line (exit status 2, nothing on stdout, no traceback)."""
    capsys.readouterr()
    rc = main(list(argv))
    out, err = capsys.readouterr()
    assert rc == 2 and out == "", (rc, out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("gvb: error: "), err
    return lines[0][len("gvb: error: "):]
