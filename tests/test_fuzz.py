"""Fuzzing with hypothesis: damaged or crafted files either open or raise a one-line GvbError.

Targets: .mkv files of every codec path (byte flips, overwrites, insertions, deletions, truncation),
a block track stripped of its CRC-32 elements (so damage reaches the EBML parser), frame-codec blocks
with valid checksums (so damage reaches OpenJPEG, OpenEXR and the wavelet decoder), version-2
sidebands mutated as parsed JSON header and as int32 arrays (written into real files and decoded)
and as bytes, and the mesh inputs (OBJ, PLY, npz, PC2, glTF binary). Any other exception, a case running past
CASE_SECONDS, or one allocating more than CASE_BYTES through Python or numpy fails.

A short, derandomized run is the default (CI). A long random one:

    GVB_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest -q tests/test_fuzz.py
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import signal
import struct
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from geovideo_bridge.chart.chart import ChartOptions, build_chart
from geovideo_bridge.chart.grid import chart_grid
from geovideo_bridge.cli import main
from geovideo_bridge.coding import CODECS, get_codec
from geovideo_bridge.coding.framing import HEADER, frame_block
from geovideo_bridge.container import blocktrack
from geovideo_bridge.container.blocktrack import read_blocks, write_block_mkv
from geovideo_bridge.container.mkv import write_mkv
from geovideo_bridge.container.sideband import ARRAYS_MIME, ARRAYS_NAME, decode_sideband, parse_header
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.formats import load_animation, write_animation, write_pc2
from geovideo_bridge.formats.glbwrite import write_glb
from geovideo_bridge.formats.gltf import read_gltf
from geovideo_bridge.pipeline import file_info, pack, read_header, unpack
from geovideo_bridge.samples import deforming_sphere, waving_sheet

SIZE = 33
CASE_SECONDS = 20
CASE_BYTES = 256 << 20
LONG = int(os.environ.get("GVB_FUZZ_EXAMPLES", "0"))
MKV_PRESETS = ("ffv1-lossless", "x265-crf", "wavelet", "j2k-lossy", "exr-half")
STREAM = {"ffv1-lossless", "x265-crf"}


def fuzz(examples: int):
    """Hypothesis settings: `examples` cases (GVB_FUZZ_EXAMPLES instead, random, when set)."""
    return settings(max_examples=LONG or examples, derandomize=not LONG, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


class Hang(BaseException):
    """A case ran past CASE_SECONDS (a BaseException, so no `except Exception` turns it into GvbError)."""


def _alarm(signum, frame):
    raise Hang(f"no result after {CASE_SECONDS} s")


def survives(call, *args, **kwargs):
    """call(...)'s result, or None when it raised a one-line GvbError; within the time and memory bounds."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
    tracemalloc.start()
    try:
        return call(*args, **kwargs)
    except GvbError as err:
        assert "\n" not in str(err), repr(str(err))
        return None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < CASE_BYTES, f"{peak >> 20} MiB allocated"


# ---------------------------------------------------------------- mutations

POSITION = st.one_of(st.integers(0, 255), st.integers(0, 1 << 32))  # the head of a file matters most
TEXTISH = st.sampled_from([b"-", b"0", b"9" * 25, b"nan", b"1e999", b"\n", b" ", b"/", b"\x00", b'"', b"{", b"]"])
OP = st.one_of(
    st.tuples(st.just("flip"), POSITION, st.integers(0, 7)),
    st.tuples(st.just("set"), POSITION, st.integers(0, 255)),
    st.tuples(st.just("insert"), POSITION, st.one_of(st.binary(min_size=1, max_size=16), TEXTISH)),
    st.tuples(st.just("delete"), POSITION, st.integers(1, 64)),
    st.tuples(st.just("truncate"), POSITION),
)
MUTATIONS = st.lists(OP, min_size=1, max_size=4)


def mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for op in ops:
        at = op[1] % (len(b) + 1)
        if op[0] == "flip" and at < len(b):
            b[at] ^= 1 << op[2]
        elif op[0] == "set" and at < len(b):
            b[at] = op[2]
        elif op[0] == "insert":
            b[at:at] = op[2]
        elif op[0] == "delete":
            del b[at:at + op[2]]
        elif op[0] == "truncate":
            del b[at:]
    return bytes(b)


# ---------------------------------------------------------------- real files


@pytest.fixture(scope="module")
def mkv(tmp_path_factory) -> dict[str, bytes]:
    """preset -> the bytes of a tiny packed file (the deforming sphere, 4 frames at 33 x 33)."""
    folder = tmp_path_factory.mktemp("fuzz")
    anim = deforming_sphere(frames=4, subdivisions=2)
    chart = build_chart(anim, chart_grid(SIZE), ChartOptions(), max_grid=SIZE - 1)
    return {p: pack(anim, folder / f"{p}.mkv", preset=p, size=SIZE, chart=chart).path.read_bytes()
            for p in MKV_PRESETS}


def open_every_way(path: Path) -> None:
    """What a user can do to a file: its header, gvb info, a full unpack, and a range from the middle."""
    survives(read_header, path)
    survives(file_info, path)
    survives(unpack, path)
    survives(unpack, path, frames="2:4")


@pytest.mark.parametrize("preset", MKV_PRESETS)
def test_damaged_mkv_files(tmp_path, mkv, preset):
    path = tmp_path / "case.mkv"

    @fuzz(40 if preset in STREAM else 150)
    @given(ops=MUTATIONS)
    def case(ops):
        path.write_bytes(mutate(mkv[preset], ops))
        open_every_way(path)

    case()


def without_checksums(data: bytes, path: Path) -> bytes:
    """The block file `data` with every level-1 CRC-32 element turned into a Void of the same size."""
    path.write_bytes(data)
    r = blocktrack.MatroskaFile(path)
    b = bytearray(data)
    try:
        pos = r.seg_data
        while pos < r.seg_end:
            _, start, end = r.level1(pos)
            if b[start] == blocktrack.CRC32:
                b[start] = blocktrack.VOID
            pos = end
    finally:
        r.close()
    return bytes(b)


def test_block_track_without_checksums(tmp_path, mkv):
    path = tmp_path / "case.mkv"
    plain = without_checksums(mkv["wavelet"], path)
    path.write_bytes(plain)
    assert unpack(path).positions.shape[0] == 4  # still a valid file: the checksums are optional

    @fuzz(150)
    @given(ops=MUTATIONS)
    def case(ops):
        path.write_bytes(mutate(plain, ops))
        open_every_way(path)
        survives(lambda: list(read_blocks(path, 1, 3)))

    case()


def reframe(codec: str, data: bytes) -> bytes:
    """A block with a valid checksum again: the wavelet block's CRC-32 trailer, or the framing header."""
    if codec == "wavelet":
        return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))
    return frame_block(data[:4], data[HEADER.size:])


@pytest.mark.parametrize("preset, codec", [("wavelet", "wavelet"), ("j2k-lossy", "j2k"), ("exr-half", "exr")])
def test_frame_blocks_with_valid_checksums(tmp_path, mkv, preset, codec):
    path = tmp_path / "src.mkv"
    path.write_bytes(mkv[preset])
    blocks = [b for _, b in read_blocks(path)]
    decode = get_codec(codec).decode
    keep = 0 if codec == "wavelet" else HEADER.size  # the wavelet block's checksum is at its end

    @fuzz(300)
    @given(k=st.integers(0, len(blocks) - 1), ops=MUTATIONS)
    def case(k, ops):
        block = blocks[k]
        damaged = block[:keep] + mutate(block[keep:], ops)
        if len(damaged) >= HEADER.size + 4:
            damaged = reframe(codec, damaged)
        survives(decode, damaged, SIZE, False, "f.mkv")

    case()


# ---------------------------------------------------------------- sidebands

EDGE = st.sampled_from([None, True, False, 0, 1, -1, 2, 3, 32, 33, 34, SIZE * SIZE, SIZE * SIZE - 1, 1 << 31, 1 << 63,
                        10 ** 30, -(1 << 63), 0.5, -0.0, 1e308, -1e308, float("nan"), float("inf"), "", "I", "P",
                        "B", "ffv1", "wavelet", [], [0], [-1], {}, {"name": 1}])
JSON = st.recursive(st.one_of(EDGE, st.integers(), st.floats(), st.text(max_size=8)),
                    lambda inner: st.one_of(st.lists(inner, max_size=4),
                                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                    max_leaves=8)


def json_paths(node, prefix=()):
    """Every (key or index) path into a parsed JSON value (the first 8 entries of long lists)."""
    items = node.items() if isinstance(node, dict) else enumerate(node[:8]) if isinstance(node, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from json_paths(v, prefix + (k,))


def apply(side: dict, edits) -> dict:
    side = copy.deepcopy(side)
    for pick, how, value in edits:
        paths = list(json_paths(side))
        if not paths:
            break
        *parents, last = paths[pick % len(paths)]
        parent = side
        for k in parents:
            parent = parent[k]
        if how == "delete":
            del parent[last]
        elif how == "insert" and isinstance(parent, list):
            parent.insert(last, copy.deepcopy(value))
        else:
            parent[last] = copy.deepcopy(value)
    return side


EDITS = st.lists(st.tuples(st.integers(0, 1 << 16), st.sampled_from(["set", "set", "delete", "insert"]), JSON),
                 max_size=3)


ARRAY_EDGE = st.sampled_from([0, 1, -1, 2, 3, 4 * (SIZE - 1), 4 * (SIZE - 1) - 1, SIZE * SIZE, 1023, 1024,
                               -(1 << 31), (1 << 31) - 1])
ARRAY_EDITS = st.lists(st.tuples(st.integers(0, 1 << 16), st.sampled_from(["set", "set", "delete", "insert"]),
                                 st.one_of(ARRAY_EDGE, st.integers(-(1 << 31), (1 << 31) - 1))), max_size=3)


def array_values(arrays: bytes) -> list[int]:
    """The int32 values of a version-2 arrays attachment (zlib of 4 little-endian byte planes)."""
    planes = np.frombuffer(zlib.decompress(arrays), np.uint8).reshape(4, -1)
    return np.ascontiguousarray(planes.T).view("<i4").ravel().tolist()


def arrays_bytes(values: list[int]) -> bytes:
    planes = np.asarray(values, dtype="<i4").view(np.uint8).reshape(-1, 4).T
    return zlib.compress(np.ascontiguousarray(planes).tobytes(), 9)


def edit_values(values: list[int], edits) -> list[int]:
    values = list(values)
    for pick, how, value in edits:
        at = pick % (len(values) + 1)
        if how == "insert":
            values.insert(at, value)
        elif at < len(values):
            if how == "delete":
                del values[at]
            else:
                values[at] = value
    return values


def write_with_sideband(src: Path, header: bytes, arrays: bytes, out: Path) -> None:
    """src's track (stream copy, or its blocks) with the sideband attachments header and arrays."""
    sb = read_header(src)
    extra = ((ARRAYS_NAME, ARRAYS_MIME, arrays),)
    if sb.codec.name == "ffv1":
        write_mkv(src, header, out, extra)
    else:
        keys = [sb.frame_types[f] == "I" for f in sb.coding.order]
        write_block_mkv(out, [b for _, b in read_blocks(src)], "V_GVB/WAVELET", sb.image.size, sb.fps, header, keys,
                        extra)


def cli_info(path: Path) -> None:
    """gvb info and gvb info --json, output discarded; the exit status is 0 or 2."""
    for argv in (["info", str(path)], ["info", "--json", str(path)]):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
            rc = main(argv)
        assert rc in (0, 2) and len(err.getvalue().splitlines()) <= 1, err.getvalue()


@pytest.mark.parametrize("preset", ["wavelet", "ffv1-lossless", "multipart"])
def test_mutated_sidebands(tmp_path, mkv, preset):
    """Version-2 sidebands with edited JSON headers and int32 arrays, written into real files: every
    way of opening them reads or fails in one line (multipart: the golden file of two charts, whose
    atlas and chart-border seams are mutated too)."""
    src = tmp_path / "src.mkv"
    src.write_bytes(mkv[preset] if preset in mkv else (Path(__file__).parent / "data/golden-v2-multipart.mkv").read_bytes())
    header, arrays = open_gvb(src).sideband_parts()
    side, values = parse_header(header, src), array_values(arrays)
    out = tmp_path / "case.mkv"
    passed = []

    @fuzz({"wavelet": 200, "multipart": 100}.get(preset, 40))
    @given(edits=EDITS, array_edits=ARRAY_EDITS)
    def case(edits, array_edits):
        # allow_nan: a file may hold what gvb never writes
        write_with_sideband(src, json.dumps(apply(side, edits)).encode(), arrays_bytes(edit_values(values, array_edits)),
                            out)
        if survives(read_header, out) is not None:
            passed.append(1)
            open_every_way(out)
        survives(cli_info, out)

    case()
    assert passed  # some mutations are valid sidebands, so the decoders saw them too


def test_mutated_sideband_bytes(mkv, tmp_path):
    """The header's text and the arrays' deflated bytes, damaged: decoding reads or fails in one line."""
    path = tmp_path / "src.mkv"
    path.write_bytes(mkv["wavelet"])
    header, arrays = open_gvb(path).sideband_parts()

    @fuzz(400)
    @given(header_ops=st.one_of(st.just([]), MUTATIONS), array_ops=st.one_of(st.just([]), MUTATIONS))
    def case(header_ops, array_ops):
        survives(decode_sideband, mutate(header, header_ops), mutate(arrays, array_ops), "f.mkv", CODECS)

    case()


# ---------------------------------------------------------------- mesh inputs


def input_files(folder: Path) -> dict[str, tuple[Path, Path | None]]:
    """kind -> (a small valid input file, the base mesh a .pc2 needs)."""
    a = waving_sheet(frames=3, n=5)
    files = {}
    for kind in ("obj", "ply"):
        (path,) = write_animation(folder / kind, a.faces, a.positions[:1], None, None, kind, 30.0)
        files[kind] = (path, None)
    np.savez(folder / "stored.npz", positions=a.positions, faces=a.faces, fps=np.float64(24))
    np.savez_compressed(folder / "deflated.npz", positions=a.positions, faces=a.faces)
    files["npz"], files["npz-deflated"] = (folder / "stored.npz", None), (folder / "deflated.npz", None)
    files["pc2"] = (write_pc2(folder / "a.pc2", a.positions), files["obj"][0])
    return files


INPUTS = ("obj", "ply", "npz", "npz-deflated", "pc2")


@pytest.mark.parametrize("kind", INPUTS)
def test_damaged_inputs(tmp_path, kind):
    path, base = input_files(tmp_path)[kind]
    data = path.read_bytes()
    assert load_animation(path, base=base).n_frames >= 1
    case_path = tmp_path / f"case{path.suffix}"

    @fuzz(100)
    @given(ops=MUTATIONS)
    def case(ops):
        case_path.write_bytes(mutate(data, ops))
        survives(load_animation, case_path, base=base)

    case()


def test_damaged_gltf_binary(tmp_path):
    a = waving_sheet(frames=3, n=5)
    path = write_glb(tmp_path / "a.glb", a.faces, a.positions, None, None, 24.0)
    data = Path(path).read_bytes()
    assert read_gltf(path).n_frames >= 1
    case_path = tmp_path / "case.glb"

    @fuzz(200)
    @given(ops=MUTATIONS)
    def case(ops):
        case_path.write_bytes(mutate(data, ops))
        survives(read_gltf, case_path)

    case()
