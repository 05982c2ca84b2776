"""Matroska files of opaque per-frame blocks (container/blocktrack.py): our own EBML writer/reader."""
import hashlib
import io
import random
import re
import shutil
import struct
import subprocess
import tracemalloc
import zlib
from types import SimpleNamespace

import av
import imageio_ffmpeg
import pytest

from geovideo_bridge.container import blocktrack as bt
from geovideo_bridge.container import ebml
from geovideo_bridge.container.blocktrack import block_track_info, read_blocks, write_block_mkv
from geovideo_bridge.container.sideband import json_bytes
from geovideo_bridge.container.track import open_gvb, read_sideband
from geovideo_bridge.errors import GvbError

SIZE = 65
FPS = 30.0
CODEC = "V_GVB/WAVELET"
SIDEBAND = {"format": "geovideo-bridge", "version": 1, "codec": {"name": "wavelet"},
            "image": {"size": SIZE}, "fps": FPS, "frames": 300, "seams": {"groups": [[0, 5], [9, 1]]}}
SIDEBAND_BYTES = json_bytes(SIDEBAND)


def random_blocks(n=300, seed=1):
    """n blocks of varied sizes, including empty ones, 127/128 (EBML size-field edges) and 100 kB."""
    rng = random.Random(seed)
    sizes = [0, 1, 3, 126, 127, 128, 500, 4000, 16383, 16384, 100_000]
    blocks = [rng.randbytes(rng.choice(sizes)) for _ in range(n)]
    blocks[1], blocks[2] = b"", bytes(100_000)
    return blocks


def keyframe_flags(n, every=10):
    return [i % every == 0 for i in range(n)]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A file of 300 random blocks, a keyframe every 10 frames."""
    path = tmp_path_factory.mktemp("blocks") / "video.mkv"
    blocks = random_blocks()
    keys = keyframe_flags(len(blocks))
    write_block_mkv(path, blocks, CODEC, SIZE, FPS, SIDEBAND_BYTES, keys)
    return SimpleNamespace(path=path, blocks=blocks, keys=keys)


@pytest.fixture(scope="module")
def long_file(tmp_path_factory):
    """3000 blocks of 2 kB (100 s at 30 fps; about 6 MB), a keyframe every 30 frames."""
    path = tmp_path_factory.mktemp("long") / "long.mkv"
    rng = random.Random(5)
    blocks = [rng.randbytes(2000) for _ in range(3000)]
    write_block_mkv(path, iter(blocks), CODEC, SIZE, FPS, SIDEBAND_BYTES, iter(keyframe_flags(3000, 30)))
    return SimpleNamespace(path=path, blocks=blocks)


# --- round trip -------------------------------------------------------------------------------

def test_round_trip(written):
    got = list(read_blocks(written.path))
    assert [i for i, _ in got] == list(range(len(written.blocks)))
    assert [b for _, b in got] == written.blocks
    info = block_track_info(written.path)
    assert info == {"codec_id": CODEC, "size": SIZE, "n_blocks": 300, "fps": FPS,
                    "keyframes": [i for i, k in enumerate(written.keys) if k]}
    assert read_sideband(written.path) == SIDEBAND


def test_one_parse_gives_the_track_and_the_attachments(tmp_path, written, count_reads):
    """open_gvb reads the head once (no blocks); the block track reads only what it is asked for."""
    size = written.path.stat().st_size
    f = open_gvb(written.path)
    assert f.sideband_parts() == (SIDEBAND_BYTES, None) and set(f.attachments) == {"gvb-sideband.json"}
    assert isinstance(f.track, bt.BlockTrack) and count_reads() < size / 20
    assert f.track.info() == {"codec": CODEC, "width": SIZE, "height": SIZE, "frames": 300, "pix_fmt": None,
                              "fps": FPS}
    assert list(f.track.blocks(37, 43)) == written.blocks[37:43]
    CountingRaw.total = 0
    f.track.info()  # once per file: nothing read again
    assert count_reads() == 0


def test_byte_identical_output(tmp_path, written):
    other = tmp_path / "again.mkv"
    write_block_mkv(other, iter(written.blocks), CODEC, SIZE, FPS, SIDEBAND_BYTES, iter(written.keys))
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert digest(other) == digest(written.path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.mkv"]  # no temporaries


def test_default_all_keyframes_and_views(tmp_path):
    import numpy as np

    arr = np.arange(12, dtype=np.uint16)
    blocks = [b"ab", bytearray(b"cd"), memoryview(arr), memoryview(b"0123456789")[::2]]
    path = tmp_path / "k.mkv"
    write_block_mkv(path, blocks, "V_GVB/J2K", 4, 24, b"{}")
    assert [b for _, b in read_blocks(path)] == [b"ab", b"cd", arr.tobytes(), b"02468"]
    assert block_track_info(path)["keyframes"] == [0, 1, 2, 3]
    assert block_track_info(path)["fps"] == 24.0


@pytest.mark.parametrize("fps", [29.97, 59.94, 1000.0, 7.3, 0.001, 24000 / 1001])
def test_frame_index_from_timestamp(fps):
    reader = SimpleNamespace(fps=fps)
    for i in list(range(5000)) + list(range(10**6, 10**6 + 2000)) + [10**7]:
        assert bt.MatroskaFile.index(reader, bt._ts(i, fps)) == i


# --- other readers ----------------------------------------------------------------------------

def test_pyav_opens_it(written):
    with av.open(str(written.path)) as c:
        assert "matroska" in c.format.name
        assert len(c.streams.video) == 1 and len(c.streams.audio) == 0
        st = c.streams.video[0]
        assert st.average_rate == FPS
        assert st.metadata.get("GVB_FPS") == repr(FPS)
        # ffmpeg knows no V_GVB/* codec: PyAV 18 gives the stream no codec context (the size is
        # checked on ffmpeg's own report below)
        assert st.codec_context is None
        (att,) = c.streams.attachments
        assert att.name == "gvb-sideband.json" and att.mimetype == "application/json"
        assert bytes(att.data) == SIDEBAND_BYTES
        packets = [(p.pts, bytes(p), p.is_keyframe) for p in c.demux(st) if p.pts is not None]
        # ffmpeg reads the Cues when it first seeks: then its index holds exactly the keyframes
        key_times = [bt._ts(i, FPS) for i, k in enumerate(written.keys) if k]
        c.seek(bt._ts(255, FPS), stream=st)
        assert sorted({e.timestamp for e in st.index_entries}) == key_times
        first = next(p for p in c.demux(st) if p.pts is not None)
        assert first.is_keyframe and first.pts in key_times
    # ffmpeg's demuxer drops empty blocks; every other block comes out exactly, with its time
    want = [(bt._ts(i, FPS), b, k) for i, (b, k) in enumerate(zip(written.blocks, written.keys)) if b]
    assert packets == want


def test_ffmpeg_reports_size_and_attachment(written):
    proc = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(written.path)],
                          capture_output=True, text=True)
    log = proc.stderr
    assert re.search(r"Stream #0:0.*: Video: .*\b65x65\b", log), log
    assert "30 fps" in log and "Duration: 00:00:10.00" in log
    assert "gvb-sideband.json" in log and "application/json" in log
    assert "Attachment" in log


@pytest.mark.skipif(shutil.which("mkvmerge") is None, reason="no mkvmerge (Debian: apt-get install mkvtoolnix)")
def test_mkvmerge_remux_reads_back(tmp_path, written):
    """mkvmerge (libebml) accepts the file, and its remux, with its own CRC-32s, reads back."""
    out = tmp_path / "remux.mkv"
    subprocess.run(["mkvmerge", "-q", "-o", str(out), str(written.path)], check=True)
    assert [b for _, b in read_blocks(out)] == written.blocks
    assert read_sideband(out) == SIDEBAND


# --- layout -----------------------------------------------------------------------------------

def clusters(path):
    """[(first frame, [relative timestamps])] per Cluster, from the module's own reader."""
    r = bt.MatroskaFile(path)
    try:
        out = []
        for _, start, end in r.clusters(r.first_cluster):
            items = list(r.blocks(start, end))
            out.append((r.index(items[0][0]), [ts - items[0][0] for ts, _, _ in items]))
        return out
    finally:
        r.close()


@pytest.mark.parametrize("fps,every,starts", [
    (30.0, 10, list(range(0, 300, 10))),    # keyframes every 1/3 s: a Cluster at each keyframe
    (30.0, 4, list(range(0, 300, 8))),      # every 4/30 s: a Cluster at each keyframe after >= 1/4 s
    (30.0, 45, list(range(0, 300, 45))),    # every 1.5 s: a Cluster at each keyframe
    (30.0, 1000, list(range(0, 300, 150))),  # only frame 0: a Cluster every 5 s
    (0.1, 1, list(range(300))),             # 10 s per frame: one block per Cluster
])
def test_cluster_layout(tmp_path, fps, every, starts):
    path = tmp_path / "c.mkv"
    write_block_mkv(path, [b"x"] * 300, CODEC, 5, fps, b"{}", keyframe_flags(300, every))
    got = clusters(path)
    assert [first for first, _ in got] == starts
    assert all(0 <= rel[-1] < 5000 for _, rel in got)
    assert block_track_info(path)["n_blocks"] == 300


# --- seeking ----------------------------------------------------------------------------------

class CountingRaw(io.FileIO):
    """Counts the bytes the operating system hands over (below Python's read buffer)."""
    total = 0

    def readinto(self, b):
        n = super().readinto(b)
        CountingRaw.total += n or 0
        return n


@pytest.fixture
def count_reads(monkeypatch):
    CountingRaw.total = 0
    monkeypatch.setattr(ebml, "open_input", lambda path: io.BufferedReader(CountingRaw(path, "r")))
    return lambda: CountingRaw.total


def test_read_range(written):
    blocks = written.blocks
    for start in (0, 1, 9, 10, 11, 150, 289, 290, 299):
        assert list(read_blocks(written.path, start)) == list(enumerate(blocks))[start:]
    assert list(read_blocks(written.path, 37, 43)) == list(enumerate(blocks))[37:43]
    assert list(read_blocks(written.path, 5, 5)) == []
    assert list(read_blocks(written.path, 300)) == [] and list(read_blocks(written.path, 10**6)) == []
    with pytest.raises(ValueError):
        read_blocks(written.path, -1)


def test_seek_near_end_reads_little(long_file, count_reads):
    size = long_file.path.stat().st_size
    assert list(read_blocks(long_file.path, 2990)) == list(enumerate(long_file.blocks))[2990:]
    near_end = count_reads()
    assert near_end < size / 40, (near_end, size)  # the header, the Cues and one Cluster
    CountingRaw.total = 0
    assert sum(1 for _ in read_blocks(long_file.path, 1500, 1510)) == 10
    assert count_reads() < size / 40
    CountingRaw.total = 0
    assert block_track_info(long_file.path)["n_blocks"] == 3000
    assert count_reads() < size / 40
    CountingRaw.total = 0
    assert sum(1 for _ in read_blocks(long_file.path)) == 3000
    assert count_reads() >= size  # the instrumentation does see the reads


def test_seek_without_nearby_keyframe(tmp_path, count_reads):
    """Only frame 0 is a keyframe: the reader skips Clusters by their headers, not their data."""
    path = tmp_path / "p.mkv"
    blocks = [bytes([i % 256]) * 3000 for i in range(3000)]
    write_block_mkv(path, blocks, CODEC, SIZE, FPS, b"{}", [i == 0 for i in range(3000)])
    CountingRaw.total = 0
    assert list(read_blocks(path, 2995)) == list(enumerate(blocks))[2995:]
    assert count_reads() < path.stat().st_size / 10


# --- writing errors ---------------------------------------------------------------------------

def test_no_temp_files_after_error_while_writing(tmp_path):
    def failing():
        yield b"a" * 1000
        yield b"b" * 1000
        raise RuntimeError("encoder failed")

    path = tmp_path / "out.mkv"
    with pytest.raises(RuntimeError, match="encoder failed"):
        write_block_mkv(path, failing(), CODEC, SIZE, FPS, SIDEBAND_BYTES)
    assert list(tmp_path.iterdir()) == []

    path.write_bytes(b"old content")
    with pytest.raises(RuntimeError):
        write_block_mkv(path, failing(), CODEC, SIZE, FPS, SIDEBAND_BYTES)
    assert path.read_bytes() == b"old content" and list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("kwargs,message", [
    ({"codec_id": "GVB"}, "CodecID"),
    ({"codec_id": "V_GVB WAVELET"}, "CodecID"),
    ({"size": 0}, "image size"),
    ({"size": 3.0}, "image size"),
    ({"fps": 0}, "frame rate"),
    ({"fps": float("nan")}, "frame rate"),
    ({"fps": 5000}, "frame rate"),
    ({"blocks": []}, "no blocks"),
    ({"keyframes": [True, False]}, "fewer keyframe flags"),
    ({"keyframes": [True] * 4}, "more keyframe flags"),
    ({"keyframes": [False, True, True]}, "first block must be a keyframe"),
])
def test_bad_arguments(tmp_path, kwargs, message):
    args = {"blocks": [b"1", b"2", b"3"], "codec_id": CODEC, "size": SIZE, "fps": FPS,
            "sideband": b"{}", "keyframes": None} | kwargs
    with pytest.raises(GvbError, match=message):
        write_block_mkv(tmp_path / "x.mkv", **args)
    assert list(tmp_path.iterdir()) == []


def test_non_bytes_block_or_sideband(tmp_path):
    with pytest.raises(TypeError):
        write_block_mkv(tmp_path / "x.mkv", [b"1", 2], CODEC, SIZE, FPS, b"{}")
    with pytest.raises(TypeError, match="sideband is dict, not bytes"):
        write_block_mkv(tmp_path / "x.mkv", [b"1"], CODEC, SIZE, FPS, {})
    assert list(tmp_path.iterdir()) == []


# --- damaged and hostile files ----------------------------------------------------------------

@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A small file (about 5 kB, a dozen Clusters) for exhaustive damage tests."""
    rng = random.Random(7)
    blocks = [rng.randbytes(rng.choice([0, 1, 2, 10, 127, 128, 200])) for _ in range(100)]
    path = tmp_path_factory.mktemp("small") / "small.mkv"
    write_block_mkv(path, blocks, "V_GVB/X", 9, 25.0, json_bytes({"k": [1, 2]}), keyframe_flags(100, 7))
    return SimpleNamespace(path=path, data=path.read_bytes(), blocks=blocks)


READERS = {
    "all": lambda p: list(read_blocks(p)),
    "range": lambda p: list(read_blocks(p, 80, 90)),
    "info": block_track_info,
    "sideband": read_sideband,
}


def outcomes(path):
    """{reader: result or "error"}; any exception other than a one-line GvbError naming the file fails."""
    out = {}
    for name, fn in READERS.items():
        try:
            out[name] = fn(path)
        except GvbError as err:
            msg = str(err)
            assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
            out[name] = "error"
    return out


@pytest.fixture
def strict(monkeypatch):
    """Without the safety net that maps stray ValueError/IndexError/... to GvbError: the parser's
    own checks must catch everything."""
    monkeypatch.setattr(bt, "_SAFETY_NET", False)


def test_truncated_anywhere(tmp_path, small, strict):
    data, path = small.data, tmp_path / "t.mkv"
    rng = random.Random(11)
    cuts = sorted(set(range(0, 200)) | set(rng.sample(range(len(data)), 200)) | {len(data) - 1})
    for cut in cuts:
        path.write_bytes(data[:cut])
        assert set(outcomes(path).values()) == {"error"}, cut


def test_byte_flips_never_give_wrong_data(tmp_path, small, strict):
    """A flipped byte either raises GvbError or changes nothing that is read (CRC-32 everywhere)."""
    data, path = small.data, tmp_path / "f.mkv"
    good = outcomes(small.path)
    assert good["all"] == list(enumerate(small.blocks))
    rng = random.Random(12)
    errors = 0
    for _ in range(400):
        i = rng.randrange(len(data))
        bad = bytearray(data)
        bad[i] ^= rng.randrange(1, 256)
        path.write_bytes(bad)
        got = outcomes(path)
        for name, value in got.items():
            assert value == "error" or value == good[name], (i, name)
        errors += "error" in got.values()
    assert errors > 350  # nearly every flip is detected (those in the EBML header may be harmless)


def test_garbage_files(tmp_path, small, strict):
    path = tmp_path / "g.mkv"
    rng = random.Random(13)
    cases = [b"", b"\x00", b"\xff" * 64, b"\x1a\x45\xdf\xa3", b"\x1a\x45\xdf\xa3\x80",
             b"\x1a\x45\xdf\xa3\x01\xff\xff\xff\xff\xff\xff\xff", small.data + b"\0",
             small.data + small.data, small.data[:40] + small.data[40:][::-1]]
    for _ in range(150):
        n = rng.choice([1, 4, 20, 100, 3000])
        junk = rng.randbytes(n)
        cases.append(rng.choice([junk, small.data[:rng.randrange(1, 300)] + junk, small.data + junk]))
    for case in cases:
        path.write_bytes(case)
        assert set(outcomes(path).values()) == {"error"}, case[:16]


def test_not_a_file(tmp_path):
    for path in (tmp_path / "missing.mkv", tmp_path):
        for fn in READERS.values():
            with pytest.raises(GvbError, match=re.escape(str(path))):
                fn(path)


def crc_fixed(data) -> bytes:
    """``data`` with the CRC-32 of every level-1 element recomputed (to reach the checks behind it)."""
    data = bytes(data)
    out = bytearray(data)
    _, size, hl = ebml.element_header(data, 0, len(data), "file")
    pos = hl + size
    _, _, hl = ebml.element_header(data, pos, len(data), "file")
    pos += hl
    while pos < len(data):
        _, size, hl = ebml.element_header(data, pos, len(data), "Segment")
        body, end = pos + hl, pos + hl + size
        if data[body:body + 2] == b"\xbf\x84":
            out[body + 2:body + 6] = struct.pack("<I", zlib.crc32(data[body + 6:end]))
        pos = end
    return bytes(out)


def patched(data: bytes, offset: int, new: bytes, fix_crc=True) -> bytes:
    out = data[:offset] + new + data[offset + len(new):]
    return crc_fixed(out) if fix_crc else out


def test_specific_damage(tmp_path, small, strict):
    path = tmp_path / "d.mkv"
    data = small.data
    seg = data.index(bytes.fromhex("18538067"))
    cluster = data.index(bytes.fromhex("1F43B675"))
    block = cluster + 12 + 6 + 3  # Cluster ID and size, CRC-32, Timestamp: then the first block
    assert data[block] == 0xA3 and data[block + 2] == 0x81  # SimpleBlock, size, track 1
    scale = data.index(bytes.fromhex("2ad7b1830f4240"))
    track_type = data.index(bytes.fromhex("8381019c8100"))
    cases = {
        "DocType": (data.replace(b"\x88matroska", b"\x88matrosk_"), "DocType"),
        "webm": (data.replace(b"\x88matroska", b"\x84webm\xec\x82\0\0"), "DocType 'webm'"),
        "segment size": (patched(data, seg + 4, bytes.fromhex("01FFFFFFFFFFFFFE"), False), "extends past"),
        "unknown size": (patched(data, seg + 4, bytes.fromhex("01FFFFFFFFFFFFFF"), False), "unknown size"),
        "cluster size": (patched(data, cluster + 4, bytes.fromhex("0100FFFFFFFFFFF0"), False),
                         "extends past"),
        "crc": (patched(data, cluster + 14, bytes([data[cluster + 14] ^ 1]), False), "checksum"),
        "other track": (patched(data, block + 2, b"\x82"), "block for track 2"),
        "laced": (patched(data, block + 5, bytes([data[block + 5] | 2])), "laced"),
        "timestamp scale": (patched(data, scale + 6, b"\x41"), "TimestampScale"),
        "track type": (patched(data, track_type + 2, b"\x02"), "not a video track"),
        "block time": (patched(data, block + 3, b"\x00\x01"), "not on a frame"),
        "trailing": (data + b"\xec\x80", "after the Segment"),
    }
    for name, (bad, message) in cases.items():
        path.write_bytes(bad)
        tracemalloc.start()
        try:
            with pytest.raises(GvbError, match=message):
                READERS["all"](path)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 2 * len(bad) + 100_000, (name, peak)
