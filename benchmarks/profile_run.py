"""Where the time of one `evesc run` of the sine with dwell goes (benchmarks/NOTES.md).

    .venv/bin/python benchmarks/profile_run.py [--repeat 3]

1. Its phases in this one process, one after another as a run without helpers would do them: imports (numpy,
   fmpy, the rest), FMU extraction, the co-simulation, formatting timeseries.csv, the criteria, importing
   matplotlib and drawing the three plots.
2. The co-simulation loop of real `evesc run` commands (summary.json's wall_time_s), with --no-plots and with
   the plot process importing matplotlib beside it, --repeat times each: what the second vCPU is worth.
3. Where a real `evesc run` with its plots waits, --repeat times: the steps (master.run_fixed), finishing
   timeseries.csv (CsvStream.finish: the helper's last rows), handing the results to the plot helper
   (PlotProcess.draw) and waiting for its plots (PlotProcess.wait), and the whole command in-process.
Printed figures; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "sine_with_dwell.toml"


def phases(fmu_dir: str) -> list[tuple[str, float]]:
    code = f"""
import time, sys, json
t = [time.perf_counter()]
marks = []
def mark(name):
    t.append(time.perf_counter()); marks.append((name, t[-1] - t[-2]))
import numpy; mark("import numpy")
import fmpy.fmi2; mark("import fmpy")
from evesc import api; from evesc.cosim import component, master; mark("import evesc (api, master)")
from evesc.fmi.build import fmu_paths
for p in fmu_paths({fmu_dir!r}).values(): extracted_fmus.unzipped(p)
mark("extract the three FMUs")
scn = api.load_scenario({str(SCENARIO)!r})
r = api.run(scn, mode="cosim", fmu_dir={fmu_dir!r}); mark("co-simulation (set-up and loop)")
from evesc.support.csv_rows import format_rows
format_rows(r.data.ravel().tolist(), r.data.shape[1]); mark("format timeseries.csv")
api.summarize(r, scn); mark("criteria and metrics")
from evesc.analysis import plots; mark("import matplotlib (analysis.plots)")
import tempfile; from pathlib import Path
plots.run_plots({{"x": r}}, Path(tempfile.mkdtemp()), title="t"); mark("draw the three plots")
from evesc.analysis import plotter
if hasattr(plotter, "draw_in_parallel"):   # since 97f8a8f
    plotter.draw_in_parallel(plots.run_plot_jobs({{"x": r}}, Path(tempfile.mkdtemp()), title="t"))
    mark("draw them at once (the plot helper's way)")
print(json.dumps(marks))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def loop_walls(fmu_dir: str, plots: bool, repeat: int) -> list[float]:
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            command = [str(Path(sys.executable).with_name("evesc")), "run", str(SCENARIO), "--fmu-dir", fmu_dir,
                       "--out", tmp, *([] if plots else ["--no-plots"])]
            subprocess.run(command, check=True, capture_output=True)
            walls.append(json.loads((Path(tmp) / "summary.json").read_text())["wall_time_s"])
    return walls


def waits(fmu_dir: str) -> list[tuple[str, float]]:
    code = f"""
import time, json, tempfile
start = time.perf_counter()
from evesc import cli
from evesc.analysis import plotter
from evesc.cosim import master, observers
took = {{}}
def timed(owner, name, label):
    function = getattr(owner, name)
    def wrapper(*args, **kwargs):
        begun = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            took[label] = took.get(label, 0.0) + time.perf_counter() - begun
    setattr(owner, name, wrapper)
timed(master, "run_fixed", "the steps (master.run_fixed)")
timed(observers.CsvStream, "finish", "finishing timeseries.csv (CsvStream.finish)")
timed(plotter.PlotProcess, "draw", "handing the results to the plot helper")
timed(plotter.PlotProcess, "wait", "waiting for the plots")
cli.main(["run", {str(SCENARIO)!r}, "--fmu-dir", {fmu_dir!r}, "--out", tempfile.mkdtemp()])
took["the command in-process (interpreter start excluded)"] = time.perf_counter() - start
print(json.dumps(sorted(took.items())))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from evesc.fmi.build import build_fmus
    with tempfile.TemporaryDirectory() as fmu_dir:
        build_fmus(fmu_dir)
        print("phases of one run, in one process:")
        for name, seconds in phases(fmu_dir):
            print(f"  {name:36s} {seconds:6.3f} s")
        for plots in (False, True):
            walls = loop_walls(fmu_dir, plots, args.repeat)
            label = "with the plot process beside it" if plots else "--no-plots"
            print(f"co-simulation loop of `evesc run`, {label}: {min(walls):.3f}-{max(walls):.3f} s")
        runs = [dict(waits(fmu_dir)) for _ in range(args.repeat)]
        print("where `evesc run` with its plots waits (range over the runs):")
        for name in runs[0]:
            values = [run[name] for run in runs]
            print(f"  {name:48s} {min(values):6.3f}-{max(values):6.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
