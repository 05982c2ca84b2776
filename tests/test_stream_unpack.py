"""Unpacking a stream codec's file the fast way gives the same bits as the plain way: vertices
looked up from the decoded samples (gim/lookup.py), the track read as YUV4MPEG into reused
buffers (ffmpeg.Y4mReader), ffmpeg started before the decoder's imports (`gvb unpack`)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from geovideo_bridge import ffmpeg
from geovideo_bridge.cli import main
from geovideo_bridge.coding.depth import from_12bit
from geovideo_bridge.ffmpeg import Y4M_FRAME, Y4mReader, picture_bytes
from geovideo_bridge.formats.npz import write_npz
from geovideo_bridge.gim.gridmesh import grid_mesh
from geovideo_bridge.gim.lookup import sample_vertices
from geovideo_bridge.gim.seams import closed_vertices
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.pipeline.unpack import decode_codes, mesh_reader, open_packed, sampled_vertices
from geovideo_bridge.samples import deforming_sphere

SIZE = 33


def test_looked_up_vertices_are_closed_vertices_bit_for_bit():
    rng = np.random.default_rng(4)
    groups = [[p, p + SIZE * (SIZE - 1)] for p in range(1, SIZE - 1)]
    groups += [[0, SIZE - 1, SIZE * (SIZE - 1), SIZE * SIZE - 1], [5, 40]]  # pixel 5 in two groups: the last wins
    mesh = grid_mesh(SIZE, groups[:-1])
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 3.0, 2.5])
    table = from_12bit(np.arange(1 << 16, dtype=np.uint16))  # samples above 4095 clip, as from_12bit does
    planes = rng.integers(0, 4200, (3, SIZE * SIZE)).astype(np.uint16)
    codes = table[planes].transpose(1, 0).reshape(SIZE, SIZE, 3).astype(np.float64)
    for bits in (16, 12):  # 12: codes above the code range clip
        want = closed_vertices(groups, mesh.vertex_pixels, lo, hi, bits)(codes)
        got = sample_vertices(groups, mesh.vertex_pixels, lo, hi, bits, table, SIZE)(planes)
        assert got.dtype == np.float64 and np.array_equal(got, want)
        single = sample_vertices(groups, mesh.vertex_pixels, lo, hi, bits, table, SIZE, np.float32)
        assert np.array_equal(single(planes), want.astype(np.float32))
    assert np.array_equal(sample_vertices([], mesh.vertex_pixels, lo, hi, 16, table, SIZE)(planes),
                          closed_vertices([], mesh.vertex_pixels, lo, hi, 16)(codes))


@pytest.fixture(scope="module")
def x265_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("x265")
    return pack(deforming_sphere(frames=5, subdivisions=2), folder / "x.mkv", preset="x265-crf", size=SIZE).path


def test_x265_vertices_looked_up_from_the_samples_are_the_decoded_ones(x265_file):
    file, sideband = open_packed(x265_file)
    reader = mesh_reader(file, sideband)
    plain = [reader.from_codes(codes) for _, codes in decode_codes(file, sideband)]
    fast = sampled_vertices(file, sideband, reader, list(range(sideband.frames)))
    assert fast is not None
    got = list(fast)
    assert [t for t, _ in got] == list(range(5))
    assert all(np.array_equal(a, b) for a, (_, b) in zip(plain, got, strict=True))
    assert sampled_vertices(file, sideband, reader, [0, 2]) is None  # a selection: the plain path


def test_x265_vertices_at_level_1_looked_up_from_full_size_samples_are_the_decoded_ones(x265_file):
    file, sideband = open_packed(x265_file)
    reader = mesh_reader(file, sideband, level=1)
    plain = [reader.from_codes(codes) for _, codes in decode_codes(file, sideband, level=1)]
    assert plain[0].shape == (reader.n_vertices, 3) and reader.n_vertices < mesh_reader(file, sideband).n_vertices
    fast = sampled_vertices(file, sideband, reader, list(range(sideband.frames)), level=1)
    assert fast is not None
    got = [v for _, v in fast]
    assert len(got) == 5 and all(np.array_equal(a, b) for a, b in zip(plain, got, strict=True))


def test_gvb_unpack_of_x265_writes_the_unpacked_positions_without_a_probe(x265_file, tmp_path):
    out = tmp_path / "o.npz"
    code = ("import sys; from geovideo_bridge.cli import main; "
            f"main(['unpack', {str(x265_file)!r}, '-o', {str(out)!r}, '--format', 'npz', '-q']); "
            "print(sorted(m for m in ('scipy', 'trimesh', 'PIL', 'av') if m in sys.modules))")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert printed.strip().splitlines()[-1] == "[]"  # PyAV's probe is not needed: the YUV4MPEG header says it
    d = unpack(x265_file)
    ref = write_npz(tmp_path / "ref.npz", d.faces, d.positions, d.uv, d.faces_uv, d.fps)
    assert out.read_bytes() == ref.read_bytes()
    assert main(["unpack", str(x265_file), "-o", str(tmp_path / "again.npz"), "--format", "npz", "-q"]) == 0
    assert (tmp_path / "again.npz").read_bytes() == ref.read_bytes()  # in process: ffmpeg started early too


def test_gvb_unpack_as_the_console_script_ends_at_once_with_its_output_whole(x265_file, tmp_path):
    out = tmp_path / "o.npz"
    script = "import sys; from geovideo_bridge.cli import main; sys.exit(main())"  # as the gvb script runs
    done = subprocess.run([sys.executable, "-c", script, "unpack", str(x265_file), "-o", str(out), "--format", "npz"],
                          capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith(f"{out}: 1 file(s), 5 frames")  # flushed before the exit
    d = unpack(x265_file)
    ref = write_npz(tmp_path / "ref.npz", d.faces, d.positions, d.uv, d.faces_uv, d.fps)
    assert out.read_bytes() == ref.read_bytes()
    again = subprocess.run([sys.executable, "-c", script, "unpack", str(x265_file), "-o", str(out), "--format", "npz"],
                           capture_output=True, text=True)
    assert again.returncode == 2 and "already exists" in again.stderr  # a failure exits as usual


def test_hevc_decodes_on_the_cores_but_one_with_the_same_pictures(x265_file):
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert ffmpeg.decode_threads("V_MPEGH/ISO/HEVC") == max(1, cores - 1)
    assert ffmpeg.decode_threads("V_FFV1") is None  # slices: every core, as ffmpeg chooses

    def pictures(threads):
        reader = Y4mReader(x265_file, threads)
        try:
            return [bytes(buf) for buf in reader.buffers()]
        finally:
            reader.close()

    assert pictures(1) == pictures(None) == pictures(2)


def test_y4m_reader_reuses_released_buffers_and_stops_ffmpeg_when_closed(x265_file, monkeypatch):
    monkeypatch.setattr(ffmpeg, "AHEAD_BYTES", 1)  # two pictures ahead at most
    reader = Y4mReader(x265_file)
    assert reader.header() == (SIZE, SIZE, "yuv444p12le")
    seen = []
    for buf in reader.buffers():
        assert len(buf) == len(Y4M_FRAME) + picture_bytes("yuv444p12le", SIZE, SIZE)
        seen.append(id(buf))
        reader.release(buf)
    assert len(seen) == 5 and len(set(seen)) <= 3  # two ahead and the one being read
    reader.close()
    early = Y4mReader(x265_file)
    next(early.buffers())
    early.close()  # mid-stream
    assert early._proc.returncode is not None
