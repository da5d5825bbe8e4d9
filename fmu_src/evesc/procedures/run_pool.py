"""Where the runs of a sweep or of the FMVSS 126 procedure run: in this process, or on Dask workers.

One local worker runs in this process: no cluster to start or stop, the fastest way for one core (a run
that crashes the interpreter then ends the command, as `evesc run` would). More local workers are a
LocalCluster whose worker processes are forked from this one once it has imported what a run needs
(numpy, scipy, fmpy, evesc): a worker is ready in a tenth of a second instead of importing it all again on
a core the runs need. Before the first task each worker finds the FMUs extracted (component.unzipped: in the
user cache) and makes its temporary files in the pool's scratch folder, which is removed when the pool
closes. With `scheduler` the workers of an existing cluster import and extract on their first task.

Runs go as batches of a few items per task, larger first and single ones last, so the scheduler's cost
is paid per batch and no worker waits long for another at the end.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time as wallclock
from typing import Any, Callable, Iterator, Sequence

from ..cosim.scenario import ScenarioError

SCHEDULER_TIMEOUT_S = 5
BATCHES_PER_WORKER = 4     # of what is left: batches shrink as the grid ends
MAX_BATCH = 8              # items per task at most: a killed worker loses no more than this
RETRIES = 2                # a batch whose worker died runs again elsewhere, this many times


class WorkerLost(Exception):
    """An item's worker died more often than the retries allow."""


def warm_imports(mode: str) -> None:
    """The modules a run imports, imported here so that forked workers start with them."""
    from .. import api  # noqa: F401
    from ..analysis import criteria  # noqa: F401
    if mode == "cosim":
        from ..cosim import fixed_loop, master  # noqa: F401
        fixed_loop.available()   # compiled (once per source) and loaded before the workers fork
        # What the slaves import when an FMU is instantiated (0.02 s of a worker's first run).
        from ..fmi import model_description, model_steps, slave  # noqa: F401
    else:
        from ..cosim import monolithic  # noqa: F401


def extract_fmus(fmu_dir: str | None) -> None:
    """Each FMU unzipped once in this process (component.unzipped keeps it); missing ones are left to the
    run, which says what is missing."""
    from ..cosim.component import unzipped
    from ..fmi.build import fmu_paths
    for path in fmu_paths(fmu_dir).values():
        if path.exists():
            unzipped(path)


def _in_scratch(scratch: str | None) -> None:
    """On a local worker: its temp folders (a run's; an FMU's where the user cache cannot be written) go inside
    the pool's scratch folder, which the pool removes at the end, also when the worker was killed and could not
    remove its own."""
    if scratch and os.path.isdir(scratch):
        tempfile.tempdir = scratch


def _warm_worker(scratch: str | None, fmu_dir: str | None, mode: str) -> None:
    """On each local worker before the first task: the scratch folder, Ctrl-C left to the client (which
    closes the cluster), the FMUs extracted. A worker that replaces a dead one gets the scratch folder from
    its first batch and extracts the FMUs at its first run."""
    _in_scratch(scratch)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:   # not the worker's main thread
        pass
    if mode == "cosim":
        extract_fmus(fmu_dir)


def _run_batch(task: Callable[[Any], Any], items: Sequence[Any], scratch: str | None) -> list[tuple[bool, Any]]:
    """On a worker: (True, task(item)) or (False, its exception) per item; one failing item loses no other."""
    _in_scratch(scratch)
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
    `pool.ordered(task, items)`. `task(item)` must be picklable (a module-level function or a partial)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, fmu_dir: str | None = None,
                 mode: str = "cosim"):
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.fmu_dir = None if fmu_dir is None else str(fmu_dir)
        self.mode = mode
        self.in_process = scheduler is None and self.workers == 1
        self.client = self.cluster = self.scratch = None
        self._config = None
        self.startup_s = 0.0

    def __enter__(self) -> RunPool:
        started = wallclock.perf_counter()
        try:
            if self.in_process:
                warm_imports(self.mode)
            elif self.scheduler:
                self._connect()
            else:
                self._start_local()
        except BaseException:
            self.close()
            raise
        self.startup_s = wallclock.perf_counter() - started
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

    def _start_local(self) -> None:
        import dask
        from dask.distributed import Client, LocalCluster
        warm_imports(self.mode)   # before the fork: the workers inherit them
        self.scratch = tempfile.mkdtemp(prefix="evesc-runs-")
        # Kept for the pool's life: a worker that replaces a dead one is forked too.
        self._config = dask.config.set({"distributed.worker.multiprocessing-method": "fork"})
        self._config.__enter__()
        self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                    dashboard_address=None)
        self.client = Client(self.cluster)
        self.client.run(_warm_worker, self.scratch, self.fmu_dir, self.mode)

    def close(self) -> None:
        try:
            if self.client is not None:
                self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        finally:
            self.client = self.cluster = None
            if self._config is not None:
                self._config.__exit__(None, None, None)
                self._config = None
            if self.scratch is not None:
                shutil.rmtree(self.scratch, ignore_errors=True)
                self.scratch = None

    def unordered(self, task: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """(index, task(items[index])) as they finish; an exception (the task's, or WorkerLost) in place of
        the result of its item."""
        if self.in_process:
            for index, item in enumerate(items):
                try:
                    yield index, task(item)
                except Exception as exc:
                    yield index, exc
            return
        from dask.distributed import as_completed
        futures, start = {}, 0
        for size in batch_sizes(len(items), self.workers):
            indices = range(start, start + size)
            future = self.client.submit(_run_batch, task, [items[i] for i in indices], self.scratch,
                                        pure=False, retries=RETRIES)
            futures[future] = indices
            start += size
        try:
            for future in as_completed(futures):
                indices = futures[future]
                try:
                    results = [value for _, value in future.result()]
                except Exception as exc:  # the worker died more often than the retries allow
                    lost = WorkerLost(f"worker lost: {type(exc).__name__}: {exc}")
                    results = [lost] * len(indices)
                yield from zip(indices, results)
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


@contextlib.contextmanager
def importing_meanwhile(modules: Sequence[str], when: bool = True):
    """`modules` imported in a thread during the block: matplotlib for the plots at the end (0.3-0.5 s)
    loads while other processes run, instead of after them. Joined on leaving (no import cut short at
    exit)."""
    thread = None
    if when:
        thread = threading.Thread(target=_import_all, args=(modules,), name="evesc-imports", daemon=True)
        thread.start()
    try:
        yield
    finally:
        if thread is not None:
            thread.join()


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
