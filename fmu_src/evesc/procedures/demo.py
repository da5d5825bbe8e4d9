"""The main job on built-in defaults: build the FMUs, run the sine with dwell with and without ESC,
in co-simulation and monolithically, and write the plots and a report."""

from __future__ import annotations

from pathlib import Path

from .. import api, native
from ..analysis import plots
from ..analysis.criteria import (
    LATERAL_DISPLACEMENT_LIMIT,
    LATERAL_DISPLACEMENT_TIME,
    YAW_RATIO_1_75S_LIMIT,
    YAW_RATIO_1S_LIMIT,
)
from ..analysis.report import RUN_PLOTS, plots_section, write_report
from ..cosim.results import Result, write_json
from ..cosim.scenario import Scenario
from .compare import errors


def main_job(out: Path, fmu_dir: str | Path | None = None, scenario: Scenario | None = None) -> dict:
    from ..fmi.on_demand import build_fmus
    out = Path(out)
    built = build_fmus(fmu_dir)
    print("built " + ", ".join(str(p) for p in built.values()))
    base = scenario or Scenario(name="sine_with_dwell",
                                description="FMVSS 126 sine with dwell at 80 km/h (built-in defaults)")
    runs: dict[str, Result] = {}
    summaries: dict[str, dict] = {}
    for esc in (True, False):
        scn = base.with_overrides({"esc.enabled": esc})
        for mode in ("cosim", "mono"):
            label = f"{mode}, ESC {'on' if esc else 'off'}"
            result = api.run(scn, mode=mode, fmu_dir=fmu_dir)
            summaries[label] = api.write_run(result, scn, out / f"{mode}_esc_{'on' if esc else 'off'}")
            runs[label] = result
            print(f"{label}: {'passed' if summaries[label]['passed'] else 'failed'} "
                  f"({result.wall_time_s:.2f} s wall)")
    plots.run_plots(runs, out, title=base.name)
    agreement = {
        esc: {**errors(runs[f"cosim, ESC {esc}"], runs[f"mono, ESC {esc}"]),
              "peak_yaw_rate_mono": summaries[f"mono, ESC {esc}"]["metrics"]["peak_yaw_rate"]}
        for esc in ("on", "off")}
    report = {"runs": {k: {key: v[key] for key in ("mode", "esc", "passed", "criteria", "metrics", "wall_time_s")}
                       for k, v in summaries.items()},
              "cosim_vs_mono": agreement}
    write_json(report, out / "demo.json")
    path = write_report(_report_markdown(base, summaries, agreement, out), out)
    print(f"report: {path}")
    return report


def _report_markdown(scn: Scenario, summaries: dict, agreement: dict, folder: Path) -> str:
    """report.md: the FMVSS 126 criteria of the four runs, co-simulation against monolithic, the plots in
    `folder`."""
    lines = [f"# {scn.name}: ESC on against off, co-simulation against monolithic", "",
             scn.description, "",
             f"Communication step H = {scn.cosim.step * 1000:g} ms ({scn.cosim.coupling}, extrapolation "
             f"{scn.cosim.extrapolation}); ECU period {scn.esc.sample_time * 1000:g} ms; road mu = {scn.road.mu}. "
             f"Physics code: {native.describe()} (`evesc native status`).",
             "", "## FMVSS 126 criteria", "",
             f"| run | yaw ratio at COS+1.00 s (<= {YAW_RATIO_1S_LIMIT:.2f}) | yaw ratio at COS+1.75 s "
             f"(<= {YAW_RATIO_1_75S_LIMIT:.2f}) | lateral displacement at BOS+{LATERAL_DISPLACEMENT_TIME:.2f} s "
             f"(>= {LATERAL_DISPLACEMENT_LIMIT:.2f} m) | verdict | wall time |",
             "|---|---|---|---|---|---|"]
    for label, s in summaries.items():
        c = s["criteria"]

        def cell(key, fmt="{:.3f}"):
            entry = c.get(key)
            if entry is None or entry["value"] is None:
                return "n/a"
            return fmt.format(entry["value"]) + ("" if entry["pass"] else " (fail)")
        lines.append(f"| {label} | {cell('yaw_ratio_1s')} | {cell('yaw_ratio_1_75s')} | "
                     f"{cell('lateral_displacement', '{:.2f} m')} | {'pass' if s['passed'] else 'FAIL'} | "
                     f"{s['wall_time_s']:.2f} s |")
    lines += ["", "## Co-simulation against the monolithic reference", "",
              "| ESC | max yaw-rate difference | relative to the peak | max lateral-position difference |",
              "|---|---|---|---|"]
    for esc, a in agreement.items():
        rel = a["yaw_rate_max_error"] / a["peak_yaw_rate_mono"] if a["peak_yaw_rate_mono"] else float("nan")
        lines.append(f"| {esc} | {a['yaw_rate_max_error']:.3g} rad/s | {rel:.3%} | "
                     f"{a['lateral_position_max_error'] * 100:.3g} cm |")
    lines += ["", *plots_section(RUN_PLOTS, folder),
              "Each run's files (timeseries.csv, summary.json, plots) are in the folders beside this report.", ""]
    return "\n".join(lines)
