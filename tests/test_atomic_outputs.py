"""Outputs: an existing output is kept without --force, outputs get the usual permissions, and an error,
Ctrl-C or SIGTERM during pack leaves neither a partial output nor temporary files nor ffmpeg behind."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from geovideo_bridge.atomic import AtomicOutput, atomic_dir, refuse_overwrite, signals_deferred
from geovideo_bridge.cli import main
from geovideo_bridge.pipeline import read_header
from geovideo_bridge.samples import deforming_sphere

from conftest import error_of, one_line_cli_error


def sha256(array: np.ndarray, dtype: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=dtype).tobytes()).hexdigest()


# ---------------------------------------------------------------- --force


def test_refuse_overwrite(tmp_path):
    f = tmp_path / "x.mkv"
    refuse_overwrite(f, force=False)  # nothing there
    f.write_bytes(b"old")
    assert error_of(refuse_overwrite, f, False) == f"{f}: already exists (use --force to overwrite)"
    refuse_overwrite(f, force=True)
    d = tmp_path / "frames"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    refuse_overwrite(d, False, "frame_*.obj")  # a folder without frames is no output of ours
    (d / "frame_0001.obj").write_text("v 0 0 0\n")
    assert error_of(refuse_overwrite, d, False, "frame_*.obj") == f"{d}: already exists (use --force to overwrite)"


def test_pack_unpack_chart_keep_an_existing_output_without_force(tmp_path, capsys, tiny):
    a = deforming_sphere(frames=4, subdivisions=2)
    src = tmp_path / "in.npz"
    np.savez(src, positions=a.positions, faces=a.faces)
    out = tmp_path / "x.mkv"
    out.write_bytes(b"previous")
    side = tmp_path / "y.gvb.json"
    side.write_text("{}")
    line = one_line_cli_error(capsys, "pack", str(src), "-o", str(out), "--size", "33", "-q")
    assert line == f"{out}: already exists (use --force to overwrite)" and out.read_bytes() == b"previous"
    line = one_line_cli_error(capsys, "pack", str(src), "-o", str(tmp_path / "y.mkv"), "--size", "33", "-q", "--sidecar")
    assert line == f"{side}: already exists (use --force to overwrite)" and not (tmp_path / "y.mkv").exists()
    assert main(["pack", str(src), "-o", str(out), "--size", "33", "-q", "--force"]) == 0
    assert read_header(out).frames == 4

    frames = tmp_path / "frames"
    assert main(["unpack", str(out), "-o", str(frames), "-q"]) == 0
    first = (frames / "frame_0001.obj").read_bytes()
    (frames / "frame_0001.obj").write_bytes(b"edited")
    line = one_line_cli_error(capsys, "unpack", str(out), "-o", str(frames), "-q")
    assert line == f"{frames}: already exists (use --force to overwrite)"
    assert (frames / "frame_0001.obj").read_bytes() == b"edited"
    assert main(["unpack", str(out), "-o", str(frames), "-q", "--force"]) == 0
    assert (frames / "frame_0001.obj").read_bytes() == first
    assert main(["unpack", str(out), "-o", str(tmp_path / "one"), "--format", "npz", "-q"]) == 0
    line = one_line_cli_error(capsys, "unpack", str(out), "-o", str(tmp_path / "one.npz"), "--format", "npz", "-q")
    assert line == f"{tmp_path / 'one.npz'}: already exists (use --force to overwrite)"

    chart = tmp_path / "chart.npz"
    chart.write_bytes(b"old chart")
    line = one_line_cli_error(capsys, "chart", str(src), "-o", str(chart), "--size", "33", "-q")
    assert line == f"{chart}: already exists (use --force to overwrite)" and chart.read_bytes() == b"old chart"
    assert main(["chart", str(src), "-o", str(chart), "--size", "33", "-q", "--force"]) == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries


def test_outputs_get_the_permissions_open_would_give(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    with AtomicOutput(tmp_path / "a.mkv") as tmp:
        Path(tmp).write_bytes(b"data")
    with atomic_dir(tmp_path / "frames", "frame_*.obj") as folder:
        (folder / "frame_0001.obj").write_text("v 0 0 0\n")
    assert (tmp_path / "a.mkv").stat().st_mode & 0o777 == 0o666 & ~umask  # not tempfile's 0600
    assert (tmp_path / "frames").stat().st_mode & 0o777 == 0o777 & ~umask  # not 0700


# ---------------------------------------------------------------- signals


def test_signals_in_a_commit_wait_for_its_end():
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        pytest.skip("SIGINT is ignored in this process (started in the background by a shell without job control)")
    done = []
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
            done.append("the block ran to its end")
    assert done == ["the block ran to its end"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def children_naming(text: str) -> list[str]:
    """Command lines of running processes that mention text (Linux /proc)."""
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
        except OSError:
            continue
        if text in cmd:
            found.append(cmd)
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc to look for ffmpeg")
@pytest.mark.parametrize("sig, rc, last", [(signal.SIGINT, 130, "gvb: interrupted"),
                                           (signal.SIGTERM, 143, "gvb: terminated")])
def test_a_signal_during_pack_leaves_nothing_behind(tmp_path, sig, rc, last):
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        pytest.skip("SIGINT is ignored in this process, so it would be in gvb too")
    a = deforming_sphere(frames=400, subdivisions=2)
    src = tmp_path / "in.npz"
    np.savez(src, positions=a.positions, faces=a.faces)
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "geovideo_bridge.cli", "pack", str(src), "-o", str(out / "x.mkv"),
                             "--size", "129", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not any(out.iterdir()):  # the temporary output appears when encoding starts
            assert proc.poll() is None, f"pack ended before writing: {proc.communicate()}"
            assert time.monotonic() < deadline, "no temporary file after 120 s"
            time.sleep(0.02)
        time.sleep(0.3)
        assert [p.name for p in out.iterdir() if p.name.startswith(".gvb-")], "encoding already over"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == rc, err
    assert err.splitlines()[-1] == last and "Traceback" not in err
    assert list(out.iterdir()) == []
    assert children_naming(str(out)) == []  # ffmpeg was stopped too
