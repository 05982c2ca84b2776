"""Untrusted files: damaged or crafted containers, sidebands, frame blocks and input files give one
line naming the file, never a traceback; what a file may ask for is bounded by the limits."""

from __future__ import annotations

import hashlib
import struct
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from geovideo_bridge.cli import main
from geovideo_bridge.coding import exr, get_codec, j2k
from geovideo_bridge.coding.codec import StreamCodec
from geovideo_bridge.coding.framing import HEADER, frame_block
from geovideo_bridge.container.blocktrack import read_blocks, write_block_mkv
from geovideo_bridge.container.mkv import write_mkv
from geovideo_bridge.container.sideband import (ARRAYS_MIME, ARRAYS_NAME, FORMAT_VERSION, Image, Limits, Seams, Sideband,
                                                encode_sideband, json_bytes, limits_in_effect, parse_header)
from geovideo_bridge.container.track import open_gvb, read_sideband
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_pc2
from geovideo_bridge.pipeline import read_header, unpack
from geovideo_bridge.samples import deforming_sphere

from conftest import TINY_SIZE as SIZE, error_of, one_line_cli_error


def rewrite(src: Path, out: Path, sideband: tuple[bytes, bytes | None], blocks=None) -> Path:
    """A copy of the packed file src (same track; its blocks, or ``blocks``) with another sideband:
    (JSON header, arrays) bytes, written as they are (arrays None: none)."""
    sb = read_header(src)
    header, arrays = sideband
    extra = () if arrays is None else ((ARRAYS_NAME, ARRAYS_MIME, arrays),)
    if isinstance(get_codec(sb.codec.name), StreamCodec):
        write_mkv(src, header, out, extra)
    else:
        write_block_mkv(out, blocks or [b for _, b in read_blocks(src)], get_codec(sb.codec.name).codec_id,
                        sb.image.size, sb.fps, header, [sb.frame_types[f] == "I" for f in sb.coding.order], extra)
    return out


def with_header(src: Path, out: Path, change) -> Path:
    """A copy of src whose sideband's JSON header is change(header as a dict) (the same arrays)."""
    header, arrays = open_gvb(src).sideband_parts()
    return rewrite(src, out, (json_bytes(change(parse_header(header, src))), arrays))


def with_sideband(src: Path, out: Path, change) -> Path:
    """A copy of src whose sideband is change(its Sideband), encoded as gvb writes it."""
    return rewrite(src, out, encode_sideband(change(read_header(src))))


def with_blocks(src: Path, out: Path, change) -> Path:
    """A copy of the block file src whose blocks are change(list of blocks)."""
    return rewrite(src, out, open_gvb(src).sideband_parts(), change([b for _, b in read_blocks(src)]))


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
    assert error_of(parse_header, text, "f.mkv") == f"f.mkv: {message}"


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
    p = with_header(tiny["wavelet"], tmp_path / "v3.mkv", lambda s: s | {"version": FORMAT_VERSION + 1})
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

    p = with_header(tiny[preset], tmp_path / "more.mkv", more)
    assert read_sideband(p)["from_the_future"] == {"anything": [1, 2, 3]} and read_header(p) == read_header(tiny[preset])
    a, b = unpack(tiny[preset]), unpack(p)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)


def test_the_packed_sidebands_are_version_2_and_read_back_to_their_bytes(tiny):
    for path in tiny.values():
        parts = open_gvb(path).sideband_parts()
        assert read_sideband(path)["version"] == 2 and parts[1] is not None
        assert encode_sideband(read_header(path)) == parts  # what is read is what was written


def test_a_version_2_file_without_its_arrays_is_refused(tmp_path, tiny):
    header, _ = open_gvb(tiny["wavelet"]).sideband_parts()
    p = rewrite(tiny["wavelet"], tmp_path / "x.mkv", (header, None))
    assert error_of(read_header, p) == (f"{p}: sideband: version 2 keeps its arrays in a gvb-sideband.bin "
                                        "attachment, which is missing")


def first_frames(sb: Sideband, n: int) -> Sideband:
    """sb for its first n display frames (coded in display order)."""
    c = sb.coding
    assert c.order == tuple(range(sb.frames))
    return replace(sb, frames=n, frame_types=sb.frame_types[:n],
                   coding=replace(c, order=c.order[:n], references=c.references[:n], transforms=c.transforms[:n]))


@pytest.mark.parametrize("preset, change, message", [
    ("wavelet", lambda s: replace(s, codec=replace(s.codec, name="j2k")),
     "the track is V_GVB/WAVELET, the sideband's codec writes V_GVB/J2K (damaged file)"),
    ("wavelet", lambda s: first_frames(s, 3),
     "the track holds 4 V_GVB/WAVELET blocks of 33x33, the sideband says 3 V_GVB/WAVELET frames of 33x33 (damaged file)"),
    ("wavelet", lambda s: replace(s, codec=replace(s.codec, name="ffv1")),
     "the track is V_GVB/WAVELET, the sideband's codec writes V_FFV1 (damaged file)"),
    ("ffv1-lossless", lambda s: replace(s, image=Image(size=65), seams=Seams(groups=()), cut_nodes=()),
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
    assert read_header(p, Limits(max_image_size=33, max_frames=4)).frames == 4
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
    a = deforming_sphere(frames=4, subdivisions=2)
    p = tmp_path / "a.npz"
    np.savez(p, positions=a.positions, faces=a.faces, fps="fast")
    assert error_of(load_animation, p) == f"{p}: fps must be one positive number, got 'fast'"


def test_npz_key_names_stay_on_one_line(tmp_path):
    a = deforming_sphere(frames=4, subdivisions=2)
    p = tmp_path / "a.npz"
    np.savez(p, **{"positions": a.positions, "face\ns": a.faces})
    assert error_of(load_animation, p) == f"{p}: missing key 'faces' (has: 'face\\ns', positions)"


def test_pc2_with_nan_names_the_vertex_without_a_warning(tmp_path):
    a = deforming_sphere(frames=4, subdivisions=2)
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
