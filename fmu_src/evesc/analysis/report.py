"""report.md beside a run's files: the headline criteria table, the plots and the parameters that differ
from the defaults. Markdown only; the numbers come from the summaries the runs wrote."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

from ..cosim.results import atomic_write
from ..cosim.scenario import Scenario
from ..support.outputs import REPORT_MARKER

# Plot files a run writes (plots.run_plots), with their captions.
RUN_PLOTS = (("path.png", "Path on the road plane"),
             ("speed_radius.png", "Speed and turn radius (the paper's Fig. 11)"),
             ("yaw_rate.png", "Yaw rate against its reference"))


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table cell: n/a for None, booleans as yes/no, floats with `digits` significant digits."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def parameter_differences(scn: Scenario) -> list[tuple[str, Any, Any]]:
    """(SECTION.KEY, value, default) of every resolved parameter that differs from the built-in default."""
    return [(f"{section}.{key}", value, default)
            for section, changed in scn.differences_from_defaults().items()
            for key, (value, default) in changed.items()]


def parameters_section(scn: Scenario) -> list[str]:
    diffs = parameter_differences(scn)
    lines = ["## Parameters that differ from the defaults", ""]
    if not diffs:
        return lines + ["None: the paper's car on the default road, driver and controller.", ""]
    lines += ["| parameter | value | default |", "|---|---|---|"]
    lines += [f"| `{key}` | {fmt(value, 6)} | {fmt(default, 6)} |" for key, value, default in diffs]
    return lines + [""]


def criteria_table(rows: dict[str, dict[str, dict]]) -> list[str]:
    """One row per criterion and one column per run label: value, limit and verdict."""
    names: list[str] = []
    for found in rows.values():
        names += [n for n in found if n not in names]
    if not names:
        return ["No pass/fail criteria apply to this manoeuvre (see the metrics in summary.json).", ""]
    labels = list(rows)
    limit_of = {n: next(found[n].get("limit") for found in rows.values() if n in found) for n in names}
    lines = ["| criterion | limit | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for name in names:
        cells = []
        for label in labels:
            c = rows[label].get(name)
            cells.append("" if c is None else f"{fmt(c['value'])} {'pass' if c['pass'] else '**FAIL**'}")
        lines.append(f"| `{name}` | {fmt(limit_of[name])} | " + " | ".join(cells) + " |")
    return lines + [""]


def plots_section(plots: Iterable[tuple[str, str]], folder: Path) -> list[str]:
    lines = ["## Plots", ""]
    for name, caption in plots:
        if (Path(folder) / name).exists():
            lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    return lines


def run_report(summary: dict[str, Any], scn: Scenario, folder: Path) -> str:
    """report.md of one `evesc run`."""
    esc = "on" if summary["esc"] else "off"
    lines = [f"# {summary['scenario']}: {summary['mode']}, ESC {esc}", "",
             f"Yaw control {esc}; ABS {'on' if summary.get('abs', True) else 'off'}; traction control "
             f"{'on' if summary.get('tcs', True) else 'off'}.", ""]
    if summary.get("description"):
        lines += [summary["description"], ""]
    verdict = "passed" if summary["passed"] else "**failed**"
    code = summary.get("physics_code", "python")
    lines += [f"{summary['duration']:g} s simulated in {summary['wall_time_s']:.2f} s ({code} physics code); "
              f"{verdict}.", "",
              "## Criteria", ""]
    lines += criteria_table({f"{summary['mode']}, ESC {esc}": summary["criteria"]})
    m = summary["metrics"]
    lines += ["## Headline metrics", "", "| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {fmt(v)} |" for k, v in m.items()]
    lines += [""] + plots_section(RUN_PLOTS, folder) + parameters_section(scn)
    return "\n".join(lines)


def comparison_report(comparison: dict[str, Any], scn: Scenario, folder: Path) -> str:
    """report.md of `evesc run --compare-esc`: the criteria side by side, what the ESC changes, the plots."""
    lines = [f"# {comparison['scenario']}: ESC on against off ({comparison['mode']})", ""]
    if comparison.get("description"):
        lines += [comparison["description"], ""]
    verdicts = ", ".join(f"ESC {s}: {'passed' if v else '**failed**'}" for s, v in comparison["passed"].items())
    lines += [f"{verdicts}.", "", "## Criteria", ""]
    lines += criteria_table({f"ESC {s}": c for s, c in comparison["criteria"].items()})
    lines += ["## What the ESC changes", "", "| metric | ESC on | ESC off | reduction with ESC |", "|---|---|---|---|"]
    for key, e in comparison["esc_effect"].items():
        reduction = "n/a" if e["reduction"] is None else f"{e['reduction']:.0%}"
        lines.append(f"| `{key}` | {fmt(e['on'])} | {fmt(e['off'])} | {reduction} |")
    lines += [""] + plots_section((("path.png", "Both paths, with the paths their reference yaw rates would "
                                                "give (dotted; the paper's Fig. 12)"),) + RUN_PLOTS[1:], folder)
    lines += ["Each run's files (timeseries.csv, summary.json, report.md, plots) are in `esc_on/` and "
              "`esc_off/`.", ""]
    lines += [line for line in parameters_section(scn) if "`esc.enabled`" not in line]  # on and off by design
    return "\n".join(lines)


def write_report(text: str, folder: Path) -> Path:
    """report.md in `folder`, its first line REPORT_MARKER (the command line refuses to overwrite a report.md
    without it: outputs.lock_output_dir)."""
    path = Path(folder) / "report.md"
    atomic_write(path, lambda handle: handle.write(f"{REPORT_MARKER}\n{text}"))
    return path
