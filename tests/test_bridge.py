"""The bridge both ways: `gvb frames` (image sequences out, the residual channel) and `gvb mux`
(a video coded by another encoder, or the image sequence, back in), bit-exact where lossless."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from conftest import error_of, one_line_cli_error
from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS
from geovideo_bridge.coding.sequence import Plan, encode_sequence
from geovideo_bridge.container.sideband_json import from_json
from geovideo_bridge.ffmpeg import ffmpeg_exe
from geovideo_bridge.pipeline import decode_codes, levels_of, pack, read_header, unpack
from geovideo_bridge.pipeline.frames_out import write_frames
from geovideo_bridge.pipeline.mux import mux
from geovideo_bridge.samples import deforming_sphere

pytest.importorskip("OpenImageIO")
from geovideo_bridge.formats.images import read_image  # noqa: E402

SIZE, FRAMES, FPS = 33, 7, 25


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """The deforming sphere packed with ffv1-affine (lossless, I B P B P B P) and its unpack."""
    folder = tmp_path_factory.mktemp("bridge")
    anim = deforming_sphere(frames=FRAMES, subdivisions=2)
    path = pack(anim, folder / "src.mkv", preset="ffv1-affine", size=SIZE,
                overrides={"gop": FRAMES, "bframes": 1}).path
    return path, unpack(path, keep_images=True)


def ffmpeg_code(frames_dir, out, codec: str, pix_fmt: str):
    """The frames coded by the bundled ffmpeg binary, a codec no gvb preset uses."""
    subprocess.run([ffmpeg_exe(), "-v", "error", "-y", "-framerate", str(FPS), "-i", str(frames_dir / "frame_%05d.png"),
                    "-c:v", codec, "-pix_fmt", pix_fmt, str(out)], check=True)
    return out


@pytest.mark.parametrize("codec,pix_fmt", [("png", "rgb48be"), ("ffvhuff", "gbrp16le")])
def test_frames_out_coded_by_ffmpeg_and_muxed_back_unpack_bit_exactly(source, tmp_path, capsys, codec, pix_fmt):
    path, ref = source
    assert main(["frames", str(path), "-o", str(tmp_path / "fr"), "-q"]) == 0
    names = sorted(p.name for p in (tmp_path / "fr").iterdir())
    assert names == [f"frame_{k:05d}.png" for k in range(FRAMES)] + ["sideband.json"]
    video = ffmpeg_code(tmp_path / "fr", tmp_path / f"{codec}.mkv", codec, pix_fmt)
    out = tmp_path / "back.mkv"
    assert main(["mux", str(video), "--sideband", str(tmp_path / "fr" / "sideband.json"), "-o", str(out)]) == 0
    sb = read_header(out)
    assert sb.codec.name == "external" and sb.codec.options["pix_fmt"] == pix_fmt and sb.frame_types == "I" * FRAMES
    back = unpack(out)
    assert np.array_equal(back.positions, ref.positions) and np.array_equal(back.faces, ref.faces)
    assert np.array_equal(unpack(out, frames="3:6").positions, ref.positions[3:6])  # a range: PyAV seeks
    # the track is copied, not re-encoded
    assert subprocess.run([ffmpeg_exe(), "-v", "error", "-i", str(out), "-map", "0:v", "-c", "copy", "-f", "hash",
                           "-"], capture_output=True).stdout == \
        subprocess.run([ffmpeg_exe(), "-v", "error", "-i", str(video), "-map", "0:v", "-c", "copy", "-f", "hash",
                        "-"], capture_output=True).stdout


def test_png16_codes_are_the_decoded_codes_and_the_sequence_muxes_back(source, tmp_path):
    path, ref = source
    write_frames(path, tmp_path / "t", "tiff16")
    side = json.loads((tmp_path / "t" / "sideband.json").read_text())
    assert side["gvb_frames"]["content"] == "codes" and side["codec"]["name"] == "external"
    out, _ = mux(tmp_path / "t", tmp_path / "t" / "sideband.json", tmp_path / "t.mkv")
    assert read_header(out).codec.name == "ffv1"
    assert np.array_equal(unpack(out).positions, ref.positions)


def test_residual_images_are_the_encoders_residuals(source, tmp_path):
    """--residual: in coding order, exactly the samples gvb's encoder gave FFV1 (residual + 32768)."""
    path, ref = source
    sb = read_header(path)
    entry = write_frames(path, tmp_path / "r", "png16", residual=True)
    assert entry["frames"] == list(sb.coding.order) and set(entry["affine_maps"]) == {"1", "2", "3", "4", "5", "6"}
    side = json.loads((tmp_path / "r" / "sideband.json").read_text())
    assert side["frame_types"] == sb.frame_types == "IBPBPBP" and side["coding"]["transforms"][2]
    codes = dict(decode_codes(path, sb))  # what pack coded: the quantized images (a lossless file)
    fed = []

    class Capture:  # a stream codec that keeps what the sequence coder feeds it
        name, depth, lossless, pix_fmt = "capture", 16, True, "yuv444p16le"

        def encode(self, frames, size, fps, out_path, options):
            fed.extend(frames)

    encode_sequence(lambda t: codes[t], FRAMES, SIZE, FPS, Capture(), Plan(gop=FRAMES, bframes=1, lossless=True,
                                                                          affine_bits=sb.coding.affine_bits))
    written = [read_image(tmp_path / "r" / name)[0] for name in entry["files"]]
    assert len(fed) == FRAMES and all(np.array_equal(a, b) for a, b in zip(written, fed))
    assert not np.array_equal(written[1], codes[sb.coding.order[1]])  # a P-frame: not its codes
    # coded by another encoder and muxed back: decoded by the sideband's prediction
    video = ffmpeg_code(tmp_path / "r", tmp_path / "r.mkv", "ffvhuff", "gbrp16le")
    out, back = mux(video, tmp_path / "r" / "sideband.json", tmp_path / "rb.mkv")
    assert back.frame_types == "IBPBPBP" and np.array_equal(unpack(out).positions, ref.positions)


def test_exr_float_frames_are_the_dequantized_images(source, tmp_path):
    path, ref = source
    write_frames(path, tmp_path / "e", "exr-float", frames="2:5")
    for k, t in enumerate(range(2, 5)):
        pixels, kind = read_image(tmp_path / "e" / f"frame_{k:05d}.exr")
        assert kind == "float" and np.array_equal(pixels, ref.images[t].astype(np.float32))
    write_frames(path, tmp_path / "h", "exr-half")
    pixels, kind = read_image(tmp_path / "h" / "frame_00001.exr")
    assert kind == "half" and np.allclose(pixels, ref.images[1], atol=1e-3, rtol=1e-3)
    assert "16-bit PNG or TIFF" in error_of(mux, tmp_path / "h", tmp_path / "h" / "sideband.json", tmp_path / "x.mkv")


def test_level_and_frames_selections(source, tmp_path):
    path, _ = source
    top = levels_of(read_header(path))
    assert top >= 2
    for level in (1, top):
        d = tmp_path / f"l{level}"
        entry = write_frames(path, d, "png16", level=level, frames="1:7:2")
        assert entry["frames"] == [1, 3, 5] and len(entry["files"]) == 3
        out, sb = mux(d, d / "sideband.json", tmp_path / f"l{level}.mkv")
        assert sb.image.size == (SIZE - 1) // 2 ** level + 1 and sb.fps == read_header(path).fps / 2
        a, b = unpack(out), unpack(path, level=level, frames="1:7:2")
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)


def test_one_line_errors_for_a_sideband_that_does_not_fit(source, tmp_path, capsys):
    path, _ = source
    write_frames(path, tmp_path / "f", "png16")
    write_frames(path, tmp_path / "l1", "png16", level=1)
    write_frames(path, tmp_path / "r", "png16", residual=True)
    write_frames(path, tmp_path / "few", "png16", frames="0:5")
    full, level1 = tmp_path / "f" / "sideband.json", tmp_path / "l1" / "sideband.json"
    out = str(tmp_path / "o.mkv")
    assert "is 33x33 with 3 channels, the sideband says 17x17 RGB" in one_line_cli_error(
        capsys, "mux", str(tmp_path / "f"), "--sideband", str(level1), "-o", out)
    assert "7 images, the sideband says 5 frames" in one_line_cli_error(
        capsys, "mux", str(tmp_path / "f"), "--sideband", str(tmp_path / "few" / "sideband.json"), "-o", out)
    video = ffmpeg_code(tmp_path / "f", tmp_path / "v.mkv", "ffvhuff", "gbrp16le")
    assert "the video has 7 frames, the sideband says 5" in one_line_cli_error(
        capsys, "mux", str(video), "--sideband", str(tmp_path / "few" / "sideband.json"), "-o", out)
    assert "the video is 33x33, the sideband says 17x17" in one_line_cli_error(
        capsys, "mux", str(video), "--sideband", str(level1), "-o", out)
    gray = ffmpeg_code(tmp_path / "f", tmp_path / "gray.mkv", "ffvhuff", "gray16le")
    assert "the video is gray16le: gvb reads 4:4:4 or RGB" in one_line_cli_error(
        capsys, "mux", str(gray), "--sideband", str(full), "-o", out)
    v12 = ffmpeg_code(tmp_path / "r", tmp_path / "v12.mkv", "ffvhuff", "gbrp12le")
    assert "12-bit samples: a residual sequence" in one_line_cli_error(
        capsys, "mux", str(v12), "--sideband", str(tmp_path / "r" / "sideband.json"), "-o", out)
    side = json.loads(full.read_text())
    side["quantization"]["bits"] = 12
    (tmp_path / "q12.json").write_text(json.dumps(side))
    assert "the sideband quantizes to 12 bits" in one_line_cli_error(
        capsys, "mux", str(v12), "--sideband", str(tmp_path / "q12.json"), "-o", out)
    assert "quantization tops at 4095" in one_line_cli_error(
        capsys, "mux", str(tmp_path / "f"), "--sideband", str(tmp_path / "q12.json"), "-o", out)
    side = json.loads(full.read_text())
    side["seams"]["groups"][0] = [500, 501]  # inside the image, not on its border
    assert "sideband: seams.groups[0][0] = 500 (row 15, column 5) is not on the image border" in error_of(from_json, side, "s.json", CODECS)
    assert "sideband: codec is missing" in error_of(from_json, {"format": "geovideo-bridge"}, "s.json", CODECS)
    assert not (tmp_path / "o.mkv").exists()
    assert "--residual writes the whole sequence" in one_line_cli_error(
        capsys, "frames", str(path), "-o", str(tmp_path / "x"), "--residual", "--level", "1")
    assert "already exists" in one_line_cli_error(capsys, "frames", str(path), "-o", str(tmp_path / "f"))


def test_a_12_bit_track_reads_as_rescaled_codes(source, tmp_path):
    """A lossy-depth track (12 bits): samples rescaled to 16-bit codes, as x265's are."""
    path, ref = source
    write_frames(path, tmp_path / "f", "png16")
    video = ffmpeg_code(tmp_path / "f", tmp_path / "v12.mkv", "ffvhuff", "gbrp12le")
    out, sb = mux(video, tmp_path / "f" / "sideband.json", tmp_path / "o.mkv")
    q = sb.quantization
    step = (np.asarray(q.bbox_max) - np.asarray(q.bbox_min)) / 65535
    assert np.all(np.abs(unpack(out).positions - ref.positions) <= 17 * step)  # 16-bit -> 12-bit rounding
