"""The Python API behind the command line: load a scenario, run it in either mode, write its results.

>>> from evesc import api
>>> scn = api.load_scenario("scenarios/sine_with_dwell.toml", ["esc.enabled=false"])
>>> result = api.run(scn, mode="mono")
>>> summary = api.write_run(result, scn, "out/mono")
>>> result["yaw_rate"].max()
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from . import __version__, native
from .analysis import criteria, report
from .cosim.results import Result, output_every, write_csv, write_json
from .cosim.scenario import Scenario, ScenarioError, load
from .fmi import provenance
from .fmi.signals import COLUMNS
from .support.outputs import OutputError, PartialOutput, check_target

MODES = ("cosim", "mono")


def load_scenario(path: str | Path, overrides: list[str] | dict[str, Any] = ()) -> Scenario:
    """A scenario file with `SECTION.KEY=VALUE` overrides, fully resolved and checked."""
    return load(path, overrides)


# A run keeps every row in memory until its end (the criteria need the whole series): the row's doubles and,
# in co-simulation, the bytes object and list slot that hold them (cosim.observers.Recorder). A row of
# timeseries.csv takes about 960 characters on the sine with dwell (66 columns at full precision).
ROW_BYTES_IN_MEMORY = 8 * len(COLUMNS) + 41
CSV_BYTES_PER_ROW = 1000
MEMORY_SHARE = 0.5   # of this machine's physical memory, at most, for one run's rows


def run_rows(scn: Scenario, mode: str) -> int:
    """Rows a run records: one per communication step (at most, with the adaptive step: one per min_step)."""
    step = scn.cosim.min_step if mode == "cosim" and scn.cosim.adaptive else scn.cosim.step
    return int(scn.duration / step) + 1


def check_run_size(scn: Scenario, mode: str, output_interval: float | None = None,
                   out_dir: str | Path | None = None) -> None:
    """Refuse up front, as bad input, a run whose rows cannot fit in memory, or whose timeseries.csv cannot fit
    on the disk of `out_dir`, naming the estimate and what makes it smaller; ScenarioError."""
    rows = run_rows(scn, mode)
    memory = rows * ROW_BYTES_IN_MEMORY
    available = _physical_memory()
    if available and memory > MEMORY_SHARE * available:
        raise ScenarioError(f"the run would keep {rows:,} rows, about {_size(memory)} in memory, more than "
                            f"{MEMORY_SHARE:.0%} of this machine's {_size(available)}: shorten the duration or "
                            f"take a longer step (cosim.step {scn.cosim.step:g} s)")
    if out_dir is None:
        return
    every = output_every(output_interval, scn.cosim.step) if output_interval else 1
    csv_bytes = (rows // every + 1) * CSV_BYTES_PER_ROW
    folder = Path(out_dir).resolve()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if csv_bytes > free:
        raise ScenarioError(f"timeseries.csv would take about {_size(csv_bytes)} ({rows // every + 1:,} rows), "
                            f"more than the {_size(free)} free in {folder}: write fewer rows with "
                            f"--output-interval, or shorten the run")


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):   # not a POSIX system: no check
        return 0


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


def run(scn: Scenario, mode: str = "cosim", fmu_dir: str | Path | None = None, debug: bool = False,
        **master_options) -> Result:
    """One run: `cosim` through the FMUs and evesc's fmpy master, `mono` through the monolithic reference."""
    check_run_size(scn, mode)
    if mode == "mono":
        from .cosim.monolithic import simulate
        return simulate(scn)
    if mode == "cosim":
        from .cosim.master import simulate as cosimulate
        return cosimulate(scn, fmu_dir=fmu_dir, debug=debug, **master_options)
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def summarize(result: Result, scn: Scenario) -> dict[str, Any]:
    """summary.json's content (docs/interface.md)."""
    found = criteria.criteria(result, scn)
    return {
        "scenario": scn.name,
        "description": scn.description,
        "mode": result.mode,
        "step_size": scn.cosim.step,
        "coupling": scn.cosim.coupling if result.mode == "cosim" else None,
        "extrapolation": scn.cosim.extrapolation if result.mode == "cosim" else None,
        "esc": scn.esc.enabled,
        # The slip layer is switched apart from the yaw control, as a car's ESC-off button leaves ABS on.
        "abs": scn.esc.abs_enabled,
        "tcs": scn.esc.tcs_enabled,
        "duration": scn.duration,
        "wall_time_s": result.wall_time_s,
        # The FMUs run inside this process and so import its evesc: one answer for both modes.
        "physics_code": "native" if native.active_build is not None else "python",
        # Which sources computed it (the FMUs' are checked to be these before a co-simulation starts).
        "evesc_version": __version__,
        "physics_hash": provenance.physics_hash(),
        "real_time_factor": scn.duration / result.wall_time_s if result.wall_time_s > 0 else None,
        "parameters": scn.parameters(),
        "metrics": criteria.metrics(result, scn),
        "criteria": found,
        "passed": all(c["pass"] for c in found.values()),
        **({"realtime": result.extra["realtime"]} if "realtime" in result.extra else {}),
        **({"run": {k: v for k, v in result.extra.items() if k != "realtime"}} if result.extra else {}),
    }


def prepare_run_dir(out_dir: str | Path) -> Path:
    """The directory of one run, made ready before anything is written into it: the targets checked (a
    directory, a device or a symlink is never replaced), an ESC comparison refused, and an earlier run's
    summary.json removed, so that a half-rewritten directory never looks complete."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("summary.json", "timeseries.csv", "report.md"):
        check_target(out / name)
    if (out / "esc_comparison.json").exists():
        raise OutputError(f"{out}: holds an ESC on/off comparison (esc_comparison.json, esc_on/, esc_off/); a "
                          f"single run there would mix with it: choose another --out")
    stale = out / "summary.json"
    if stale.exists():
        stale.unlink()
    return out


def run_and_write(scn: Scenario, out_dir: str | Path, mode: str = "cosim", fmu_dir: str | Path | None = None,
                  make_plots: bool = True, output_interval: float | None = None, plotter=None, **master_options):
    """run() and write_run() in one, the fast way, using the second core: in co-simulation at a fixed step
    timeseries.csv is written while the run goes on (cosim.observers.CsvStream), and the plots are drawn by
    a process that imports matplotlib meanwhile (analysis.plotter; `plotter`: one started earlier still,
    which this stops in any case)."""
    every = rows_every(scn, mode, output_interval)
    check_run_size(scn, mode, output_interval, out_dir)
    out = prepare_run_dir(out_dir)
    streamed = mode == "cosim"
    if streamed:
        master_options["csv"] = (out / "timeseries.csv", every)
    try:
        if make_plots and plotter is None:
            from .analysis.plotter import PlotProcess
            plotter = PlotProcess(out)
        result = run(scn, mode=mode, fmu_dir=fmu_dir, **master_options)
        if plotter is not None:
            plotter.draw({_label(result, scn): result}, scn.name)
        return result, write_run(result, scn, out, make_plots, output_interval, csv_written=streamed,
                                 plotter=plotter)
    finally:
        if plotter is not None:
            plotter.abort()


def rows_every(scn: Scenario, mode: str, output_interval: float | None) -> int:
    """Rows of the run per row of timeseries.csv for an output interval (s); ValueError naming what is wrong
    unless it is a whole number of communication steps of a fixed-step run."""
    every = output_every(output_interval, scn.cosim.step)
    if every > 1 and mode == "cosim" and scn.cosim.adaptive:
        raise ValueError("an output interval needs a fixed communication step (not --step auto)")
    return every


def _label(result: Result, scn: Scenario) -> str:
    return f"{result.mode}, ESC {'on' if scn.esc.enabled else 'off'}"


def write_run(result: Result, scn: Scenario, out_dir: str | Path, make_plots: bool = True,
              output_interval: float | None = None, csv_written: bool = False, plotter=None) -> dict[str, Any]:
    """timeseries.csv, the plots, then summary.json (last: its presence means the run is complete).

    output_interval: timeseries.csv holds a row every so many seconds (a whole number of communication steps;
    the criteria, metrics and plots still use every step). Without plots, those of an earlier run in the
    directory are removed, so that report.md shows none that belong to another run. csv_written: the run
    wrote timeseries.csv itself; plotter: a PlotProcess drawing the plots (both from run_and_write).
    An output lost by a helper process (the CSV writer's `result.missing`, the plotter's) does not cost the
    others: summary.json is written, naming it in `missing_outputs`, and then PartialOutput is raised.
    """
    every = rows_every(scn, result.mode, output_interval)
    out = prepare_run_dir(out_dir)
    if not csv_written:
        write_csv(result, out / "timeseries.csv", every)
    if make_plots and plotter is None:
        from .analysis import plots  # matplotlib: only where plots are drawn
        plots.run_plots({_label(result, scn): result}, out, title=scn.name)
    elif not make_plots:
        for name, _ in report.RUN_PLOTS:
            if (out / name).is_file():
                (out / name).unlink()
    summary = summarize(result, scn)
    missing = dict(result.missing)
    if plotter is not None:
        plotter.wait()   # report.md lists the plots that exist
        missing.update(dict.fromkeys(plotter.missing, plotter.failure))
    if missing:
        summary["missing_outputs"] = missing
    report.write_report(report.run_report(summary, scn, out), out)
    write_json(summary, out / "summary.json")
    if missing:   # the run's results are kept: only what its helper processes lost is missing
        raise PartialOutput(out, missing, summary)
    return summary


def compare_esc(scn: Scenario, out_dir: str | Path, mode: str = "cosim", fmu_dir: str | Path | None = None,
                make_plots: bool = True, output_interval: float | None = None, **master_options) -> dict[str, Any]:
    """The scenario with the ESC on and off: each run in esc_on/ and esc_off/, and beside them the two on
    one set of plots (the paper's Figs. 11 and 12: speed and radius; both paths with the paths of their
    reference yaw rates), esc_comparison.json and report.md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "summary.json").exists():
        raise OutputError(f"{out}: holds a single run (summary.json, timeseries.csv); an ESC on/off comparison "
                          f"there would mix with it: choose another --out")
    check_target(out / "esc_comparison.json")
    stale = out / "esc_comparison.json"
    if stale.exists():
        stale.unlink()
    runs, summaries = {}, {}
    for esc in (True, False):
        state = "on" if esc else "off"
        variant = scn.with_overrides({"esc.enabled": esc})
        runs[f"ESC {state}"] = result = run(variant, mode=mode, fmu_dir=fmu_dir, **master_options)
        summaries[state] = write_run(result, variant, out / f"esc_{state}", make_plots, output_interval)
    if make_plots:
        from .analysis import plots
        plots.run_plots(runs, out, title=scn.name, reference_path=True)
    else:
        for name, _ in report.RUN_PLOTS:
            if (out / name).is_file():
                (out / name).unlink()
    on, off = summaries["on"]["metrics"], summaries["off"]["metrics"]
    effect = {key: {"on": on[key], "off": off[key],
                    "reduction": (off[key] - on[key]) / off[key] if off[key] else None}
              for key in ("yaw_rate_tracking_rms", "max_sideslip", "peak_yaw_rate", "max_lateral_acceleration")}
    comparison = {"scenario": scn.name, "description": scn.description, "mode": mode,
                  "passed": {state: s["passed"] for state, s in summaries.items()},
                  "criteria": {state: s["criteria"] for state, s in summaries.items()},
                  "esc_effect": effect, "parameters": scn.parameters()}
    report.write_report(report.comparison_report(comparison, scn, out), out)
    write_json(comparison, out / "esc_comparison.json")
    return comparison

