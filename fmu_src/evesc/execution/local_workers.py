"""Local worker processes for the runs of a sweep or of the FMVSS 126 procedure (run_pool.py).

The workers are forked from this process once it has imported what a run needs (numpy, fmpy, evesc) and
extracted the FMUs, so each is ready in milliseconds and starts with all of it; off Linux (macOS, Windows)
they are spawned and import it themselves (start_method). A thread of this process per worker hands it one
item at a time over a pipe and puts the result where the caller collects them, so a worker never waits for
a batch of another and the last items end together (the cost per item: benchmarks/pool_costs.py). Items,
task and results travel by cloudpickle, as Dask sends them, so what runs on a Dask worker runs here.

Why not a Dask LocalCluster on one machine: on two cores its fixed cost, importing distributed and the
scheduler's, nannies' and workers' event loops, takes CPU the runs of a short sweep need (benchmarks/NOTES.md),
for nothing a sweep uses here. Dask is for runs
that go beyond this machine (`--scheduler`). As there, an item whose worker dies running it runs again on a
replacement, RETRIES times, and then is WorkerLost; a caller that leaves (a Ctrl-C, an error) kills the
workers that are running an item instead of waiting for it. An item still running after the caller's
`timeout` (a run that cannot finish, a worker stopped by SIGSTOP) is ItemTimeout, not retried: its worker is
killed and replaced, and the others go on.
"""

from __future__ import annotations

import collections
import functools
import itertools
import multiprocessing
import os
import queue
import sys
import threading
from typing import Any, Callable, Iterator, Sequence

STOP = b""            # to a worker: exit
TASK, ITEM = b"T", b"I"   # the first byte of a message: the task of the items that follow, or an item
JOIN_S = 5.0          # a worker told to stop that is still there after this is killed
RETRIES = 2           # an item whose worker died runs again on a replacement, this many times
POLL_S = 0.5          # a wait for results looks up this often (a Ctrl-C is taken within it)
NAME = "evesc-worker"


class WorkerLost(Exception):
    """An item's worker died more often than the retries allow."""


class ItemTimeout(Exception):
    """An item ran longer than the caller's timeout; its worker was killed and replaced."""


def start_method() -> str:
    """Fork on Linux; spawn where there is no fork (Windows) or where a forked child may crash in the system's
    libraries (macOS: Python spawns there by default, and numpy's Accelerate is not fork-safe)."""
    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity: `taskset`, a container's cpuset), not the machine's."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):   # no affinity here (macOS, Windows)
        return os.cpu_count() or 1


class _Worker:
    """One process and this end of its pipe; `task_id`: the task it holds, `running`: the item it runs."""

    def __init__(self, context, prepare: Callable[[], None], name: str, others: Sequence[_Worker]):
        self.conn, child = context.Pipe()
        # A forked worker gets copies of this process's pipe ends, its own and the other workers': it closes
        # them first, or it would not see its pipe end (and exit) when this process dies.
        inherited = (self.conn, *(w.conn for w in others)) if context.get_start_method() == "fork" else ()
        self.process = context.Process(target=_serve, args=(child, prepare, inherited), name=name, daemon=True)
        self.process.start()
        child.close()
        self.task_id: int | None = None
        self.running: int | None = None

    def stop(self) -> None:
        try:
            self.conn.send_bytes(STOP)
        except OSError:   # gone already
            pass

    def end(self) -> None:
        self.process.join(JOIN_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class _Call:
    """One `run()`: the items, which are left (`todo`), how often each one's worker died, and where the
    results go."""

    def __init__(self, call_id: int, task: bytes, items: list[Any], timeout: float | None = None):
        self.id, self.task, self.items, self.timeout = call_id, task, items, timeout
        self.todo = collections.deque(range(len(items)))
        self.deaths: collections.Counter = collections.Counter()
        # (index, result or the exception in its place), or a feeder's _Replacement request
        self.results: queue.Queue = queue.Queue()
        self.waiting: list[_Replacement] = []       # requests not answered yet
        self.open = True                            # False once the caller has left


class _Replacement:
    """A feeder's request: a new worker for `slot`, forked by the caller's thread; `ready` once it is there
    (or the caller has left)."""

    def __init__(self, slot: int):
        self.slot = slot
        self.ready = threading.Event()


class LocalWorkers:
    """`LocalWorkers(count, prepare)` starts the processes (`prepare()` runs in each first: temp folder,
    signals); `run(task, items)` yields (index, task(items[index])) as they finish; `close()` (or leaving a
    `with` block) ends them.

    Every worker is forked by the thread that runs `run()` (the caller's, which also prints and writes the
    rows), never by a feeding thread: a child inherits the locks other threads hold at the fork, and those of
    the caller's thread are free then. The first workers are forked before the caller starts any thread; for
    a worker that replaces a dead one, `before_fork()` is called first, for the caller's other threads (an
    import under way, whose module locks a child would inherit held) to finish."""

    def __init__(self, count: int, prepare: Callable[[], None], before_fork: Callable[[], None] | None = None):
        self._context = multiprocessing.get_context(start_method())
        self._prepare = prepare
        self._before_fork = before_fork
        self._lock = threading.Lock()
        self._calls = itertools.count()
        self._workers: list[_Worker] = []
        self.replaced = 0   # workers started in place of one that died
        try:
            for slot in range(count):
                self._workers.append(self._start(slot))
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> LocalWorkers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start(self, slot: int) -> _Worker:
        return _Worker(self._context, self._prepare, f"{NAME}-{slot + 1}", self._workers)

    def _restart(self, slot: int) -> _Worker:
        """A worker in place of one that is gone, forked once the caller's threads allow it."""
        if self._before_fork is not None:
            self._before_fork()
        return self._start(slot)

    def run(self, task: Callable[[Any], Any], items: Sequence[Any],
            timeout: float | None = None) -> Iterator[tuple[int, Any]]:
        """Each item once, in the order they finish; an exception (the task's, WorkerLost, ItemTimeout
        after `timeout` seconds of an item, or the one that kept an item or its result from travelling) in
        place of its result. A task that cannot be pickled is refused here, before anything runs."""
        import cloudpickle
        call = _Call(next(self._calls), TASK + cloudpickle.dumps(task), list(items), timeout)
        if not call.items:
            return
        for slot, worker in enumerate(self._workers):   # one killed when an earlier caller left
            if not worker.process.is_alive():
                worker.end()
                self._workers[slot] = self._restart(slot)
        feeders = [threading.Thread(target=self._feed, args=(slot, call), name=f"{NAME}-feed-{slot + 1}",
                                    daemon=True) for slot in range(len(self._workers))]
        for feeder in feeders:
            feeder.start()
        try:
            left = len(call.items)
            while left:
                try:
                    message = call.results.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                if isinstance(message, _Replacement):
                    self._replace(message, call)
                    continue
                left -= 1
                yield message
        finally:
            with self._lock:
                call.open = False
                busy = [w for w in self._workers if w.running is not None]
                waiting, call.waiting = call.waiting, []
            for worker in busy:   # the caller left: nothing keeps running (its feeder sees the pipe end)
                worker.process.kill()
            for request in waiting:   # a feeder waiting for a replacement finds the caller gone
                request.ready.set()
            for feeder in feeders:
                feeder.join()

    def _replace(self, request: _Replacement, call: _Call) -> None:
        """In the caller's thread: a new worker in the slot of one that died."""
        try:
            replacement = self._restart(request.slot)
            with self._lock:
                self._workers[request.slot] = replacement
                self.replaced += 1
        finally:
            with self._lock:
                if request in call.waiting:
                    call.waiting.remove(request)
            request.ready.set()

    def _feed(self, slot: int, call: _Call) -> None:
        """Hands the items to the worker of `slot`, one at a time, until none is left; replaces the worker
        if it dies."""
        import cloudpickle
        while True:
            with self._lock:
                if not call.open or not call.todo:
                    return
                index = call.todo.popleft()
                worker = self._workers[slot]
                worker.running = index
            try:
                message = ITEM + cloudpickle.dumps(call.items[index])
            except Exception as exc:   # this item cannot travel: its error, not the end of the others
                self._finished(worker, call, index, exc)
                continue
            try:
                if worker.task_id != call.id:
                    worker.conn.send_bytes(call.task)
                    worker.task_id = call.id
                worker.conn.send_bytes(message)
                # poll: True also once the pipe is closed (the worker died), which recv_bytes then raises
                if call.timeout is not None and not worker.conn.poll(call.timeout):
                    if not self._lost(slot, worker, call, index, timed_out=True):
                        return
                    continue
                reply = worker.conn.recv_bytes()
            except (EOFError, OSError):   # the worker died (killed, or its run crashed the interpreter)
                if not self._lost(slot, worker, call, index):
                    return
                continue
            try:
                result = cloudpickle.loads(reply)
            except Exception as exc:   # a result this process cannot read is its item's error
                result = exc
            self._finished(worker, call, index, result)

    def _finished(self, worker: _Worker, call: _Call, index: int, result: Any) -> None:
        with self._lock:
            worker.running = None
        call.results.put((index, result))

    def _lost(self, slot: int, worker: _Worker, call: _Call, index: int, timed_out: bool = False) -> bool:
        """After `worker` died running `index`: the item runs again (first of those left) or, after RETRIES,
        is WorkerLost; this feeder waits for the caller's thread to fork a new worker into the slot. False if
        the caller has left (it killed the worker, or leaves before the new one is there). `timed_out`: the
        worker was still running the item at the call's timeout: it is killed (SIGKILL ends a stopped
        process too) and the item is ItemTimeout, not run again (it would most likely time out again)."""
        if timed_out:
            worker.process.kill()
        worker.process.join(JOIN_S)
        with self._lock:
            worker.running = None
            if not call.open:
                return False
            call.deaths[index] += 1
            if timed_out:
                call.results.put((index, ItemTimeout(f"timed out: still running after {call.timeout:g} s; its "
                                                     f"worker was killed and replaced")))
            elif call.deaths[index] > RETRIES:
                call.results.put((index, WorkerLost(f"worker lost: it died running this item {RETRIES + 1} "
                                                    f"times (last exit code {worker.process.exitcode})")))
            else:
                call.todo.appendleft(index)
            request = _Replacement(slot)
            call.waiting.append(request)
        worker.end()
        call.results.put(request)
        request.ready.wait()
        with self._lock:
            return call.open

    def close(self) -> None:
        """Every worker ended: told to stop (killed if it is running an item, or still there after JOIN_S)."""
        with self._lock:
            workers, self._workers = self._workers, []
        for worker in workers:
            if worker.running is not None:
                worker.process.kill()
            else:
                worker.stop()
        for worker in workers:
            worker.end()


def _raise(exc: BaseException, item: Any) -> Any:
    raise exc


def _serve(conn, prepare: Callable[[], None], inherited: Sequence[Any]) -> None:
    """In a worker: items until told to stop or this process's end of the pipe is gone (then it exits
    quietly, also with a result it could not send); each result, or the exception in its place."""
    for other in inherited:
        other.close()
    import cloudpickle
    prepare()
    task: Callable[[Any], Any] = functools.partial(_raise, RuntimeError("no task was sent before the item"))
    while True:
        try:
            message = conn.recv_bytes()
        except EOFError:
            return
        if message == STOP:
            return
        kind, body = message[:1], message[1:]
        if kind == TASK:
            try:
                task = cloudpickle.loads(body)
            except Exception as exc:   # every item of this task gets the reason
                task = functools.partial(_raise, exc)
            continue
        try:
            result = task(cloudpickle.loads(body))
        except Exception as exc:
            result = exc
        try:
            reply = cloudpickle.dumps(result)
        except Exception as exc:
            reply = cloudpickle.dumps(RuntimeError(f"the result could not be pickled: {type(exc).__name__}: {exc}"))
        try:
            conn.send_bytes(reply)
        except OSError:   # the command is gone (killed outright): nobody waits for the result, nor a traceback
            return
