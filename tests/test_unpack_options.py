"""Levels of detail, frame ranges, --skip-b, the level-of-service table, original connectivity and
the one shared texture (issue 6, items 1-5)."""

from __future__ import annotations

import io
from pathlib import Path
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from geovideo_bridge import cli
from geovideo_bridge.container import ebml
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim.levels import level_pixels
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline import file_info, pack, unpack
from geovideo_bridge.samples import bending_torus, deforming_sphere, textured_sheet

SIZE = 65


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    """Small files of each kind: closed sphere and torus, I/P/B wavelet, affine FFV1, x265 with GOPs."""
    d = tmp_path_factory.mktemp("access")
    sphere, torus = deforming_sphere(frames=24), bending_torus(frames=4)
    slow = replace(sphere, fps=2.0)
    return {
        "sphere": (sphere, pack(sphere, d / "sphere.mkv", size=SIZE, keep_connectivity=True).path),
        "torus": (torus, pack(torus, d / "torus.mkv", size=SIZE, levels=2).path),
        # at 2 fps a GOP of 4 lasts 2 s: Clusters start at keyframes after >= 1 s (blocktrack.py)
        "wavelet-pb": (slow, pack(slow, d / "pb.mkv", preset="wavelet-pb", size=SIZE,
                                  overrides={"gop": 4}).path),
        "ffv1-affine": (sphere, pack(sphere, d / "aff.mkv", preset="ffv1-affine", size=SIZE,
                                     overrides={"gop": 4}).path),
    }


class CountingFile(io.FileIO):
    """A file that adds the bytes it reads to a shared counter."""

    counter = [0]

    def read(self, n=-1):
        data = super().read(n)
        self.counter[0] += len(data)
        return data

    def readinto(self, b):
        n = super().readinto(b)
        self.counter[0] += n or 0
        return n


@pytest.mark.parametrize("name", ["sphere", "torus"])
def test_every_level_of_a_closed_input_is_watertight(packed, name):
    anim, path = packed[name]
    levels = file_info(path)["levels"]
    assert len(levels) >= 2 and levels[1]["size"] == (SIZE - 1) // 2 + 1
    euler = {"sphere": 2, "torus": 0}[name]
    for cost in levels:
        dec = unpack(path, level=cost["level"], frames="0")
        mesh = trimesh.Trimesh(dec.positions[0], dec.faces, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent, f"level {cost['level']}"
        assert mesh.euler_number == euler
        # the level-of-service table, computed from the header, matches what the decoder gives
        assert (cost["vertices"], cost["triangles"]) == (dec.positions.shape[1], len(dec.faces))
        assert cost["mesh_bytes"] == dec.positions[0].nbytes
    with pytest.raises(GvbError, match=f"levels 0..{len(levels) - 1}"):
        unpack(path, level=len(levels))


def test_coarse_level_vertices_are_the_fine_level_pixels(packed):
    _, path = packed["sphere"]
    fine = unpack(path, frames="2", keep_images=True)
    coarse = unpack(path, level=1, frames="2")
    pixels = coarse.grid.vertex_pixels
    r, c = np.divmod(pixels, SIZE)
    assert np.all(r % 2 == 0) and np.all(c % 2 == 0)
    assert np.array_equal(coarse.positions[0], fine.images[0].reshape(-1, 3)[pixels])


def test_a_coarse_level_of_a_lossless_file_is_exactly_its_pixels_and_of_a_wavelet_file_close(packed):
    """Predicted at the level's size: every 2^L-th pixel exactly for the lossless FFV1 file; for
    the wavelet file (its finest bands left out) close to them, well within the level's own
    remeshing error (the torus' samples at level 1 lie about 1/33 of the box apart)."""
    for name in ("ffv1-affine", "wavelet-pb"):
        anim, path = packed[name]
        fine = unpack(path, frames="0:8", keep_images=True)
        coarse = unpack(path, level=1, frames="0:8", keep_images=True)
        step_pixels = fine.images[:, ::2, ::2].reshape(8, -1, 3)[:, level_pixels(coarse.grid.vertex_pixels, SIZE, 1)]
        assert coarse.images.shape == (8, (SIZE - 1) // 2 + 1, (SIZE - 1) // 2 + 1, 3)
        if name == "ffv1-affine":
            assert np.array_equal(coarse.positions, step_pixels)
        else:
            box = np.ptp(anim.positions.reshape(-1, 3), axis=0).max()
            assert 0 < np.sqrt(np.mean((coarse.positions - step_pixels) ** 2)) < 1e-3 * box


@pytest.mark.parametrize("name", ["wavelet-pb", "ffv1-affine"])
def test_a_frame_range_decodes_as_the_full_decode_and_reads_fewer_bytes(packed, monkeypatch, name):
    anim, path = packed[name]
    monkeypatch.setattr(ebml, "open_input", lambda p: CountingFile(p, "r"))
    CountingFile.counter[0] = 0
    full = unpack(path, frames="0:23")  # a range too (not the whole track), so both are read the same way
    read_all = CountingFile.counter[0]
    CountingFile.counter[0] = 0
    part = unpack(path, frames="21:23")  # in the last of six GOPs of 4
    read = CountingFile.counter[0]
    assert part.frames == [21, 22]
    for i, t in enumerate(part.frames):
        assert np.array_equal(part.positions[i], full.positions[t])
    assert np.array_equal(full.positions, unpack(path).positions[:23])  # and the whole-file decode agrees
    assert 0 < read < 0.5 * read_all, f"read {read} of {read_all} bytes"


def test_a_frame_step_halves_the_frame_rate(packed):
    anim, path = packed["wavelet-pb"]
    full = unpack(path)
    step = unpack(path, frames="1::2")
    assert step.frames == list(range(1, anim.n_frames, 2))
    assert step.fps == pytest.approx(full.fps / 2)
    assert np.array_equal(step.positions, full.positions[1::2])


def test_skip_b_gives_the_full_decodes_i_and_p_frames(packed):
    _, path = packed["wavelet-pb"]
    full = unpack(path)
    types = full.sideband.frame_types
    no_b = unpack(path, skip_b=True)
    assert "B" in types
    assert no_b.frames == [t for t, k in enumerate(types) if k != "B"]
    for i, t in enumerate(no_b.frames):
        assert np.array_equal(no_b.positions[i], full.positions[t])
    rates = file_info(path)["rates"]
    assert [r["name"] for r in rates] == ["all frames", "--skip-b"]
    assert rates[1]["frames"] == len(no_b.frames)


@pytest.mark.parametrize("spec,message", [("5:2", "empty"), ("a:b", "whole numbers"), ("0:4:0", "STEP > 0"),
                                          ("40", "out of range")])
def test_bad_frame_selections_are_refused(packed, spec, message):
    _, path = packed["sphere"]
    with pytest.raises(GvbError, match=message):
        unpack(path, frames=spec)


def test_original_connectivity_has_the_input_faces_and_a_small_kg_error(packed, tmp_path):
    anim, path = packed["sphere"]
    dec = unpack(path, original_connectivity=True)
    assert np.array_equal(dec.faces, anim.faces)
    assert dec.positions.shape == anim.positions.shape
    kg = kg_error(anim.positions, dec.positions)
    assert kg < 1.0, kg  # lossless 16-bit at 65 x 65: what is left is the resampling
    # a lossy coding of the same chart has a larger error
    lossy = pack(anim, tmp_path / "lossy.mkv", preset="wavelet", size=SIZE, keep_connectivity=True,
                 overrides={"quality": 400.0})
    assert kg_error(anim.positions, unpack(lossy.path, original_connectivity=True).positions) > kg


def test_the_stored_connectivity_is_counted_in_the_file(packed, tmp_path):
    anim, path = packed["sphere"]
    without = pack(anim, tmp_path / "plain.mkv", size=SIZE)
    assert path.stat().st_size > without.bytes
    with pytest.raises(GvbError, match="--keep-connectivity"):
        unpack(without.path, original_connectivity=True)


def test_one_texture_serves_every_frame(tmp_path):
    anim = textured_sheet(frames=4)
    r = pack(anim, tmp_path / "tex.mkv", size=SIZE, preset="wavelet", overrides={"quality": 20.0})
    dec = unpack(r.path)
    assert dec.texture is not None and dec.uv is not None and dec.colors is not None
    tex = dec.texture.astype(np.float64) / 255
    side = tex.shape[0]
    x = np.clip(np.rint(dec.uv[:, 0] * side - 0.5).astype(int), 0, side - 1)
    y = np.clip(np.rint((1 - dec.uv[:, 1]) * side - 0.5).astype(int), 0, side - 1)
    texel = tex[y, x]
    vertex = np.zeros(len(dec.uv), dtype=np.int64)
    vertex[dec.faces_uv.ravel()] = dec.faces.ravel()
    # the sheet's x and y never move (only z waves), so (x / 1.6, y) names a surface point in every
    # frame; the texture's red and green are that point's (u, v): the texel at a vertex's uv must
    # show the point the vertex is on, in frame 0 and in frame 3 alike (one uv set for all frames)
    for t in (0, 3):
        point = dec.positions[t][vertex][:, :2] / [1.6, 1.0]
        assert np.abs(texel[:, :2] - point).max() < 0.03, f"frame {t}"
    assert np.abs(dec.positions[0][:, :2] - dec.positions[3][:, :2]).max() < 0.01
    # vertex colours (u, v, 0.5) come back per output vertex
    assert np.abs(dec.colors[:, 2] - 0.5).max() < 2 / 255


def test_cli_unpack_selects_level_and_frames(packed, tmp_path, capsys):
    _, path = packed["wavelet-pb"]
    out = tmp_path / "out"
    assert cli.main(["unpack", str(path), "-o", str(out), "--level", "1", "--frames", "0:6:2", "-q"]) == 0
    assert len(sorted(out.glob("*.obj"))) == 3
    assert "3 frames" in capsys.readouterr().out
    assert cli.main(["unpack", str(path), "-o", str(tmp_path / "o2"), "--level", "9"]) == 2
    assert "level 9 is not available" in capsys.readouterr().err
    # counted from the end, Python's way, as a separate argument too (argparse took "-2:" for an option)
    assert cli.main(["unpack", str(path), "-o", str(tmp_path / "o3"), "--frames", "-2:", "-q"]) == 0
    assert len(sorted((tmp_path / "o3").glob("*.obj"))) == 2


def test_info_lists_levels_and_rates(packed, capsys):
    _, path = packed["wavelet-pb"]
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "--level 1: 33x33" in out and "--skip-b:" in out


def test_the_python_api_round_trips(tmp_path):
    import geovideo_bridge as gvb

    anim = gvb.load_animation(Path(__file__).resolve().parents[1] / "samples" / "sphere.npz")
    result = gvb.pack(anim, tmp_path / "api.mkv", preset="wavelet", size=SIZE, overrides={"quality": 40.0})
    clip = gvb.unpack(result.path, level=1, frames="0:4:2")
    assert clip.positions.shape[0] == 2 and clip.faces.shape[1] == 3 and clip.uv.shape[1] == 2
    assert clip.fps == pytest.approx(anim.fps / 2)
    with pytest.raises(AttributeError):
        gvb.no_such_name  # noqa: B018


@pytest.mark.parametrize("fmt", ["pc2", "mdd", "obj", "glb"])
def test_cli_unpack_streams_frames_into_the_writer(packed, tmp_path, fmt):
    from geovideo_bridge.formats import load_animation

    _, path = packed["wavelet-pb"]
    full = unpack(path, frames="0:5")
    out = tmp_path / "stream"
    assert cli.main(["unpack", str(path), "-o", str(out), "--frames", "0:5", "--format", fmt, "-q"]) == 0
    target = {"pc2": tmp_path / "stream.pc2", "mdd": tmp_path / "stream.mdd", "obj": out,
              "glb": tmp_path / "stream.glb"}[fmt]
    back = load_animation(target, base=tmp_path / "stream.obj" if fmt in ("pc2", "mdd") else None)
    assert back.positions.shape[0] == full.positions.shape[0]
    from scipy.spatial import cKDTree

    for t in range(len(back.positions)):  # a GLB splits vertices at UV seams: compare as point sets
        assert cKDTree(full.positions[t]).query(back.positions[t])[0].max() < 1e-5  # float32 in the file
        assert cKDTree(back.positions[t]).query(full.positions[t])[0].max() < 1e-5


def test_a_frame_stream_is_read_in_order():
    from geovideo_bridge.formats import FrameStream

    frames = FrameStream((np.full((2, 3), t, dtype=float) for t in range(3)), 3, 2)
    assert frames.shape == (3, 2, 3) and frames[0][0, 0] == 0 and frames[1][0, 0] == 1
    assert frames[0][0, 0] == 0 and frames[1][0, 0] == 1  # frame 0 and the latest may be read again
    with pytest.raises(IndexError):
        frames[0 + 3]
    assert np.asarray(FrameStream(iter([np.zeros((2, 3))]), 1, 2)).shape == (1, 2, 3)


def test_frames_given_as_indices_come_out_in_display_order_once(packed):
    _, path = packed["wavelet-pb"]
    full = unpack(path)
    some = unpack(path, frames=[7, 2, 7, 5])
    assert some.frames == [2, 5, 7]
    assert np.array_equal(some.positions, full.positions[[2, 5, 7]])
