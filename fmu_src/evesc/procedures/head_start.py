"""A head start for a local Dask cluster: one process forked from this one runs the first items of a task,
one at a time, while the cluster starts (run_pool.py), and stops once it is ready.

Starting the cluster costs this process 0.5-0.8 s on two cores (importing dask, the scheduler, forking the
workers), during which the other core would be idle: as long as two or three runs of a sweep, or both slowly
increasing steers of FMVSS 126. The process is forked before dask is imported, while this process has no
other thread; a thread here hands it an item, waits for its result and puts it where the pool collects the
cluster's results. Items travel as Dask's do (cloudpickle), so what runs on a worker runs here.
"""

from __future__ import annotations

import multiprocessing
import queue
import threading
from typing import Any, Callable, Sequence

STOP = b""          # to the process: no more items, exit
JOIN_S = 5.0        # a process told to stop that is still there after this is killed


class HeadStart:
    """`HeadStart(prepare)` forks the process (`prepare()` runs there first: temp folder, signals, FMUs);
    `lead(task, items, arrived)` starts handing it items from the first on, `stop()` ends that and returns the
    indices not taken, `close()` ends the process (killed if it is running an item)."""

    def __init__(self, prepare: Callable[[], None]):
        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, prepare), name="evesc-head-start",
                                       daemon=True)
        self.process.start()
        child.close()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._open = False
        self._next = self._count = 0
        self._given_back: list[int] = []
        self._running: int | None = None
        self.usable = True   # it takes items (not once its process died or an item could not travel)

    def lead(self, task: Callable[[Any], Any], items: Sequence[Any], arrived: queue.Queue) -> bool:
        """Items 0, 1, ... run there one at a time until `stop()`; each result (or the exception in its place)
        is put on `arrived` as ("item", index, result); an item it died running, after `stop()`, as
        ("lost", index). False (nothing started) if it has led before or its process is gone."""
        if self._thread is not None or not self.usable or not self.process.is_alive():
            return False
        with self._lock:
            self._open, self._next, self._count = True, 0, len(items)
        self._thread = threading.Thread(target=self._feed, args=(task, items, arrived), name="evesc-head-start",
                                        daemon=True)
        self._thread.start()
        return True

    def stop(self) -> list[int]:
        """No more items: the indices it has not taken, in order (the one it is running still arrives)."""
        with self._lock:
            if not self._open:
                return []
            self._open = False
            rest = sorted(self._given_back) + list(range(self._next, self._count))
            self._given_back = []
            return rest

    def close(self) -> None:
        """The process ended: told to, once it has no item; killed if it has (an interrupted command does not
        wait for a run)."""
        self.stop()
        with self._lock:
            busy = self._running is not None
        if busy and self.process.is_alive():
            self.process.kill()
        elif self.process.is_alive():
            try:
                self._conn.send_bytes(STOP)
            except OSError:
                pass
        self.process.join(JOIN_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        if self._thread is not None:
            self._thread.join()
        self._conn.close()

    def _take(self) -> int | None:
        with self._lock:
            if not self._open or not self.usable or self._next >= self._count:
                self._running = None
                return None
            self._running = self._next
            self._next += 1
            return self._running

    def _feed(self, task: Callable[[Any], Any], items: Sequence[Any], arrived: queue.Queue) -> None:
        import cloudpickle
        while (index := self._take()) is not None:
            try:
                message = cloudpickle.dumps((task, items[index]))
            except Exception:   # it cannot travel: the cluster says so, as without a head start
                self._give_back(index, arrived)
                return
            try:
                self._conn.send_bytes(message)
                reply = self._conn.recv_bytes()
            except (EOFError, OSError):   # the process died (killed, or its run crashed the interpreter)
                self._give_back(index, arrived)
                return
            try:
                result = cloudpickle.loads(reply)
            except Exception as exc:   # a result this process cannot read is its item's error, not a lost item
                result = exc
            arrived.put(("item", index, result))
        try:   # led: the process leaves at once, not at close()
            self._conn.send_bytes(STOP)
        except OSError:
            pass

    def _give_back(self, index: int, arrived: queue.Queue) -> None:
        """It takes no more items; `index` goes to the cluster: with the rest if the cluster is still starting
        (stop() returns it), as ("lost", index) if it is running."""
        with self._lock:
            self.usable, self._running = False, None
            if self._open:
                self._given_back.append(index)
                return
        arrived.put(("lost", index))


def _serve(conn, prepare: Callable[[], None]) -> None:
    """In the forked process: items until told to stop; each result, or the exception in its place."""
    import cloudpickle
    prepare()
    while True:
        try:
            message = conn.recv_bytes()
        except EOFError:
            return
        if message == STOP:
            return
        task, item = cloudpickle.loads(message)
        try:
            result = task(item)
        except Exception as exc:
            result = exc
        try:
            reply = cloudpickle.dumps(result)
        except Exception as exc:
            reply = cloudpickle.dumps(RuntimeError(f"the result could not be pickled: {type(exc).__name__}: {exc}"))
        conn.send_bytes(reply)
