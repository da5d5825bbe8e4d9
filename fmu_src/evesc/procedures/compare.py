"""`evesc compare`: co-simulation against the monolithic reference over the communication step H.

For each H, coupling and extrapolation order, the co-simulation's yaw rate and
lateral position are compared with one monolithic run on the finest grid, at
the co-simulation's communication points. The observed order is the slope of
log(error) against log(H). Two variants: the scenario as given (sampled ECU
and steering robot), and both blocks evaluated continuously
(``esc.sample_time = 0``, ``driver.sample_time = 0``: at every communication
point in co-simulation, inside the right-hand side in the monolithic run),
where the coupling error of the control loop shows.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import api
from ..analysis.report import write_report
from ..cosim.results import Result, write_json
from ..cosim.scenario import Scenario
from ..support.outputs import save_png

DEFAULT_STEPS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02)
COUPLINGS = ("gauss-seidel", "jacobi")
ORDERS = (0, 1, 2)


def errors(cosim: Result, mono: Result) -> dict[str, float]:
    """Largest differences at the co-simulation's communication points."""
    t = cosim.time
    out = {}
    for key, name in (("yaw_rate_max_error", "yaw_rate"), ("lateral_position_max_error", "y"),
                      ("sideslip_max_error", "beta")):
        out[key] = float(np.max(np.abs(cosim[name] - np.interp(t, mono.time, mono[name]))))
    for key, name in (("peak_yaw_rate", "yaw_rate"), ("peak_sideslip", "beta")):
        out[f"{key}_bias"] = float(np.max(np.abs(cosim[name])) - np.max(np.abs(mono[name])))
    out["final_lateral_position_bias"] = float(cosim["y"][-1] - np.interp(t[-1], mono.time, mono["y"]))
    return out


# Errors at or below these are solver noise, not coupling error; they are left out of the order fit. Where
# the co-simulation reproduces the monolithic run (Gauss-Seidel, zero-order hold, H dividing the ECU and
# driver periods), the sine with dwell leaves up to ~1e-8 rad/s of yaw rate and ~1e-9 m of lateral position.
NOISE_FLOOR = 1e-7            # rad/s: the yaw-rate error (yaw_rate_max_error)
LATERAL_NOISE_FLOOR = 1e-7    # m: the lateral-position error (lateral_position_max_error)
NOISE_FLOORS = {"yaw_rate_max_error": NOISE_FLOOR, "lateral_position_max_error": LATERAL_NOISE_FLOOR}


def observed_order(steps, errs, noise_floor: float = NOISE_FLOOR) -> float | None:
    """Least-squares slope of log(error) against log(H) over the errors above `noise_floor` (in the errors'
    unit; by default the yaw rate's, rad/s); None if fewer than two such points."""
    pts = [(math.log(h), math.log(e)) for h, e in zip(steps, errs) if e > noise_floor and math.isfinite(e)]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


ADAPTIVE_TOLERANCES = (1e-2, 1e-3)


def compare(scn: Scenario, out: Path, steps=None, fmu_dir=None, couplings=COUPLINGS, orders=ORDERS,
            variants=("sampled", "continuous"), tolerances=ADAPTIVE_TOLERANCES) -> dict:
    steps = sorted(steps or DEFAULT_STEPS)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"scenario": scn.name, "steps": steps, "runs": [], "observed_order": {}}
    overlays: dict[str, Result] = {}
    for variant in variants:
        base = scn if variant == "sampled" else scn.with_overrides({"esc.sample_time": 0.0,
                                                                    "driver.sample_time": 0.0})
        mono = api.run(base.with_overrides({"cosim.step": steps[0]}), mode="mono")
        overlays[f"{variant}: mono"] = mono
        for coupling in couplings:
            for order in orders:
                errs = []
                for h in steps:
                    variant_scn = base.with_overrides({"cosim.step": h, "cosim.coupling": coupling,
                                                       "cosim.extrapolation": order})
                    try:
                        res = api.run(variant_scn, mode="cosim", fmu_dir=fmu_dir)
                    except Exception as exc:  # a diverging coupling is a finding, not the end of the study
                        report["runs"].append({"variant": variant, "step_size": h, "coupling": coupling,
                                               "extrapolation": order, "error": str(exc).splitlines()[0]})
                        errs.append(math.nan)
                        continue
                    e = errors(res, mono)
                    errs.append(e["yaw_rate_max_error"])
                    report["runs"].append({"variant": variant, "step_size": h, "coupling": coupling,
                                           "extrapolation": order, **e, "wall_time_s": res.wall_time_s})
                    if order == 0 and h == steps[-1]:
                        overlays[f"{variant}: {coupling} H={h * 1000:g} ms"] = res
                key = f"{coupling}/{order}"
                target = report["observed_order"] if variant == "sampled" else \
                    report.setdefault("observed_order_continuous_esc", {})
                target[key] = observed_order(steps, errs, NOISE_FLOORS["yaw_rate_max_error"])
        # The adaptive step (Gauss-Seidel, step doubling with rollback) against the fixed steps above.
        for tolerance in tolerances:
            variant_scn = base.with_overrides({"cosim.adaptive": True, "cosim.tolerance": tolerance,
                                               "cosim.coupling": "gauss-seidel", "cosim.extrapolation": 0,
                                               "cosim.step": steps[0]})
            try:
                res = api.run(variant_scn, mode="cosim", fmu_dir=fmu_dir)
            except Exception as exc:
                report["runs"].append({"variant": variant, "adaptive": True, "tolerance": tolerance,
                                       "step_size": None, "coupling": "gauss-seidel", "extrapolation": 0,
                                       "error": str(exc).splitlines()[0]})
                continue
            report["runs"].append({"variant": variant, "adaptive": True, "tolerance": tolerance,
                                   "step_size": None, "coupling": "gauss-seidel", "extrapolation": 0,
                                   **errors(res, mono), "wall_time_s": res.wall_time_s,
                                   "accepted_steps": res.extra["steps"],
                                   "rejected_steps": res.extra["rejected_steps"],
                                   "step_size_min": res.extra["step_size_min"],
                                   "step_size_max": res.extra["step_size_max"]})
    write_json(report, out / "compare.json")
    _plots(report, overlays, out)
    write_report(_markdown(report), out)
    print(f"compare: {len(report['runs'])} runs; results in {out}")
    return report


def _plots(report: dict, overlays: dict[str, Result], out: Path) -> None:
    from matplotlib.figure import Figure  # no pyplot: the user's backend stays as it is
    for variant in {r["variant"] for r in report["runs"]}:
        fig = Figure(figsize=(11, 4))
        axes = fig.subplots(1, 2)
        for metric, ax in zip(NOISE_FLOORS, axes):
            for coupling in COUPLINGS:
                for order in ORDERS:
                    rows = [r for r in report["runs"] if r["variant"] == variant and r["coupling"] == coupling
                            and r["extrapolation"] == order and metric in r and not r.get("adaptive")]
                    if not rows:
                        continue
                    hs = [r["step_size"] for r in rows]
                    es = [max(r[metric], 1e-16) for r in rows]
                    p = observed_order(hs, es, NOISE_FLOORS[metric])
                    label = f"{coupling}/{order}" + (f" (order {p:.2f})" if p is not None else "")
                    ax.loglog(np.array(hs) * 1000, es, "o-" if coupling == "jacobi" else "s--", label=label)
            ax.set_xlabel("communication step H [ms]")
            ax.set_ylabel(metric.replace("_", " "))
            ax.grid(True, which="both", alpha=0.3)
            if ax.get_legend_handles_labels()[0]:   # every run of the panel may have failed
                ax.legend(fontsize=7)
        fig.suptitle(f"{report['scenario']} ({variant} ESC): co-simulation error against H")
        fig.tight_layout()
        save_png(fig, out / f"error_vs_step_{variant}.png")
    for variant in {r["variant"] for r in report["runs"]}:
        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        fixed = [r for r in report["runs"] if r["variant"] == variant and not r.get("adaptive")
                 and r["coupling"] == "gauss-seidel" and r["extrapolation"] == 0 and "yaw_rate_max_error" in r]
        adaptive = [r for r in report["runs"] if r["variant"] == variant and r.get("adaptive")
                    and "yaw_rate_max_error" in r]
        for rows, style, label in ((fixed, "s--", "fixed H (gauss-seidel/0)"), (adaptive, "o-", "adaptive")):
            if rows:
                ax.loglog([r["wall_time_s"] for r in rows], [max(r["yaw_rate_max_error"], 1e-16) for r in rows],
                          style, label=label)
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("yaw-rate error [rad/s]")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        ax.set_title(f"accuracy per wall time ({variant} ESC)")
        fig.tight_layout()
        save_png(fig, out / f"accuracy_vs_wall_time_{variant}.png")
    fig = Figure(figsize=(9, 4))
    ax = fig.subplots()
    for label, res in overlays.items():
        ax.plot(res.time, np.degrees(res["yaw_rate"]), label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("yaw rate [deg/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, out / "trajectories.png")


def _markdown(report: dict) -> str:
    lines = [f"# Co-simulation against the monolithic run: {report['scenario']}", "",
             "Positive bias: co-simulation over-predicts (peak |yaw rate|, peak |sideslip|, final lateral "
             "position); negative: it under-predicts.", ""]
    for variant in ("sampled", "continuous"):
        rows = [r for r in report["runs"] if r["variant"] == variant]
        if not rows:
            continue
        orders = report["observed_order"] if variant == "sampled" else report.get("observed_order_continuous_esc", {})
        lines += [f"## ESC {variant}", "",
                  "Observed order of the yaw-rate error: " + ", ".join(
                      f"{k} {'n/a' if v is None else f'{v:.2f}'}" for k, v in orders.items()), "",
                  "| H [ms] | coupling | extrap. | yaw-rate error [rad/s] | lateral error [m] | "
                  "peak yaw-rate bias [rad/s] | peak sideslip bias [rad] | final y bias [m] |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if r.get("adaptive"):
                continue
            if "error" in r:
                lines.append(f"| {r['step_size'] * 1000:g} | {r['coupling']} | {r['extrapolation']} | "
                             f"failed: {r['error']} | | | | |")
                continue
            lines.append(f"| {r['step_size'] * 1000:g} | {r['coupling']} | {r['extrapolation']} | "
                         f"{r['yaw_rate_max_error']:.3g} | {r['lateral_position_max_error']:.3g} | "
                         f"{r['peak_yaw_rate_bias']:+.3g} | {r['peak_sideslip_bias']:+.3g} | "
                         f"{r['final_lateral_position_bias']:+.3g} |")
        adaptive = [r for r in rows if r.get("adaptive")]
        if adaptive:
            lines += ["", "Adaptive step (Gauss-Seidel, step doubling with rollback):", "",
                      "| tolerance | yaw-rate error [rad/s] | lateral error [m] | accepted / rejected steps | "
                      "H min-max [ms] | wall time [s] |", "|---|---|---|---|---|---|"]
            for r in adaptive:
                if "error" in r:
                    lines.append(f"| {r['tolerance']:g} | failed: {r['error']} | | | | |")
                    continue
                lines.append(f"| {r['tolerance']:g} | {r['yaw_rate_max_error']:.3g} | "
                             f"{r['lateral_position_max_error']:.3g} | {r['accepted_steps']} / "
                             f"{r['rejected_steps']} | {r['step_size_min'] * 1000:.3g}-{r['step_size_max'] * 1000:.3g} "
                             f"| {r['wall_time_s']:.2f} |")
        lines.append("")
    lines += ["How to read the orders. Smooth-coupling theory says degree-k extrapolation converges at order "
              "k + 1. With the ECU and the steering robot sampled at fixed periods, the monolithic reference "
              "holds their outputs too, so Gauss-Seidel with zero-order hold reproduces it exactly whenever H "
              "divides both periods (errors at the solver's noise floor, left out of the fit), and "
              "extrapolating a piecewise-constant signal across a sample jump adds error instead of removing "
              "it. In the continuous variant, zero-order hold gives order 1 and linear extrapolation order 2; "
              "quadratic extrapolation stays at order 2 because the steering input has kinks (its slope jumps "
              "at the beginning and end of the steer, and at the dwell), and the switching of the ESC "
              "thresholds (its dead band) and tyre saturation lower the orders further on harsh manoeuvres.",
              "",
              "![error, sampled ESC](error_vs_step_sampled.png)", "",
              "![error, continuous ESC](error_vs_step_continuous.png)", "", "![trajectories](trajectories.png)", ""]
    return "\n".join(lines)
