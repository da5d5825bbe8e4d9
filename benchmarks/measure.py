"""One benchmark measurement per call, each meant to run in a fresh interpreter (run.py starts one per figure).

    python benchmarks/measure.py NAME '{"option": value, ...}'   # prints one JSON object

A fresh process per figure keeps the measurements independent: no FMU already extracted or imported, no
module cached by an earlier figure, and the pythonfmu slave modules of one kind of FMU never meet another's.
Wall times are time.perf_counter(); cpu_s is the process's CPU time (less sensitive to other load).
"""

from __future__ import annotations

import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO = "scenarios/sine_with_dwell.toml"


def scenario(duration: float, step: float | None = None, coupling: str | None = None, dense: bool = False):
    from evesc import api
    overrides = [f"duration={duration}"]
    if dense:
        overrides.append("solver.dense_output=true")
    if step is not None:
        overrides.append(f"cosim.step={step}")
    if coupling is not None:
        overrides.append(f"cosim.coupling={coupling}")
    return api.load_scenario(_repository() / SCENARIO, overrides)


def _repository() -> Path:
    from evesc.fmi import build as fmu_build
    return fmu_build.source_root() or Path.cwd()


def _best(run, repeat: int) -> dict:
    """The fastest of `repeat` runs (the least disturbed by other load), with every wall time kept."""
    results = [run() for _ in range(max(1, repeat))]
    best = min(results, key=lambda r: r["wall_s"])
    return {**best, "wall_s_all": [r["wall_s"] for r in results]}


def cosim(duration: float, step: float, coupling: str, repeat: int = 1, fmu_dir: str | None = None,
          dense: bool = False) -> dict:
    """The master's stepping loop (initialisation excluded: Result.wall_time_s) over the real FMUs;
    dense: with the vehicle's solver.dense_output."""
    from evesc import api
    scn = scenario(duration, step, coupling, dense)
    api.run(scenario(10 * step, step, coupling, dense), mode="cosim", fmu_dir=fmu_dir)  # extract, import once

    def once():
        cpu = time.process_time()
        result = api.run(scn, mode="cosim", fmu_dir=fmu_dir)
        steps = result.extra["steps"]
        return {"wall_s": result.wall_time_s, "cpu_s": time.process_time() - cpu, "steps": steps,
                "fmu_steps": result.extra.get("fmu_steps", 3 * steps),
                "real_time_factor": duration / result.wall_time_s, "us_per_step": result.wall_time_s / steps * 1e6}
    return _best(once, repeat)


def overhead(duration: float, step: float, coupling: str = "gauss-seidel", repeat: int = 1) -> dict:
    """The same loop over the physics-less twins (null_fmus.py): master + FMI + slave bookkeeping, per FMU and
    communication step, and per doStep made (the multirate master steps the ECU once per sample period)."""
    sys.path.insert(0, str(HERE))
    from null_fmus import build_null_fmus
    with tempfile.TemporaryDirectory(prefix="evesc-bench-null-") as tmp:
        build_null_fmus(tmp)
        result = cosim(duration, step, coupling, repeat, fmu_dir=tmp)
    result["us_per_fmu_per_step"] = result["us_per_step"] / 3
    result["us_per_fmu_step"] = result["wall_s"] / result["fmu_steps"] * 1e6
    return result


def mono(duration: float, repeat: int = 1) -> dict:
    """The monolithic reference (Result.wall_time_s: its integration loop)."""
    from evesc import api
    scn = scenario(duration)

    def once():
        cpu = time.process_time()
        result = api.run(scn, mode="mono")
        return {"wall_s": result.wall_time_s, "cpu_s": time.process_time() - cpu,
                "rhs_evaluations": result.extra.get("rhs_evaluations")}
    return _best(once, repeat)


def libcosim(duration: float, step: float, repeat: int = 1, dense: bool = False) -> dict:
    """libcosim (Open Simulation Platform) on the exported SSP, every output observed (as evesc records)."""
    from evesc.cosim import ssp
    scn = scenario(duration, step, "jacobi", dense)
    with tempfile.TemporaryDirectory(prefix="evesc-bench-ssp-") as tmp:
        archive = ssp.export_ssp(scn, Path(tmp) / "system.ssp")

        def once():
            cpu = time.process_time()
            run = ssp.run_with_libcosim(archive, duration=duration, step_size=step)
            return {"wall_s": run.wall_time_s, "cpu_s": time.process_time() - cpu, "steps": int(round(duration / step)),
                    "us_per_step": run.wall_time_s / round(duration / step) * 1e6}
        return _best(once, repeat)


def sweep(workers: int, points: int, duration: float, on: str = "dask") -> dict:
    """evesc.procedures.sweep.sweep over `points` runs: runs per minute.

    `on="dask"`: on a Dask LocalCluster of `workers` processes, what `--scheduler` connects to. The cluster is
    started first and its workers import evesc (what a long sweep pays once); the sweep then runs on it through
    its scheduler address, so `runs_per_minute` is the throughput of the runs themselves (FMU extraction per
    worker, scheduling, summaries and runs.csv included) and `startup_s` is apart. `on="local"`: what
    `--workers` does, local worker processes (in this process for one), their start included.
    """
    from evesc.procedures import sweep as sweeper
    scn = scenario(duration)
    amplitudes = [round(2.0 + 3.0 * i / max(1, points // 2 - 1), 3) for i in range(max(1, points // 2))]
    grid = {"esc.enabled": [True, False], "driver.amplitude": amplitudes}
    n = len(sweeper.grid_points(grid))
    startup = 0.0
    with contextlib.ExitStack() as stack:
        pool = {"workers": workers}
        if on == "dask":
            from dask.distributed import Client, LocalCluster
            start = time.perf_counter()
            cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                       dashboard_address=None))
            stack.enter_context(Client(cluster)).run(_warm_up)
            startup = time.perf_counter() - start
            pool = {"scheduler": cluster.scheduler_address}
        with tempfile.TemporaryDirectory(prefix="evesc-bench-sweep-") as tmp:
            start = time.perf_counter()
            rows = sweeper.sweep(scn, grid, Path(tmp), progress=False, **pool)
            wall = time.perf_counter() - start
    failed = [r for r in rows if r.get("error")]
    return {"wall_s": wall, "startup_s": startup, "points": n, "failed": len(failed),
            "runs_per_minute": 60.0 * n / wall,
            "run_wall_s_mean": sum(float(r["wall_time_s"]) for r in rows) / len(rows)}


def _warm_up():
    import evesc.api
    import evesc.cosim.master
    import evesc.cosim.monolithic
    import evesc.procedures.sweep  # noqa: F401


def procedure(name: str, workers: int, repeat: int = 1) -> dict:
    """The wall time of a whole `evesc` command as a user types it, interpreter and worker start-up, FMU
    extraction, the runs and the files included: `sweep` over 16 points of the 6 s sine with dwell, or the
    whole FMVSS 126 procedure (co-simulation)."""
    import subprocess

    import evesc.physics  # noqa: F401  (chooses the physics code the command's runs use, for physics_code)
    command = {"sweep": ["sweep", SCENARIO, "--grid", "road.mu=0.5,0.7,0.9,1.0",
                         "--grid", "driver.amplitude=2,2.5,3,3.5"],
               "fmvss126": ["fmvss126"]}[name]
    evesc = Path(sys.executable).with_name("evesc")

    def once():
        with tempfile.TemporaryDirectory(prefix="evesc-bench-procedure-") as tmp:
            start = time.perf_counter()
            subprocess.run([str(evesc), *command, "--workers", str(workers), "--no-progress", "--out", tmp],
                           check=True, cwd=_repository(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            return {"wall_s": time.perf_counter() - start}
    return _best(once, repeat)


def rhs(repeat: int = 1, evaluations: int = 20000) -> dict:
    """One evaluation of the vehicle's right-hand side (vehicle.derivatives) and of the right-hand side with
    every output signal (derivatives_and_signals), in a turn with every wheel slipping: the unit of the
    solver's cost (six evaluations per 1 ms step)."""
    from evesc.physics import vehicle
    from evesc.physics.parameters import RoadParams, VehicleParams
    p, road = VehicleParams(), RoadParams()
    state = vehicle.initial_state(22.0, p)
    state[1:3] = [0.3, 0.2]
    state[6] *= 1.02
    state[10], state[14], state[18], state[19] = 50.0, 30.0, 0.5, 2.0
    inputs = [0.05, 100.0, 100.0, 100.0, 100.0, 0.0, 0.0, 50.0, 0.0]

    def once():
        start = time.perf_counter()
        for _ in range(evaluations):
            vehicle.derivatives(state, inputs, p, road)
        middle = time.perf_counter()
        for _ in range(evaluations):
            vehicle.derivatives_and_signals(state, inputs, p, road)
        end = time.perf_counter()
        return {"wall_s": end - start, "derivatives_us": (middle - start) / evaluations * 1e6,
                "with_signals_us": (end - middle) / evaluations * 1e6}
    return _best(once, repeat)


def build(repeat: int = 1) -> dict:
    """evesc.fmi.build.build_fmus into a temporary folder: the three FMUs."""
    from evesc.fmi.build import build_fmus

    def once():
        with tempfile.TemporaryDirectory(prefix="evesc-bench-build-") as tmp:
            start = time.perf_counter()
            build_fmus(tmp)
            return {"wall_s": time.perf_counter() - start}
    return _best(once, repeat)


def first_step(step: float = 0.001) -> dict:
    """From nothing to the first communication step done: hash check, extraction, instantiation,
    parameters, initialisation and one doStep of each FMU. Cold: first run in this process, with the FMUs not
    extracted yet (an empty cache of extracted FMUs, as on a new machine or after a build); warm: the next run
    in the same process."""
    import os

    from evesc import api
    from evesc.support import extracted_fmus
    scn = scenario(step, step)
    figures = {}
    with tempfile.TemporaryDirectory() as cache:
        os.environ[extracted_fmus.EXTRACTED_VARIABLE] = cache   # an empty cache of extracted FMUs
        for label in ("cold", "warm"):
            start = time.perf_counter()
            api.run(scn, mode="cosim")
            figures[f"{label}_s"] = time.perf_counter() - start
        del os.environ[extracted_fmus.EXTRACTED_VARIABLE]
    return {"wall_s": figures["cold_s"], **figures}


def command_line(repeat: int = 3) -> dict:
    """What a user waits for at the prompt: `evesc --help`, and `evesc run` of the sine with dwell (6 s, H = 1 ms)
    without and with its plots, each a fresh process timed from start to exit (imports, FMU extraction, the
    run, the files). FMUs built beforehand; one untimed run first warms the file cache. Every wall time kept."""
    import os
    import subprocess

    from evesc.fmi.build import build_fmus
    evesc = str(Path(sys.executable).with_name("evesc"))
    with tempfile.TemporaryDirectory() as tmp:
        build_fmus(tmp)
        run = [evesc, "run", str(_repository() / SCENARIO), "--fmu-dir", tmp, "--out", os.path.join(tmp, "out")]
        commands = {"help": [evesc, "--help"], "run_no_plots": [*run, "--no-plots"], "run_plots": run}
        subprocess.run(commands["run_plots"], check=True, capture_output=True)
        figures: dict = {}
        for key, command in commands.items():
            walls = []
            for _ in range(max(1, repeat)):
                start = time.perf_counter()
                subprocess.run(command, check=True, capture_output=True)
                walls.append(time.perf_counter() - start)
            figures[f"{key}_s"], figures[f"{key}_s_all"] = min(walls), walls
    return {"wall_s": figures["run_no_plots_s"], **figures}


MEASUREMENTS = {f.__name__: f for f in (cosim, overhead, rhs, mono, libcosim, sweep, procedure, build,
                                        first_step, command_line)}

if __name__ == "__main__":
    name, options = sys.argv[1], json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    figures = MEASUREMENTS[name](**options)
    from evesc import native
    figures["physics_code"] = "native" if native.active_build is not None else "python"
    print(json.dumps(figures))
