"""Matroska container (video + JSON sideband attachment) and sideband schema validation."""
import copy
import hashlib

import av
import numpy as np
import pytest

from geovideo_bridge.coding import ffv1
from geovideo_bridge.ffmpeg import run_ffmpeg
from geovideo_bridge.coding import CODECS
from geovideo_bridge.container.mkv import write_mkv
from geovideo_bridge.container.track import open_gvb, read_sideband
from geovideo_bridge.container.sideband import FORMAT_VERSION, Limits, validate
from geovideo_bridge.errors import GvbError

SIZE = 33


def good_sideband():
    return {"format": "geovideo-bridge", "version": 1,
            "codec": {"name": "ffv1", "pix_fmt": "yuv444p16le", "lossless": True, "preset": "ffv1-lossless"},
            "image": {"size": SIZE, "padding": 0},
            "quantization": {"bits": 16, "bbox_min": [-1.0, -2.0, 0], "bbox_max": [1.0, 2.0, 0.5]},
            "fps": 30.0, "frames": 3, "frame_types": ["I", "I", "I"],
            "mesh": {"vertices": 100, "faces": 196},
            "seams": {"groups": [[0, 5, 9], [SIZE * SIZE - 1, 1]]},
            "cut_nodes": [{"vertex": 17, "pixels": [3, 4]}],
            "coding": {"order": [0, 1, 2], "references": [[], [], []], "transforms": [[], [], []],
                       "affine_bits": 11, "affine_bound": 2.0, "residual_offset": 0},
            "chart": {"method": "test"}}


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
    side = good_sideband()
    write_mkv(path, side, out)
    assert read_sideband(out) == side
    assert validate(read_sideband(out), out, codecs=CODECS) == side
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mkv", "video.mkv"]  # no temporaries
    for got, want in zip(video_codes(ffv1.CODEC, out, SIZE), frames, strict=True):
        np.testing.assert_array_equal(got, want)


def test_output_opens_in_pyav(tmp_path, video):
    out = tmp_path / "out.mkv"
    write_mkv(video[0], good_sideband(), out)
    with av.open(str(out)) as c:
        assert "matroska" in c.format.name
        assert len(c.streams.video) == 1 and len(c.streams.audio) == 0
        (att,) = c.streams.attachments
        assert att.name == "gvb-sideband.json" and att.mimetype == "application/json"
        assert bytes(att.data).startswith(b'{"chart":{"method":"test"},"codec":{')  # sorted, compact
    info = open_gvb(out).track.info()
    assert (info["codec"], info["width"], info["height"], info["pix_fmt"]) == ("ffv1", SIZE, SIZE, "yuv444p16le")
    assert info["fps"] == 30.0


def test_same_input_gives_identical_files(tmp_path, video):
    hashes = []
    for i in range(2):
        v, out = tmp_path / f"v{i}.mkv", tmp_path / f"o{i}.mkv"
        ffv1.CODEC.encode(video[1], SIZE, 30, v, {})
        write_mkv(v, good_sideband(), out)
        hashes.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert hashes[0] == hashes[1]
    changed = good_sideband() | {"fps": 25.0}
    write_mkv(video[0], changed, tmp_path / "o2.mkv")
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
        write_mkv(missing, good_sideband(), tmp_path / "never.mkv")
    assert not (tmp_path / "never.mkv").exists()


def _set(d, dotted, value):
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d[k]
    if value is KeyError:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value


@pytest.mark.parametrize("key, value, message", [
    ("version", 3, "file format version 3 is newer than this gvb (2); upgrade geovideo-bridge"),
    ("version", 0, "version = 0 must be >= 1"),
    ("format", "other", "format = 'other', expected 'geovideo-bridge'"),
    ("image.size", 32, "image.size = 32 must be 2^k+1"),
    ("image.size", 16385, "image.size = 16385 must be in [3, 2049]"),
    ("image.size", 1, "image.size = 1 must be in [3, 2049]"),
    ("seams.groups", [[0, 1], [2, 3], [4, 5], [6, 70000]], "seams.groups[3][1] = 70000 is outside the 33x33 image"),
    ("seams.groups", [[5]], "seams.groups[0] has 1 entries, needs at least 2"),
    ("seams.groups", [[5, 5]], "seams.groups[0] repeats a pixel"),
    ("seams.groups", [[5, 2.0]], "seams.groups[0][1] = 2.0 must be an integer pixel index"),
    ("cut_nodes", [{"vertex": 100, "pixels": [1]}], "cut_nodes[0].vertex = 100 must be in [0, 99]"),
    ("cut_nodes", [{"vertex": 1, "pixels": [-1]}], "cut_nodes[0].pixels[0] = -1 is outside the 33x33 image"),
    ("frame_types", ["I", "I"], "frame_types has 2 entries, frames = 3"),
    ("frame_types", ["I", "X", "I"], "frame_types[1] = 'X' is not one of I"),
    ("frames", 0, "frames = 0 must be in [1, 1000000]"),
    ("quantization.bits", 17, "quantization.bits = 17 must be in [1, 16]"),
    ("quantization.bbox_min", [0, 0, float("nan")], "quantization.bbox_min[2] = nan must be a finite number"),
    ("quantization.bbox_max", [1.0, 2.0], "quantization.bbox_max has 2 entries, needs 3"),
    ("quantization.bbox_max", [1.0, -3.0, 1.0], "quantization.bbox_min[1] = -2.0 > bbox_max[1] = -3.0"),
    ("fps", 0, "fps = 0 must be > 0"),
    ("fps", float("inf"), "fps = inf must be a finite number"),
    ("mesh.faces", 0, "mesh.faces = 0 must be >= 1"),
    ("mesh.vertices", True, "mesh.vertices = True must be an integer"),
    ("codec.lossless", "yes", "codec.lossless = 'yes' must be true or false"),
    ("mesh", KeyError, "mesh is missing"),
    ("quantization.bbox_min", KeyError, "quantization.bbox_min is missing"),
    ("cut_nodes", KeyError, "cut_nodes is missing"),
    ("chart", [1], "chart must be an object"),
])
def test_validate_rejects(key, value, message):
    side = copy.deepcopy(good_sideband())
    _set(side, key, value)
    with pytest.raises(GvbError) as e:
        validate(side, "f.mkv", codecs=CODECS)
    assert str(e.value).startswith(f"f.mkv: sideband: {message}")


def test_validate_accepts_good_with_unknown_keys():
    side = good_sideband() | {"future_key": {"anything": [1, 2]}}
    side["image"]["extra"] = 1
    assert validate(side, "f.mkv", codecs=CODECS) is side
    no_chart = good_sideband()
    del no_chart["chart"]
    assert validate(no_chart, "f.mkv", codecs=CODECS) is no_chart
    assert FORMAT_VERSION == 2
    big = good_sideband() | {"image": {"size": 8193, "padding": 0}}
    big["seams"]["groups"] = [[0, 8193 * 8193 - 1]]
    with pytest.raises(GvbError, match="--max-image-size"):
        validate(big, "f.mkv", codecs=CODECS)  # past the default limit ...
    assert validate(big, "f.mkv", Limits(max_image_size=8193), codecs=CODECS) is big  # ... which a user can raise
