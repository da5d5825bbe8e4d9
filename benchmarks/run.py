"""evesc benchmarks: the project's standard figures in one run, printed side by side and written to JSON.

    python3 tasks.py bench                     # the full set (30 s spans), about two minutes on 2 cores
    .venv/bin/python benchmarks/run.py --quick # 6 s spans, fewer sweep points: a quick look
    .venv/bin/python benchmarks/run.py --only cosim,overhead --repeat 3 --baseline old.json

Each figure is measured in a fresh interpreter (measure.py). Times are wall-clock (perf_counter) and the
machine is shared: --repeat N keeps the fastest of N runs per figure, and the load average before and after
is recorded beside the figures. Benchmarks print figures; they assert nothing.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SECTIONS = ("cosim", "overhead", "rhs", "mono", "libcosim", "sweep", "procedure", "build", "first_step",
            "command_line")

# Targets on a 2-core machine.
TARGET_REAL_TIME_FACTOR = 40.0          # Gauss-Seidel, three FMUs, H = 1 ms, 30 s simulated
TARGET_RUN_S = 0.6                      # `evesc run scenarios/sine_with_dwell.toml --no-plots`, start to exit
TARGET_RUN_PLOTS_S = 1.0                # the same with its plots
TARGET_HELP_S = 0.15                    # `evesc --help`
TARGET_OVERHEAD_US = 10.0               # master + FMI per FMU per step
TARGET_LIBCOSIM_RATIO = 3.0             # libcosim wall / evesc wall, same SSP, H and span
TARGET_MONO_S = 2.0                     # the monolithic sine with dwell (its 6 s)
# Two workers against one, whole commands, start-up included.
TARGET_SWEEP_SPEEDUP = 1.6
TARGET_FMVSS126_SPEEDUP = 1.7


def plan(quick: bool, repeat: int) -> list[tuple[str, str, dict]]:
    """(key, measurement, options) in the order they run."""
    span = 6.0 if quick else 30.0
    jobs = []
    for coupling in ("gauss-seidel", "jacobi"):
        for step in (0.001, 0.01):
            jobs.append((f"cosim/{coupling}/{step * 1000:g}ms", "cosim",
                         {"duration": span, "step": step, "coupling": coupling, "repeat": repeat}))
    # The same physics run as Python modules (EVESC_NATIVE=0), beside the compiled build (evesc.native).
    for coupling in ("gauss-seidel", "jacobi"):
        jobs.append((f"cosim/{coupling}/1ms/python", "cosim",
                     {"duration": span, "step": 0.001, "coupling": coupling, "repeat": repeat, "python": True}))
    for coupling in ("gauss-seidel", "jacobi"):
        jobs.append((f"cosim/{coupling}/1ms/dense", "cosim",
                     {"duration": span, "step": 0.001, "coupling": coupling, "repeat": repeat, "dense": True}))
    jobs.append(("overhead/gauss-seidel/1ms", "overhead",
                 {"duration": span, "step": 0.001, "coupling": "gauss-seidel", "repeat": repeat}))
    jobs.append(("rhs", "rhs", {"repeat": repeat}))
    jobs.append(("rhs/python", "rhs", {"repeat": repeat, "python": True}))
    for duration in sorted({6.0, span}):
        jobs.append((f"mono/{duration:g}s", "mono", {"duration": duration, "repeat": repeat}))
    jobs.append(("mono/6s/python", "mono", {"duration": 6.0, "repeat": repeat, "python": True}))
    for step in (0.001, 0.01):
        jobs.append((f"libcosim/{step * 1000:g}ms", "libcosim", {"duration": span, "step": step, "repeat": repeat}))
    jobs.append(("libcosim/1ms/dense", "libcosim", {"duration": span, "step": 0.001, "repeat": repeat, "dense": True}))
    points = 4 if quick else 8
    for workers in (1, 2):
        jobs.append((f"sweep/{workers}", "sweep", {"workers": workers, "points": points, "duration": 6.0}))
        jobs.append((f"sweep/local/{workers}", "sweep", {"workers": workers, "points": points, "duration": 6.0,
                                                          "on": "local"}))
    for name in ("sweep", "fmvss126"):
        for workers in (1, 2):
            jobs.append((f"procedure/{name}/{workers}", "procedure", {"name": name, "workers": workers,
                                                                      "repeat": repeat}))
    jobs.append(("build", "build", {"repeat": repeat}))
    jobs.append(("first_step", "first_step", {"step": 0.001}))
    jobs.append(("command_line", "command_line", {"repeat": max(3, repeat)}))
    return jobs


def measure(name: str, options: dict) -> dict:
    options = dict(options)
    env = {**os.environ, **({"EVESC_NATIVE": "0"} if options.pop("python", False) else {})}
    proc = subprocess.run([sys.executable, str(HERE / "measure.py"), name, json.dumps(options)],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version(),
            "platform": platform.platform()}


def reference_speed() -> float:
    """ns per iteration of a fixed pure-Python loop, fastest of five: how fast this machine runs Python now.

    Machines of one kind differ (one compiled right-hand side took half as long again on one as on another)
    and one machine drifts (benchmarks/machine_speed.py times this loop again and again), so the
    figures of two runs compare only beside their reference speeds.
    """
    import time
    best = float("inf")
    for _ in range(5):
        start, total = time.perf_counter(), 0
        for i in range(1_000_000):
            total += i
        best = min(best, time.perf_counter() - start)
    return best * 1e3   # s per 1e6 iterations -> ns per iteration


def _load() -> list[float] | None:
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=HERE, check=True).stdout.strip() + (
            "+dirty" if subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                       capture_output=True, text=True, cwd=HERE).stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def figures(results: dict) -> list[tuple[str, float | None, str, str]]:
    """(label, value, unit, target) rows of the printed table, derived from the raw results."""
    def get(key, field):
        r = results.get(key)
        return None if r is None or "error" in r else r.get(field)

    rows = []
    for coupling in ("gauss-seidel", "jacobi"):
        for step in ("1ms", "10ms"):
            target = f">= {TARGET_REAL_TIME_FACTOR:g}" if (coupling, step) == ("gauss-seidel", "1ms") else ""
            rows.append((f"co-simulation real-time factor, {coupling}, H = {step}",
                         get(f"cosim/{coupling}/{step}", "real_time_factor"), "x", target))
    rows.append(("co-simulation time per step, gauss-seidel, H = 1ms",
                 get("cosim/gauss-seidel/1ms", "us_per_step"), "us", ""))
    for coupling in ("gauss-seidel", "jacobi"):
        rows.append((f"  the same with the Python physics (EVESC_NATIVE=0), {coupling}, H = 1ms",
                     get(f"cosim/{coupling}/1ms/python", "real_time_factor"), "x", ""))
    for coupling in ("gauss-seidel", "jacobi"):
        target = f">= {TARGET_REAL_TIME_FACTOR:g}" if coupling == "gauss-seidel" else ""
        rows.append((f"  the same with solver.dense_output, {coupling}, H = 1ms",
                     get(f"cosim/{coupling}/1ms/dense", "real_time_factor"), "x", target))
    rows.append(("master + FMI cost per FMU per step (physics-less FMUs)",
                 get("overhead/gauss-seidel/1ms", "us_per_fmu_per_step"), "us", f"<= {TARGET_OVERHEAD_US:g}"))
    rows.append(("  per doStep made (set, step, get, routing; the ECU steps every 10 ms)",
                 get("overhead/gauss-seidel/1ms", "us_per_fmu_step"), "us", f"<= {TARGET_OVERHEAD_US:g}"))
    for key, code in (("rhs", "compiled"), ("rhs/python", "Python")):
        rows.append((f"vehicle right-hand side, one evaluation, {code}",
                     get(key, "derivatives_us"), "us", ""))
        rows.append((f"  the same with every output signal, {code}", get(key, "with_signals_us"), "us", ""))
    for key in sorted(k for k in results if k.startswith("mono/")):
        target = f"<= {TARGET_MONO_S:g}" if key == "mono/6s" else ""
        label = f"monolithic reference wall time, {key.split('/')[1]} simulated"
        rows.append((label + (", Python physics" if key.endswith("/python") else ""), get(key, "wall_s"), "s",
                     target))
    for step in ("1ms", "10ms"):
        lib = get(f"libcosim/{step}", "wall_s")
        for coupling in ("jacobi", "gauss-seidel"):
            ours = get(f"cosim/{coupling}/{step}", "wall_s")
            ratio = lib / ours if lib and ours else None
            # libcosim's algorithm is Jacobi: the like-for-like ratio carries the target.
            rows.append((f"libcosim / evesc {coupling} wall time, H = {step}", ratio, "x",
                         f">= {TARGET_LIBCOSIM_RATIO:g}" if coupling == "jacobi" else ""))
        rows.append((f"libcosim wall time, H = {step}", lib, "s", ""))
    lib, ours = get("libcosim/1ms/dense", "wall_s"), get("cosim/jacobi/1ms/dense", "wall_s")
    rows.append(("libcosim / evesc jacobi wall time, H = 1ms, both with solver.dense_output",
                 lib / ours if lib and ours else None, "x", f">= {TARGET_LIBCOSIM_RATIO:g}"))
    for workers in (1, 2):
        rows.append((f"sweep throughput, {workers} worker{'s' if workers > 1 else ''} on a Dask cluster (--scheduler; "
                     f"{get(f'sweep/{workers}', 'points')} runs of 6 s, H = 1 ms)",
                     get(f"sweep/{workers}", "runs_per_minute"), "runs/min", ""))
    rows.append(("  Dask cluster start-up, 2 workers (not in the throughput)", get("sweep/2", "startup_s"), "s", ""))
    for workers in (1, 2):
        where = "local worker processes, their start included" if workers > 1 else "in-process"
        rows.append((f"sweep throughput, {workers} worker{'s' if workers > 1 else ''} ({where}; "
                     f"{get(f'sweep/local/{workers}', 'points')} runs)",
                     get(f"sweep/local/{workers}", "runs_per_minute"), "runs/min", ""))
    for name, label, target in (("sweep", "evesc sweep, 16 points of the 6 s sine with dwell", TARGET_SWEEP_SPEEDUP),
                                ("fmvss126", "evesc fmvss126, the whole procedure", TARGET_FMVSS126_SPEEDUP)):
        one, two = get(f"procedure/{name}/1", "wall_s"), get(f"procedure/{name}/2", "wall_s")
        rows.append((f"{label}, wall with start-up, 1 worker (in-process)", one, "s", ""))
        rows.append((f"{label}, wall with start-up, 2 workers", two, "s", ""))
        rows.append((f"  2 workers against 1, {name}", one / two if one and two else None, "x", f">= {target:g}"))
    rows.append(("FMU build time (three FMUs)", get("build", "wall_s"), "s", ""))
    rows.append(("instantiate to first step, cold (extract, hash check, 3 FMUs)", get("first_step", "cold_s"), "s", ""))
    rows.append(("instantiate to first step, warm (FMUs already extracted)", get("first_step", "warm_s"), "s", ""))
    for key, label, target in (("run_no_plots", "`evesc run` sine with dwell, --no-plots, start to exit", TARGET_RUN_S),
                               ("run_plots", "  the same with its three plots", TARGET_RUN_PLOTS_S),
                               ("help", "`evesc --help`, start to exit", TARGET_HELP_S)):
        walls = get("command_line", f"{key}_s_all")
        rows.append((label, get("command_line", f"{key}_s"), "s", f"<= {target:g}"))
        rows.append(("    slowest of the runs", max(walls) if walls else None, "s", ""))
    return rows


def _met(value, target: str) -> str:
    if value is None or not target:
        return ""
    op, bound = target.split()
    ok = value >= float(bound) if op == ">=" else value <= float(bound)
    return "met" if ok else "NOT met"


def _fmt(value) -> str:
    if value is None:
        return "-"
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def print_table(results: dict, baseline: dict | None) -> None:
    rows = figures(results)
    before = {label: value for label, value, _, _ in figures(baseline["results"])} if baseline else {}
    width = max(len(r[0]) for r in rows)
    head = f"{'figure':<{width}}  {'value':>9} {'unit':<9}"
    if baseline:
        head += f" {'before':>9}"
    print(head + f"  {'target':<8} ")
    print("-" * (len(head) + 20))
    for label, value, unit, target in rows:
        line = f"{label:<{width}}  {_fmt(value):>9} {unit:<9}"
        if baseline:
            line += f" {_fmt(before.get(label)):>9}"
        print(line + f"  {target:<8} {_met(value, target)}")
    errors = {k: r["error"] for k, r in results.items() if "error" in r}
    for key, message in errors.items():
        print(f"  {key} failed: {message}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 s spans and 4 sweep points instead of 30 s and 8")
    ap.add_argument("--only", help=f"comma-separated sections to run, of {','.join(SECTIONS)}")
    ap.add_argument("--repeat", type=int, default=1, help="keep the fastest of N runs of each timed figure")
    ap.add_argument("--out", default=str(HERE / "results.json"), help="the JSON file to write")
    ap.add_argument("--baseline", help="an earlier results.json: printed as a 'before' column")
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else set(SECTIONS)
    unknown = only - set(SECTIONS)
    if unknown:
        ap.error(f"--only: unknown sections {sorted(unknown)}; choose from {','.join(SECTIONS)}")
    baseline = json.loads(Path(args.baseline).read_text()) if args.baseline else None

    jobs = [job for job in plan(args.quick, args.repeat) if job[1] in only]
    from evesc.fmi import build as fmu_build
    fmu_build.ensure_fmus()   # the repository's FMUs, rebuilt if the sources changed since they were built
    load_before = _load()
    speed_before = reference_speed()
    results = {}
    for i, (key, name, options) in enumerate(jobs, start=1):
        print(f"[{i}/{len(jobs)}] {key} ...", end=" ", flush=True, file=sys.stderr)
        results[key] = measure(name, options)
        r = results[key]
        print("failed" if "error" in r else f"{r.get('wall_s', 0):.2f} s", file=sys.stderr)
    report = {
        "command": " ".join([Path(sys.executable).name, "benchmarks/run.py",
                             *(argv if argv is not None else sys.argv[1:])]),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "commit": _commit(), "machine": machine(), "load_average_before": load_before,
        "load_average_after": _load(), "reference_ns_per_loop": [speed_before, reference_speed()],
        "quick": args.quick, "repeat": args.repeat,
        "results": results,
        "figures": [{"figure": label, "value": value, "unit": unit, "target": target, "met": _met(value, target)}
                    for label, value, unit, target in figures(results)],
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print()
    m = report["machine"]
    print(f"evesc benchmarks on {m['nproc']} cores, {m['cpu']}, Python {m['python']}; commit {report['commit']}; "
          f"load average {load_before[0]:.2f} before, {report['load_average_after'][0]:.2f} after"
          if load_before else "")
    before, after = report["reference_ns_per_loop"]
    print(f"reference speed (pure-Python loop, fastest of 5): {before:.0f} ns per iteration before, {after:.0f} after")
    codes = sorted({f"{k}: {r['physics_code']}" for k, r in results.items() if r.get("physics_code") == "python"
                    and not k.endswith("/python")})
    print("physics code: the compiled build (evesc.native) unless marked Python"
          + (f"; NOT compiled in {', '.join(codes)} (run `evesc native build`)" if codes else ""))
    print_table(results, baseline)
    print(f"\nwritten to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
