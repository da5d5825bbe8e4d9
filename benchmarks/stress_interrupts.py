"""The stress check of interrupts, outside the suite: interrupted co-simulation runs and the heap-corruption recipe.

    .venv/bin/python benchmarks/stress_interrupts.py [--runs 200] [--loops 200] [--load 2] [--duration 10]

1. `--runs` co-simulation runs (the `evesc` program beside this Python, sine with dwell, `--duration` s of
   it), each sent SIGINT at a random instant between 0.2 s after its start and 1.1 times as long as a whole
   run takes here (one is timed first): each must end with exit 0 (finished first) or 130, never by a
   signal, and leave nothing in its own TMPDIR and no .part file in its --out.
2. `--loops` fresh interpreters (PYTHONMALLOC=debug) that build the FMUs, send a NaN input to EvVehicle
   (fmi2Discard), terminate and free it, then run 50 instantiate / 10 doSteps / terminate / free cycles
   through fmpy's FMU2Slave, gc.collect() between calls: each must exit 0.
3. `--sweeps` two-worker sweeps (16 points of the 6 s sine with dwell, `evesc sweep --workers 2`), each sent a
   signal at a random instant of its run, in turn: SIGINT to its whole process group (a terminal's Ctrl-C),
   SIGTERM to the group, SIGINT and SIGTERM to the command alone: each must end with exit 0, 130 or 143, leave
   no process of its group, nothing in its TMPDIR, and a runs.csv that reads whole (the rows done).
`--load N` keeps N busy-looping processes (nice 19) running meanwhile: the runs under full CPU load.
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
RECIPE = r"""
import gc, math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from evesc.fmi.build import build_fmus
path = str(build_fmus(sys.argv[1])["EvVehicle"])
md, unzipdir = read_model_description(path), extract(path)
def instance(name):
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    f.instantiate(); gc.collect()
    f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode(); gc.collect()
    return f
car = instance("car")
car.setReal([v.valueReference for v in md.modelVariables if v.name == "delta"], [math.nan])
try:
    car.doStep(0.0, 0.001)
    sys.exit("the NaN input was accepted")
except FMICallException:
    pass
gc.collect(); car.terminate(); gc.collect(); car.freeInstance(); gc.collect()
for i in range(50):
    f = instance(f"c{i}")
    for k in range(10):
        f.doStep(k * 0.001, 0.001); gc.collect()
    f.terminate(); gc.collect(); f.freeInstance(); gc.collect()
"""


def burn() -> None:
    os.nice(19)
    while True:
        pass


def interrupted_runs(n: int, fmu_dir: str, work: Path, duration: float) -> list[str]:
    problems, codes, reported = [], {}, 0

    def start(i: int) -> subprocess.Popen:
        temp = work / f"tmp{i}"
        temp.mkdir()
        return subprocess.Popen([str(Path(sys.executable).parent / "evesc"), "run", "scenarios/sine_with_dwell.toml",
                                 "--set", f"duration={duration}", "--fmu-dir", fmu_dir, "--out", str(work / f"out{i}")],
                                cwd=ROOT, env={**os.environ, "TMPDIR": str(temp), "PYTHONFAULTHANDLER": "1"},
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_default_sigint)
    started = time.perf_counter()
    start(-1).communicate(timeout=300)   # how long a whole run takes here: the instants lie within it
    whole = time.perf_counter() - started
    print(f"a whole run: {whole:.2f} s", flush=True)
    for i in range(n):
        temp = work / f"tmp{i}"
        proc = start(i)
        delay = random.uniform(0.2, max(0.3, 1.1 * whole))
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
        codes[proc.returncode] = codes.get(proc.returncode, 0) + 1
        # Nothing in its TMPDIR, and no temporary file of the helpers that write the CSV and draw the plots.
        left = sorted(p.name for p in temp.iterdir()) + sorted(p.name for p in (work / f"out{i}").glob(".*.part"))
        if proc.returncode not in (0, 130):
            problems.append(f"run {i} (SIGINT at {delay:.3f} s): exit {proc.returncode}: {err.strip()[-3000:]}")
        if left:
            problems.append(f"run {i}: left {left}")
        while len(problems) > reported:   # as they happen, not only at the end
            print(problems[reported], flush=True)
            reported += 1
    print(f"interrupted runs: {n}, exit codes {dict(sorted(codes.items()))}", flush=True)
    if n and not codes.get(130):
        problems.append("no run was interrupted: is SIGINT ignored here?")
    return problems


SWEEP_SIGNALS = (("group", signal.SIGINT), ("group", signal.SIGTERM), ("command", signal.SIGINT),
                 ("command", signal.SIGTERM))


def interrupted_sweeps(n: int, fmu_dir: str, work: Path) -> list[str]:
    import csv
    problems, codes = [], {}

    def start(i: int) -> subprocess.Popen:
        temp = work / f"sweep-tmp{i}"
        temp.mkdir()
        return subprocess.Popen([str(Path(sys.executable).parent / "evesc"), "sweep", "scenarios/sine_with_dwell.toml",
                                 "--grid", "road.mu=0.5,0.7,0.9,1.0", "--grid", "driver.amplitude=2,2.5,3,3.5",
                                 "--workers", "2", "--no-progress", "--fmu-dir", fmu_dir,
                                 "--out", str(work / f"sweep{i}")],
                                cwd=ROOT, env={**os.environ, "TMPDIR": str(temp), "PYTHONFAULTHANDLER": "1"},
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                start_new_session=True, preexec_fn=_default_sigint)
    started = time.perf_counter()
    start(-1).communicate(timeout=300)
    whole = time.perf_counter() - started
    print(f"a whole sweep: {whole:.2f} s", flush=True)
    for i in range(n):
        where, sig = SWEEP_SIGNALS[i % len(SWEEP_SIGNALS)]
        proc = start(i)
        delay = random.uniform(0.05, 1.1 * whole)
        time.sleep(delay)
        try:
            (os.killpg if where == "group" else os.kill)(proc.pid, sig)
        except ProcessLookupError:   # it had finished
            pass
        what = f"sweep {i} ({signal.Signals(sig).name} to the {where} at {delay:.3f} s)"
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
            problems.append(f"{what}: still running after 120 s: {err.strip()[-3000:]}")
            continue
        codes[proc.returncode] = codes.get(proc.returncode, 0) + 1
        if proc.returncode not in (0, 130, 143):
            problems.append(f"{what}: exit {proc.returncode}: {err.strip()[-3000:]}")
        time.sleep(0.3)
        try:
            os.killpg(proc.pid, 0)
            problems.append(f"{what}: a process of its group is left")
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        left = sorted(p.name for p in (work / f"sweep-tmp{i}").iterdir())
        if left:
            problems.append(f"{what}: left {left} in its TMPDIR")
        runs = work / f"sweep{i}" / "runs.csv"
        if runs.exists():
            with open(runs, newline="") as handle:
                rows = list(csv.DictReader(handle))
            if any(None in row or None in row.values() for row in rows):
                problems.append(f"{what}: runs.csv has a row cut short")
    for problem in problems:
        print(problem, flush=True)
    print(f"interrupted sweeps: {n}, exit codes {dict(sorted(codes.items()))}", flush=True)
    return problems


def _default_sigint() -> None:
    # A process started in the background by a shell without job control inherits SIGINT ignored, and a
    # Python started so keeps it ignored: the runs would never be interrupted.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def recipe_loops(n: int, work: Path) -> list[str]:
    problems, codes = [], {}
    for i in range(n):
        proc = subprocess.run([sys.executable, "-c", RECIPE, str(work / f"fmus{i}")], capture_output=True,
                              text=True, env={**os.environ, "PYTHONMALLOC": "debug"}, timeout=600)
        codes[proc.returncode] = codes.get(proc.returncode, 0) + 1
        if proc.returncode != 0:
            problems.append(f"loop {i}: exit {proc.returncode}: {proc.stderr.strip()[-1500:]}")
            print(problems[-1], flush=True)
    print(f"heap recipe loops: {n}, exit codes {dict(sorted(codes.items()))}", flush=True)
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--loops", type=int, default=200)
    parser.add_argument("--load", type=int, default=2)
    parser.add_argument("--duration", type=float, default=10.0, help="s of the sine with dwell per run")
    parser.add_argument("--sweeps", type=int, default=40)
    args = parser.parse_args()
    import multiprocessing
    burners = [multiprocessing.Process(target=burn, daemon=True) for _ in range(args.load)]
    for b in burners:
        b.start()
    try:
        with tempfile.TemporaryDirectory(prefix="evesc-stress-") as work:
            work = Path(work)
            from evesc.fmi.build import build_fmus
            fmu_dir = str(work / "fmus")
            build_fmus(fmu_dir)
            problems = (interrupted_runs(args.runs, fmu_dir, work, args.duration) + recipe_loops(args.loops, work)
                        + interrupted_sweeps(args.sweeps, fmu_dir, work))
    finally:
        for b in burners:
            b.terminate()
    print("no problem" if not problems else f"{len(problems)} problems (above)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
