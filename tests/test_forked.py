"""forked.py: work shared out between this process and a forked child (pack's coding passes)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from geovideo_bridge import forked
from geovideo_bridge.errors import GvbError

needs_fork = pytest.mark.skipif(not forked.can_fork(), reason="forking needs Linux, 2 cores and one thread")


def test_results_in_order_and_shared_memory():
    out = forked.shared_zeros((20, 3), np.int64)

    def fn(k):
        out[k] = k * 10
        time.sleep(0.01)  # long enough for the child to take some
        return k, os.getpid()

    results = forked.fork_map(fn, range(20))
    assert [k for k, _ in results] == list(range(20))
    assert (out[:, 0] == np.arange(20) * 10).all()  # the child's writes reach the parent
    if forked.can_fork():
        assert len({pid for _, pid in results}) == 2  # both processes took items


@needs_fork
def test_error_in_child_is_raised_here():
    parent = os.getpid()

    def fn(k):
        if os.getpid() != parent:
            raise GvbError("bad frame", "x.npz")
        time.sleep(0.01)
        return k

    with pytest.raises(GvbError, match="x.npz: bad frame"):
        forked.fork_map(fn, range(40))


@needs_fork
def test_child_that_dies_leaves_its_items_to_the_parent():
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
