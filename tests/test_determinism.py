"""Determinism: packing is byte-identical across processes, decoding bit-exact across runs, and the golden
files of every format version still decode to their hashes."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.pipeline import read_header, unpack

from conftest import DATA


def sha256(array: np.ndarray, dtype: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=dtype).tobytes()).hexdigest()


# ---------------------------------------------------------------- determinism


PACK_SCRIPT = """
import sys
from dataclasses import replace
from pathlib import Path
from geovideo_bridge.pipeline import pack
from geovideo_bridge.samples import deforming_sphere
for preset in sys.argv[2:]:
    pack(deforming_sphere(frames=4, subdivisions=2), Path(sys.argv[1]) / f"{preset}.mkv", preset=preset, size=33)
"""
DETERMINISM_PRESETS = ("ffv1-lossless", "wavelet", "j2k-lossy")


def test_packing_is_byte_identical_across_processes(tmp_path):
    digests = []
    for run, seed in ((1, "1"), (2, "2")):
        folder = tmp_path / f"run{run}"
        folder.mkdir()
        env = {**os.environ, "PYTHONHASHSEED": seed}
        done = subprocess.run([sys.executable, "-c", PACK_SCRIPT, str(folder), *DETERMINISM_PRESETS], env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        digests.append({p: hashlib.sha256((folder / f"{p}.mkv").read_bytes()).hexdigest() for p in DETERMINISM_PRESETS})
    assert digests[0] == digests[1]
    assert len(set(digests[0].values())) == len(DETERMINISM_PRESETS)


@pytest.mark.parametrize("preset", ["ffv1-lossless", "wavelet", "j2k-lossless"])
def test_decoding_is_bit_exact_across_runs(tiny, preset):
    first, second = unpack(tiny[preset]), unpack(tiny[preset])
    assert sha256(first.positions, "<f8") == sha256(second.positions, "<f8")
    assert sha256(first.faces, "<i8") == sha256(second.faces, "<i8")


# ---------------------------------------------------------------- golden files


GOLDEN = json.loads((DATA / "golden.json").read_text())


@pytest.mark.parametrize("name", sorted(GOLDEN["files"]))
def test_golden_file_still_decodes_to_the_same_hash(name):
    want = GOLDEN["files"][name]
    path = DATA / name
    assert hashlib.sha256(path.read_bytes()).hexdigest() == want["file_sha256"], \
        "the golden file changed: regenerate it and golden.json together (tests/data/make_golden.py)"
    d = unpack(path)
    assert list(d.positions.shape) == want["positions_shape"] and list(d.faces.shape) == want["faces_shape"]
    assert sha256(d.positions, "<f8") == want["positions_sha256"]
    assert sha256(d.faces, "<i8") == want["faces_sha256"]


def test_golden_files_are_small_and_cover_lossless_lossy_and_every_version():
    read = {name: read_header(DATA / name) for name in GOLDEN["files"]}
    kinds = {(sb.version, sb.codec.name, sb.codec.lossless) for sb in read.values()}
    assert kinds == {(v, "ffv1", True) for v in (1, 2)} | {(v, "wavelet", False) for v in (1, 2, 3)}
    assert all(sb.version == GOLDEN["files"][name]["version"] for name, sb in read.items())
    assert all((DATA / name).stat().st_size < 100_000 for name in GOLDEN["files"])
    assert all("P" in sb.frame_types for sb in read.values() if sb.codec.name == "wavelet")  # prediction is covered
    assert [name for name, sb in read.items() if sb.atlas is not None] == ["golden-v2-multipart.mkv",
                                                                            "golden-v3-multipart.mkv"]  # several charts
    assert [name for name, sb in read.items() if sb.coding.affine == "chart"] == ["golden-v3-multipart.mkv"]
    for old, new in (("golden-ffv1.mkv", "golden-v2-ffv1.mkv"), ("golden-wavelet.mkv", "golden-v2-wavelet.mkv")):
        # the same input in both versions: the same meshes (version 2 changed only how the sideband is stored)
        assert GOLDEN["files"][old]["positions_sha256"] == GOLDEN["files"][new]["positions_sha256"]
        assert read[old] == read[new] and (DATA / new).stat().st_size < (DATA / old).stat().st_size


@pytest.mark.parametrize("name", ["golden-wavelet.mkv", "golden-v2-wavelet.mkv"])
def test_gvb_info_and_unpack_open_every_version(tmp_path, capsys, name):
    path = DATA / name
    version = GOLDEN["files"][name]["version"]
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    header, arrays = open_gvb(path).sideband_parts()
    assert f"format version {version})" in out
    assert (f"sideband:    {len(header)} bytes (JSON)" if version == 1 else
            f"sideband:    {len(header) + len(arrays)} bytes ({len(header)} JSON header + {len(arrays)} arrays)") in out
    assert main(["unpack", str(path), "-o", str(tmp_path / "out.npz"), "--format", "npz", "-q"]) == 0
    assert np.load(tmp_path / "out.npz")["positions"].shape == tuple(GOLDEN["files"][name]["positions_shape"])
