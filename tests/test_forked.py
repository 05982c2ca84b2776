"""forked.py: work shared out between this process and a forked child (pack's coding passes)."""

from __future__ import annotations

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
