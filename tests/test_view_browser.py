"""gvb view's page in a real browser (headless Chromium, WebGL2 in software through SwiftShader):
it plays (the frame counter advances) and draws (the canvas differs from the background, and
between two frames); a screenshot is kept under the test's tmp_path. Skips where no Chromium is
installed."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from geovideo_bridge.formats import load_animation
from geovideo_bridge.pipeline import pack
from geovideo_bridge.view import build_page, write_page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (Debian: apt-get install chromium)")
SPHERE = Path(__file__).resolve().parents[1] / "samples" / "sphere.npz"
BACKGROUND = np.array([32, 36, 42])  # the page's clear colour (0.125, 0.141, 0.165)

# after a second of playing: the frames advanced so far, then frames 0 and 8 drawn and read back
PROBE = """<script>addEventListener("load", () => setTimeout(() => {
  const b = document.body, p = window.gvbPlayer;
  b.dataset.played = b.dataset.advanced || 0;
  if (!p) return;
  p.pause();
  p.show(0); b.dataset.shot0 = p.canvas.toDataURL();
  p.show(8); b.dataset.shot8 = p.canvas.toDataURL();
}, 1000));</script>"""


def chromium(*args: str, profile) -> subprocess.CompletedProcess:
    # no GPU here: ANGLE on SwiftShader gives WebGL2 in software (--use-gl=swiftshader gives none)
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                           "--enable-unsafe-swiftshader", "--disable-background-networking",
                           f"--user-data-dir={profile}", *args], capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def player(tmp_path_factory) -> Path:
    """The page of samples/sphere.npz (16 frames) packed at 65 x 65."""
    out = tmp_path_factory.mktemp("view-browser")
    pack(load_animation(SPHERE), out / "sphere.mkv", size=65)
    write_page(build_page(out / "sphere.mkv"), out / "player.html")
    return out / "player.html"


def png(data_url: str) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data_url.split(",", 1)[1]))).convert("RGB"))


def test_the_page_plays_and_draws_the_mesh(player):
    probed = player.with_name("probed.html")
    probed.write_text(player.read_text().replace("</body>", PROBE + "</body>"))
    dom = chromium("--window-size=640,520", "--virtual-time-budget=5000", "--dump-dom", probed.as_uri(),
                   profile=player.parent / "profile").stdout
    body = re.search(r"<body([^>]*)>", dom)
    assert body, dom[:500]
    attrs = dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))
    assert "error" not in attrs and attrs.get("ready") == "1", attrs.get("error")
    assert attrs["frames"] == "16" and int(attrs["played"]) >= 2  # it played
    assert attrs["frame"] == "8"
    first, other = png(attrs["shot0"]), png(attrs["shot8"])
    assert first.shape == other.shape and first.shape[1] > 300
    for shot in (first, other):
        mesh = np.abs(shot.astype(int) - BACKGROUND).max(axis=2) > 12
        assert 0.03 < mesh.mean() < 0.8  # a lit surface in the middle, background around it
        assert len(np.unique(shot[mesh], axis=0)) > 50  # shaded, not one flat colour
    assert (np.abs(first.astype(int) - other.astype(int)).max(axis=2) > 12).mean() > 0.002  # it moved


def test_screenshot_of_the_page(player):
    shot = player.with_name("player.png")
    chromium("--hide-scrollbars", f"--screenshot={shot}", "--window-size=900,700", "--virtual-time-budget=2000",
             player.as_uri(), profile=player.parent / "profile")
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (700, 900)
    canvas = img[:600]
    assert (np.abs(canvas - BACKGROUND).max(axis=2) > 12).mean() > 0.03  # the mesh
    assert (img[-30:].max(axis=2) > 200).mean() > 0.01  # the control bar's text and button
