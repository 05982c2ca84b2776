"""The sideband (container/sideband.py): one typed definition, format version 2 (JSON header plus
deflated int32 arrays), version-1 files still read as strictly as before, sizes bounded before
anything is allocated."""
from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import subprocess
import sys
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from geovideo_bridge.coding import CODECS
from geovideo_bridge.coding.predict import dequantize_affine, quantize_affine
from geovideo_bridge.coding.sequence import RESIDUAL_OFFSET
from geovideo_bridge.container.track import read_sideband
from geovideo_bridge.container.sideband import (AFFINE_BOUND, BASE_VERSION, FORMAT_VERSION, STREAM_RESIDUAL_OFFSET, CutNode,
                                                Limits, Sideband, check, decode_sideband, encode_sideband,
                                                encoded_size, json_bytes, limits_in_effect, to_json)
from geovideo_bridge.errors import GvbError

DATA = Path(__file__).parent / "data"
SIZE = 33
# real version-1 sidebands: the golden files' and three made by gvb e4bd245 (see the file's made_by)
V1 = {name: read_sideband(DATA / f"{name}.mkv") for name in ("golden-ffv1", "golden-wavelet")}
V1.update(json.loads((DATA / "sidebands-v1.json").read_text())["sidebands"])


def error_of(call, *args, **kwargs) -> str:
    with pytest.raises(GvbError) as err:
        call(*args, **kwargs)
    assert "\n" not in str(err.value)
    return str(err.value)


def typed(name: str) -> Sideband:
    return Sideband.from_v1(copy.deepcopy(V1[name]), "f.mkv", CODECS)


def values_of(arrays: bytes) -> list[int]:
    """The arrays' int32 values, read by the layout the module docstring gives (4 byte planes)."""
    raw = np.frombuffer(zlib.decompress(arrays), np.uint8)
    return np.ascontiguousarray(raw.reshape(4, -1).T).view("<i4").ravel().tolist()


def arrays_of(values) -> bytes:
    planes = np.asarray(values, dtype="<i4").view(np.uint8).reshape(-1, 4).T
    return zlib.compress(np.ascontiguousarray(planes).tobytes(), 9)


def v2_error(header: dict, arrays: bytes | None, **kw) -> str:
    return error_of(decode_sideband, json.dumps(header).encode(), arrays, "f.mkv", CODECS, **kw)


def small() -> Sideband:
    """A hand-made sideband: 4 frames I P B P in 5x5 images, 2 seam groups, one cut-node."""
    v1 = {"format": "geovideo-bridge", "version": 1,
          "codec": {"name": "wavelet", "pix_fmt": "V_GVB/WAVELET", "lossless": False, "preset": "wavelet-pb"},
          "image": {"size": 5, "padding": 0},
          "quantization": {"bits": 16, "bbox_min": [-1.0, -2.0, 0.0], "bbox_max": [1.0, 2.0, 0.5]},
          "fps": 30.0, "frames": 4, "frame_types": ["I", "P", "B", "P"],
          "mesh": {"vertices": 10, "faces": 12},
          "seams": {"groups": [[1, 3], [5, 9, 24]]},
          "cut_nodes": [{"vertex": 2, "pixels": [0, 4]}],
          "coding": {"order": [0, 1, 3, 2], "references": [[], [0], [1, 3], [1]],
                     "transforms": [[], list(range(12)), [512] * 24, [-1023] * 12],
                     "affine_bits": 11, "affine_bound": 2.0, "residual_offset": 0}}
    return Sideband.from_v1(v1, "f.mkv", CODECS)


# ---------------------------------------------------------------- round trips and layout


@pytest.mark.parametrize("name", sorted(V1))
def test_version_1_reads_to_the_same_sideband_as_its_version_2_bytes(name):
    sb = typed(name)
    assert sb.version == 1 and sb.frames == len(sb.frame_types) == V1[name]["frames"]
    header, arrays = encode_sideband(sb)
    back = decode_sideband(header, arrays, "f.mkv", CODECS)
    assert back == sb and back.version == BASE_VERSION  # one map per frame: version 2 holds it
    assert decode_sideband(V1[name], None, "f.mkv", CODECS) == sb  # version 1 as parsed JSON ...
    assert decode_sideband(json.dumps(V1[name]).encode(), None, "f.mkv", CODECS) == sb  # ... or as its bytes
    assert json.loads(header)["version"] == 2 and json.loads(header)["format"] == "geovideo-bridge"
    old = V1[name]  # what each typed field holds
    assert sb.frame_types == "".join(old["frame_types"]) and sb.seams.groups == tuple(map(tuple, old["seams"]["groups"]))
    assert [n.pixels for n in sb.cut_nodes] == [tuple(n["pixels"]) for n in old["cut_nodes"]]
    assert sb.coding.order == tuple(old["coding"]["order"]) and sb.coding.affine_bits == old["coding"]["affine_bits"]
    assert sb.coding.references == tuple(map(tuple, old["coding"]["references"]))
    assert sb.coding.transforms == tuple(map(tuple, old["coding"]["transforms"]))
    assert sb.quantization.bbox_min == tuple(old["quantization"]["bbox_min"]) and sb.image.size == old["image"]["size"]
    assert sb.attachments == {role: e["name"] for role, e in old.get("attachments", {}).items()}
    assert sb.codec.options == old["codec"].get("options", {}) and sb.chart == old.get("chart", {})


def test_the_fixtures_cover_prediction_stream_offsets_and_attachments():
    assert {"P", "B"} <= set(typed("wavelet-pb").frame_types) and "P" in typed("golden-wavelet").frame_types
    assert V1["ffv1-affine"]["coding"]["residual_offset"] == STREAM_RESIDUAL_OFFSET and "P" in typed("ffv1-affine").frame_types
    assert set(typed("wavelet-pb").attachments) == {"connectivity"}
    assert typed("textured").attachments == {"colors": "gvb-colors.png", "texture": "gvb-texture.png"}


def test_the_arrays_layout():
    """Types; seams and cut-nodes as count, lengths, j-th border places as differences; order - k,
    frame - reference, maps minus the identity (coefficient-major)."""
    header, arrays = encode_sideband(small())
    ident = [512 if k in (0, 5, 10) else 0 for k in range(12)]
    maps = [list(range(12)), [512] * 12, [512] * 12, [-1023] * 12]  # frames 1, 2 (two), 3
    coefficient_major = [m[k] - ident[k] for k in range(12) for m in maps]
    # 5x5 border places: pixel 1 -> 1, 3 -> 3, 5 -> 15, 9 -> 5, 24 -> 8, 0 -> 0, 4 -> 4
    seams = [2, 2, 3, 1, 15 - 1, 3, 5 - 3, 8]
    cuts = [1, 2, 0, 4]
    assert values_of(arrays) == [0, 1, 2, 1] + seams + cuts + [0, 0, 1, -1, 1, 1, -1, 2] + coefficient_major
    assert json.loads(header) == {
        "codec": {"lossless": False, "name": "wavelet", "preset": "wavelet-pb"}, "coding": {"affine_bits": 11},
        "format": "geovideo-bridge", "fps": 30.0, "frames": 4, "image": {"size": 5},
        "mesh": {"faces": 12, "vertices": 10},
        "quantization": {"bbox_max": [1.0, 2.0, 0.5], "bbox_min": [-1.0, -2.0, 0.0], "bits": 16}, "version": 2}


def test_encoding_is_deterministic():
    for name in V1:
        reordered = dict(reversed(list(copy.deepcopy(V1[name]).items())))  # key order does not matter
        a = encode_sideband(typed(name))
        assert a == encode_sideband(typed(name)) == encode_sideband(Sideband.from_v1(reordered, "f", CODECS))
        assert encode_sideband(decode_sideband(*a, "f.mkv", CODECS)) == a
        assert encoded_size(typed(name)) == len(a[0]) + len(a[1])


def test_version_2_is_smaller(capsys):
    sizes = {}
    for name in sorted(V1):
        v1 = len(json.dumps(V1[name], sort_keys=True, separators=(",", ":")))
        header, arrays = encode_sideband(typed(name))
        sizes[name] = (v1, len(header), len(arrays))
        assert len(header) + len(arrays) < v1
    with capsys.disabled():
        print("\nsideband bytes, v1 JSON -> v2 header + arrays:",
              "; ".join(f"{k} {a} -> {b} + {c}" for k, (a, b, c) in sizes.items()))
    v1, header, arrays = sizes["wavelet-pb"]  # 16 frames with P and B frames: under half
    assert header + arrays < v1 / 2


def test_json_bytes_is_the_header_encoding():
    header, _ = encode_sideband(small())
    assert json_bytes(json.loads(header)) == header
    assert error_of(json_bytes, {"x": float("nan")}, "f.mkv").startswith("f.mkv: sideband cannot be stored as JSON")
    plain = json.loads(json_bytes(to_json(small())))  # the sidecar: everything, the arrays as lists
    assert plain["format"] == "geovideo-bridge" and plain["version"] == 1 and plain["frame_types"] == "IPBP"
    assert plain["seams"]["groups"] == [[1, 3], [5, 9, 24]] and plain["cut_nodes"] == [{"pixels": [0, 4]}]
    assert plain["coding"]["references"] == [[], [0], [1, 3], [1]] and plain["mesh"]["stored_vertices"] == 10


def test_the_format_constants_are_the_coders():
    assert inspect.signature(quantize_affine).parameters["bound"].default == AFFINE_BOUND
    assert inspect.signature(dequantize_affine).parameters["bound"].default == AFFINE_BOUND
    assert RESIDUAL_OFFSET == STREAM_RESIDUAL_OFFSET


def test_the_module_imports_nothing_from_coding():
    code = ("import sys, geovideo_bridge.container.sideband as s; "
            "print(sorted(m for m in sys.modules if m.startswith('geovideo_bridge.coding')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------- version 1: every check of version 1 survives


def good_v1() -> dict:
    return {"format": "geovideo-bridge", "version": 1,
            "codec": {"name": "ffv1", "pix_fmt": "yuv444p16le", "lossless": True, "preset": "ffv1-lossless"},
            "image": {"size": SIZE, "padding": 0},
            "quantization": {"bits": 16, "bbox_min": [-1.0, -2.0, 0], "bbox_max": [1.0, 2.0, 0.5]},
            "fps": 30.0, "frames": 4, "frame_types": ["I", "P", "B", "P"],
            "mesh": {"vertices": 100, "faces": 196},
            "seams": {"groups": [[0, 5, 9], [SIZE * SIZE - 1, 1]]},
            "cut_nodes": [{"vertex": 17, "pixels": [3, 4]}],
            "coding": {"order": [0, 1, 3, 2], "references": [[], [0], [1, 3], [1]],
                       "transforms": [[], [0] * 12, [0] * 24, [0] * 12],
                       "affine_bits": 11, "affine_bound": 2.0, "residual_offset": 32768},
            "chart": {"method": "test"}}


def _set(d, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for k in parents:
        d = d[int(k)] if isinstance(d, list) else d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value


V1_CASES = [
    ("version", FORMAT_VERSION + 1, f"file format version {FORMAT_VERSION + 1} is newer than this gvb "
                                    f"({FORMAT_VERSION}); upgrade geovideo-bridge"),
    ("version", 0, "version = 0 must be >= 1"),
    ("version", "1", "version = '1' must be an integer"),
    ("format", "other", "format = 'other', expected 'geovideo-bridge'"),
    ("format", KeyError, "format is missing"),
    ("codec", KeyError, "codec is missing"),
    ("codec", [], "codec must be an object"),
    ("codec.name", "h266", "codec.name = 'h266' is not a codec this gvb knows (av1, exr, external, ffv1, j2k, svtav1, vp9, vvc, wavelet, x265)"),
    ("codec.name", 5, "codec.name = 5 must be a string"),
    ("codec.pix_fmt", KeyError, "codec.pix_fmt is missing"),
    ("codec.pix_fmt", 1, "codec.pix_fmt = 1 must be a string"),
    ("codec.preset", None, "codec.preset = None must be a string"),
    ("codec.lossless", "yes", "codec.lossless = 'yes' must be true or false"),
    ("codec.depth", 17, "codec.depth = 17 must be in [1, 16]"),
    ("codec.options", [1], "codec.options must be an object"),
    ("image.size", 32, "image.size = 32 must be 2^k+1"),
    ("image.size", 16385, "image.size = 16385 must be in [3, 2049] (raise the limit with --max-image-size)"),
    ("image.size", 1, "image.size = 1 must be in [3, 2049]"),
    ("image.padding", 17, "image.padding = 17 must be in [0, 16]"),
    ("image.padding", KeyError, "image.padding is missing"),
    ("quantization.bits", 17, "quantization.bits = 17 must be in [1, 16]"),
    ("quantization.bbox_min", [0, 0, float("nan")], "quantization.bbox_min[2] = nan must be a finite number"),
    ("quantization.bbox_max", [1.0, 2.0], "quantization.bbox_max has 2 entries, needs 3"),
    ("quantization.bbox_max", 1.0, "quantization.bbox_max must be a list"),
    ("quantization.bbox_max", [1, 1, float("inf")], "quantization.bbox_max[2] = inf must be a finite number"),
    ("quantization.bbox_max", [1.0, -3.0, 1.0], "quantization.bbox_min[1] = -2.0 > bbox_max[1] = -3.0"),
    ("quantization.bbox_min", KeyError, "quantization.bbox_min is missing"),
    ("fps", 0, "fps = 0 must be > 0"),
    ("fps", float("inf"), "fps = inf must be a finite number"),
    ("frames", 0, "frames = 0 must be in [1, 1000000]"),
    ("frames", 1_000_001, "frames = 1000001 must be in [1, 1000000] (raise the limit with --max-frames)"),
    ("frame_types", ["I", "P"], "frame_types has 2 entries, frames = 4"),
    ("frame_types", ["I", "X", "B", "P"], "frame_types[1] = 'X' is not one of I, P, B"),
    ("frame_types", "IPBP", "frame_types must be a list"),
    ("mesh", KeyError, "mesh is missing"),
    ("mesh.faces", 0, "mesh.faces = 0 must be >= 1"),
    ("mesh.vertices", True, "mesh.vertices = True must be an integer"),
    ("seams", KeyError, "seams is missing"),
    ("seams.groups", KeyError, "seams.groups is missing"),
    ("seams.groups", [[0, 1], [2, 3], [4, 5], [6, 70000]], "seams.groups[3][1] = 70000 is outside the 33x33 image"),
    ("seams.groups", [[5]], "seams.groups[0] has 1 entries, needs at least 2"),
    ("seams.groups", [[5, 5]], "seams.groups[0] repeats a pixel (5)"),
    ("seams.groups", [[5, 2.0]], "seams.groups[0][1] = 2.0 must be an integer pixel index"),
    ("seams.groups", [[0, 1], [SIZE * 5 + 5, 2]], "seams.groups[1][0] = 170 (row 5, column 5) is not on the image border"),
    ("seams.groups", [[0, 1], [2, 1]], "seams.groups[1][1] = 1 is also in an earlier seam group"),
    ("seams.groups", [5], "seams.groups[0] must be a list"),
    ("cut_nodes", KeyError, "cut_nodes is missing"),
    ("cut_nodes", [[3]], "cut_nodes[0] must be an object"),
    ("cut_nodes", [{"vertex": 100, "pixels": [1]}], "cut_nodes[0].vertex = 100 must be in [0, 99]"),
    ("cut_nodes", [{"pixels": [1]}], "cut_nodes[0].vertex is missing"),
    ("cut_nodes", [{"vertex": 1}], "cut_nodes[0].pixels is missing"),
    ("cut_nodes", [{"vertex": 1, "pixels": []}], "cut_nodes[0].pixels has 0 entries, needs at least 1"),
    ("cut_nodes", [{"vertex": 1, "pixels": [-1]}], "cut_nodes[0].pixels[0] = -1 is outside the 33x33 image"),
    ("cut_nodes", [{"vertex": 0, "pixels": [0]}, {"vertex": 1, "pixels": [0]}],
     "cut_nodes[1].pixels[0] = 0 is also in an earlier cut-node"),
    ("chart", [1], "chart must be an object"),
    ("chart.mean_l2_stretch", "1.2", "chart.mean_l2_stretch = '1.2' must be a finite number"),
    ("chart.stretch_all_frames", 1.0, "chart.stretch_all_frames must be an object"),
    ("chart.stretch_all_frames", {"worst": [1]}, "chart.stretch_all_frames.worst = [1] must be a finite number"),
    ("attachments", ["texture"], "attachments must be an object"),
    ("attachments", {"texture": "t.png"}, "attachments.texture must be an object"),
    ("attachments", {"texture": {"size": 4}}, "attachments.texture.name is missing"),
    ("attachments", {"texture": {"name": 4}}, "attachments.texture.name = 4 must be a string"),
    ("coding", KeyError, "coding is missing"),
    ("coding.order", [0, 1, 1, 2], "coding.order must list each of the 4 frames once"),
    ("coding.order", [0, 1, 3, "2"], "coding.order must list each of the 4 frames once"),
    ("coding.affine_bits", 31, "coding.affine_bits = 31 must be in [2, 30]"),
    ("coding.affine_bound", 0, "coding.affine_bound must be > 0"),
    ("coding.affine_bound", 3.0, "coding.affine_bound = 3.0 is not supported: this gvb decodes affine maps over +-2"),
    ("coding.affine_bound", KeyError, "coding.affine_bound is missing"),
    ("coding.residual_offset", 70000, "coding.residual_offset = 70000 must be in [0, 65536]"),
    ("coding.residual_offset", 5, "coding.residual_offset = 5 must be 0 or 32768"),
    ("coding.references", [[], [0], [1, 3]], "coding.references and coding.transforms need 4 entries each"),
    ("coding.references", [[], [0], [1, 3], 1], "coding.references[3] must be a list"),
    ("coding.references", [[5], [0], [1, 3], [1]], "coding.references[0] has 1 frames, a I-frame needs 0"),
    ("coding.references", [[], [7], [1, 3], [1]], "coding.references[1] = [7] names a frame outside 0..3"),
    ("coding.references", [[], [True], [1, 3], [1]], "coding.references[1] = [True] names a frame outside 0..3"),
    ("coding.references", [[], [3], [1, 3], [1]], "coding.references[1]: frame 3 is decoded after frame 1"),
    ("coding.references", [[], [0], [1, 3], [2]], "coding.references[3]: frame 2 is decoded after frame 3"),
    ("coding.transforms", [[], [0] * 12, [0] * 12, [0] * 12], "coding.transforms[2] must hold 24 integers within +-1023"),
    ("coding.transforms", [[], [1024] + [0] * 11, [0] * 24, [0] * 12],
     "coding.transforms[1] must hold 12 integers within +-1023"),
    ("coding.transforms", [[], [0.5] + [0] * 11, [0] * 24, [0] * 12],
     "coding.transforms[1] must hold 12 integers within +-1023"),
]


@pytest.mark.parametrize("key, value, message", V1_CASES)
def test_version_1_is_checked_as_before(key, value, message):
    side = good_v1()
    _set(side, key, value)
    for read in (lambda: Sideband.from_v1(side, "f.mkv", CODECS), lambda: decode_sideband(side, None, "f.mkv", CODECS)):
        assert error_of(read).startswith(f"f.mkv: sideband: {message}")


def test_a_b_frame_may_not_be_referenced():
    side = good_v1()
    side["frame_types"] = ["I", "B", "P", "P"]
    side["coding"] |= {"order": [0, 2, 1, 3], "references": [[], [0, 2], [0], [1]],
                       "transforms": [[], [0] * 24, [0] * 12, [0] * 12]}
    assert error_of(decode_sideband, side, None, "f.mkv", CODECS) == \
        "f.mkv: sideband: coding.references[3]: frame 1 is a B-frame, which nothing may reference"


def test_version_1_good_and_tolerant():
    side = good_v1() | {"future_key": {"anything": [1, 2]}}
    side["image"]["extra"] = 1
    sb = decode_sideband(side, None, "f.mkv", CODECS)
    assert sb == Sideband.from_v1(side, "f.mkv", CODECS) and sb.version == 1
    assert sb.chart == {"method": "test"} and sb.attachments == {} and sb.codec.options == {}
    del side["chart"], side["codec"]["pix_fmt"]
    assert "codec.pix_fmt is missing" in error_of(decode_sideband, side, None, "f.mkv", CODECS)
    assert error_of(decode_sideband, good_v1(), None, "f.mkv", ("wavelet",)) == \
        "f.mkv: sideband: codec.name = 'ffv1' is not a codec this gvb knows (wavelet)"
    big = good_v1() | {"image": {"size": 8193, "padding": 0}}
    big["seams"]["groups"] = [[0, 8193 * 8193 - 1]]
    assert "--max-image-size" in error_of(decode_sideband, big, None, "f.mkv", CODECS)  # past the default limit ...
    assert decode_sideband(big, None, "f.mkv", CODECS, Limits(max_image_size=8193)).image.size == 8193  # ... or raised
    huge = good_v1()
    huge["quantization"] |= {"bbox_min": [-1e308, 0, 0], "bbox_max": [1e308, 1, 1]}
    assert error_of(decode_sideband, huge, None, "f.mkv", CODECS) == \
        "f.mkv: sideband: quantization box side 0 (-1e+308 .. 1e+308) is too large for float64"
    with limits_in_effect(Limits(max_frames=3)):
        assert "frames = 4 must be in [1, 3]" in error_of(Sideband.from_v1, good_v1(), "f.mkv", CODECS)


# ---------------------------------------------------------------- version 2: the same checks on the typed sideband


def replace(sb: Sideband, dotted: str, value) -> Sideband:
    """sb with the field at a dotted path replaced."""
    head, _, rest = dotted.partition(".")
    return dataclasses.replace(sb, **{head: replace(getattr(sb, head), rest, value) if rest else value})


TYPED_CASES = [
    ("quantization.bbox_min", (2.0, 0.0, 0.0), "quantization.bbox_min[0] = 2.0 > bbox_max[0] = 1.0"),
    ("quantization.bbox_max", (1.0, float("nan"), 0.5), None),
    ("frame_types", "IPB", "frame_types has 3 entries, frames = 4"),
    ("frame_types", "IPBX", "frame_types[3] = 'X' is not one of I, P, B"),
    ("seams.groups", ((1, 3), (6, 9)), "seams.groups[1][0] = 6 (row 1, column 1) is not on the image border"),
    ("seams.groups", ((1, 3), (3, 9)), "seams.groups[1][0] = 3 is also in an earlier seam group"),
    ("seams.groups", ((1, 1),), "seams.groups[0] repeats a pixel (1)"),
    ("seams.groups", ((1,),), "seams.groups[0] has 1 entries, needs at least 2"),
    ("seams.groups", ((1, 25),), "seams.groups[0][1] = 25 is outside the 5x5 image"),
    ("cut_nodes", (CutNode(pixels=(0,)), CutNode(pixels=(0, 4))), "cut_nodes[1].pixels[0] = 0 is also in an earlier"),
    ("cut_nodes", (CutNode(pixels=(12,)),), "cut_nodes[0].pixels[0] = 12 (row 2, column 2) is not on the image border"),
    ("cut_nodes", (CutNode(pixels=()),), "cut_nodes[0].pixels has 0 entries, needs at least 1"),
    ("coding.order", (0, 1, 2), "coding.order must list each of the 4 frames once"),
    ("coding.references", ((), (0,), (1, 3), (2,)), "coding.references[3]: frame 2 is decoded after frame 3"),
    ("coding.references", ((), (0,), (1, 3), (9,)), "coding.references[3] = [9] names a frame outside 0..3"),
    ("coding.references", ((), (0,), (1,), (1,)), "coding.references[2] has 1 frames, a B-frame needs 2"),
    ("coding.transforms", ((), (0,) * 12, (0,) * 24, (0,) * 11), "coding.transforms[3] must hold 12 integers"),
    ("coding.transforms", ((), (2000,) * 12, (0,) * 24, (0,) * 12), "coding.transforms[1] must hold 12 integers within"),
    ("coding.affine_bits", 31, "coding.affine_bits = 31 must be in [2, 30]"),
    ("image.size", 7, "image.size = 7 must be 2^k+1"),
    ("codec.name", "h266", "codec.name = 'h266' is not a codec this gvb knows"),
    ("codec.options", {"step": float("nan")}, None),
    ("chart", {"levels": (1, 2)}, "sideband: chart does not read back as written"),
    ("fps", -1.0, "fps = -1.0 must be > 0"),
    ("mesh.vertices", 0, "mesh.vertices = 0 must be >= 1"),
    ("mesh.stored_vertices", 9, "mesh.stored_vertices = 9 must be >= 10"),
    ("attachments", {"texture": 3}, "attachments.texture = 3 must be a string"),
]


@pytest.mark.parametrize("key, value, message", TYPED_CASES)
def test_a_typed_sideband_is_checked_before_writing(key, value, message):
    sb = replace(small(), key, value)
    got = error_of(check, sb, "f.mkv", CODECS)
    assert got.startswith("f.mkv: sideband")
    if message is not None:
        assert message in got
    assert check(small(), "f.mkv", CODECS) == small()


def test_stored_vertices_default_to_the_vertices_and_are_written_only_when_they_differ():
    sb = small()
    assert sb.mesh.stored_vertices == sb.mesh.vertices == 10
    assert "stored_vertices" not in json.loads(encode_sideband(sb)[0])["mesh"]
    welded = replace(sb, "mesh.stored_vertices", 14)  # 14 stored vertices welded into 10
    header, arrays = encode_sideband(check(welded, "f.mkv", CODECS))
    assert json.loads(header)["mesh"] == {"faces": 12, "stored_vertices": 14, "vertices": 10}
    back = decode_sideband(header, arrays, "f.mkv", CODECS)
    assert back == welded and back.mesh.stored_vertices == 14
    v1 = good_v1()
    v1["mesh"]["stored_vertices"] = 1000  # version 2 only: a version-1 file's key is an unknown one
    assert decode_sideband(v1, None, "f.mkv", CODECS).mesh.stored_vertices == 100
    bad = json.loads(header)
    bad["mesh"]["stored_vertices"] = 3
    assert v2_error(bad, arrays) == "f.mkv: sideband: mesh.stored_vertices = 3 must be >= 10"


# ---------------------------------------------------------------- version 2: crafted files


def header_and_values(sb: Sideband | None = None) -> tuple[dict, list[int]]:
    header, arrays = encode_sideband(sb or small())
    return json.loads(header), values_of(arrays)


def test_newer_versions_and_damaged_headers_are_refused():
    header, values = header_and_values()
    arrays = arrays_of(values)
    assert v2_error(header | {"version": FORMAT_VERSION + 1}, arrays) == \
        (f"f.mkv: sideband: file format version {FORMAT_VERSION + 1} is newer than this gvb ({FORMAT_VERSION}); "
         "upgrade geovideo-bridge")
    assert error_of(decode_sideband, b"{", arrays, "f.mkv", CODECS).startswith("f.mkv: sideband attachment is not valid JSON")
    assert error_of(decode_sideband, b"[]", arrays, "f.mkv", CODECS) == "f.mkv: sideband attachment is not a JSON object"
    assert v2_error(header, None) == "f.mkv: sideband: version 2 keeps its arrays in a gvb-sideband.bin attachment, " \
                                     "which is missing"
    for key, message in (("image", "image is missing"), ("frames", "frames is missing"), ("codec", "codec is missing"),
                         ("coding", "coding is missing"), ("fps", "fps is missing")):
        assert v2_error({k: v for k, v in header.items() if k != key}, arrays) == f"f.mkv: sideband: {message}"
    assert v2_error(header | {"coding": {}}, arrays) == "f.mkv: sideband: coding.affine_bits is missing"
    assert v2_error(header | {"attachments": {"texture": {"name": "t.png"}}}, arrays) == \
        "f.mkv: sideband: attachments.texture = {'name': 't.png'} must be a string"
    assert "image.size = 5 must be in [3, 3] (raise the limit with --max-image-size)" in \
        v2_error(header, arrays, limits=Limits(max_image_size=3))
    with limits_in_effect(Limits(max_frames=2)):
        assert "frames = 4 must be in [1, 2] (raise the limit with --max-frames)" in v2_error(header, arrays)
    more = header | {"from_the_future": [1], "image": {"size": 5, "tiles": 2}}
    assert decode_sideband(json.dumps(more).encode(), arrays, "f.mkv", CODECS) == small()


def _with(values: list[int], at: int, *new: int) -> list[int]:
    return values[:at] + list(new) + values[at + 1:]


def test_crafted_arrays_give_one_line_errors():
    header, values = header_and_values()
    seams_at, order_at, refs_at, maps_at = 4, 16, 20, 24  # after 4 types, 8 seam and 4 cut-node values

    def error(vals=None, data=None) -> str:
        return v2_error(header, arrays_of(vals) if data is None else data).removeprefix("f.mkv: sideband: ")

    assert error(_with(values, 1, 7)) == "frame_types[1] = 7 is not one of 0 (I), 1 (P), 2 (B)"
    assert error(_with(values, order_at + 1, 5)) == "coding.order must list each of the 4 frames once"
    assert error(_with(values, refs_at + 1, 0)) == "coding.references[2]: frame 2 is decoded after frame 2"
    assert error(_with(values, refs_at, -3)) == "coding.references[1] = [4] names a frame outside 0..3"
    assert error(_with(values, maps_at, 2000)) == "coding.transforms[1] must hold 12 integers within +-1023"
    assert values[seams_at:seams_at + 8] == [2, 2, 3, 1, 14, 3, 2, 8]
    assert error(_with(values, seams_at + 4, 0)) == "seams.groups[1][0] = 1 is also in an earlier seam group"
    assert error(_with(values, seams_at + 4, 16)) == "seams.groups[1][0] is at border place 17, outside 0..15"
    assert error(_with(values, seams_at, 17)) == "seams.groups has 17 entries, the 5x5 image's border only 16 pixels"
    assert error(_with(values, seams_at + 1, 15)).startswith("seams.groups hold 18 pixels")
    short = values[:seams_at] + [2, 1, 3, 1, 14, 5, 8] + values[seams_at + 8:]  # group 0 of one pixel
    assert error(short) == "seams.groups[0] has 1 entries, needs at least 2"
    assert error(values[:-1]) == \
        "coding.transforms: the arrays end after 71 values, coding.transforms needs 48 more at value 24"
    assert error(values + [0]) == "arrays have 1 values after their last field"
    assert error(values[:order_at] + [1] * 4 + values[refs_at:]) == "coding.order must list each of the 4 frames once"
    data = arrays_of(values)
    assert error(data=data[:-3]) == "arrays are truncated"
    assert error(data=data + b"x") == "arrays have 1 bytes after their end"
    assert error(data=b"junk").startswith("arrays are damaged (Error -3")
    assert error(data=zlib.compress(b"\0" * 7)) == "arrays hold 7 bytes, not a whole number of 4-byte values"


def test_arrays_are_inflated_only_as_far_as_the_header_allows():
    header, values = header_and_values()
    bomb = zlib.compress(b"\0" * (64 << 20), 9)  # 64 MiB of zeros in 64 KiB
    tracemalloc.start()
    try:
        message = v2_error(header, bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    most = 4 * (28 * 4 + 2 + 4 * 16)
    assert message == f"f.mkv: sideband: arrays hold more than the {most} bytes 4 frames of 5x5 can need"
    assert peak < (1 << 20), f"{peak} bytes"
    # a header asking for more frames does not make a short stream allocate more
    assert "the arrays end after" in v2_error(header | {"frames": 1_000_000}, arrays_of(values))


JSONISH = st.one_of(st.none(), st.booleans(), st.integers(-(1 << 40), 1 << 40), st.floats(), st.text(max_size=4),
                    st.lists(st.integers(-3, 40), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=300, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(at=st.integers(0, 200), value=st.integers(-(1 << 31), (1 << 31) - 1), cut=st.integers(0, 300),
       key=st.sampled_from(["fps", "frames", "image", "coding", "codec", "mesh", "quantization", "chart", "version"]),
       new=JSONISH)
def test_damaged_version_2_sidebands_read_or_fail_in_one_line(at, value, cut, key, new):
    header, values = header_and_values(typed("wavelet-pb"))
    for h, vals in ((header, _with(values, at % len(values), value)), (header | {key: new}, values),
                    (header, values[:len(values) - cut])):
        try:
            sb = decode_sideband(json.dumps(h).encode(), arrays_of(vals), "f.mkv", CODECS)
        except GvbError as err:
            assert "\n" not in str(err) and str(err).startswith("f.mkv: sideband")
        else:
            assert check(sb, "f.mkv", CODECS) == sb


def test_the_chart_labels_are_the_chart_of_every_pixel():
    """chart_labels, which the border checks look pixels up in (one lookup a pixel took 1.5 s to
    open a 41-chart file), gives every pixel the (last) chart whose square holds it, gutters -1."""
    from geovideo_bridge.gim.gridmesh import chart_labels

    size = 33
    rects = np.array([[0, 0, 17], [0, 17, 9], [9, 17, 9], [17, 0, 9], [24, 24, 9]], dtype=np.int64)
    r, c = np.divmod(np.arange(size * size), size)
    expected = np.full(size * size, -1)
    for k, (r0, c0, s) in enumerate(rects.tolist()):
        expected[(r >= r0) & (r < r0 + s) & (c >= c0) & (c < c0 + s)] = k
    assert np.array_equal(chart_labels(size, rects).ravel(), expected)
    assert (chart_labels(size, rects) == -1).any()
