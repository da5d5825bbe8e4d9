"""Two trees of evesc against each other on the commands a user waits for, interleaved, so that a machine whose
speed wanders (benchmarks/machine_speed.py) treats both alike: `evesc sweep` over 16 points and `evesc fmvss126`
with one and two workers, and `evesc run` of the sine with dwell with and without plots and `evesc --help`.

    .venv/bin/python benchmarks/interleave.py OLD_TREE [NEW_TREE] [--rounds 4] [--only procedures|command_line]

Each tree is a checkout (a `git worktree add` of an older commit, say) whose FMUs are built
(`PYTHONPATH=TREE/fmu_src .venv/bin/evesc build`); its commands run with `PYTHONPATH=TREE/fmu_src` from inside it,
the order of trees and of worker counts alternating from round to round. Prints each figure's range and
median per tree, with the CPU time of the command and every process it waited for (user and system: on two cores
a command takes at least half of it), and, for the procedures, two workers against one per round. Nothing is
asserted.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["sweep", "scenarios/sine_with_dwell.toml", "--grid", "road.mu=0.5,0.7,0.9,1.0",
         "--grid", "driver.amplitude=2,2.5,3,3.5"]   # benchmarks/measure.py's `procedure`
PROCEDURES = {"sweep": SWEEP, "fmvss126": ["fmvss126"]}
COMMAND_LINE = {"run --no-plots": ["run", "scenarios/sine_with_dwell.toml", "--no-plots"],
                "run with plots": ["run", "scenarios/sine_with_dwell.toml"], "--help": ["--help"]}


def timed(tree: Path, args: list[str]) -> tuple[float, float]:
    """Wall and CPU time of one `evesc` command of `tree`, an output folder of its own."""
    evesc = Path(sys.executable).with_name("evesc")
    env = {**os.environ, "PYTHONPATH": str(tree / "fmu_src")}
    with tempfile.TemporaryDirectory(prefix="evesc-interleave-") as out:
        writes = args[0] != "--help"
        before, start = _children_cpu(), time.perf_counter()
        subprocess.run([str(evesc), *args, *(["--out", out] if writes else [])], cwd=tree, env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - start, _children_cpu() - before


def _children_cpu() -> float:
    """User and system seconds of the waited-for children so far (a command's own children, its workers and
    helpers, count once the command has waited for them)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path, nargs="?", default=ROOT)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--only", choices=("procedures", "command_line"))
    args = ap.parse_args(argv)
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    walls: dict[tuple[str, str], list[float]] = {}
    cpus: dict[tuple[str, str], list[float]] = {}

    def record(label: str, name: str, measured: tuple[float, float]) -> None:
        walls.setdefault((label, name), []).append(measured[0])
        cpus.setdefault((label, name), []).append(measured[1])

    for turn in range(args.rounds):
        order = list(trees) if turn % 2 == 0 else list(reversed(trees))
        for name in order:
            if args.only != "command_line":
                for procedure, command in PROCEDURES.items():
                    for workers in ((1, 2) if turn % 2 == 0 else (2, 1)):
                        record(f"{procedure}, {workers} worker(s)", name,
                               timed(trees[name], [*command, "--workers", str(workers), "--no-progress"]))
            if args.only != "procedures":
                for label, command in COMMAND_LINE.items():
                    record(label, name, timed(trees[name], command))
        print(f"round {turn + 1} of {args.rounds} done", file=sys.stderr, flush=True)
    for (label, name), values in sorted(walls.items()):
        print(f"{label:28s} {name}: {min(values):7.3f}-{max(values):7.3f} s, median {statistics.median(values):7.3f}; "
              f"CPU median {statistics.median(cpus[(label, name)]):7.3f} s")
    for procedure in (PROCEDURES if args.only != "command_line" else ()):
        for name in trees:
            one = walls[(f"{procedure}, 1 worker(s)", name)]
            two = walls[(f"{procedure}, 2 worker(s)", name)]
            per_round = ", ".join(f"{a / b:.2f}" for a, b in zip(one, two))
            print(f"{procedure} {name}: two workers against one, fastest of each {min(one) / min(two):.2f}, "
                  f"medians {statistics.median(one) / statistics.median(two):.2f}, per round {per_round}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
