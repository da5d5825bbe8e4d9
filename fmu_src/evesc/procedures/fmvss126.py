"""FMVSS 126 as a test engineer runs it (49 CFR 571.126 S7.6, S7.9, S5.2).

1. Slowly increasing steer at 80 km/h, 13.5 deg/s, to the left and to the right (the
   ESC on, as the car is delivered; it stays silent in the linear range). The
   reference angle A is the steering-wheel angle that gives 0.3 g, from a linear
   regression of the 6 Hz filtered lateral acceleration against the 10 Hz filtered
   steering-wheel angle over the linear range 0.1-0.375 g (NHTSA's laboratory
   procedure); |A| of the two directions is averaged and rounded to 0.1 deg. (The
   track averages six runs; a simulated car repeats itself, so one per direction.)
2. Sine with dwell (0.7 Hz, 0.5 s dwell, coasting from 80 km/h) at 1.5A, 2A, ... in
   steps of 0.5A up to the larger of 6.5A and 270 deg, never above 300 deg, each
   amplitude to the left and to the right, ESC on and off.
3. Per run, criteria.fmvss126: yaw rate at COS + 1.00 s <= 35 % and at COS + 1.75 s
   <= 20 % of the first yaw-rate peak after the steering reverses; the lateral
   displacement at BOS + 1.07 s >= 1.83 m, required for runs at 5A and above.

The standard judges the car with its ESC: ``passed["overall"]`` is the verdict of the
ESC-on runs (of the ESC-off runs when only those ran); the ESC-off series shows what
the controller does. Runs are independent: one after another in this process, or
on local worker processes or Dask workers (run_pool.py) with the same results in
the same order.
"""

from __future__ import annotations

import contextlib
import functools
import math
import time as wallclock
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .. import api
from ..analysis import criteria, report
from ..control.driver import completion_of_steer
from ..control.esc import steady_yaw_rate
from ..cosim.results import Result, write_json
from ..cosim.scenario import Scenario
from ..execution.run_pool import ProgressBar, RunPool

SIS_RAMP_RATE = math.radians(13.5)        # rad/s steering-wheel rate of the slowly increasing steer
REFERENCE_LATERAL_ACCELERATION = 0.3      # g: A gives this lateral acceleration
REGRESSION_RANGE = (0.1, 0.375)           # g: the linear range the regression uses
SIS_END_LATERAL_ACCELERATION = 0.5        # g: the ramp runs until about this
SIS_MAX_RAMP_TIME = 30.0                  # s: longest slowly increasing steer
SERIES_FIRST, SERIES_STEP, SERIES_LAST = 1.5, 0.5, 6.5   # multiples of A
SERIES_FINAL_MIN = math.radians(270.0)    # the last amplitude is at least this ...
SERIES_CEILING = math.radians(300.0)      # ... and never above this
RESPONSIVENESS_FROM = 5.0                 # lateral displacement required from 5A on
RUN_MARGIN = 0.5                          # s simulated after COS + 1.75 s (filter end effects)
DIRECTIONS = {"left": 1.0, "right": -1.0}  # first steer counter-clockwise (left) or clockwise
A_ROUNDING = math.radians(0.1)            # the standard rounds A to 0.1 deg
PLOT_MODULES = ("evesc.analysis.plots", "matplotlib.backends.backend_agg")   # write()'s, loaded meanwhile


def base_scenario(overrides: list[str] | dict[str, Any] = (), scn: Scenario | None = None) -> Scenario:
    """The car and road of the procedure: the built-in defaults (80 km/h, the paper's car) or `scn`."""
    base = scn or Scenario(name="fmvss126", description="FMVSS 126: slowly increasing steer, then the sine "
                                                        "with dwell series, ESC on and off")
    return base.with_overrides(overrides) if overrides else base


# --------------------------------------------------------------------------- reference angle A

def slowly_increasing_steer(base: Scenario, direction: float) -> Scenario:
    """The 13.5 deg/s ramp at constant speed (cruise), long enough to pass 0.5 g with margin."""
    vx = max(base.driver.speed, 1.0)
    # Twice the linear bicycle's steering-wheel angle at 0.5 g: the tyres soften before the end.
    ay_per_rad = vx * steady_yaw_rate(1.0, vx, base.vehicle)   # steady ay per rad of road-wheel angle
    swa_linear = base.driver.steering_ratio * SIS_END_LATERAL_ACCELERATION * base.vehicle.body.gravity / ay_per_rad
    ramp_time = min(SIS_MAX_RAMP_TIME, 2.0 * swa_linear / SIS_RAMP_RATE)
    return base.with_overrides({"driver.maneuver": "slowly_increasing_steer", "driver.speed_control": "cruise",
                                "driver.ramp_rate": SIS_RAMP_RATE, "driver.direction": direction,
                                "esc.enabled": True, "duration": round(base.driver.start_time + ramp_time, 3)})


def regress_reference_angle(result: Result, scn: Scenario) -> dict[str, float]:
    """A (rad, positive) of one slowly increasing steer: linear regression of the filtered lateral
    acceleration against the filtered steering-wheel angle over REGRESSION_RANGE, solved at 0.3 g."""
    g = scn.vehicle.body.gravity
    time = result.time
    sign = scn.driver.direction
    ay = criteria.phaseless_lowpass(result["ay"], time, criteria.FILTER_CUTOFF_HZ) * sign / g
    swa = criteria.phaseless_lowpass(result["steering_wheel_angle"], time,
                                     criteria.STEERING_FILTER_CUTOFF_HZ) * sign
    lo, hi = REGRESSION_RANGE
    steering = time > scn.driver.start_time
    past_top = np.flatnonzero(steering & (ay > hi))
    if len(past_top) == 0:
        raise RuntimeError(f"the slowly increasing steer never reached {hi} g (peak {np.max(ay):.3f} g): "
                           f"no reference angle on this road")
    end = int(past_top[0])
    window = np.flatnonzero(steering[:end] & (ay[:end] >= lo))
    slope, intercept = np.polyfit(swa[window], ay[window], 1)
    angle = (REFERENCE_LATERAL_ACCELERATION - intercept) / slope
    fit = slope * swa[window] + intercept
    residual = ay[window] - fit
    r2 = 1.0 - float(np.sum(residual ** 2) / np.sum((ay[window] - np.mean(ay[window])) ** 2))
    return {"rad": float(angle), "deg": math.degrees(angle), "slope_g_per_deg": float(slope) * math.pi / 180.0,
            "intercept_g": float(intercept), "r_squared": r2, "samples": int(len(window)),
            "swa_range_deg": [math.degrees(float(swa[window[0]])), math.degrees(float(swa[window[-1]]))]}


def reference_angle(base: Scenario, mode: str = "cosim", fmu_dir=None, log: Callable[[str], None] = print,
                    pool: RunPool | None = None, progress: bool = False) -> tuple[dict[str, Any], dict[str, Result]]:
    """The reference angle A from a slowly increasing steer each way (both at once on a pool of two workers
    or more); returns the record and the runs."""
    per_direction, runs = {}, {}
    with _own_pool(pool, fmu_dir, mode) as pool:
        bar = ProgressBar(len(DIRECTIONS), enabled=progress)
        task = functools.partial(_reference_run, base, mode, pool.fmu_dir)
        for name, record, result in pool.ordered(task, list(DIRECTIONS)):
            per_direction[name], runs[name] = record, result
            bar.note(f"slowly increasing steer, {name}: A = {record['deg']:.2f} deg "
                     f"(r^2 {record['r_squared']:.4f}, {result.wall_time_s:.1f} s wall)", log)
            bar.advance()
        bar.finish()
    mean = sum(abs(d["rad"]) for d in per_direction.values()) / len(per_direction)
    angle = round(mean / A_ROUNDING) * A_ROUNDING
    record = {"rad": angle, "deg": round(math.degrees(angle), 1),
              "lateral_acceleration_g": REFERENCE_LATERAL_ACCELERATION,
              "regression_range_g": list(REGRESSION_RANGE), "ramp_rate_deg_s": math.degrees(SIS_RAMP_RATE),
              "speed_kmh": base.driver.speed * 3.6, "per_direction": per_direction}
    return record, runs


def _reference_run(base: Scenario, mode: str, fmu_dir, name: str) -> tuple[str, dict[str, float], Result]:
    """On a worker: one slowly increasing steer and its regression."""
    scn = slowly_increasing_steer(base, DIRECTIONS[name])
    result = api.run(scn, mode=mode, fmu_dir=fmu_dir)
    return name, regress_reference_angle(result, scn), result


def _own_pool(pool: RunPool | None, fmu_dir, mode: str):
    """The caller's pool, left open, or one worker in this process for this call."""
    return contextlib.nullcontext(pool) if pool is not None else RunPool(1, None, fmu_dir, mode)


# --------------------------------------------------------------------------- the sine with dwell series

def amplitude_series(reference: float) -> list[float]:
    """Steering-wheel amplitudes (rad): 1.5A, 2A, ... in 0.5A steps up to max(6.5A, 270 deg) <= 300 deg."""
    final = min(max(SERIES_LAST * reference, SERIES_FINAL_MIN), SERIES_CEILING)
    amplitudes, k = [], 0
    while (SERIES_FIRST + k * SERIES_STEP) * reference < final - 1e-9:
        amplitudes.append((SERIES_FIRST + k * SERIES_STEP) * reference)
        k += 1
    return amplitudes + [final]


def sine_with_dwell(base: Scenario, amplitude: float, direction: float, esc: bool) -> Scenario:
    """One run of the series, simulated to COS + 1.75 s plus a margin."""
    scn = base.with_overrides({"driver.maneuver": "sine_with_dwell", "driver.speed_control": "coast",
                               "driver.amplitude": amplitude, "driver.direction": direction,
                               "esc.enabled": esc})
    duration = completion_of_steer(scn.driver) + 1.75 + RUN_MARGIN
    return scn.with_overrides({"duration": round(duration, 3)})


def judge(found: dict[str, dict], amplitude_over_a: float) -> tuple[dict[str, dict], bool]:
    """Mark the lateral displacement required only from 5A on; the run's verdict."""
    found = {k: dict(v) for k, v in found.items()}
    required = amplitude_over_a >= RESPONSIVENESS_FROM - 1e-9
    found["lateral_displacement"]["required"] = required
    passed = all(c["pass"] for k, c in found.items() if k != "lateral_displacement")
    if required:
        passed = passed and found["lateral_displacement"]["pass"]
    return found, bool(passed)


def run_procedure(base: Scenario, esc_states: Iterable[bool] = (True, False), mode: str = "cosim",
                  fmu_dir=None, amplitudes: Iterable[float] | None = None, reference: float | None = None,
                  log: Callable[[str], None] = print, workers: int | None = 1, scheduler: str | None = None,
                  progress: bool = False) -> tuple[dict[str, Any], dict[str, Result]]:
    """The whole procedure. `amplitudes` (multiples of A) replaces the standard series (a reduced series);
    `reference` (rad) skips the slowly increasing steer. Returns the report and a few runs to plot.

    The runs are independent: with `workers` > 1 on local worker processes, with a `scheduler` on Dask
    (run_pool.py), the two slowly increasing steers at once, then the series; results, report and log are
    those of one worker in this process, in the same order. `progress`: a bar on stderr."""
    started = wallclock.perf_counter()
    kept: dict[str, Result] = {}
    with RunPool(workers, scheduler, fmu_dir, mode, meanwhile=PLOT_MODULES) as pool:
        if reference is None:
            ref, sis_runs = reference_angle(base, mode, fmu_dir, log, pool=pool, progress=progress)
            kept.update({f"sis_{k}": v for k, v in sis_runs.items()})
        else:
            ref = {"rad": reference, "deg": round(math.degrees(reference), 1), "given": True}
        a = ref["rad"]
        series = amplitude_series(a) if amplitudes is None else [float(k) * a for k in amplitudes]
        log(f"reference angle A = {ref['deg']:.1f} deg; {len(series)} amplitudes from "
            f"{math.degrees(series[0]):.1f} to {math.degrees(series[-1]):.1f} deg")
        plan = [(esc, amplitude, name) for esc in esc_states for amplitude in series for name in DIRECTIONS]
        bar = ProgressBar(len(plan), enabled=progress)
        task = functools.partial(_series_run, base, a, series[-1], mode, pool.fmu_dir)
        runs = []
        for (esc, amplitude, name), (run, result) in zip(plan, pool.ordered(task, plan)):
            runs.append(run)
            if result is not None:
                kept[f"swd_{'on' if esc else 'off'}"] = result
            bar.note(f"ESC {'on ' if esc else 'off'} {math.degrees(amplitude):6.1f} deg ({amplitude / a:4.2f}A) "
                     f"{name:5s}: {_cell(run)}", log)
            bar.advance()
        bar.finish()
    states = sorted({r["esc"] for r in runs}, key=lambda s: s != "on")
    passed = {s: all(r["passed"] for r in runs if r["esc"] == s) for s in states}
    passed["overall"] = passed["on"] if "on" in passed else all(passed.values())
    out = {"procedure": "FMVSS 126 sine with dwell (49 CFR 571.126)", "mode": mode,
           "scenario": base.parameters(), "reference_angle": ref,
           "amplitudes_deg": [math.degrees(x) for x in series],
           "limits": {"yaw_ratio_1s": criteria.YAW_RATIO_1S_LIMIT,
                      "yaw_ratio_1_75s": criteria.YAW_RATIO_1_75S_LIMIT,
                      "lateral_displacement": criteria.LATERAL_DISPLACEMENT_LIMIT,
                      "lateral_displacement_from_a": RESPONSIVENESS_FROM},
           "runs": runs, "passed": passed, "wall_time_s": wallclock.perf_counter() - started}
    return out, kept


def _series_run(base: Scenario, a: float, last: float, mode: str, fmu_dir,
                item: tuple[bool, float, str]) -> tuple[dict[str, Any], Result | None]:
    """On a worker: one sine with dwell judged; its Result only for the plot's run (the largest amplitude,
    to the left), the others stay where they ran."""
    esc, amplitude, name = item
    scn = sine_with_dwell(base, amplitude, DIRECTIONS[name], esc)
    result = api.run(scn, mode=mode, fmu_dir=fmu_dir)
    found, passed = judge(criteria.fmvss126(result, scn), amplitude / a)
    m = criteria.metrics(result, scn)
    run = {"amplitude": amplitude, "amplitude_deg": math.degrees(amplitude),
           "amplitude_over_a": amplitude / a, "direction": name,
           "esc": "on" if esc else "off", "criteria": found, "passed": passed,
           "metrics": {k: m[k] for k in ("peak_yaw_rate", "max_sideslip", "final_speed")},
           "wall_time_s": result.wall_time_s}
    return run, result if amplitude == last and name == "left" else None


# --------------------------------------------------------------------------- tables and files

def _cell(run: dict) -> str:
    c = run["criteria"]

    def value(key, unit=""):
        v = c[key]["value"]
        return "n/a" if v is None else f"{round(v, 2) + 0.0:.2f}{unit}"   # + 0.0: no "-0.00"
    lateral = value("lateral_displacement", " m")
    if not c["lateral_displacement"]["required"]:
        lateral = f"({lateral})"
    verdict = "pass" if run["passed"] else "**FAIL**"
    return f"{verdict} {value('yaw_ratio_1s')} / {value('yaw_ratio_1_75s')} / {lateral}"


def table(result: dict[str, Any]) -> list[str]:
    """Markdown: one row per amplitude, one column per ESC state and direction."""
    runs = result["runs"]
    columns = [(esc, d) for esc in ("on", "off") for d in DIRECTIONS if any(
        r["esc"] == esc and r["direction"] == d for r in runs)]
    lines = ["| amplitude | | " + " | ".join(f"ESC {esc}, {d}" for esc, d in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for amplitude in result["amplitudes_deg"]:
        row = [r for r in runs if abs(r["amplitude_deg"] - amplitude) < 1e-6]
        cells = []
        for esc, d in columns:
            match = [r for r in row if r["esc"] == esc and r["direction"] == d]
            cells.append(_cell(match[0]) if match else "")
        lines.append(f"| {amplitude:.1f} deg | {row[0]['amplitude_over_a']:.2f}A | " + " | ".join(cells) + " |")
    verdicts = ", ".join(f"ESC {s}: {'pass' if v else 'FAIL'}" for s, v in result["passed"].items()
                         if s != "overall")
    lines += ["", f"Cells: yaw-rate ratio at COS + 1.00 s (<= {result['limits']['yaw_ratio_1s']}) / at "
              f"COS + 1.75 s (<= {result['limits']['yaw_ratio_1_75s']}) / lateral displacement at BOS + 1.07 s "
              f"(>= {result['limits']['lateral_displacement']} m, required from "
              f"{result['limits']['lateral_displacement_from_a']:g}A on; in parentheses below that).", "",
              f"Verdict: {verdicts}; " + (
                  f"FMVSS 126 (the car with its ESC): {'PASS' if result['passed']['overall'] else 'FAIL'}."
                  if "on" in result["passed"] else "no FMVSS 126 verdict without the ESC-on series.")]
    return lines


PLOTS = (("yaw_rate_ratios.png", "Yaw-rate ratios at COS + 1.00 s and COS + 1.75 s against the amplitude"),
         ("lateral_displacement.png", "Lateral displacement at BOS + 1.07 s against the amplitude"),
         ("reference_angle.png", "Slowly increasing steer: lateral acceleration against steering-wheel angle, "
                                 "with the regression that gives A"),
         ("sine_with_dwell_yaw_rate.png", "The largest amplitude to the left: yaw rate, ESC on and off"))


def markdown(result: dict[str, Any], base: Scenario, out: Path, command: str = "") -> str:
    """report.md: A, the verdict table, the plots in `out` and the parameters that differ from the defaults."""
    ref = result["reference_angle"]
    how = "regression over 0.1-0.375 g" if "per_direction" in ref else "given"
    lines = ["# FMVSS 126: electronic stability control, sine with dwell", ""]
    if command:
        lines += [f"Made by `{command}` ({result['mode']}, {len(result['runs'])} sine-with-dwell runs, "
                  f"{result['wall_time_s']:.0f} s wall).", ""]
    lines += [f"Reference angle A = **{ref['deg']:.1f} deg** steering-wheel angle (0.3 g in the slowly "
              f"increasing steer at {base.driver.speed * 3.6:.0f} km/h, {how}).", "",
              "## Verdict per amplitude", ""]
    lines += table(result) + [""]
    lines += report.plots_section(PLOTS, out) + report.parameters_section(base)
    return "\n".join(lines)


def write(result: dict[str, Any], kept: dict[str, Result], base: Scenario, out: Path, command: str = "") -> None:
    """The plots, report.md and fmvss126.json in `out` (the JSON last: it says the procedure finished)."""
    from ..analysis import plots
    from ..analysis.plotter import draw_in_parallel
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stale = out / "fmvss126.json"
    if stale.exists():
        stale.unlink()
    # Four plots of 0.1-0.25 s each (tight_layout draws them twice): on both cores, forked.
    jobs = plots.fmvss126_plot_jobs(result, out)
    if "sis_left" in kept:
        jobs.append(lambda: plots.reference_angle_plot(kept["sis_left"], result["reference_angle"],
                                                       base.vehicle.body.gravity, out))
    swd = {f"ESC {k[4:]}": v for k, v in kept.items() if k.startswith("swd_")}
    if swd:
        title = f"sine with dwell at {result['amplitudes_deg'][-1]:.0f} deg, left"
        jobs.append(lambda: plots.yaw_rate_plot(swd, out / "sine_with_dwell_yaw_rate.png", title=title))
    draw_in_parallel(jobs)
    report.write_report(markdown(result, base, out, command), out)
    write_json(result, out / "fmvss126.json")
