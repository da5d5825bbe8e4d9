"""What running on local workers costs beside the runs themselves (execution/local_workers.py; the figures
of benchmarks/NOTES.md's section on local workers without a Dask cluster).

    .venv/bin/python benchmarks/pool_costs.py [--rounds 2]

1. The pool's own cost per item: a task that does nothing (abs) over 200 and 2000 items on two local workers,
   wall time per item.
2. Each point of the 16-point sweep of the 6 s sine with dwell (the benchmark's `procedure` grid), timed
   where it runs: in this process (one worker) and on two local workers, its wall and thread CPU time, the
   first point of each process apart (its FMUs loaded, and with two workers the command importing
   matplotlib for the map beside them).
Printed figures; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GRID = ["road.mu=0.5,0.7,0.9,1.0", "driver.amplitude=2,2.5,3,3.5"]


def timed_point(scn, point, mode, fmu_dir):
    """sweep.run_point, its row with where and how long it ran (columns of this benchmark's runs.csv only)."""
    from evesc.procedures.sweep import run_point
    wall, cpu = time.perf_counter(), time.thread_time()
    row = run_point(scn, point, mode, fmu_dir)
    row.update(pid=os.getpid(), point_wall_s=time.perf_counter() - wall, point_cpu_s=time.thread_time() - cpu)
    return row


def per_item(rounds: int) -> None:
    from evesc.execution.run_pool import RunPool
    with RunPool(2, mode="mono") as pool:
        for count in (200, 2000):
            figures = []
            for _ in range(rounds):
                start = time.perf_counter()
                found = dict(pool.unordered(abs, list(range(count))))
                figures.append((time.perf_counter() - start) / count * 1e6)
                assert len(found) == count
            print(f"pool's own cost, {count} items that do nothing on 2 local workers: "
                  f"{min(figures):.0f}-{max(figures):.0f} us per item")


def per_point(rounds: int) -> None:
    from evesc.cosim.scenario import load
    from evesc.procedures.sweep import parse_grid, sweep
    scn = load(ROOT / "scenarios" / "sine_with_dwell.toml")
    for workers in (1, 2):
        first, later = [], []
        for _ in range(rounds):
            with tempfile.TemporaryDirectory(prefix="evesc-pool-costs-") as tmp:
                rows = sweep(scn, parse_grid(GRID), Path(tmp), workers=workers, progress=False, runner=timed_point)
            seen = set()
            for row in rows:   # in the order they arrived: a process's first point is its first row
                pair = (float(row["point_wall_s"]), float(row["point_cpu_s"]))
                (later if row["pid"] in seen else first).append(pair)
                seen.add(row["pid"])
        where = "in this process" if workers == 1 else "on 2 local workers"
        for name, pairs in (("first point of a process", first), ("later points", later)):
            walls, cpus = [p[0] for p in pairs], [p[1] for p in pairs]
            print(f"{where}, {name}: wall {min(walls):.3f}-{max(walls):.3f} s, thread CPU "
                  f"{min(cpus):.3f}-{max(cpus):.3f} s ({len(pairs)} points)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    os.chdir(ROOT)
    per_item(args.rounds)
    per_point(args.rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
