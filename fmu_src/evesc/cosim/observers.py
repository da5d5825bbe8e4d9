"""The recorder, and the observers of a co-simulation: called at every communication point, after the FMUs
have exchanged their values there (libcosim's observer: the stepping does not know what watches it).

``observe(k, t)``: point k at time t. The real-time pacer holds the step that ended at point k to the wall
clock; the CSV stream sends the recorder's new rows on. The rows themselves are an operation of the step
plan (plan.py: RECORD), which calls ``Recorder.record`` (or, in C, makes the rows for ``add_rows``).
"""

from __future__ import annotations

import collections
import os
import signal
import struct
import threading
import time as wallclock
from pathlib import Path

import numpy as np

from ..fmi.signals import COLUMNS
from .results import Result

_TIME = struct.Struct("d")
_SPIN_WINDOW = 0.0003  # s: the real-time pacer busy-waits the last part of each step


class Recorder:
    """Rows of (time, the outputs of every FMU in the system's order), the columns of the monolithic run.

    A row is kept as the raw bytes of the exchange buffers (one copy, no float objects, nothing for the
    garbage collector to traverse) and decoded once, at the end. Executors that make rows themselves (the C
    executor, the adaptive step's accepted half steps) hand them over with add_rows.
    """

    def __init__(self, output_buffers, columns: tuple[str, ...] = COLUMNS):
        self.buffers = list(output_buffers)   # in the order of the columns
        self.columns = tuple(columns)
        self.width = 1 + sum(len(b) for b in self.buffers)
        self.rows: list[bytes] = []

    def snapshot(self, t: float) -> bytes:
        return b"".join((_TIME.pack(t), *self.buffers))

    def record(self, t: float) -> None:
        """The row of the point at t (the plan's RECORD)."""
        self.rows.append(self.snapshot(t))

    def add_rows(self, rows) -> None:
        """Rows made elsewhere, each the bytes of one row (snapshot's layout)."""
        self.rows.extend(rows)

    def __len__(self) -> int:
        return len(self.rows)

    def on_grid(self, start: int, every: int) -> bytes:
        """The rows from `start` on whose index is a multiple of `every`, joined (an output interval)."""
        return b"".join(self.rows[start + (-start % every)::every])

    def result(self, wall_time_s: float, extra: dict, missing: dict[str, str] | None = None) -> Result:
        data = np.frombuffer(bytearray(b"".join(self.rows)), dtype=float).reshape(len(self.rows), self.width)
        return Result(columns=self.columns, data=data, mode="cosim", wall_time_s=wall_time_s, extra=extra,
                      missing=dict(missing or {}))


class RealtimePacer:
    """Holds every communication step to the wall clock, as a hardware-in-the-loop bench needs.

    Step k ends at start + k * H / factor; a step whose computation ends after that instant is an overrun
    (the pacer then does not sleep, and later steps try to catch up to the same schedule).
    """

    def __init__(self, wall_step: float, factor: float):
        if not factor > 0:
            raise ValueError(f"realtime factor must be positive, got {factor}")
        self.wall_step, self.factor = wall_step, factor
        self.start = self.last = wallclock.perf_counter()
        self.step_times: list[float] = []
        self.overruns = 0
        self.max_lateness = 0.0

    def observe(self, k: int, t: float) -> None:
        if k:
            self.wait(k)

    def wait(self, k: int) -> None:
        now = wallclock.perf_counter()
        self.step_times.append(now - self.last)
        deadline = self.start + k * self.wall_step
        delay = deadline - now
        if delay > 0:
            # The OS sleeps coarsely: sleep most of the way, then spin to the deadline.
            if delay > _SPIN_WINDOW:
                wallclock.sleep(delay - _SPIN_WINDOW)
            while wallclock.perf_counter() < deadline:
                pass
        else:
            self.overruns += 1
            self.max_lateness = max(self.max_lateness, -delay)
        self.last = wallclock.perf_counter()

    def report(self) -> dict:
        times = np.asarray(self.step_times)
        elapsed = self.last - self.start
        return {"factor": self.factor, "wall_time_s": elapsed,
                "simulated_s": len(times) * self.wall_step * self.factor,
                "overruns": self.overruns, "max_lateness_s": self.max_lateness,
                "step_time_s": {"mean": float(times.mean()), "p50": float(np.percentile(times, 50)),
                                "p95": float(np.percentile(times, 95)), "p99": float(np.percentile(times, 99)),
                                "max": float(times.max())} if len(times) else {}}


class CsvStream:
    """Observer: timeseries.csv written while the co-simulation runs, by a helper process on another core.

    Formatting the sine with dwell's 6000 rows takes longer than its co-simulation at 1 ms; the recorder's
    raw rows go to the helper in blocks, which turns them into the same text as
    results.write_csv (support/csv_rows.py, every `every`-th row). A thread of this process writes the blocks
    into the helper's pipe, so that the run does not wait whenever the pipe is full (only once it is QUEUED
    blocks ahead). At finish this process formats the blocks still waiting itself, while the helper does the
    ones it has, and appends them after the helper's. The file is made as `replacing` makes files (a temporary
    file beside it, renamed at finish); abort() stops the helper and removes it.

    Nothing here waits on the helper without looking at `pending` (the master's record of a Ctrl-C or a
    SIGTERM, interrupts.deferred) every POLL_S: a helper that is stopped, or stuck on a stalled filesystem,
    stops draining its pipe, and the run must still end at the signal. A helper that dies (a signal, an
    error) does not cost the run: finish() leaves the file out and `failure` says what happened.
    """

    BLOCK = 256   # rows per write to the helper
    QUEUED = 64   # blocks (about 8 MB of the plant's rows) the run may be ahead of the helper
    POLL_S = 0.05   # a wait for the helper or the writer thread looks at `pending` this often
    ABORT_WAIT_S = 5.0   # abort() waits this long for the killed helper and the writer thread, then leaves

    def __init__(self, path: Path, recorder: Recorder, every: int = 1, pending=None):
        import subprocess
        import sys
        import tempfile

        from ..support.outputs import OutputError, check_target, file_mode
        self.path, self.recorder, self.every = Path(path), recorder, every
        self.pending = pending
        self.failure: str | None = None   # why the file is missing, once finish() found the helper failed
        check_target(self.path)
        try:
            fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        try:
            os.fchmod(fd, file_mode())
            os.write(fd, (",".join(recorder.columns) + "\n").encode())
            command = [sys.executable, "-P", "-m", "evesc.support.csv_rows", str(recorder.width)]
            self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=fd, stderr=subprocess.PIPE)
        except BaseException:
            os.close(fd)
            os.unlink(self.tmp)
            raise
        os.close(fd)
        self.sent = 0   # rows of the recorder handed on (or skipped by the output interval)
        # Blocks for the writer thread; `closed`: it takes no more (it ends once it has none); `stopped`: it
        # has ended (set under the condition's lock, so a run waiting for room cannot miss it).
        self.waiting: collections.deque[bytes] = collections.deque()
        self.closed = self.stopped = False
        self.changed = threading.Condition()
        self.writer = threading.Thread(target=self._write, name="evesc-csv", daemon=True)
        self.writer.start()

    def observe(self, k: int, t: float) -> None:
        if len(self.recorder) - self.sent >= self.BLOCK:
            self._send()

    def _send(self) -> None:
        block = self.recorder.on_grid(self.sent, self.every)
        self.sent = len(self.recorder)
        with self.changed:
            # A writer that stopped (the helper is gone) takes no more: finish() then says why.
            while not self.changed.wait_for(lambda: len(self.waiting) < self.QUEUED or self.stopped,
                                            timeout=self.POLL_S):
                self._check()
            self.waiting.append(block)
            self.changed.notify_all()

    def _write(self) -> None:
        """The writer thread: the waiting blocks, oldest first, into the helper's pipe, until closed and none
        is left (or the pipe broke: the helper is gone); then the pipe closed."""
        try:
            while True:
                with self.changed:
                    self.changed.wait_for(lambda: self.waiting or self.closed)
                    if not self.waiting:
                        return
                    block = self.waiting.popleft()
                    self.changed.notify_all()
                self.proc.stdin.write(block)
        except (OSError, ValueError):
            pass
        finally:
            with self.changed:
                self.stopped = True
                self.changed.notify_all()   # a run waiting for room sees the writer gone
            try:
                self.proc.stdin.close()
            except (OSError, ValueError):
                pass

    def _take_back(self) -> list[bytes]:
        """The blocks the writer has not taken (the last of the rows), and no more for it: it ends after the
        one it writes."""
        with self.changed:
            taken, self.closed = list(self.waiting), True
            self.waiting.clear()
            self.changed.notify_all()
        return taken

    def _check(self) -> None:
        """Unwind (interrupts.Interrupted) if a signal came while this process waits for the helper."""
        if self.pending is not None:
            self.pending.check()

    def _helper_stderr(self) -> bytes:
        """What the helper printed, once it has closed its end (at its exit); read as it comes, so that the
        wait looks at `pending` and returns as soon as the helper is done."""
        import select
        fd, chunks = self.proc.stderr.fileno(), []
        while True:
            self._check()
            if select.select([fd], [], [], self.POLL_S)[0]:
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    return b"".join(chunks)
                chunks.append(chunk)

    def finish(self) -> dict[str, str]:
        """The rest of the rows, then the file in place; {}. If the helper failed, no file: {its name: what
        happened} (also in `failure`), and the run's other results are still written."""
        from array import array
        from subprocess import TimeoutExpired

        from ..support.csv_rows import format_rows
        from ..support.outputs import check_target
        try:
            self._send()
            # The helper's share is what it has; this process formats the rest meanwhile.
            tail = "".join(format_rows(array("d", block).tolist(), self.recorder.width)
                           for block in self._take_back())
            while self.writer.is_alive():
                self._check()
                self.writer.join(self.POLL_S)
            error = self._helper_stderr().decode("utf-8", "replace").strip()
            while True:   # it closed its stderr: it is exiting
                self._check()
                try:
                    code = self.proc.wait(self.POLL_S)
                    break
                except TimeoutExpired:
                    pass
            if code != 0:
                self.failure = helper_failure(code, error, "the CSV writer process")
                self.abort()
                return {self.path.name: self.failure}
            with open(self.tmp, "a", encoding="utf-8", newline="") as handle:
                handle.write(tail)
            check_target(self.path)
            os.replace(self.tmp, self.path)
            return {}
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Stop the helper, reap it and remove the temporary file (idempotent). A helper the kernel cannot
        end at once (in a filesystem call that does not return) is waited for ABORT_WAIT_S, then left."""
        from subprocess import TimeoutExpired
        if self.proc.poll() is None:
            self.proc.kill()   # a stopped process ends by SIGKILL too
        try:
            self.proc.wait(self.ABORT_WAIT_S)
        except TimeoutExpired:
            pass
        self._take_back()   # the writer ends: after its write, which the killed helper's pipe refuses
        self.writer.join(self.ABORT_WAIT_S)
        for stream in (self.proc.stdin, self.proc.stderr):
            try:
                stream.close()
            except (OSError, ValueError):
                pass
        try:
            os.unlink(self.tmp)
        except FileNotFoundError:
            pass


def helper_failure(code: int, error: str, what: str) -> str:
    """Why a helper process ended without its output, in a few words: the signal that killed it (a negative
    exit code), else the last line it printed."""
    if code < 0:
        try:
            name = f"{signal.Signals(-code).name}, signal {-code}"
        except ValueError:
            name = f"signal {-code}"
        return f"{what} died ({name})"
    return f"{what} failed ({(error.splitlines() or [f'exit code {code}'])[-1]})"
