"""Stress check, outside the suite: `evesc run` interrupted while its CSV helper is stopped.

    .venv/bin/python benchmarks/stress_stopped_csv_helper.py [--runs 200] [--duration 6]

Each run is a co-simulation of the sine with dwell (`--duration` s of it, no plots) through the `evesc`
program beside this Python, in a session of its own. Once its CSV helper (`python -m evesc.support.csv_rows`)
is there, the helper is stopped by SIGSTOP at a random instant of its life (uniform over the time a whole
run's helper lives here, timed first), as a stalled filesystem would hold it; then, at a random instant up
to 0.3 s later, the run's process group gets SIGINT (a terminal's Ctrl-C). Every run must end within 60 s
with exit 130 and "evesc: interrupted", leave nothing in its --out but the folder's lock, nothing in its
TMPDIR, no process of its group, and its helper gone (killed and reaped, not left stopped). A helper that
had already exited when the SIGSTOP came does not count (the run finished first); the script runs until
`--runs` counted runs, or twice as many attempts.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EVESC = str(Path(sys.executable).parent / "evesc")
HELPER = b"evesc.support.csv_rows"


def _default_sigint() -> None:
    # A process started in the background by a shell without job control inherits SIGINT ignored.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(work: Path, i: int, fmu_dir: str, duration: float) -> subprocess.Popen:
    temp = work / f"tmp{i}"
    temp.mkdir()
    return subprocess.Popen([EVESC, "run", "scenarios/sine_with_dwell.toml", "--no-plots", "--set",
                             f"duration={duration}", "--fmu-dir", fmu_dir, "--out", str(work / f"out{i}")],
                            cwd=ROOT, env={**os.environ, "TMPDIR": str(temp)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=_default_sigint)


def find_helper(proc: subprocess.Popen) -> int | None:
    """The pid of the run's CSV helper once it is there; None if the run ended first."""
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        except OSError:
            children = []
        for child in children:
            try:
                if HELPER in Path(f"/proc/{child}/cmdline").read_bytes():
                    return int(child)
            except OSError:
                pass
        time.sleep(0.0005)
    return None


def state(pid: int) -> str | None:
    """The process's state letter (T: stopped, Z: exited, not reaped), None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=6.0, help="s of the sine with dwell per run")
    args = parser.parse_args()
    from evesc.fmi.build import build_fmus
    with tempfile.TemporaryDirectory(prefix="evesc-stress-csv-") as folder:
        work = Path(folder)
        fmu_dir = str(work / "fmus")
        build_fmus(fmu_dir)
        proc = start(work, -1, fmu_dir, args.duration)   # how long a whole run's helper lives here
        helper = find_helper(proc)
        born = time.perf_counter()
        proc.communicate(timeout=300)
        life = time.perf_counter() - born
        if helper is None or proc.returncode != 0:
            print(f"the timing run failed (exit {proc.returncode})")
            return 1
        print(f"a whole run's CSV helper lives {life:.3f} s", flush=True)
        problems, counted, missed, attempts, codes = [], 0, 0, 0, {}
        started = time.perf_counter()
        while counted < args.runs and attempts < 2 * args.runs:
            i, attempts = attempts, attempts + 1
            proc = start(work, i, fmu_dir, args.duration)
            helper = find_helper(proc)
            if helper is None:
                problems.append(f"run {i}: ended before its CSV helper was seen (exit {proc.wait()})")
                continue
            stop_at, signal_after = random.uniform(0, life), random.uniform(0, 0.3)
            time.sleep(stop_at)
            try:
                os.kill(helper, signal.SIGSTOP)
            except ProcessLookupError:
                pass
            while state(helper) not in ("T", "Z", None):   # the stop takes effect at its next scheduling
                time.sleep(0.0005)
            if state(helper) != "T":   # it had exited: the run finishes on its own
                missed += 1
                try:
                    proc.communicate(timeout=60)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    problems.append(f"run {i}: its helper had exited, but the run did not end")
                continue
            time.sleep(signal_after)
            os.killpg(proc.pid, signal.SIGINT)
            what = f"run {i} (helper stopped at {stop_at:.3f} s, SIGINT {signal_after:.3f} s later)"
            try:
                _, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                _, err = proc.communicate()
                err = "(still running 60 s after the SIGINT) " + err
            counted += 1
            codes[proc.returncode] = codes.get(proc.returncode, 0) + 1
            if proc.returncode != 130 or err.strip().splitlines()[-1:] != ["evesc: interrupted"]:
                problems.append(f"{what}: exit {proc.returncode}: {err.strip()[-2000:]}")
            out = work / f"out{i}"
            left = sorted(p.name for p in out.iterdir() if p.name != ".evesc.lock") if out.exists() else []
            left += sorted(f"TMPDIR/{p.name}" for p in (work / f"tmp{i}").iterdir())
            if left:
                problems.append(f"{what}: left {left}")
            if state(helper) is not None:
                problems.append(f"{what}: its helper is still there (state {state(helper)})")
                os.kill(helper, signal.SIGKILL)
            if group_alive(proc.pid):
                problems.append(f"{what}: a process of its group is left")
                os.killpg(proc.pid, signal.SIGKILL)
            for problem in problems[-3:]:
                if problem.startswith(f"run {i} "):
                    print(problem, flush=True)
        elapsed = time.perf_counter() - started
        print(f"interrupted runs with the CSV helper stopped: {counted} ({attempts} started, {missed} finished "
              f"before the stop) in {elapsed:.0f} s; exit codes {dict(sorted(codes.items()))}; "
              f"problems: {len(problems)}", flush=True)
        return 1 if problems or counted < args.runs else 0


if __name__ == "__main__":
    sys.exit(main())
