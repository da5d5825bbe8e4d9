"""`evesc sweep`: a grid of runs on local worker processes or on a Dask cluster.

Local worker processes by default (the FMUs share one interpreter per process,
so threads would not run in parallel; one worker is this process), or the workers
of an existing Dask cluster with `--scheduler` (run_pool.py: local workers forked
warm with the FMUs extracted; batches on a cluster).
``runs.csv`` grows as results arrive, one row per grid point; a failing run is a
row with its error, never the end of the sweep; running the same sweep into the
same directory again skips the points already done. A point still running after the
point timeout (default_point_timeout) is a row with that error, and its local worker
is killed and replaced: a run that cannot finish, or a stopped worker, never stalls
the sweep.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import sys
import time as wallclock
from pathlib import Path
from typing import Any

from ..cosim.scenario import Scenario, ScenarioError, parse_value
from ..execution.local_workers import ItemTimeout
from ..execution.run_pool import ProgressBar, RunPool, WorkerLost
from ..support.outputs import check_target, replacing, save_png

STATUS_COLUMNS = ("passed", "error", "wall_time_s")
MAP_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg")   # robustness_map's
# The default point timeout: a point of n communication steps may run max(floor, n x per step) seconds. The
# per-step share is far above what a step of the closed loop costs, in either mode, even on a loaded machine
# (benchmarks/NOTES.md), so it grows with a point that is long by design; the floor covers a short point's
# start-up (an FMU extracted, a first import) however slow the machine. A point past it is stuck (a run that
# cannot finish, a stopped worker), not slow.
POINT_TIMEOUT_FLOOR_S = 600.0
POINT_TIMEOUT_PER_STEP_S = 0.002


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
        unique: dict[str, Any] = {}
        for value in parsed:   # a value given twice (also as 1e-3 and 0.001) runs once
            unique.setdefault(_cell(value), value)
        grid[key] = list(unique.values())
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
    from .. import api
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
    """runs.csv, one row per grid point, beside sweep.json: what determines every run of the sweep (the
    scenario as resolved after its overrides, the mode, the physics code), so that a resumed sweep never
    returns rows of other runs.

    Rows are appended as they arrive (flushed and synced); the file is rewritten whole, atomically, when a
    row brings columns the header lacks (a first row that is an error has no criteria or metrics), and when
    it is opened with a damaged tail (a row cut short by a kill is not done) or with error rows (their points
    run again and get one row each)."""

    def __init__(self, path: Path, grid_columns: list[str], identity: dict[str, Any] | None = None,
                 fresh: bool = False):
        self.path = path
        self.meta = path.with_name("sweep.json")
        self.grid_columns = grid_columns
        self.identity = identity
        check_target(path)
        check_target(self.meta)
        if fresh:
            for stale in (path, self.meta, path.with_name("robustness_map.png")):
                check_target(stale)
                if stale.exists():
                    stale.unlink()
        self.columns: list[str] = [*grid_columns, *STATUS_COLUMNS]
        self.rows: list[dict[str, Any]] = []
        self.done: dict[str, dict[str, str]] = {}
        if path.exists() and path.stat().st_size:
            self._check_identity()
            self._read()
        elif identity is not None:
            write_json_file(self.meta, identity)

    def _check_identity(self) -> None:
        if self.identity is None:
            return
        try:
            stored = json.loads(self.meta.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ScenarioError(f"{self.path}: no sweep.json beside it says which runs it holds; choose another "
                                f"--out, or give --fresh to start over") from None
        except ValueError:
            raise ScenarioError(f"{self.meta}: damaged; choose another --out, or give --fresh to start "
                                f"over") from None
        differences = identity_differences(stored, self.identity, self.grid_columns)
        if differences:
            shown = "; ".join(differences[:3]) + (f"; and {len(differences) - 3} more" if len(differences) > 3 else "")
            raise ScenarioError(f"{self.path}: holds runs of another sweep ({shown}); choose another --out, or "
                                f"give --fresh to start over")

    def _read(self) -> None:
        with open(self.path, encoding="utf-8", newline="") as handle:
            text = handle.read()
        records = list(csv.reader(io.StringIO(text, newline="")))
        header = records[0] if records else []
        missing = [c for c in self.grid_columns if c not in header]
        if missing:
            raise ScenarioError(f"{self.path}: holds another sweep (no column {missing[0]}); choose "
                                f"another --out, or give --fresh to start over")
        body = records[1:]
        damaged = bool(body) and not text.endswith("\n")   # the last row was cut short
        if damaged:
            body = body[:-1]
        complete = [r for r in body if len(r) == len(header)]
        damaged = damaged or len(complete) != len(body)
        rows = [dict(zip(header, r)) for r in complete]
        good = [r for r in rows if not r.get("error")]
        self.columns = header
        self.rows = good
        for row in good:
            self.done[point_key({k: row[k] for k in self.grid_columns})] = row
        if damaged or len(good) != len(rows):
            self._rewrite()

    def _rewrite(self) -> None:
        with replacing(self.path) as handle:
            writer = csv.DictWriter(handle, fieldnames=self.columns, extrasaction="ignore", restval="")
            writer.writeheader()
            for row in self.rows:
                writer.writerow(_cells(row))
            handle.flush()
            os.fsync(handle.fileno())

    def append(self, row: dict[str, Any]) -> None:
        new_columns = [c for c in row if c not in self.columns]
        self.rows.append(row)
        if new_columns or not self.path.exists() or not self.path.stat().st_size:
            self.columns = [*self.columns, *new_columns]
            self._rewrite()
            return
        check_target(self.path)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC)
        with os.fdopen(fd, "a", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=self.columns, extrasaction="ignore", restval="")
            writer.writerow(_cells(row))
            handle.flush()
            os.fsync(handle.fileno())


def _cells(row: dict[str, Any]) -> dict[str, Any]:
    return {k: _cell(v) if isinstance(v, bool) else v for k, v in row.items()}


def write_json_file(path: Path, obj: Any) -> None:
    with replacing(path) as handle:
        json.dump(obj, handle, indent=2)
        handle.write("\n")


def sweep_identity(scn: Scenario, mode: str) -> dict[str, Any]:
    """Everything besides the grid values that determines a run of the sweep."""
    from ..fmi.provenance import physics_hash
    return {"scenario": scn.parameters(), "mode": mode, "physics_hash": physics_hash()}


def identity_differences(stored: dict[str, Any], now: dict[str, Any], grid_columns: list[str]) -> list[str]:
    """What differs between two sweep identities, one phrase each (grid keys excluded: the grid sets them)."""
    out = []
    if stored.get("mode") != now["mode"]:
        out.append(f"mode {stored.get('mode')} there, {now['mode']} now")
    if stored.get("physics_hash") != now["physics_hash"]:
        out.append(f"physics code {str(stored.get('physics_hash'))[:12]} there, {now['physics_hash'][:12]} now")
    before, after = _flat(stored.get("scenario") or {}), _flat(now["scenario"])
    for key in sorted(set(before) | set(after)):
        if key not in grid_columns and before.get(key) != after.get(key):
            out.append(f"{key} = {_short(before.get(key))} there, {_short(after.get(key))} now")
    return out


def _flat(parameters: dict[str, Any]) -> dict[str, Any]:
    flat = {}
    for key, value in parameters.items():
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    return flat


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def sweep(scn: Scenario, grid: dict[str, list[Any]], out: Path, workers: int | None = None,
          scheduler: str | None = None, mode: str = "cosim", fmu_dir: str | None = None,
          progress: bool = True, runner=run_point, fresh: bool = False,
          point_timeout: float | None = None) -> list[dict[str, Any]]:
    """Run every grid point (skipping those runs.csv already holds); returns all rows, old and new.

    `runner(scn, point, mode, fmu_dir) -> row` runs one point on a worker (run_point unless a caller
    wraps it). One local worker runs the points in this process; more are local worker processes, and
    `scheduler` the workers of an existing Dask cluster (run_pool.py). A worker that dies is replaced and
    its points retried. Rows already in runs.csv are reused only if sweep.json says they were made by the
    same scenario, mode and physics code; otherwise the sweep is refused naming what differs (`fresh`:
    start over). `point_timeout`: seconds a point may run on a local worker process before it is an error
    row and its worker is replaced (None: default_point_timeout of the points; 0: no limit).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = grid_points(grid)
    # A bad key or value fails here, before any worker starts.
    variants = [scn.with_overrides(point) for point in points]
    if point_timeout is None:
        point_timeout = default_point_timeout(variants)
    runs = RunsFile(out / "runs.csv", list(grid), sweep_identity(scn, mode), fresh=fresh)
    todo = [p for p in points if point_key(p) not in runs.done]
    rows = list(runs.done.values())
    if progress:
        print(f"sweep: {len(points)} points, {len(points) - len(todo)} already done, {len(todo)} to run",
              file=sys.stderr)
    if not todo:
        return rows
    if mode == "cosim":
        # Missing or stale FMUs are built here, once, not found out in every row.
        from ..fmi.on_demand import ensure_fmus
        ensure_fmus(fmu_dir)
    draws_map = len([k for k in grid if k != "esc.enabled"]) >= 2
    with RunPool(workers, scheduler, fmu_dir, mode, meanwhile=MAP_MODULES if draws_map else (),
                 at_most=len(todo)) as pool:
        if progress:
            print(f"sweep: {_where(pool)}", file=sys.stderr)
        bar = ProgressBar(len(todo), enabled=progress)
        for index, row in pool.unordered(_PointTask(runner, scn, mode, pool.fmu_dir), todo,
                                         timeout=point_timeout or None):
            if isinstance(row, BaseException):
                row = {**{k: _cell(v) for k, v in todo[index].items()}, "passed": "",
                       "error": _error_text(row), "wall_time_s": ""}
            runs.append(row)
            rows.append(row)
            bar.advance()
        elapsed = bar.finish()
        if progress:
            print(f"sweep: {len(todo)} points in {elapsed:.1f} s ({60.0 * len(todo) / elapsed:.0f} runs per "
                  f"minute)", file=sys.stderr)
    return rows


class _PointTask:
    """runner(scn, point, mode, fmu_dir) as a one-argument task; the scenario travels once per batch."""

    def __init__(self, runner, scn: Scenario, mode: str, fmu_dir: str | None):
        self.runner, self.scn, self.mode, self.fmu_dir = runner, scn, mode, fmu_dir

    def __call__(self, point: dict[str, Any]) -> dict[str, Any]:
        return self.runner(self.scn, point, self.mode, self.fmu_dir)


def _where(pool: RunPool) -> str:
    if pool.in_process:
        return f"runs in this process (one worker), ready in {pool.startup_s:.1f} s"
    plural = "s" if pool.workers > 1 else ""
    if pool.scheduler:
        return (f"runs on the cluster at {pool.scheduler}, {pool.workers} worker{plural}, ready in "
                f"{pool.startup_s:.1f} s")
    return f"runs on {pool.workers} local worker processes, ready in {pool.startup_s:.1f} s"


def default_point_timeout(variants: list[Scenario]) -> float:
    """Seconds the largest of these points may run (POINT_TIMEOUT_FLOOR_S, POINT_TIMEOUT_PER_STEP_S)."""
    steps = max((v.duration / v.cosim.step for v in variants if v.cosim.step > 0), default=0.0)
    return max(POINT_TIMEOUT_FLOOR_S, POINT_TIMEOUT_PER_STEP_S * steps)


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, (WorkerLost, ItemTimeout)):
        return str(exc)
    return f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0]}"


def robustness_map(rows: list[dict[str, Any]], grid: dict[str, list[Any]], out: Path,
                   metric: str | None = None) -> Path | None:
    """Pass/fail (or a metric) over the first two grid axes other than esc.enabled, one panel per ESC state."""
    axes = [k for k in grid if k != "esc.enabled"]
    if len(axes) < 2:
        return None
    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: the user's backend stays as it is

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
    return save_png(fig, out / "robustness_map.png")
