"""Where the runs of a sweep or of the FMVSS 126 procedure run: in this process, on local worker processes,
or on the workers of a Dask cluster.

One local worker runs in this process: nothing to start or stop, the fastest way for one core (a run that
crashes the interpreter then ends the command, as `evesc run` would). More local workers are processes forked
from this one once it has imported what a run needs (numpy, fmpy, evesc) and extracted the FMUs
(local_workers.py): ready in milliseconds, each fed one item at a time. Their temporary files go in the pool's
scratch folder, which is removed when the pool closes, also of a worker that was killed.

With `scheduler` the runs go to the workers of an existing Dask cluster (beyond this machine), which import
and extract on their first task; they go as batches of a few items per task, larger first and single ones
last, so the scheduler's cost is paid per batch and no worker waits long for another at the end.
"""

from __future__ import annotations

import functools
import importlib
import math
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import time as wallclock
from typing import Any, Callable, Iterator, Sequence

from ..cosim.scenario import ScenarioError
from .local_workers import POLL_S, LocalWorkers, WorkerLost, available_cores

SCHEDULER_TIMEOUT_S = 5
BATCHES_PER_WORKER = 4     # of what is left: batches shrink as the grid ends
MAX_BATCH = 8              # items per task at most: a killed worker loses no more than this
RETRIES = 2                # a batch whose worker died runs again elsewhere, this many times


def warm_imports(mode: str) -> None:
    """The modules a run imports, imported here so that forked workers start with them."""
    from .. import api  # noqa: F401
    from ..analysis import criteria  # noqa: F401
    if mode == "cosim":
        from ..cosim import c_executor, master  # noqa: F401
        c_executor.available()   # compiled (once per source) and loaded before the workers fork
        # What the slaves import when an FMU is instantiated, imported once here, not in every worker's first run.
        from ..fmi import model_description, model_steps, slave  # noqa: F401
    else:
        from ..cosim import monolithic  # noqa: F401


def extract_fmus(fmu_dir: str | None) -> None:
    """Each FMU unzipped once in this process (support.extracted_fmus.unzipped keeps it); missing ones are left to the
    run, which says what is missing."""
    from ..fmi.on_demand import fmus
    from ..support.extracted_fmus import unzipped
    for path in fmus(fmu_dir).values():
        if path.exists():
            unzipped(path)


def _warm_worker(scratch: str | None, fmu_dir: str | None, mode: str) -> None:
    """On each local worker (one that replaces a dead one too) before its first item: its temp folders (a
    run's; an FMU's where the user cache cannot be written) inside the pool's scratch folder, which the pool
    removes at the end, also of a worker that was killed; Ctrl-C left to the command (which ends the workers);
    the FMUs extracted (a forked worker finds them extracted already)."""
    if scratch and os.path.isdir(scratch):
        tempfile.tempdir = scratch
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:   # not the worker's main thread
        pass
    if mode == "cosim":
        extract_fmus(fmu_dir)


def _run_batch(task: Callable[[Any], Any], items: Sequence[Any]) -> list[tuple[bool, Any]]:
    """On a Dask worker: (True, task(item)) or (False, its exception) per item; one failing item loses no
    other."""
    out = []
    for item in items:
        try:
            out.append((True, task(item)))
        except Exception as exc:
            out.append((False, exc))
    return out


def batch_sizes(count: int, workers: int) -> list[int]:
    """Guided batches: a 1/(BATCHES_PER_WORKER x workers) share of what is left, at most MAX_BATCH."""
    sizes, left = [], count
    while left:
        size = max(1, min(MAX_BATCH, math.ceil(left / (BATCHES_PER_WORKER * max(1, workers)))))
        sizes.append(size)
        left -= size
    return sizes


class RunPool:
    """`with RunPool(workers, scheduler, fmu_dir, mode) as pool:` then `pool.unordered(task, items)` or
    `pool.ordered(task, items)`. `task(item)` must be picklable (a module-level function or a partial).

    `workers`: local workers, by default one per core this process may run on, never more than `at_most`
    (the items there will be: no idle worker; one runs in this process). `meanwhile`: modules this process
    needs after the runs (matplotlib for the plots, a slow import), imported in a thread once the workers are
    started, while they run (not with one worker in this process, whose runs would share the interpreter with
    the import)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, fmu_dir: str | None = None,
                 mode: str = "cosim", meanwhile: Sequence[str] = (), at_most: int | None = None):
        self.workers = min(workers or available_cores(), at_most or math.inf)
        self.scheduler = scheduler
        self.fmu_dir = None if fmu_dir is None else str(fmu_dir)
        self.mode = mode
        self.meanwhile = tuple(meanwhile)
        self.in_process = scheduler is None and self.workers == 1
        self.client = self.local = self.scratch = None
        self._importer: threading.Thread | None = None
        self._entered = 0.0
        self.startup_s = 0.0        # from entering the pool until its workers were ready

    def __enter__(self) -> RunPool:
        self._entered = wallclock.perf_counter()
        try:
            if self.in_process:
                warm_imports(self.mode)
                self.startup_s = wallclock.perf_counter() - self._entered
            elif self.scheduler:
                self._connect()
                self._ready()
            else:
                # Before the forks: the workers inherit the modules and the extracted FMUs.
                warm_imports(self.mode)
                if self.mode == "cosim":
                    extract_fmus(self.fmu_dir)
                self.scratch = tempfile.mkdtemp(prefix="evesc-runs-")
                self.local = LocalWorkers(self.workers, functools.partial(_warm_worker, self.scratch,
                                                                          self.fmu_dir, self.mode),
                                          before_fork=self._imports_done)
                self._ready()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _connect(self) -> None:
        from dask.distributed import Client
        try:
            self.client = Client(self.scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ScenarioError(f"--scheduler {self.scheduler}: no Dask scheduler answered within "
                                f"{SCHEDULER_TIMEOUT_S} s ({type(exc).__name__})") from None
        self.workers = max(1, len(self.client.scheduler_info()["workers"]))

    def _ready(self) -> None:
        self.startup_s = wallclock.perf_counter() - self._entered
        if self.meanwhile:
            self._importer = threading.Thread(target=_import_all, args=(self.meanwhile,), name="evesc-imports",
                                              daemon=True)
            self._importer.start()

    def _imports_done(self) -> None:
        if self._importer is not None:
            self._importer.join()

    def close(self) -> None:
        try:
            if self.local is not None:
                self.local.close()
            if self.client is not None:
                self.client.close()
        finally:
            self.client = self.local = None
            if self.scratch is not None:
                shutil.rmtree(self.scratch, ignore_errors=True)
                self.scratch = None
            if self._importer is not None:   # no import cut short at exit
                self._importer.join()
                self._importer = None

    def unordered(self, task: Callable[[Any], Any], items: Sequence[Any],
                  timeout: float | None = None) -> Iterator[tuple[int, Any]]:
        """(index, task(items[index])) as they finish; an exception (the task's, WorkerLost, ItemTimeout)
        in place of the result of its item. `timeout`: seconds an item may run on a local worker process
        before that worker is killed and replaced (neither a run in this process nor a Dask cluster's is
        stopped)."""
        if self.in_process:
            for index, item in enumerate(items):
                try:
                    yield index, task(item)
                except Exception as exc:
                    yield index, exc
            return
        if self.local is not None:
            yield from self.local.run(task, items, timeout)
            return
        yield from self._on_cluster(task, list(items))

    def _on_cluster(self, task: Callable[[Any], Any], items: list[Any]) -> Iterator[tuple[int, Any]]:
        """unordered() on a Dask cluster: guided batches, each retried where its worker died."""
        arrived: queue.Queue = queue.Queue()   # the futures of batches as they finish
        futures: dict[Any, list[int]] = {}
        indices = list(range(len(items)))
        try:
            for size in batch_sizes(len(items), self.workers):
                chosen, indices = indices[:size], indices[size:]
                future = self.client.submit(_run_batch, task, [items[i] for i in chosen], pure=False,
                                            retries=RETRIES)
                futures[future] = chosen
                future.add_done_callback(arrived.put)
            left = len(items)
            while left:
                try:
                    future = arrived.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                chosen = futures[future]
                try:
                    results = [value for _, value in future.result()]
                except Exception as exc:  # the worker died more often than the retries allow
                    lost = WorkerLost(f"worker lost: {type(exc).__name__}: {exc}")
                    results = [lost] * len(chosen)
                left -= len(chosen)
                yield from zip(chosen, results)
        finally:
            for future in futures:   # an interrupted caller leaves nothing running
                future.cancel()

    def ordered(self, task: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[Any]:
        """task(item) for every item, in the items' order (those that finish early wait); an exception of
        a task is raised when its turn comes."""
        waiting: dict[int, Any] = {}
        turn = 0
        for index, result in self.unordered(task, items):
            waiting[index] = result
            while turn in waiting:
                result = waiting.pop(turn)
                turn += 1
                if isinstance(result, BaseException):
                    raise result
                yield result


def _import_all(modules: Sequence[str]) -> None:
    for name in modules:
        importlib.import_module(name)


class ProgressBar:
    """`[####      ] 3/16   1.2 s` on stderr, rewritten in place; `note` clears it for a line of the log
    (the next `advance` draws it again)."""

    WIDTH = 30

    def __init__(self, total: int, enabled: bool = True, stream=None):
        self.total, self.enabled, self.done = total, enabled and total > 0, 0
        self.stream = stream or sys.stderr
        self.start = wallclock.perf_counter()
        self.shown = False

    def advance(self, count: int = 1) -> None:
        self.done += count
        self._draw()

    def note(self, text: str, log: Callable[[str], None] = print) -> None:
        if self.shown:
            print("\r" + " " * (self.WIDTH + 24) + "\r", end="", file=self.stream, flush=True)
            self.shown = False
        log(text)

    def finish(self) -> float:
        """Ends the bar's line; the seconds since it started."""
        if self.shown:
            print(file=self.stream)
            self.shown = False
        return wallclock.perf_counter() - self.start

    def _draw(self) -> None:
        if not self.enabled:
            return
        bar = "#" * int(self.WIDTH * self.done / self.total)
        print(f"\r[{bar:<{self.WIDTH}}] {self.done}/{self.total} {wallclock.perf_counter() - self.start:6.1f} s",
              end="", file=self.stream, flush=True)
        self.shown = True
