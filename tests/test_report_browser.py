"""report.html in a real browser (headless Chromium): every picture loads, the table renders and sorts;
a screenshot is kept under the test's tmp_path. Skips where no Chromium is installed."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from geovideo_bridge.compare.driver import CompareOptions, compare
from geovideo_bridge.samples import deforming_sphere

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (Debian: apt-get install chromium)")

# counts what the page shows, after clicking the bpv heading once, into attributes of <body>
PROBE = """<script>addEventListener("load", () => {
  const b = document.body, images = [...document.images], table = document.querySelector("table#runs");
  b.dataset.images = images.length;
  b.dataset.loaded = images.filter(i => i.complete && i.naturalWidth > 0).length;
  b.dataset.rows = table.tBodies[0].rows.length;
  b.dataset.width = Math.round(table.getBoundingClientRect().width);
  const col = [...table.tHead.rows[0].cells].findIndex(th => th.textContent === "bpv");
  table.tHead.rows[0].cells[col].click();
  b.dataset.sorted = [...table.tBodies[0].rows].map(r => r.cells[col].dataset.v).join(" ");
});</script>"""


def chromium(*args: str, profile) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                           f"--user-data-dir={profile}", *args], capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser")
    anim = deforming_sphere(frames=4)
    # the matplotlib fallback draws the meshes here (the other report test renders through pyvista where it can)
    opts = CompareOptions(presets=("wavelet",), bpvs=(4.0, 16.0), size=33, eval_frames=2, draco_qbits=(8,),
                          picture_backend="matplotlib")
    doc = compare(anim, out / "report", opts)
    return out, doc


def test_every_picture_loads_and_the_table_renders_and_sorts(page):
    out, doc = page
    probed = out / "probed.html"
    probed.write_text((out / "report" / "report.html").read_text().replace("</body>", PROBE + "</body>"))
    dom = chromium("--virtual-time-budget=10000", "--dump-dom", probed.as_uri(), profile=out / "profile").stdout
    body = re.search(r"<body([^>]*)>", dom)
    assert body, dom[:500]
    attrs = dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))
    assert int(attrs["images"]) == 5  # rate-distortion, per frame, speed, renders, residual
    assert attrs["loaded"] == attrs["images"]
    assert int(attrs["rows"]) == len(doc["runs"])
    assert int(attrs["width"]) > 600
    bpvs = [float(v) for v in attrs["sorted"].split()]
    assert bpvs == sorted(bpvs) and len(bpvs) == len(doc["runs"])


def test_screenshot_of_the_page(page):
    out, _ = page
    shot = out / "report.png"
    chromium("--hide-scrollbars", f"--screenshot={shot}", "--window-size=1280,3600",
             (out / "report" / "report.html").as_uri(), profile=out / "profile")
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (3600, 1280)
    # the page is drawn: the white cards on the grey background and dark text both appear in the top half
    top = img[:1800]
    assert (top.min(axis=2) > 250).mean() > 0.2 and (top.max(axis=2) < 80).mean() > 0.002
