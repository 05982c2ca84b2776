"""Work split over this process and one forked child: both cores without the GIL between them.

pack's coding passes run the wavelet coder frame after frame in Python with many small numpy
calls; on two threads they hold the GIL most of the time (two threads coded pcow 1.14x faster
than one, for 1.3x the CPU). A forked child shares every array the parent made (copy on write),
takes independent items (closed GOPs, frames) from the same queue, and sends its results back
pickled when it is done.

    fork_map(fn, items, progress=None) -> [fn(item) for item in items]
    thread_map(fn, items, progress=None) -> the same on two threads (what fork_map falls back to)
    shared_zeros(shape, dtype) -> an array that a forked child's writes reach
    fork_ahead(fill, count, shape, dtype, prepare=None) -> Ahead (arrays fill(k, out) for k = 0, 1, ...
        in order, made ahead by a forked child in shared memory as the caller uses them; prepare:
        items both processes share out first, such as the shared arrays every fill reads), or None
    with in_background(fn, *args) as later: ...; later.result() -> fn(*args), computed on a forked
        child while this process goes on (where it cannot fork: computed at once, here)
    with Pool(name=obj, ...) as pool: pool.map(fn, context, items) -> [fn(context, item) for item in
        items], several maps in turn shared with one child forked once (no fork, and no cold child
        memory, per map)

unpack's frame decode (coding/sequence.py) uses fork_ahead: the child entropy-decodes and
synthesizes the next frames' blocks while this process predicts, closes and writes the earlier ones;
the temporal transform's (coding/temporal.py) with ``prepare``: the two decode a segment's basis
images into shared memory, then the child forms the frames' products ahead of this process.

Forking needs Linux, two usable cores and no other thread in this process (a lock held by another
thread at the fork would stay held in the child); elsewhere ``fork_map`` runs ``fn`` on
``fallback`` threads, as before. The child ignores the signal handlers of the parent (SIGINT,
SIGTERM kill it), runs no clean-up of the parent's (``os._exit``), and is killed and reaped when the
parent stops early. An error in the child comes back and is raised in the parent; a child that
dies without a word leaves its items to the parent.
"""

from __future__ import annotations

import io
import mmap
import os
import pickle
import select
import signal
import struct
import sys
import threading
from typing import Callable, Iterator, Sequence, TypeVar

import numpy as np

T = TypeVar("T")
R = TypeVar("R")

ENABLED = True  # tests and benchmarks switch forking off to compare
_ALONE = False  # set in an in_background child: its fork_map calls run their items one after the other


def usable_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def can_fork() -> bool:
    """Whether fork_map forks: Linux, two usable cores, no other thread alive, enabled, not in an
    in_background child."""
    return (ENABLED and not _ALONE and sys.platform.startswith("linux") and usable_cores() >= 2
            and threading.active_count() == 1)


def shared_zeros(shape: tuple[int, ...], dtype) -> np.ndarray:
    """A zeroed array in anonymous shared memory (MAP_SHARED): what a child forked after it was
    made writes into it, this process reads (a plain array where the platform has no such memory: no fork
    there either)."""
    dtype = np.dtype(dtype)
    if not hasattr(mmap, "MAP_SHARED"):  # Windows
        return np.zeros(shape, dtype=dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    buf = mmap.mmap(-1, max(nbytes, 1), flags=mmap.MAP_SHARED | mmap.MAP_ANONYMOUS)
    return np.frombuffer(buf, dtype=dtype, count=int(np.prod(shape))).reshape(shape)


def fork_map(fn: Callable[[T], R], items: Sequence[T], progress: Callable[[int], None] | None = None,
             fallback: int = 2) -> list[R]:
    """[fn(item) for item in items], the items shared out between this process and a forked
    child, each taking the next one left (so an uneven load evens out); results pickled back.

    progress(k), if given, is called in this process after each of its items with k = items done
    by both. Without fork (can_fork), fn runs on ``fallback`` threads. fn's results must pickle.
    """
    items = list(items)
    if len(items) < 2 or not can_fork():
        return thread_map(fn, items, progress, 1 if _ALONE else fallback)
    counter = shared_zeros((2,), np.int64)  # [next item to take, items done]
    lock = _Tokens(1)  # a lock across fork (multiprocessing's costs 30-60 ms of imports)
    read, write = os.pipe()
    pid = os.fork()
    run = lambda k: fn(items[k])  # noqa: E731
    if pid == 0:  # the child: take items, send {index: result} (or the error), leave without clean-up
        _child_sends(read, write, lambda: _run_taken(run, len(items), counter, lock))
    os.close(write)
    finished = False
    try:
        mine = _run_taken(run, len(items), counter, lock, progress)
        with os.fdopen(read, "rb") as pipe:
            data = pipe.read()
        os.waitpid(pid, 0)
        finished = True
    finally:
        if not finished:
            _stop(pid)
            try:
                os.close(read)
            except OSError:
                pass
    return _merged(mine, _sent(data) if data else {}, len(items), run, progress)


def thread_map(fn: Callable[[T], R], items: Sequence[T], progress: Callable[[int], None] | None = None,
               threads: int = 2) -> list[R]:
    """[fn(item) for item in items] on ``threads`` threads (one: in this thread); progress(k) after the
    k-th result, in order."""
    out: list[R] = []
    if threads <= 1:
        for item in items:
            out.append(fn(item))
            if progress:
                progress(len(out))
        return out
    from concurrent.futures import ThreadPoolExecutor  # (4 ms: an unpack that forks needs none)

    with ThreadPoolExecutor(threads) as pool:
        for r in pool.map(fn, items):
            out.append(r)
            if progress:
                progress(len(out))
    return out


def _run_taken(run: Callable[[int], R], n: int, counter: np.ndarray, lock, progress=None) -> dict[int, R]:
    """{k: run(k)} for the items k < n this process takes from the shared counter (_taken);
    counter[1] counts the items done by every process, progress(that count) after each here."""
    done: dict[int, R] = {}
    for k in _taken(counter, lock, n):
        done[k] = run(k)
        with lock:
            counter[1] += 1
            now = int(counter[1])
        if progress:
            progress(now)
    return done


def _merged(mine: dict[int, R], theirs: dict[int, R], n: int, run: Callable[[int], R], progress=None) -> list[R]:
    """[result of item k for k < n] from this process's and the child's; the items neither has (a
    child that died) are run here; progress(n) at the end."""
    for k in range(n):
        if k not in mine and k not in theirs:
            mine[k] = run(k)
    if progress:
        progress(n)
    return [mine[k] if k in mine else theirs[k] for k in range(n)]


def _sent(data: bytes):
    """What a child sent (_child_sends, Pool): its result, or its error raised here."""
    ok, payload = pickle.loads(data)
    if not ok:
        raise payload
    return payload


def _child_signals() -> None:
    """In a forked child: SIGINT and SIGTERM kill it (not the parent's handlers)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)


def _child_sends(read: int, write: int, compute: Callable[[], object]) -> None:
    """In a forked child: the pipe's ``read`` end closed, SIGINT and SIGTERM kill it, (True,
    compute()) or (False, its error) goes pickled down ``write``, and the child leaves without the
    parent's clean-up (os._exit)."""
    status = 1
    try:
        os.close(read)
        _child_signals()
        try:
            message = (True, compute())
        except BaseException as err:  # noqa: BLE001 - any error goes back to the parent
            message = (False, err)
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        with os.fdopen(write, "wb") as pipe:
            pipe.write(data)
        status = 0
    finally:
        os._exit(status)


class Later:
    """The result of fn(*args), being computed on a forked child (in_background)."""

    def __init__(self, fn: Callable[..., R], args: tuple):
        global _ALONE
        self._pid = None
        if not can_fork():
            try:
                self._done = (True, fn(*args))
            except Exception as err:  # raised by result(), as from a child
                self._done = (False, err)
            return
        self._done = None
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: fn alone (no fork of its own, no threads), its result down the pipe
            _ALONE = True
            _child_sends(read, write, lambda: fn(*args))
        os.close(write)
        self._pid, self._read, self._fn, self._args = pid, read, fn, args

    def result(self):
        """fn(*args) (waiting for the child); its error raised here; computed here if the child died silently."""
        if self._done is None:
            with os.fdopen(self._read, "rb") as pipe:
                data = pipe.read()
            os.waitpid(self._pid, 0)
            self._pid = None
            self._done = pickle.loads(data) if data else (True, self._fn(*self._args))
        ok, value = self._done
        if not ok:
            raise value
        return value

    def close(self) -> None:
        """Kill and reap the child if its result was not taken."""
        if self._pid is not None:
            _stop(self._pid)
            os.close(self._read)
            self._pid = None

    def __enter__(self) -> "Later":
        return self

    def __exit__(self, *_) -> None:
        self.close()


def in_background(fn: Callable[..., R], *args) -> Later:
    """fn(*args) on a forked child, while this process goes on; Later.result() waits for it. The
    child runs fn alone (its fork_map calls in one thread) and shares this process's arrays as
    they were at the fork; fn's result must pickle. Where fork_map could not fork (can_fork), fn
    runs here at once. Use it as a context manager, so that the child is stopped on an error."""
    return Later(fn, args)


class Pool:
    """This process and one child forked when the pool is made, sharing out the items of several
    maps in turn (fork_map's way: each takes the next item left). A fork costs both processes the
    first writes to every page they share (copy on write) and the child a cold start: on crane's
    257x257 GOPs 0.06-0.08 CPU seconds a process, a third of a GOP; the pool pays that once, not
    once a map.

    The child has what this process had at the fork. ``known`` names objects made before it (large
    arrays, a sparse matrix: shared_zeros arrays, whose later writes the child sees, or arrays
    that no longer change): a map's fn, context and items are pickled to the child with these
    objects by name (fn: a module-level function; a None in known is no object), everything else
    by value; results come back
    pickled. Where it cannot fork (can_fork) maps run on ``fallback`` threads, as fork_map's; a
    child that died leaves its items to this process, and so do the later maps; an error in this
    process during a map stops the child. Use it as a context manager (close)."""

    def __init__(self, **known):
        self._pid = None
        self._known = known
        self._names = {id(obj): name for name, obj in known.items() if obj is not None}
        if not can_fork():
            return
        self._counter = shared_zeros((2,), np.int64)  # [next item to take, items done]
        self._lock = _Tokens(1)
        task_r, task_w = os.pipe()
        done_r, done_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(task_w)
            os.close(done_r)
            self._serve(task_r, done_w)
        os.close(task_r)
        os.close(done_w)
        self._pid, self._tasks, self._results = pid, os.fdopen(task_w, "wb"), os.fdopen(done_r, "rb")

    def _serve(self, task_r: int, done_w: int) -> None:
        """The child: maps until the task pipe closes, then leave without clean-up (os._exit)."""
        global _ALONE
        _ALONE = True
        status = 1
        try:
            _child_signals()
            with os.fdopen(task_r, "rb") as tasks, os.fdopen(done_w, "wb") as results:
                while (data := _receive(tasks)) is not None:
                    unpickler = pickle.Unpickler(io.BytesIO(data))
                    unpickler.persistent_load = self._known.__getitem__
                    try:
                        fn, context, items = unpickler.load()
                        message = (True, _run_taken(lambda k: fn(context, items[k]), len(items), self._counter,
                                                    self._lock))
                    except BaseException as err:  # noqa: BLE001 - any error goes back to the parent
                        message = (False, err)
                    _send(results, pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
            status = 0
        finally:
            os._exit(status)

    def map(self, fn: Callable, context, items: Sequence, progress: Callable[[int], None] | None = None,
            fallback: int = 2) -> list:
        """[fn(context, item) for item in items], shared with the child; progress(k) as fork_map's."""
        items = list(items)
        if self._pid is None or len(items) < 2:
            return thread_map(lambda item: fn(context, item), items, progress, 1 if _ALONE else fallback)
        self._counter[:] = 0
        buf = io.BytesIO()
        pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
        pickler.persistent_id = lambda obj: self._names.get(id(obj))
        pickler.dump((fn, context, items))
        run = lambda k: fn(context, items[k])  # noqa: E731
        finished = False
        try:
            try:
                _send(self._tasks, buf.getvalue())
            except OSError:  # the child is gone (its pipe closed): reaped, the pool goes on without one
                self.close()
            mine = _run_taken(run, len(items), self._counter, self._lock, progress)
            data = None if self._pid is None else _receive(self._results)
            finished = True
        finally:
            if not finished:
                self.close()
        if data is None:  # the child died: reaped, its items done here
            self.close()
        return _merged(mine, {} if data is None else _sent(data), len(items), run, progress)

    def close(self) -> None:
        """Stop the child and reap it: between maps it only waits for the next (SIGKILL then, as
        it holds nothing to keep; its pipe's end may be open in a later child, so no end of file
        would reach it)."""
        if self._pid is None:
            return
        pid, self._pid = self._pid, None
        _stop(pid)
        for f in (self._tasks, self._results):
            try:
                f.close()
            except OSError:
                pass

    def __enter__(self) -> "Pool":
        return self

    def __exit__(self, *_) -> None:
        self.close()


_LENGTH = struct.Struct("<Q")


def _send(pipe, data: bytes) -> None:
    """One message down a pipe (file object): its length, then its bytes."""
    pipe.write(_LENGTH.pack(len(data)))
    pipe.write(data)
    pipe.flush()


def _receive(pipe) -> bytes | None:
    """One message from a pipe (file object); None where it closed before a whole one came."""
    head = pipe.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (length,) = _LENGTH.unpack(head)
    data = pipe.read(length)
    return data if len(data) == length else None


AHEAD_SLOTS = 6  # items the child may hold ready in shared memory (and this process ahead of its own)
_DONE = struct.Struct("<qq")  # the child's message: item k is in slot s
PREPARED = -1  # the child's message (PREPARED, PREPARED): its prepare items are done


def fork_ahead(fill: Callable[[int, np.ndarray], None], count: int, shape: tuple[int, ...], dtype,
               slots: int = AHEAD_SLOTS, prepare: tuple[Callable[[int], None], int] | None = None) -> "Ahead | None":
    """Items 0..count-1 made ahead, in order: item k is ``fill(k, out)`` writing an array ``out``
    (shape, dtype), here or in a child forked now (it shares everything made before the call).

    The child takes the next item that no one took and writes it into one of ``slots`` arrays in
    shared memory; this process takes an item itself when the one it needs next is neither taken
    nor ready (so it waits only while the child finishes the item it needs). Returns an Ahead
    (iterate it, then close it; each array is valid until the next one is asked for), or None
    where forking is not possible (can_fork) or count < 2. An error in the child, or its death,
    leaves its items to this process, which meets the error at that item (fill raises here).

    prepare = (fn, n): first fn(j) for j = 0..n-1, each once, shared out between the child (from
    the fork on) and this process (when the first item is asked for), for work every fill needs
    (fn writes shared memory: shared_zeros made before the call); no fill starts before every
    fn(j) is done. The child's unfinished ones (an error, its death) are done here then.
    """
    if count < 2 or not can_fork():
        return None
    ring = shared_zeros((slots,) + tuple(shape), dtype)
    counter = shared_zeros((2,), np.int64)  # the next item no one took, the next prepare item no one took
    steps = None if prepare is None else shared_zeros((prepare[1],), np.int8)  # 1: that prepare item is done
    lock, free, go = _Tokens(1), _Tokens(slots), _Tokens(0)
    read, write = os.pipe()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: fill the next items into the ring, say which slot; leave without clean-up
        status = 1
        try:
            os.close(read)
            _child_signals()
            if prepare is not None:  # the prepare items it takes, then wait for this process's go
                for j in _taken(counter[1:], lock, prepare[1]):
                    prepare[0](j)
                    steps[j] = 1
                os.write(write, _DONE.pack(PREPARED, PREPARED))
                while not go.take(timeout=1.0):
                    if os.getppid() != parent:
                        return
            for m, k in enumerate(_taken(counter, lock, count)):
                while not free.take(timeout=1.0):
                    if os.getppid() != parent:  # the parent is gone
                        return
                fill(k, ring[m % slots])
                os.write(write, _DONE.pack(k, m % slots))
            status = 0
        except BaseException:  # noqa: BLE001 - this process meets the error again at that item
            pass
        finally:
            os._exit(status)
    os.close(write)
    return Ahead(fill, count, shape, dtype, ring, counter, lock, free, read, pid,
                 None if prepare is None else (prepare[0], steps, go))


class _Tokens:
    """A semaphore that works across fork: a pipe holding one byte per token (a lock with one)."""

    def __init__(self, n: int):
        self._read, self._write = os.pipe()
        os.write(self._write, b"\0" * n)

    def take(self, timeout: float | None = None) -> bool:
        """Take a token, waiting for one (at most timeout seconds: False if none came)."""
        if timeout is not None and not select.select([self._read], [], [], timeout)[0]:
            return False
        os.read(self._read, 1)
        return True

    def put(self) -> None:
        os.write(self._write, b"\0")

    def __enter__(self):
        self.take()
        return self

    def __exit__(self, *exc) -> None:
        self.put()

    def __del__(self):
        for fd in (self._read, self._write):
            try:
                os.close(fd)
            except OSError:
                pass


class Ahead:
    """The parent's side of fork_ahead: iterating gives item 0, 1, ... (arrays valid until the
    next is asked for); close() (also when collected) stops and reaps the child."""

    def __init__(self, fill, count, shape, dtype, ring, counter, lock, free, read, pid, prepare=None):
        self._child = {"pid": pid, "read": read}  # shared with the items' generator (no cycle: __del__ runs)
        self._items = _ahead_items(fill, count, tuple(shape), dtype, ring, counter, lock, free, self._child, prepare)

    def __iter__(self) -> Iterator[np.ndarray]:
        return self

    def __next__(self) -> np.ndarray:
        return next(self._items)

    def close(self) -> None:
        """Stop the child (if still running) and reap it; the items not yet given are dropped."""
        self._items.close()
        pid, read = self._child["pid"], self._child["read"]
        self._child["pid"] = self._child["read"] = None
        if pid is not None:
            _stop(pid)  # (with every item given it is leaving anyway)
        if read is not None:
            os.close(read)

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - at interpreter exit
            pass


def _ahead_items(fill, count, shape, dtype, ring, counter, lock, free, child, prepare=None) -> Iterator[np.ndarray]:
    """Ahead's items (see fork_ahead); prepare: (fn, done flags, go tokens) of its prepare items."""
    ready: dict[int, int] = {}         # item -> the child's slot
    mine: dict[int, np.ndarray | Exception] = {}   # items this process made ahead (or their error)
    spare: list[np.ndarray] = []
    pending, alive, prepared = b"", True, False
    read = child["read"]
    os.set_blocking(read, False)

    def take(k: int | None, which: int = 0, limit: int = count) -> int | None:
        """Take item k of counter[which] if no one did (None: the next one no one took); the
        item taken, or None."""
        while not lock.take(timeout=1.0):  # the child holds it for a moment, unless it died then
            if child["pid"] is None or os.waitpid(child["pid"], os.WNOHANG)[0]:
                child["pid"] = None  # reaped: no one else takes items now
                lock.put()
        try:
            j = int(counter[which])
            if j >= limit or (k is not None and j != k):
                return None
            counter[which] = j + 1
        finally:
            lock.put()
        return j

    def local(k: int) -> np.ndarray:
        out = spare.pop() if spare else np.empty(shape, dtype)
        fill(k, out)
        return out

    def receive(block: bool) -> bool:
        """Read the child's messages (waiting for one if block); False once it has exited."""
        nonlocal pending, prepared
        if block:
            select.select([read], [], [])
        try:
            data = os.read(read, 4096)
        except BlockingIOError:
            return True
        if not data:
            return False
        pending += data
        whole = len(pending) - len(pending) % _DONE.size
        for at in range(0, whole, _DONE.size):
            k, s = _DONE.unpack_from(pending, at)
            if k == PREPARED:
                prepared = True
            else:
                ready[k] = s
        pending = pending[whole:]
        return True

    if prepare is not None:  # the prepare items no one took, then those the child left (if it failed)
        step, steps, go = prepare
        while (j := take(None, 1, len(steps))) is not None:
            step(j)
            steps[j] = 1
        while alive and not prepared:
            alive = receive(True)
        for j in np.flatnonzero(steps == 0):
            step(int(j))
        go.put()

    for k in range(count):
        while True:
            if k in mine:
                out, slot = mine.pop(k), None
                if isinstance(out, Exception):
                    raise out
                break
            if k in ready:
                slot = ready.pop(k)
                out = ring[slot]
                break
            if not alive or take(k) is not None:  # the child is gone, or no one took k
                out, slot = local(k), None
                break
            alive = receive(False)
            if k in ready or not alive:
                continue
            j = take(None) if len(mine) < len(ring) else None  # work ahead while the child makes k
            if j is not None:
                try:
                    mine[j] = local(j)
                except Exception as err:  # noqa: BLE001 - raised at its item, after the ones before
                    mine[j] = err
            else:
                alive = receive(True)
        if k == count - 1:  # every item taken: the child leaves; reaped now, not at a next call that
            pid, child["pid"] = child["pid"], None  # may never come (a caller taking count items)
            if pid is not None:
                os.waitpid(pid, 0)
        yield out
        if slot is None:
            spare.append(out)
        else:
            free.put()


def _stop(pid: int) -> None:
    """Kill and reap the child."""
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def _taken(counter: np.ndarray, lock, n: int):
    """The indices this process takes, one at a time, from the shared counter."""
    while True:
        with lock:
            k = int(counter[0])
            counter[0] = k + 1
        if k >= n:
            return
        yield k
