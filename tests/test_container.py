"""Matroska container: a stream codec's video track with the sideband (JSON header + arrays) attached."""
import hashlib
from dataclasses import replace

import av
import numpy as np
import pytest

from geovideo_bridge.coding import CODECS, ffv1
from geovideo_bridge.container.mkv import write_mkv
from geovideo_bridge.container.sideband import (Codec, Coding, CutNode, Image, Mesh, Quantization, Seams, Sideband,
                                                decode_sideband, encode_sideband)
from geovideo_bridge.container.track import open_gvb, read_sideband, write_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.ffmpeg import run_ffmpeg

SIZE = 33


def good_sideband() -> Sideband:
    return Sideband(codec=Codec(name="ffv1", lossless=True, preset="ffv1-lossless"), image=Image(size=SIZE),
                    quantization=Quantization(bits=16, bbox_min=(-1.0, -2.0, 0.0), bbox_max=(1.0, 2.0, 0.5)),
                    fps=30.0, frames=3, frame_types="III", mesh=Mesh(vertices=100, faces=196),
                    seams=Seams(groups=((0, 5, 9), (SIZE * SIZE - 1, 1))), cut_nodes=(CutNode(pixels=(3, 4)),),
                    chart={"method": "test"},
                    coding=Coding(order=(0, 1, 2), affine_bits=11, references=((),) * 3, transforms=((),) * 3))


def write(video, sb: Sideband, out) -> None:
    write_gvb(out, video, encode_sideband(sb), codec_id="ffv1", size=SIZE, fps=30.0, keyframes=[True] * 3)


@pytest.fixture
def video(tmp_path):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 65536, (SIZE, SIZE, 3), dtype=np.uint16) for _ in range(3)]
    path = tmp_path / "video.mkv"
    ffv1.CODEC.encode(frames, SIZE, 30, path, {})
    return path, frames


def test_write_read_round_trip(video_codes, tmp_path, video):
    path, frames = video
    out = tmp_path / "out.mkv"
    write(path, good_sideband(), out)
    f = open_gvb(out)
    assert decode_sideband(*f.sideband_parts(), out, CODECS) == good_sideband()
    assert f.sideband_parts() == encode_sideband(good_sideband())
    assert read_sideband(out)["version"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mkv", "video.mkv"]  # no temporaries
    for got, want in zip(video_codes(ffv1.CODEC, out, SIZE), frames, strict=True):
        np.testing.assert_array_equal(got, want)


def test_output_opens_in_pyav(tmp_path, video):
    out = tmp_path / "out.mkv"
    write(video[0], good_sideband(), out)
    with av.open(str(out)) as c:
        assert "matroska" in c.format.name
        assert len(c.streams.video) == 1 and len(c.streams.audio) == 0
        header, arrays = c.streams.attachments
        assert header.name == "gvb-sideband.json" and header.mimetype == "application/json"
        assert bytes(header.data).startswith(b'{"chart":{"method":"test"},"codec":{')  # sorted, compact
        assert arrays.name == "gvb-sideband.bin" and arrays.mimetype == "application/octet-stream"
        assert (bytes(header.data), bytes(arrays.data)) == encode_sideband(good_sideband())
    info = open_gvb(out).track.info()
    assert (info["codec"], info["width"], info["height"], info["pix_fmt"]) == ("ffv1", SIZE, SIZE, "yuv444p16le")
    assert info["fps"] == 30.0


def test_same_input_gives_identical_files(tmp_path, video):
    hashes = []
    for i in range(2):
        v, out = tmp_path / f"v{i}.mkv", tmp_path / f"o{i}.mkv"
        ffv1.CODEC.encode(video[1], SIZE, 30, v, {})
        write(v, good_sideband(), out)
        hashes.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert hashes[0] == hashes[1]
    write(video[0], replace(good_sideband(), fps=25.0), tmp_path / "o2.mkv")
    assert hashlib.sha256((tmp_path / "o2.mkv").read_bytes()).hexdigest() != hashes[0]


def test_read_sideband_errors(tmp_path, video):
    missing = tmp_path / "missing.mkv"
    with pytest.raises(GvbError, match=r"missing\.mkv: no such file"):
        read_sideband(missing)
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"this is not a video\n" * 10)
    with pytest.raises(GvbError, match=r"junk\.mkv: not a Matroska file \(no EBML header\)") as e:
        read_sideband(junk)
    assert "\n" not in str(e.value)
    with pytest.raises(GvbError, match=r"video\.mkv: no gvb-sideband\.json attachment"):
        read_sideband(video[0])
    bad_json = tmp_path / "bad.json"
    bad_json.write_bytes(b'{"format": "geovideo-bridge",')
    bad = tmp_path / "badjson.mkv"
    run_ffmpeg(["-i", str(video[0]), "-c", "copy", "-attach", str(bad_json),
                "-metadata:s:t:0", "mimetype=application/json",
                "-metadata:s:t:0", "filename=gvb-sideband.json", str(bad)])
    with pytest.raises(GvbError, match=r"badjson\.mkv: sideband attachment is not valid JSON"):
        read_sideband(bad)
    with pytest.raises(GvbError, match=r"missing\.mkv: no such file"):
        write_mkv(missing, b"{}", tmp_path / "never.mkv")
    assert not (tmp_path / "never.mkv").exists()
