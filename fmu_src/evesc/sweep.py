"""`evesc sweep`: a grid of runs on Dask distributed.

A local cluster of worker processes by default (the FMUs share one interpreter
per process, so threads would not run in parallel), or an existing cluster.
Each worker extracts the FMUs once (``master.unzipped``) and runs many points.
``runs.csv`` grows as results arrive, one row per grid point; a failing run is a
row with its error, never the end of the sweep; running the same sweep into the
same directory again skips the points already done.
"""

from __future__ import annotations

import csv
import itertools
import os
import sys
import time as wallclock
from pathlib import Path
from typing import Any

from .scenario import Scenario, ScenarioError, parse_value

STATUS_COLUMNS = ("passed", "error", "wall_time_s")


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """`SECTION.KEY=V1,V2,...` -> {"SECTION.KEY": [V1, V2, ...]} with TOML-typed values."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"--grid {item!r}: expected SECTION.KEY=V1,V2,...")
        key, values = item.split("=", 1)
        key = key.strip()
        if key in grid:
            raise ScenarioError(f"--grid {key}: given twice")
        parsed = [parse_value(v.strip()) for v in values.split(",") if v.strip()]
        if not parsed:
            raise ScenarioError(f"--grid {key}: no values")
        grid[key] = parsed
    return grid


def grid_points(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """The cartesian product, in a stable order."""
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def point_key(point: dict[str, Any]) -> str:
    """A canonical text for a grid point, as it appears in runs.csv's grid columns."""
    return "|".join(f"{k}={_cell(v)}" for k, v in point.items())


def _cell(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def run_point(scn: Scenario, point: dict[str, Any], mode: str, fmu_dir: str | None) -> dict[str, Any]:
    """One grid point on a worker: the row of runs.csv (grid values, pass, criteria, metrics) or its error."""
    from . import api
    row: dict[str, Any] = {k: _cell(v) for k, v in point.items()}
    start = wallclock.perf_counter()
    try:
        variant = scn.with_overrides(point)
        result = api.run(variant, mode=mode, fmu_dir=fmu_dir)
        summary = api.summarize(result, variant)
    except Exception as exc:  # the sweep records the failure and goes on
        row.update(passed="", error=f"{type(exc).__name__}: {str(exc).splitlines()[0]}",
                   wall_time_s=wallclock.perf_counter() - start)
        return row
    row.update(passed=summary["passed"], error="", wall_time_s=result.wall_time_s)
    for name, c in summary["criteria"].items():
        row[name] = "" if c["value"] is None else c["value"]
        row[f"{name}_pass"] = c["pass"]
    row.update(summary["metrics"])
    return row


class RunsFile:
    """runs.csv, appended row by row (flushed), readable for a resumed sweep."""

    def __init__(self, path: Path, grid_columns: list[str]):
        self.path = path
        self.grid_columns = grid_columns
        self.columns: list[str] | None = None
        self.done: dict[str, dict[str, str]] = {}
        if path.exists() and path.stat().st_size:
            with open(path, newline="") as handle:
                reader = csv.DictReader(handle)
                self.columns = list(reader.fieldnames or [])
                missing = [c for c in grid_columns if c not in self.columns]
                if missing:
                    raise ScenarioError(f"{path}: holds another sweep (no column {missing[0]}); choose "
                                        f"another --out")
                for row in reader:
                    if not row.get("error"):
                        self.done[point_key({k: row[k] for k in grid_columns})] = row

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists() or not self.path.stat().st_size
        if self.columns is None:
            rest = [c for c in row if c not in self.grid_columns and c not in STATUS_COLUMNS]
            self.columns = [*self.grid_columns, *STATUS_COLUMNS, *rest]
        with open(self.path, "a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=self.columns, extrasaction="ignore", restval="")
            if new:
                writer.writeheader()
            writer.writerow({k: _cell(v) if isinstance(v, bool) else v for k, v in row.items()})
            handle.flush()
            os.fsync(handle.fileno())


def sweep(scn: Scenario, grid: dict[str, list[Any]], out: Path, workers: int | None = None,
          scheduler: str | None = None, mode: str = "cosim", fmu_dir: str | None = None,
          progress: bool = True, runner=run_point) -> list[dict[str, Any]]:
    """Run every grid point (skipping those runs.csv already holds); returns all rows, old and new.

    `runner(scn, point, mode, fmu_dir) -> row` runs one point on a worker (run_point unless a caller
    wraps it). A worker that dies is replaced and its point retried (Dask's retries).
    """
    from dask.distributed import Client, LocalCluster, as_completed

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = grid_points(grid)
    for point in points:  # a bad key or value fails here, before any cluster starts
        scn.with_overrides(point)
    runs = RunsFile(out / "runs.csv", list(grid))
    todo = [p for p in points if point_key(p) not in runs.done]
    rows = list(runs.done.values())
    if progress:
        print(f"sweep: {len(points)} points, {len(points) - len(todo)} already done, {len(todo)} to run",
              file=sys.stderr)
    if todo:
        if mode == "cosim":
            # Missing or stale FMUs are built here, once, not found out in every row.
            from .fmu_build import ensure_fmus
            ensure_fmus(fmu_dir)
        cluster = None
        started = wallclock.perf_counter()
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        if progress:
            print(f"sweep: cluster ready in {wallclock.perf_counter() - started:.1f} s "
                  f"({len(client.scheduler_info()['workers'])} workers)", file=sys.stderr)
        try:
            futures = [client.submit(runner, scn, p, mode, None if fmu_dir is None else str(fmu_dir),
                                     pure=False, retries=2) for p in todo]
            start = wallclock.perf_counter()
            for i, future in enumerate(as_completed(futures), start=1):
                try:
                    row = future.result()
                except Exception as exc:  # a worker died more often than the retries allow
                    point = todo[futures.index(future)]
                    row = {**{k: _cell(v) for k, v in point.items()}, "passed": "",
                           "error": f"worker lost: {type(exc).__name__}: {exc}", "wall_time_s": ""}
                runs.append(row)
                rows.append(row)
                if progress:
                    elapsed = wallclock.perf_counter() - start
                    bar = "#" * int(30 * i / len(todo))
                    print(f"\r[{bar:<30}] {i}/{len(todo)} {elapsed:6.1f} s", end="", file=sys.stderr, flush=True)
            if progress:
                print(f"\nsweep: {len(todo)} points in {wallclock.perf_counter() - start:.1f} s "
                      f"({60.0 * len(todo) / (wallclock.perf_counter() - start):.0f} runs per minute)",
                      file=sys.stderr)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return rows


def robustness_map(rows: list[dict[str, Any]], grid: dict[str, list[Any]], out: Path,
                   metric: str | None = None) -> Path | None:
    """Pass/fail (or a metric) over the first two grid axes other than esc.enabled, one panel per ESC state."""
    axes = [k for k in grid if k != "esc.enabled"]
    if len(axes) < 2:
        return None
    from matplotlib.figure import Figure  # no pyplot: the user's backend stays as it is
    import numpy as np

    x_key, y_key = axes[:2]
    states = [_cell(v) for v in grid.get("esc.enabled", [None])]
    fig = Figure(figsize=(5 * len(states), 4))
    panels = fig.subplots(1, len(states), squeeze=False)
    for panel, state in zip(panels[0], states):
        values = np.full((len(grid[y_key]), len(grid[x_key])), np.nan)
        for row in rows:
            if state is not None and row.get("esc.enabled") != state:
                continue
            try:
                i = [_cell(v) for v in grid[y_key]].index(row[y_key])
                j = [_cell(v) for v in grid[x_key]].index(row[x_key])
            except (KeyError, ValueError):
                continue
            if row.get("error"):
                continue
            if metric:
                try:
                    values[i, j] = float(row.get(metric, "nan"))
                except ValueError:
                    pass
            else:
                values[i, j] = 1.0 if str(row["passed"]).lower() == "true" else 0.0
        image = panel.imshow(values, origin="lower", aspect="auto",
                             cmap="RdYlGn" if not metric else "viridis",
                             vmin=None if metric else 0, vmax=None if metric else 1)
        panel.set_xticks(range(len(grid[x_key])), [_cell(v) for v in grid[x_key]])
        panel.set_yticks(range(len(grid[y_key])), [_cell(v) for v in grid[y_key]])
        panel.set_xlabel(x_key)
        panel.set_ylabel(y_key)
        panel.set_title(f"ESC {'on' if state == 'true' else 'off' if state == 'false' else ''}: "
                        f"{metric or 'pass (green) / fail (red)'}")
        fig.colorbar(image, ax=panel)
    fig.tight_layout()
    path = out / "robustness_map.png"
    fig.savefig(path, dpi=110)
    return path
