"""The lean core install: pack, unpack and info import none of the extras' packages; a command that
needs a missing extra says in one line which to install (exit 2); `gvb info --versions`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from geovideo_bridge import extras
from geovideo_bridge.cli import main
from geovideo_bridge.compare import results

ROOT = Path(__file__).resolve().parents[1]
SPHERE = ROOT / "samples" / "sphere.npz"
EXTRA_MODULES = ("matplotlib", "pyvista", "vtk", "DracoPy", "pymeshlab", "pxr", "dask", "distributed")
# runs gvb's main on sys.argv[1:] with the extras' packages unimportable, as in a core install
WITHOUT_EXTRAS = (f"import sys\nfor m in {EXTRA_MODULES!r}:\n    sys.modules[m] = None\n"
                  "from geovideo_bridge.cli import main\nsys.exit(main(sys.argv[1:]))\n")


def python(code: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=300)


def hint(extra: str) -> str:
    return f'needs the {extra} extra: pip install "geovideo-bridge[{extra}]"'


@pytest.fixture(scope="module")
def core_run(tmp_path_factory):
    """Pack, unpack and describe samples/sphere.npz at 65 x 65 through the CLI in a fresh process;
    its stdout's last line is the JSON list of the extras' modules that got imported."""
    out = tmp_path_factory.mktemp("core")
    code = ("import json, sys\nimport geovideo_bridge, geovideo_bridge.cli\n"
            "from geovideo_bridge.cli import main\n"
            "mkv, frames = sys.argv[1], sys.argv[2]\n"
            "for argv in (['pack', sys.argv[3], '-o', mkv, '--size', '65', '-q'],\n"
            "             ['unpack', mkv, '-o', frames, '-q'], ['info', mkv]):\n"
            "    assert main(argv) == 0, argv\n"
            f"print(json.dumps([m for m in {EXTRA_MODULES!r} if m in sys.modules]))\n")
    proc = python(code, str(out / "s.mkv"), str(out / "frames"), str(SPHERE))
    return proc, out


def test_core_commands_import_no_extra(core_run):
    proc, out = core_run
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[-1]) == []
    assert len(list((out / "frames").glob("frame_*.obj"))) == 16


def test_core_commands_run_without_the_extras(core_run, tmp_path):
    _, out = core_run
    proc = python(WITHOUT_EXTRAS, "unpack", str(out / "s.mkv"), "-o", str(tmp_path / "s.npz"), "--format", "npz",
                  "-q")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "s.npz").is_file()


@pytest.mark.parametrize("argv, message", [
    (["compare", str(SPHERE), "-o", "{tmp}/report", "--quick"], "gvb: error: gvb compare " + hint("compare")),
    (["demo", "-o", "{tmp}/demo"], "gvb: error: gvb demo " + hint("compare")),
    (["batch", str(SPHERE), "-o", "{tmp}/batch"], "gvb: error: gvb batch " + hint("batch")),
    (["pack", "{tmp}/in.usda", "-o", "{tmp}/x.mkv"], "gvb: error: {tmp}/in.usda: reading USD " + hint("usd")),
    (["unpack", "{mkv}", "-o", "{tmp}/out.usda", "--format", "usd"],
     "gvb: error: {tmp}/out.usda: writing USD " + hint("usd")),
])
def test_a_missing_extra_is_one_line(core_run, tmp_path, argv, message):
    fill = {"tmp": str(tmp_path), "mkv": str(core_run[1] / "s.mkv")}
    (tmp_path / "in.usda").write_text("#usda 1.0\n")
    proc = python(WITHOUT_EXTRAS, *[a.format(**fill) for a in argv])
    assert (proc.returncode, proc.stderr, proc.stdout) == (2, message.format(**fill) + "\n", "")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.usda"]  # nothing written


def test_require_passes_with_the_extras_installed():
    for extra in extras.EXTRAS:
        extras.require(extra, "this test")


def test_info_versions(capsys):
    assert main(["info", "--versions", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["geovideo-bridge"] and found["numpy"] and found["imageio-ffmpeg"] and found["av"]
    assert found["ffmpeg"].startswith("ffmpeg version ")
    assert "libavcodec " in found["av libraries"] and "libavformat " in found["av libraries"]
    assert main(["info", "--versions"]) == 0
    text = capsys.readouterr().out
    assert f"ffmpeg:                 {found['ffmpeg']}\n" in text and found["av libraries"] in text
    assert main(["info"]) == 2
    assert capsys.readouterr().err == "gvb: error: gvb info needs a FILE (or --versions)\n"


def test_the_compare_report_names_both_ffmpeg_builds():
    found = results.versions()
    assert found.items() >= extras.versions().items()
    assert found["matplotlib"] and found["vtk"]
