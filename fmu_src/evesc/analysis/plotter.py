"""A run's plots drawn by a helper process, which imports matplotlib while the run goes on.

Importing matplotlib and drawing the three run plots take longer together than the sine with dwell's whole
co-simulation. `evesc run` starts this process before the run (the import then
happens on the other core), hands it the results when the run is done, and writes the CSV and the
criteria while it draws, on both cores (one plot in a forked child). The plots are run_plots' own, so they
are the same as drawn in the process itself. A helper that fails or is killed costs only the plots: `failure`
says what happened, and none of them (whole or half-written) is left, from this run or an earlier one.

    python -m evesc.analysis.plotter OUT_DIR   # stdin: the name of a pickle of (title, {label: (columns, data, mode)})
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

ABORT_WAIT_S = 10   # how long abort() waits for a stopped helper before it kills it


class PlotProcess:
    """The helper: start() before the run, draw(runs) after it, wait() before the report lists the plots."""

    def __init__(self, out_dir: Path):
        self.out_dir = Path(out_dir)
        # A process group of its own: the children it forks to draw are found and stopped through it if the
        # helper itself dies (they would go on drawing, or leave a half-written plot).
        self.proc = subprocess.Popen([sys.executable, "-m", __name__, str(self.out_dir)],
                                     stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     **({"process_group": 0} if hasattr(os, "killpg") else {}))
        self.handed_over: str | None = None   # the file of the results, until the helper has read it
        self.failure: str | None = None   # why there are no plots, once wait() found the helper failed
        self.missing: list[str] = []      # then the plots' names

    def draw(self, runs, title: str = "") -> None:
        """Hand over the runs ({label: Result}); the helper draws while the caller goes on.

        Through a temporary file whose name goes down the pipe: the pickle of a run is megabytes, and a pipe
        that takes 64 kB would hold the caller until the helper is done importing matplotlib."""
        payload = (title, {label: (r.columns, r.data, r.mode) for label, r in runs.items()})
        try:
            fd, self.handed_over = tempfile.mkstemp(prefix="evesc-plots-", suffix=".pickle")
            with os.fdopen(fd, "wb") as handle:
                pickle.dump(payload, handle, protocol=pickle.HIGHEST_PROTOCOL)
        except OSError as exc:   # a full or unwritable TMPDIR costs the plots, not the run's other results
            self.abort()
            self.missing = self._remove_plots()
            self.failure = (f"the results could not be handed to the plot process through "
                            f"{tempfile.gettempdir()} ({exc.strerror or exc}; TMPDIR names another folder)")
            return
        try:
            self.proc.stdin.write(os.fsencode(self.handed_over) + b"\n")
            self.proc.stdin.close()
        except BrokenPipeError:
            pass   # the helper failed already: wait() says why

    def wait(self) -> None:
        """Until the helper is done. If it failed (an error, a signal), `failure` says so in one line, its
        children are stopped and the run's plots removed, with any half-written one."""
        from ..cosim.observers import helper_failure
        if self.failure is not None:   # draw() could not hand the results over; the helper is stopped
            return
        error = self.proc.stderr.read().decode("utf-8", "replace").strip()
        self.proc.stderr.close()
        self._remove_handed_over()
        code = self.proc.wait()
        if code != 0:
            self._stop_children()
            self.missing = self._remove_plots()
            self.failure = helper_failure(code, error, "the plot process")

    def _stop_children(self) -> None:
        """The children the helper forked, if it died before them: SIGTERM (each removes the plot it was
        writing), then SIGKILL to any still there after ABORT_WAIT_S; never longer than twice that (an
        orphan's parent, which reaps it, may be slow)."""
        import time
        if not hasattr(os, "killpg"):
            return
        start = time.monotonic()
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):   # none left
                return
            while time.monotonic() - start < ABORT_WAIT_S * (1 if sig == signal.SIGTERM else 2):
                time.sleep(0.01)
                try:
                    os.killpg(self.proc.pid, 0)
                except (ProcessLookupError, PermissionError):
                    return

    def _remove_parts(self) -> None:
        from .report import RUN_PLOTS
        for name, _ in RUN_PLOTS:
            for path in self.out_dir.glob(f".{name}.*.part"):
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass

    def _remove_plots(self) -> list[str]:
        """The run's plots and their temporary files removed from the folder; their names."""
        from .report import RUN_PLOTS
        self._remove_parts()
        for name, _ in RUN_PLOTS:
            try:
                (self.out_dir / name).unlink()
            except FileNotFoundError:
                pass
        return [name for name, _ in RUN_PLOTS]

    def abort(self) -> None:
        """Stop the helper (it removes the plot it was writing, if any); idempotent.

        SIGTERM first, then the end of its input, for a helper that was waiting for its results and did not
        stop: a SIGTERM whose handler runs inside a finaliser is reported there and lost. A stopped helper
        (SIGSTOP) is continued to take the SIGTERM, with its children. One that is still there after
        ABORT_WAIT_S is killed."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                if hasattr(os, "killpg"):
                    os.killpg(self.proc.pid, signal.SIGCONT)
                else:
                    self.proc.send_signal(signal.SIGCONT)
            except (ProcessLookupError, PermissionError, AttributeError):
                pass
        for stream in (self.proc.stdin, self.proc.stderr):
            try:
                stream.close()
            except (OSError, ValueError):
                pass
        try:
            self.proc.wait(timeout=ABORT_WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.returncode != 0:   # killed, or failed: its children and their part plots too
            self._stop_children()
            self._remove_parts()
        self._remove_handed_over()

    def _remove_handed_over(self) -> None:
        """The results' file, if the helper did not get as far as removing it."""
        if self.handed_over is not None:
            try:
                os.unlink(self.handed_over)
            except FileNotFoundError:
                pass
            self.handed_over = None


def _stop(signum, frame):
    raise SystemExit(128 + signum)   # unwinds through `replacing`, which removes its temporary file


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent decides: a terminal's Ctrl-C reaches both
    signal.signal(signal.SIGTERM, _stop)
    out_dir = Path(argv[0])
    from ..cosim.results import Result
    from . import plots  # matplotlib, imported while the run goes on
    handed_over = os.fsdecode(sys.stdin.buffer.readline().rstrip(b"\n"))
    with open(handed_over, "rb") as handle:
        title, payload = pickle.load(handle)
    os.unlink(handed_over)
    runs = {label: Result(columns=tuple(columns), data=data, mode=mode, wall_time_s=0.0)
            for label, (columns, data, mode) in payload.items()}
    draw_in_parallel(plots.run_plot_jobs(runs, out_dir, title=title))
    return 0


def draw_in_parallel(jobs) -> None:
    """The plot jobs at once: the first here, each other one in a child forked from this process (matplotlib
    already imported). Once the run is done both cores are free, and one plot after another would leave one
    of them idle. In order here where there is no fork; a failed child fails the helper."""
    if not hasattr(os, "fork") or len(jobs) < 2:
        for job in jobs:
            job()
        return
    children = []
    try:
        for job in jobs[1:]:
            child = os.fork()
            if child == 0:
                _child(job)
            children.append(child)
        jobs[0]()
        failed = [status for status in (os.waitpid(child, 0)[1] for child in children) if status != 0]
    except BaseException:   # stopped (SIGTERM: _stop) or failed: so are the children, removing their part plots
        for child in children:
            try:
                os.kill(child, signal.SIGTERM)
                os.waitpid(child, 0)
            except ChildProcessError:   # already waited for
                pass
        raise
    if failed:
        raise RuntimeError(f"a plot drawn in a child process failed (wait status {failed[0]})")


def _child(job) -> None:
    """A forked child: its one plot, then out without the parent's exit handlers."""
    code = 1
    try:
        job()
        code = 0
    except BaseException:
        traceback.print_exc()
    finally:
        sys.stderr.flush()
        os._exit(code)


if __name__ == "__main__":
    try:
        code = main(sys.argv[1:])
    except SystemExit as stopped:   # _stop, at a SIGTERM
        code = stopped.code if isinstance(stopped.code, int) else 1
    except BaseException:
        traceback.print_exc()
        code = 1
    # Out without the interpreter's teardown of matplotlib and numpy (0.05-0.1 s, which `evesc run` waits
    # for): the plots are written and closed, and nothing else is left to do.
    sys.stderr.flush()
    os._exit(code)
