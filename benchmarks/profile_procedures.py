"""Where the time of `evesc sweep` (16 points) and `evesc fmvss126` goes (benchmarks/NOTES.md): a timeline of
each command run in this process, and the interpreter's exit after each run as a program.

    .venv/bin/python benchmarks/profile_procedures.py [--workers 2] [--plots-in-turn]

1. Timeline (seconds from the command's start): the pool entered (with two or more workers they are forked
   then), the workers ready, the first result (for an older tree whose pool has a head start: how many
   items the head start took while the cluster started), FMVSS 126's reference angle, the runs' end, and the
   plots (the sweep's map; FMVSS 126's four, drawn at once, or one after another with --plots-in-turn).
2. The exit: each command run as the program in a subprocess, from its return to the process's end (the
   interpreter's teardown), three times.
With PYTHONPATH pointing at another tree's fmu_src, that tree's code is what runs. Printed figures; nothing is
asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["sweep", "scenarios/sine_with_dwell.toml", "--grid", "road.mu=0.5,0.7,0.9,1.0",
         "--grid", "driver.amplitude=2,2.5,3,3.5"]   # benchmarks/measure.py's `procedure`
COMMANDS = {"sweep": SWEEP, "fmvss126": ["fmvss126"]}


def timeline(command: list[str], workers: int, plots_in_turn: bool) -> list[tuple[float, str]]:
    """The command in this process with its steps stamped."""
    from evesc import cli
    from evesc.analysis import plotter
    from evesc.execution import run_pool
    from evesc.procedures import fmvss126, sweep
    marks: list[tuple[float, str]] = []
    start = time.perf_counter()

    def mark(text: str) -> None:
        marks.append((time.perf_counter() - start, text))

    def stamped(owner, name: str, before: str | None, after: str):
        original = getattr(owner, name, None)
        if original is None:   # an older tree without it
            return None

        def wrapper(*args, **kwargs):
            if before:
                mark(before)
            result = original(*args, **kwargs)
            mark(after)
            return result
        setattr(owner, name, wrapper)
        return original

    def first_result(original):
        def unordered(pool, task, items):
            # Older trees with a head start count the items it took while the cluster started.
            first, ahead = True, lambda: (f"; {pool.head_start_items} taken by the head start"
                                          if hasattr(pool, "head_start_items") else "")
            try:
                for pair in original(pool, task, items):
                    if first:
                        mark(f"first result{ahead()}")
                        first = False
                    yield pair
            finally:   # the caller may stop asking once it has every item (fmvss126 zips the plan with them)
                mark(f"the runs done ({len(items)} items{ahead()})")
        return unordered

    def in_turn(jobs) -> None:
        for job in jobs:
            job()

    original_draw = plotter.draw_in_parallel
    if plots_in_turn:
        plotter.draw_in_parallel = in_turn
    saved = [(run_pool.RunPool, "__enter__", stamped(run_pool.RunPool, "__enter__", None, "pool entered")),
             (run_pool.RunPool, "_ready", stamped(run_pool.RunPool, "_ready", None, "workers ready")),
             (fmvss126, "reference_angle", stamped(fmvss126, "reference_angle", None, "reference angle known")),
             (sweep, "robustness_map", stamped(sweep, "robustness_map", "map started", "map drawn")),
             (plotter, "draw_in_parallel", stamped(plotter, "draw_in_parallel", "plots started", "plots drawn"))]
    original_unordered = run_pool.RunPool.unordered
    run_pool.RunPool.unordered = first_result(original_unordered)
    try:
        with tempfile.TemporaryDirectory(prefix="evesc-bench-profile-") as out, \
                contextlib.redirect_stdout(io.StringIO()):   # the command's own log and report
            code = cli.main([*command, "--workers", str(workers), "--no-progress", "--out", out])
        mark(f"command returned {code}")
    finally:
        run_pool.RunPool.unordered = original_unordered
        for owner, name, original in saved:
            if original is not None:
                setattr(owner, name, original)
        plotter.draw_in_parallel = original_draw
    return marks


PROGRAM = ("import sys, time\nfrom evesc import cli\nsys.argv = ['evesc', *sys.argv[1:]]\ncode = cli.main()\n"
           "print('RETURNED', time.time(), file=sys.stderr)\nsys.exit(code)\n")


def exit_time(command: list[str], workers: int) -> float:
    """From the command's return to the end of its process, the command run as the program."""
    with tempfile.TemporaryDirectory(prefix="evesc-bench-profile-") as out:
        proc = subprocess.run([sys.executable, "-c", PROGRAM, *command, "--workers", str(workers), "--no-progress",
                               "--out", out], cwd=ROOT, capture_output=True, text=True, check=True)
        ended = time.time()
    return ended - float(re.search(r"RETURNED ([0-9.]+)", proc.stderr).group(1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plots-in-turn", action="store_true", help="FMVSS 126's plots one after another")
    ap.add_argument("--timeline", choices=sorted(COMMANDS), help=argparse.SUPPRESS)   # one, in this process
    args = ap.parse_args(argv)
    os.chdir(ROOT)
    if args.timeline:
        for at, text in timeline(COMMANDS[args.timeline], args.workers, args.plots_in_turn):
            print(f"  {at:7.3f} s  {text}")
        return 0
    for name in COMMANDS:   # each in a fresh process: nothing imported or started by the one before
        print(f"{name}, {args.workers} worker(s):", flush=True)
        subprocess.run([sys.executable, __file__, "--timeline", name, "--workers", str(args.workers),
                        *(["--plots-in-turn"] if args.plots_in_turn else [])], check=True)
    for name, command in COMMANDS.items():
        exits = [exit_time(command, args.workers) for _ in range(3)]
        print(f"{name}, {args.workers} worker(s), as the program: the exit after the command "
              f"{min(exits):.3f}-{max(exits):.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
