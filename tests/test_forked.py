"""forked.py: work shared out between this process and a forked child (pack's coding passes)."""

from __future__ import annotations

import contextlib
import os
import signal
import time

import numpy as np
import pytest

from geovideo_bridge import forked
from geovideo_bridge.errors import GvbError



@pytest.fixture
def needs_fork(monkeypatch):
    """Skip unless fork_map can fork here (Linux, 2 cores). An idle thread an earlier test left
    (Dask's offload thread after test_batch) would turn forking off: these tests' items take no
    lock, so they fork with it alive."""
    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)
    if not forked.can_fork():
        pytest.skip("forking needs Linux and 2 cores")


def test_results_in_order_and_shared_memory():
    out = forked.shared_zeros((30, 3), np.int64)

    def fn(k):
        out[k] = k * 10
        time.sleep(0.01)  # long enough for the child to take some
        return k, os.getpid()

    results = forked.fork_map(fn, range(30))
    assert [k for k, _ in results] == list(range(30))
    assert (out[:, 0] == np.arange(30) * 10).all()  # the child's writes reach the parent
    if forked.can_fork():
        assert len({pid for _, pid in results}) == 2  # both processes took items


def test_error_in_child_is_raised_here(needs_fork):
    parent = os.getpid()

    def fn(k):
        if os.getpid() != parent:
            raise GvbError("bad frame", "x.npz")
        time.sleep(0.01)
        return k

    with pytest.raises(GvbError, match="x.npz: bad frame"):
        forked.fork_map(fn, range(40))


def test_child_that_dies_leaves_its_items_to_the_parent(needs_fork):
    parent = os.getpid()

    def fn(k):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(0.01)
        return k * k

    assert forked.fork_map(fn, range(10)) == [k * k for k in range(10)]


def test_threads_when_disabled(monkeypatch):
    monkeypatch.setattr(forked, "ENABLED", False)
    seen = []
    assert forked.fork_map(lambda k: (k, os.getpid()), range(6), progress=seen.append) == \
        [(k, os.getpid()) for k in range(6)]
    assert seen == list(range(1, 7))


def test_forked_gops_code_the_same_blocks_as_threads(monkeypatch):
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.coding.sequence import Plan, encode_sequence

    n, size = 12, 33
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    frames = [np.stack([x + 0.05 * np.sin(t / 3), y, 0.3 * np.cos(2 * x + t / 5) + y * y], axis=-1) * 40000 + 9000
              for t in range(n)]
    plan = Plan(gop=4, options={"step": 40.0})

    def coded():
        c = encode_sequence(lambda t: frames[t], n, size, 30.0, get_codec("wavelet"), plan)
        return c.track, [s.index for s in c.specs], c.maps

    forked_run = coded()
    monkeypatch.setattr(forked, "ENABLED", False)
    assert forked_run == coded()



def _items(ahead) -> list:
    """Copies of what an Ahead gives (each array is valid until the next is asked for)."""
    return [a.copy() for a in ahead]


def test_fork_ahead_gives_every_item_in_order_both_processes_making_them(needs_fork):
    def fill(k, out):
        out[0], out[1] = k, os.getpid()
        time.sleep(0.005)

    ahead = forked.fork_ahead(fill, 40, (2,), np.int64, slots=3)
    got = _items(ahead)
    assert [int(a[0]) for a in got] == list(range(40))
    assert len({int(a[1]) for a in got}) == 2
    assert ahead._child["pid"] is None  # reaped at the end


def test_fork_ahead_error_is_met_at_its_item_here(needs_fork):
    def fill(k, out):
        if k == 7:
            raise GvbError("bad block", "x.mkv")
        out[0] = k
        time.sleep(0.003)

    ahead = forked.fork_ahead(fill, 20, (1,), np.int64)
    seen = []
    with pytest.raises(GvbError, match="x.mkv: bad block"):
        for a in ahead:
            seen.append(int(a[0]))
    assert seen == list(range(7))
    ahead.close()


def test_fork_ahead_child_that_fails_or_dies_leaves_its_items_here(needs_fork):
    parent = os.getpid()
    for how in ("raise", "die"):
        def fill(k, out, how=how):
            if os.getpid() != parent and k >= 3:
                if how == "die":
                    os.kill(os.getpid(), signal.SIGKILL)
                raise GvbError("only the child fails")
            out[0] = k * k
            time.sleep(0.003)

        assert [int(a[0]) for a in forked.fork_ahead(fill, 15, (1,), np.int64)] == [k * k for k in range(15)]


def test_fork_ahead_closed_early_stops_the_child(needs_fork):
    ahead = forked.fork_ahead(lambda k, out: out.fill(k), 1000, (4,), np.float64, slots=2)
    assert int(next(ahead)[0]) == 0
    pid = ahead._child["pid"]
    ahead.close()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # killed and reaped


def test_fork_ahead_prepares_on_both_processes_before_any_item(needs_fork):
    done = forked.shared_zeros((30,), np.int64)

    def step(j):
        done[j] = os.getpid()
        time.sleep(0.002)

    def fill(k, out):
        out[0], out[1] = np.count_nonzero(done), os.getpid()  # every prepare item done before any fill

    ahead = forked.fork_ahead(fill, 12, (2,), np.int64, slots=2, prepare=(step, 30))
    time.sleep(0.02)  # the child takes prepare items from the fork on, this process from its first item
    got = _items(ahead)
    assert [int(a[0]) for a in got] == [30] * 12
    assert len(set(done.tolist())) == 2 and len({int(a[1]) for a in got}) >= 1


def test_fork_ahead_prepare_items_a_dead_child_left_are_done_here(needs_fork):
    parent = os.getpid()
    count = forked.shared_zeros((10,), np.int64)

    def step(j):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)  # dies holding item j, not done
        count[j] += 1

    got = _items(forked.fork_ahead(lambda k, out: out.fill(count.sum()), 4, (1,), np.int64, prepare=(step, 10)))
    assert [int(a[0]) for a in got] == [10] * 4 and count.tolist() == [1] * 10


def test_fork_ahead_not_without_fork(monkeypatch):
    monkeypatch.setattr(forked, "ENABLED", False)
    assert forked.fork_ahead(lambda k, out: None, 10, (1,), np.int64) is None


@pytest.mark.parametrize("kind", ["frame", "chart"])
def test_forked_decode_gives_the_threads_frames(needs_fork, tmp_path, monkeypatch, kind):
    """decode_codes of wavelet P and B frames over two GOPs: forked (the blocks decoded ahead in a
    child) gives the frames of the threads' path bit for bit, at levels 0 and 1, for a range too;
    with one affine map per frame, and per chart (two parts)."""
    from geovideo_bridge.samples import deforming_sphere
    from geovideo_bridge.coding import sequence
    from geovideo_bridge.pipeline import pack, read_header

    if kind == "frame":
        path = pack(deforming_sphere(frames=20, subdivisions=2), tmp_path / "s.mkv", preset="wavelet-pb", size=33).path
    else:
        from test_chart_affine import two_parts

        path = pack(two_parts(20), tmp_path / "s.mkv", preset="wavelet-pb", size=65, levels=1,
                    overrides={"affine": "chart", "step": 40.0}).path
    sb = read_header(path)
    assert "B" in sb.frame_types and sb.frame_types.count("I") == 2 and sb.coding.affine == kind
    forks = []
    real = sequence.fork_ahead

    def counted(*a, **k):
        ahead = real(*a, **k)
        forks.append(ahead is not None)
        return ahead

    monkeypatch.setattr(sequence, "fork_ahead", counted)
    forked_decode_is_the_threads(path, sb, [5, 6, 17], monkeypatch)
    assert forks == [True] * 4  # forked (the threads when not enabled: no fork_ahead)


def forked_decode_is_the_threads(path, sb, some: list[int], monkeypatch) -> None:
    """decode_codes of every frame and of ``some``, at levels 0 and 1: forked (as it is here) and
    with forking off, the same frames bit for bit."""
    from geovideo_bridge.pipeline import decode_codes

    for level in (0, 1):
        for wanted in (None, some):
            got = list(decode_codes(path, sb, wanted, level))
            with monkeypatch.context() as m:
                m.setattr(forked, "ENABLED", False)
                want = list(decode_codes(path, sb, wanted, level))
            assert [t for t, _ in got] == [t for t, _ in want] == (wanted or list(range(sb.frames)))
            assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(got, want))


def test_in_background_gives_the_result_and_runs_alone(needs_fork):
    parent = os.getpid()

    def fn(a, b):  # its own fork_map runs its items in one process, the child's
        return a + b, os.getpid(), {pid for pid in forked.fork_map(lambda k: os.getpid(), range(4))}

    with forked.in_background(fn, 2, 3) as later:
        total, pid, inner = later.result()
    assert total == 5 and pid != parent and inner == {pid}
    assert forked.fork_map(lambda k: os.getpid(), range(1)) == [parent]  # this process forks again as before


def test_in_background_error_and_fallback(monkeypatch):
    def bad():
        raise GvbError("no stretch", "x.npz")

    with forked.in_background(bad) as later, pytest.raises(GvbError, match="x.npz: no stretch"):
        later.result()
    monkeypatch.setattr(forked, "ENABLED", False)
    with forked.in_background(lambda: os.getpid()) as later:
        assert later.result() == os.getpid()  # computed here


def test_in_background_child_stopped_when_its_result_is_not_taken(needs_fork):
    with pytest.raises(KeyError):
        with forked.in_background(time.sleep, 30) as later:
            pid = later._pid
            raise KeyError("the caller failed")
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, 0)  # reaped


def _pool_item(context, k):
    """A Pool map's item (module level: pickled by name): writes into the known array, says who made it."""
    out, scale = context
    out[k] = k * scale
    time.sleep(0.01)  # long enough for the child to take some
    if scale < 0 and os.getpid() != context[0][-1, 0]:
        raise GvbError("bad item", "x.npz")
    if scale == 0 and os.getpid() != context[0][-1, 0]:
        os.kill(os.getpid(), signal.SIGKILL)
    return k, os.getpid()


def test_pool_maps_in_turn_on_one_child_with_known_arrays_by_name(needs_fork):
    out = forked.shared_zeros((21, 1), np.int64)
    out[-1, 0] = os.getpid()
    seen = []
    with forked.Pool(out=out) as pool:
        first = pool.map(_pool_item, (out, 10), range(20), progress=seen.append)
        assert [k for k, _ in first] == list(range(20)) and (out[:20, 0] == np.arange(20) * 10).all()
        second = pool.map(_pool_item, (out, 3), range(20))
        assert (out[:20, 0] == np.arange(20) * 3).all()  # the child wrote into the known array itself
    pids = {pid for _, pid in first + second} - {os.getpid()}
    assert len(pids) == 1  # one child for both maps
    assert seen[-1] == 20 and seen == sorted(seen)
    with pytest.raises(ChildProcessError):
        os.waitpid(pids.pop(), os.WNOHANG)  # closed: the child was reaped


def test_pool_error_in_child_is_raised_here_and_the_pool_goes_on(needs_fork):
    out = forked.shared_zeros((41, 1), np.int64)
    out[-1, 0] = os.getpid()
    with forked.Pool(out=out) as pool:
        with pytest.raises(GvbError, match="x.npz: bad item"):
            pool.map(_pool_item, (out, -1), range(40))
        assert [k for k, _ in pool.map(_pool_item, (out, 2), range(10))] == list(range(10))


def test_pool_child_that_dies_leaves_its_items_and_later_maps_here(needs_fork):
    out = forked.shared_zeros((11, 1), np.int64)
    out[-1, 0] = os.getpid()
    with forked.Pool(out=out) as pool:
        assert [k for k, _ in pool.map(_pool_item, (out, 0), range(10))] == list(range(10))
        later = pool.map(_pool_item, (out, 5), range(10))
    assert {pid for _, pid in later} == {os.getpid()} and (out[:10, 0] == np.arange(10) * 5).all()


def test_pool_error_here_stops_the_child(needs_fork):
    out = forked.shared_zeros((11, 1), np.int64)
    out[-1, 0] = -1  # no process is "the parent": every item raises

    pool = forked.Pool(out=out)
    child = pool._pid
    with pytest.raises(GvbError):
        pool.map(_pool_item, (out, -1), range(10))
    assert pool._pid is None
    with pytest.raises(ChildProcessError):
        os.waitpid(child, os.WNOHANG)
    pool.close()


def test_pool_without_fork_runs_on_threads(monkeypatch):
    monkeypatch.setattr(forked, "ENABLED", False)
    out = np.zeros((7, 1), np.int64)
    out[-1, 0] = os.getpid()
    with forked.Pool(out=out) as pool:
        assert pool.map(_pool_item, (out, 4), range(6)) == [(k, os.getpid()) for k in range(6)]


def test_pooled_gops_code_the_same_blocks(needs_fork):
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.coding.sequence import Plan, encode_sequence
    from geovideo_bridge.pipeline.pack import Frames

    n, size = 12, 33
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    codes = forked.shared_zeros((n, size, size, 3), np.uint16)
    for t in range(n):
        codes[t] = np.stack([x + 0.05 * np.sin(t / 3), y, 0.3 * np.cos(2 * x + t / 5) + y * y], axis=-1) * 40000 + 9000
    plan, codec = Plan(gop=4, options={"step": 40.0}), get_codec("wavelet")
    alone = encode_sequence(Frames(codes), n, size, 30.0, codec, plan)
    with forked.Pool(codes=codes, codec=codec) as pool:
        for step in (1, 2):  # two maps on the one child, the second on every other pixel
            pooled = encode_sequence(Frames(codes, step), n, (size - 1) // step + 1, 30.0, codec, plan, pool=pool)
            want = alone if step == 1 else encode_sequence(lambda t: codes[t, ::2, ::2].astype(np.float64), n, 17,
                                                           30.0, codec, plan)
            assert (pooled.track, pooled.specs, pooled.maps) == (want.track, want.specs, want.maps)


@pytest.mark.parametrize("pooled, affine", [(False, "frame"), (True, "frame"), (True, "chart")])
def test_sequences_coded_in_one_map_give_each_its_own_blocks(pooled, affine):
    """encode_sequences (the rate sample and its proxy in one map) gives each job encode_sequence's
    blocks, with one affine map a frame or a chart (each job its own charts' regions)."""
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.coding.predict import chart_regions
    from geovideo_bridge.coding.sequence import Plan, encode_sequence, encode_sequences
    from geovideo_bridge.gim.gridmesh import level_rects
    from geovideo_bridge.pipeline.pack import Frames

    n, size = 12, 33
    y, x = np.mgrid[0:size, 0:size] / (size - 1)
    codes = forked.shared_zeros((n, size, size, 3), np.uint16)
    for t in range(n):
        codes[t] = np.stack([x, y + 0.04 * np.cos(t / 2), 0.3 * np.sin(3 * x - t / 4) + x * y], axis=-1) * 40000 + 9000
    plan, codec = Plan(gop=4, options={"step": 30.0}, affine=affine), get_codec("wavelet")
    rects = np.array([[0, 0, 17], [16, 16, 17]])  # two charts (and gutters)
    regions = [chart_regions(17, level_rects(rects, 1)), chart_regions(size, rects)] if affine == "chart" else [None] * 2
    jobs = [(Frames(codes, 2), n, 17, None, regions[0]), (Frames(codes), n, size, [0, 8], regions[1])]  # proxy, sample
    with forked.Pool(codes=codes) if pooled else contextlib.nullcontext() as pool:
        together = encode_sequences(jobs, codec, plan, pool)
    for (codes_of, frames, side, sample, charts), coded in zip(jobs, together):
        alone = encode_sequence(codes_of, frames, side, 30.0, codec, plan, regions=charts, frames=sample)
        assert (coded.track, coded.specs, coded.maps, coded.runs) == (alone.track, alone.specs, alone.maps, alone.runs)
    assert sorted(together[1].runs) == [0, 8]
