"""Robustness (issue 7): untrusted files give one-line errors, size limits, --force, atomic outputs under
SIGINT/SIGTERM, byte-identical packing, decoding that stays bit-exact, version tolerance (golden files)."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import signal
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import av
import numpy as np
import pytest

from geovideo_bridge.atomic import AtomicOutput, atomic_dir, refuse_overwrite, signals_deferred
from geovideo_bridge.chart.chart import ChartOptions, build_chart, chart_grid
from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS, exr, get_codec, j2k
from geovideo_bridge.coding.framing import HEADER, frame_block
from geovideo_bridge.container.blocktrack import read_blocks, write_block_mkv
from geovideo_bridge.container.mkv import parse_sideband, write_mkv
from geovideo_bridge.container.track import read_sideband
from geovideo_bridge.container.sideband import FORMAT_VERSION, Limits, limits_in_effect, validate
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_pc2
from geovideo_bridge.pipeline import pack, read_header, unpack
from geovideo_bridge.samples import deforming_sphere

SIZE = 33
PRESETS = ("ffv1-lossless", "wavelet", "j2k-lossless", "exr-float")
DATA = Path(__file__).parent / "data"


def tiny_anim():
    """The deforming sphere (162 vertices) with 4 frames."""
    return deforming_sphere(frames=4, subdivisions=2)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict[str, Path]:
    """preset -> the tiny sphere packed with it at 33 x 33 (one chart for all)."""
    folder = tmp_path_factory.mktemp("tiny")
    anim = tiny_anim()
    chart = build_chart(anim, chart_grid(SIZE), ChartOptions(), max_grid=SIZE - 1)
    return {p: pack(anim, folder / f"{p}.mkv", preset=p, size=SIZE, chart=chart).path for p in PRESETS}


def codec_id(side: dict) -> str:
    return get_codec(side["codec"]["name"]).codec_id


def with_sideband(src: Path, out: Path, change) -> Path:
    """A copy of the packed file src whose sideband is change(sideband) (same track, same blocks)."""
    side = read_sideband(src)
    new = change(copy.deepcopy(side))
    if side["codec"]["name"] in ("ffv1", "x265", "av1"):
        write_mkv(src, new, out)
    else:
        keys = [side["frame_types"][f] == "I" for f in side["coding"]["order"]]
        write_block_mkv(out, [b for _, b in read_blocks(src)], codec_id(side), side["image"]["size"], side["fps"], new,
                        keyframes=keys)
    return out


def with_blocks(src: Path, out: Path, change) -> Path:
    """A copy of the block file src whose blocks are change(list of blocks)."""
    side = read_sideband(src)
    keys = [side["frame_types"][f] == "I" for f in side["coding"]["order"]]
    write_block_mkv(out, change([b for _, b in read_blocks(src)]), codec_id(side), SIZE, side["fps"], side,
                    keyframes=keys)
    return out


def error_of(call, *args, **kwargs) -> str:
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


def sha256(array: np.ndarray, dtype: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=dtype).tobytes()).hexdigest()


# ---------------------------------------------------------------- the container


def test_missing_file(tmp_path):
    p = tmp_path / "none.mkv"
    assert error_of(read_header, p) == f"{p}: no such file"


def test_not_a_media_file(tmp_path):
    p = tmp_path / "junk.mkv"
    p.write_bytes(b"\x00junk\n" * 100)
    assert error_of(read_header, p) == f"{p}: not a Matroska file (no EBML header)"


def test_matroska_without_sideband(tmp_path):
    from geovideo_bridge.coding import ffv1

    p = tmp_path / "video.mkv"
    ffv1.CODEC.encode([np.zeros((SIZE, SIZE, 3), np.uint16)], SIZE, 30.0, p)
    assert error_of(read_header, p) == f"{p}: no gvb-sideband.json attachment: not a geovideo-bridge file"


@pytest.mark.parametrize("text, message", [
    (b'{"format": ', "sideband attachment is not valid JSON (Expecting value at line 1 column 12)"),
    (b"\xff\xfe{}", "sideband attachment is not UTF-8 text"),
    (b"[1, 2]", "sideband attachment is not a JSON object"),
    (b"[" * 100_000, "sideband attachment is nested too deeply"),
    (b'{"frames": ' + b"9" * 5000 + b"}",
     "sideband attachment is not readable JSON (Exceeds the limit (4300 digits) for integer string conversion)"),
])
def test_sideband_text_that_is_not_a_json_object(text, message):
    assert error_of(parse_sideband, text, "f.mkv") == f"f.mkv: {message}"


def test_truncated_block_file(tmp_path, tiny):
    data = tiny["wavelet"].read_bytes()
    p = tmp_path / "cut.mkv"
    p.write_bytes(data[:len(data) // 2])
    segment = len(data) - 40 - 12  # the Segment's size: the EBML header is 40 bytes, its own header 12
    assert error_of(unpack, p) == (f"{p}: element 0x18538067 in file at offset 40 extends past the end of the "
                                   f"file ({segment} bytes; truncated or damaged)")


def test_damaged_cluster(tmp_path, tiny):
    data = bytearray(tiny["wavelet"].read_bytes())
    cluster = data.find(bytes.fromhex("1F43B675")) + 4 + 8  # the first Cluster's data (8-byte size field)
    data[cluster + 50] ^= 0x10
    p = tmp_path / "flip.mkv"
    p.write_bytes(data)
    assert error_of(unpack, p) == f"{p}: checksum mismatch in Cluster at offset {cluster} (damaged file)"


def test_range_decode_of_a_truncated_stream_file(tmp_path, tiny):
    data = tiny["ffv1-lossless"].read_bytes()
    p = tmp_path / "cut.mkv"
    p.write_bytes(data[:int(len(data) * 0.3)])
    with pytest.raises(GvbError):
        unpack(p, frames="2:4")


# ---------------------------------------------------------------- the sideband


def test_newer_format_version_is_refused_naming_both(tmp_path, tiny, capsys):
    p = with_sideband(tiny["wavelet"], tmp_path / "v2.mkv", lambda s: s | {"version": FORMAT_VERSION + 1})
    message = (f"{p}: sideband: file format version {FORMAT_VERSION + 1} is newer than this gvb "
               f"({FORMAT_VERSION}); upgrade geovideo-bridge")
    assert error_of(read_header, p) == message
    assert one_line_cli_error(capsys, "info", str(p)) == message
    assert one_line_cli_error(capsys, "unpack", str(p), "-o", str(tmp_path / "out")) == message
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("preset", ["ffv1-lossless", "wavelet"])
def test_unknown_optional_keys_are_ignored(tmp_path, tiny, preset):
    def more(s):
        s["from_the_future"] = {"anything": [1, 2, 3]}
        s["image"]["tiles"] = 4
        s["coding"]["entropy"] = "new"
        return s

    p = with_sideband(tiny[preset], tmp_path / "more.mkv", more)
    assert read_header(p)["from_the_future"] == {"anything": [1, 2, 3]}
    a, b = unpack(tiny[preset]), unpack(p)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)


def ffv1_sideband(tiny) -> dict:
    return read_sideband(tiny["ffv1-lossless"])


def _set(side: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for k in parents:
        side = side[int(k)] if isinstance(side, list) else side[k]
    side[last] = value


@pytest.mark.parametrize("key, value, message", [
    ("codec.name", "h266", "codec.name = 'h266' is not a codec this gvb knows (av1, exr, ffv1, j2k, svtav1, vp9, vvc, wavelet, x265)"),
    ("codec.depth", 17, "codec.depth = 17 must be in [1, 16]"),
    ("codec.options", [1], "codec.options must be an object"),
    ("seams.groups", [[0, 1], [SIZE * 5 + 5, 2]], "seams.groups[1][0] = 170 (row 5, column 5) is not on the image border"),
    ("seams.groups", [[0, 1], [2, 1]], "seams.groups[1][1] = 1 is also in an earlier seam group"),
    ("seams.groups", [[0, 1, 0]], "seams.groups[0] repeats a pixel (0)"),
    ("cut_nodes", [{"vertex": 0, "pixels": [0]}, {"vertex": 1, "pixels": [0]}],
     "cut_nodes[1].pixels[0] = 0 is also in an earlier cut-node"),
    ("cut_nodes", [{"vertex": 0, "pixels": [SIZE * SIZE]}], "cut_nodes[0].pixels[0] = 1089 is outside the 33x33 image"),
    ("quantization.bbox_min", [-1e308, 0, 0], "quantization box side 0 ("),
    ("quantization.bbox_max", [1, 1, float("inf")], "quantization.bbox_max[2] = inf must be a finite number"),
    ("chart.mean_l2_stretch", "1.2", "chart.mean_l2_stretch = '1.2' must be a finite number"),
    ("chart.stretch_all_frames", 1.0, "chart.stretch_all_frames must be an object"),
    ("chart.stretch_all_frames", {"worst": [1]}, "chart.stretch_all_frames.worst = [1] must be a finite number"),
    ("attachments", ["texture"], "attachments must be an object"),
    ("attachments", {"texture": {"size": 4}}, "attachments.texture.name is missing"),
    ("coding.references", [[], [5], [], []], "coding.references[1] has 1 frames, a I-frame needs 0"),
])
def test_sideband_schema(tiny, key, value, message):
    side = ffv1_sideband(tiny)
    if key == "quantization.bbox_min":
        side["quantization"]["bbox_max"] = [1e308, 1, 1]
    _set(side, key, value)
    assert error_of(validate, side, "f.mkv", codecs=CODECS).startswith(f"f.mkv: sideband: {message}")


def test_the_packed_sidebands_pass(tiny):
    for path in tiny.values():
        side = read_sideband(path)
        assert validate(copy.deepcopy(side), path, codecs=CODECS) == side
        damaged = copy.deepcopy(side)
        damaged["frame_types"] = damaged["frame_types"][:-1]
        assert error_of(validate, damaged, path, codecs=CODECS).startswith(f"{path}: sideband: frame_types")


@pytest.mark.parametrize("preset, change, message", [
    ("wavelet", lambda s: s | {"codec": {**s["codec"], "name": "j2k"}},
     "the track is V_GVB/WAVELET, the sideband's codec writes V_GVB/J2K (damaged file)"),
    ("wavelet", lambda s: s | {"frames": 3, "frame_types": s["frame_types"][:3],
                               "coding": {**s["coding"], "order": [0, 1, 2], "references": s["coding"]["references"][:3],
                                          "transforms": s["coding"]["transforms"][:3]}},
     "the track holds 4 V_GVB/WAVELET blocks of 33x33, the sideband says 3 V_GVB/WAVELET frames of 33x33 (damaged file)"),
    ("wavelet", lambda s: s | {"codec": {**s["codec"], "name": "ffv1"}},
     "the track is V_GVB/WAVELET, the sideband's codec writes V_FFV1 (damaged file)"),
    ("ffv1-lossless", lambda s: s | {"image": {"size": 65, "padding": 0}, "seams": {"groups": []}, "cut_nodes": []},
     "the video track is 33x33, the sideband says 4 frames of 65x65 (damaged file)"),
])
def test_the_track_must_agree_with_the_sideband(tmp_path, tiny, preset, change, message):
    p = with_sideband(tiny[preset], tmp_path / "x.mkv", change)
    assert error_of(read_header, p) == f"{p}: {message}"


def test_limits_bound_image_size_and_frames(tmp_path, tiny, capsys):
    p = tiny["wavelet"]
    assert error_of(read_header, p, Limits(max_image_size=17)) == \
        f"{p}: sideband: image.size = 33 must be in [3, 17] (raise the limit with --max-image-size)"
    assert error_of(read_header, p, Limits(max_frames=3)) == \
        f"{p}: sideband: frames = 4 must be in [1, 3] (raise the limit with --max-frames)"
    assert read_header(p, Limits(max_image_size=33, max_frames=4))["frames"] == 4
    with limits_in_effect(Limits(max_frames=2)):  # what the CLI flags set for one command
        assert "frames = 4 must be in [1, 2]" in error_of(unpack, p)
    assert unpack(p).positions.shape[0] == 4      # the defaults again outside the block
    assert one_line_cli_error(capsys, "info", str(p), "--max-frames", "3").endswith("(raise the limit with --max-frames)")
    assert one_line_cli_error(capsys, "unpack", str(p), "-o", str(tmp_path / "o"), "--max-image-size", "17") == \
        f"{p}: sideband: image.size = 33 must be in [3, 17] (raise the limit with --max-image-size)"
    assert main(["info", str(p), "--max-frames", "4", "--max-image-size", "33"]) == 0
    assert error_of(Limits, max_frames=0) == "limit max_frames = 0 must be a whole number >= 1"
    assert Limits().max_image_size == 2049 and Limits().max_frames == 1_000_000


# ---------------------------------------------------------------- frame blocks


def test_wavelet_block_with_a_bad_checksum(tmp_path, tiny):
    blocks = [b for _, b in read_blocks(tiny["wavelet"])]
    bad = bytearray(blocks[2])
    bad[20] ^= 0x01
    p = with_blocks(tiny["wavelet"], tmp_path / "w.mkv", lambda blocks: [*blocks[:2], bytes(bad), *blocks[3:]])
    assert error_of(unpack, p) == f"{p}: wavelet block ({len(bad)} bytes): corrupted or truncated (checksum mismatch)"


def test_j2k_block_of_another_size(tmp_path, tiny):
    big = j2k.encode_frame(np.zeros((65, 65, 3), np.uint16))
    p = with_blocks(tiny["j2k-lossless"], tmp_path / "j.mkv", lambda blocks: [blocks[0], big, *blocks[2:]])
    assert error_of(unpack, p) == f"{p}: JPEG 2000 image is 65x65 with origin (0, 0), expected 33x33 with origin (0, 0)"


def test_damaged_exr_pixels_with_a_valid_checksum_print_nothing(capfd, tiny):
    block = next(b for _, b in read_blocks(tiny["exr-float"]))
    payload = block[HEADER.size:]
    message = None
    for pos in range(len(payload) - 1, len(payload) - 400, -7):  # into the compressed scanlines
        bad = bytearray(payload)
        bad[pos] ^= 0xFF
        capfd.readouterr()
        try:
            exr.decode_frame(frame_block(exr.MAGIC, bytes(bad)), SIZE, "f.mkv")
        except GvbError as err:
            message = str(err)
            if message == "f.mkv: EXR pixel data is damaged":
                break
    assert message == "f.mkv: EXR pixel data is damaged"
    assert capfd.readouterr() == ("", "")  # OpenEXR's own reports are silenced


# ---------------------------------------------------------------- input files


def test_npz_with_a_text_fps(tmp_path):
    a = tiny_anim()
    p = tmp_path / "a.npz"
    np.savez(p, positions=a.positions, faces=a.faces, fps="fast")
    assert error_of(load_animation, p) == f"{p}: fps must be one positive number, got 'fast'"


def test_npz_key_names_stay_on_one_line(tmp_path):
    a = tiny_anim()
    p = tmp_path / "a.npz"
    np.savez(p, **{"positions": a.positions, "face\ns": a.faces})
    assert error_of(load_animation, p) == f"{p}: missing key 'faces' (has: 'face\\ns', positions)"


def test_pc2_with_nan_names_the_vertex_without_a_warning(tmp_path):
    a = tiny_anim()
    base = tmp_path / "base.obj"
    base.write_text("".join("v %.17g %.17g %.17g\n" % tuple(v) for v in a.positions[0])
                    + "".join("f %d %d %d\n" % tuple(f + 1) for f in a.faces))
    pos = a.positions.astype(np.float32)
    pos.view(np.uint32)[1, 7, 2] = 0x7F800001  # a signalling NaN
    p = write_pc2(tmp_path / "a.pc2", pos)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert error_of(load_animation, p, base=base) == \
            f"{p}: frame 1 has 1 vertex with NaN or inf coordinates (first: vertex 7)"


def test_obj_face_index_beyond_int64(tmp_path):
    p = tmp_path / "f.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999999\n")
    with pytest.raises(GvbError):
        load_animation(p)


def test_pc2_header_that_promises_more_than_the_file_holds(tmp_path):
    p = tmp_path / "a.pc2"
    p.write_bytes(struct.pack("<12siiffi", b"POINTCACHE2\0", 1, 1 << 30, 0.0, 1.0, 1 << 30))
    assert error_of(load_animation, p, base=p) == \
        f"{p}: truncated: header says {1 << 30} samples x {1 << 30} points ({32 + 12 * (1 << 60)} bytes), file has 32 bytes"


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
    a = tiny_anim()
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
    assert read_sideband(out)["frames"] == 4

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


# ---------------------------------------------------------------- determinism


PACK_SCRIPT = """
import sys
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


def test_golden_files_are_small_and_cover_lossless_and_lossy():
    codecs = {read_sideband(DATA / name)["codec"]["name"]: read_sideband(DATA / name)["codec"]["lossless"]
              for name in GOLDEN["files"]}
    assert codecs == {"ffv1": True, "wavelet": False}
    assert all((DATA / name).stat().st_size < 100_000 for name in GOLDEN["files"])
    assert "P" in read_sideband(DATA / "golden-wavelet.mkv")["frame_types"]  # prediction is covered
