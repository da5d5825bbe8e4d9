"""evesc's co-simulation master: three FMI 2.0 co-simulation FMUs under fmpy.

simulate() reads like the standard's sequence: instantiate, setupExperiment, parameters,
enterInitializationMode; the initial exchange (exitInitializationMode); then at every communication point
the exchange and the observers, and a doStep over each communication step; terminate and free. What is
connected to what comes from the system table (system.py), how the FMUs exchange and advance from the
coupling (coupling.py: Gauss-Seidel, Jacobi, the adaptive step), who watches from the observers
(observers.py: the recorder, the real-time pacer), one FMU instance from component.py.
"""

from __future__ import annotations

import time as wallclock
from pathlib import Path

from ..fmi.on_demand import fmus
from ..support import interrupts
from . import c_executor
from .component import Component, CosimError
from .coupling import AdaptiveStep, GaussSeidel, Jacobi
from .observers import CsvStream, RealtimePacer, Recorder
from .plan import PythonExecutor
from .results import Result
from .scenario import Scenario
from .system import CONTROLLER, System, decimations, parameter_values

EXECUTORS = ("auto", "python")   # simulate(executor=...)


def simulate(scn: Scenario, fmu_dir: str | Path | None = None, debug: bool = False, realtime: bool = False,
             realtime_factor: float = 1.0, check_hash: bool = True, ecu: str | None = None,
             ecu_log: str | Path | None = None, csv: tuple[Path, int] | None = None, executor: str = "auto",
             system: System | None = None) -> Result:
    """Co-simulate the scenario; rows at every communication point, as the monolithic run.

    ecu: `can:INTERFACE:CHANNEL`, the CAN bus of the ECU that runs the controller instead of this one
    (can_ecu.py; on `virtual`, that ECU runs in this process); ecu_log: where the bus log goes (.asc, .blf, ...).
    csv: (path, every): timeseries.csv written during the run, every n-th row (CsvStream; the adaptive step
    hands its rows over at the end).
    executor: which executor runs the fixed-step plan: "auto", the C one where it can (c_executor.py: a plan
    without a Python-only operation, over FMUs with C calls), else the Python one (plan.py); "python", always
    the Python one. Both make the same calls: the results are the same to the bit.
    system: the FMUs and their connections (system.System; default: the system table's three).
    Ctrl-C (and SIGTERM) only set a flag while the FMUs live: the loop stops between steps, the FMUs are
    freed, then the signal is delivered (interrupts.py; a KeyboardInterrupt inside a slave crashes pythonfmu);
    a CSV helper that stalls is waited for only until such a signal. A CSV helper that dies leaves the run's
    result whole: the file is named in `Result.missing`.
    """
    with interrupts.deferred() as pending:
        system = System() if system is None else system
        paths = {**checked_fmus(fmu_dir, check_hash), **system.paths}   # evesc's FMUs, then the system's own
        n_steps = checked_steps(scn, realtime, ecu, executor)
        comps: dict[str, Component] = {}
        stream = None
        try:
            add_components(comps, system, paths, ecu, ecu_log)
            instantiate(comps, parameter_values(scn))
            if debug:
                print("\n".join(f"  {c.source}.{c.name} -> {c.target}.{c.name}" for c in system.connections))
            recorder = Recorder((comps[fmu.name].out_buf for fmu in system.fmus), system.columns)
            coupling = make_coupling(scn, comps, system)
            pacer = RealtimePacer(scn.cosim.step / realtime_factor, realtime_factor) if realtime else None
            stream = CsvStream(csv[0], recorder, csv[1], pending) if csv else None
            coupling.initialize()
            start = wallclock.perf_counter()
            if scn.cosim.adaptive:
                extra = run_adaptive(AdaptiveStep(coupling, comps, scn.cosim, sample_periods(scn, system), recorder),
                                     recorder, scn.duration, pending)
            else:
                observers = [o for o in (stream, pacer) if o is not None]
                # The pacer waits at every step: the C executor, which comes back every few hundred, is not
                # for it.
                in_c = executor == "auto" and pacer is None and c_executor.runs(coupling.plan)
                extra = run_fixed(coupling, recorder, observers, n_steps, scn.cosim.step, pending,
                                  c_executor.available() if in_c else None)
            wall = wallclock.perf_counter() - start
            extra.update(fmu_steps=sum(comp.steps for comp in comps.values()), coupling=scn.cosim.coupling,
                         connections=len(system.connections), **({"realtime": pacer.report()} if pacer else {}),
                         **({"remote_ecu": comps[CONTROLLER].report()} if ecu else {}))
            missing = stream.finish() if stream is not None else {}
            return recorder.result(wall, extra, missing)
        finally:
            if stream is not None:
                stream.abort()
            for comp in comps.values():
                comp.free()


def add_components(comps: dict[str, Component], system: System, paths: dict[str, Path], ecu: str | None,
                   ecu_log: str | Path | None = None) -> None:
    """Every FMU instance of the system into `comps`, in the table's order (the caller frees them)."""
    for fmu in system.fmus:
        if fmu.name not in paths:
            raise CosimError(f"{fmu.name}: no FMU file for it (System.paths names none)")
        comps[fmu.name] = component(fmu, paths[fmu.name], ecu, ecu_log)


def instantiate(comps: dict[str, Component], parameters: dict[str, dict[str, object]]) -> None:
    """FMU by FMU: fmi2Instantiate, fmi2SetupExperiment, the parameters, fmi2EnterInitializationMode."""
    for comp in comps.values():
        comp.call("fmi2Instantiate", comp.instantiate)
        comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
        comp.set_parameters(parameters.get(comp.name, {}))   # an FMU the scenario does not know: its defaults
        comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)


def run_fixed(coupling, recorder: Recorder, observers, n_steps: int, h: float, pending,
              in_c=None) -> dict:
    """The fixed step H: the coupling's plan (plan.py), its end operations at 0 (the initial point and its
    row), then for every step k its start operations at k H and its end operations at (k + 1) H (the last
    point only samples, for the last row); the rows are the plan's, into `recorder`, and the observers
    look after each point. in_c: c_executor.available(), to run the steps in C."""
    steps = PythonExecutor(coupling.plan, recorder.record)
    steps.end(0.0, h)
    for observer in observers:
        observer.observe(0, 0.0)
    if in_c is not None:
        c_executor.run(in_c, coupling.plan, recorder, observers, n_steps, h, pending)
    else:
        start, end = steps.start, steps.end
        for k in range(n_steps):
            pending.check()
            start(k * h, h)
            end((k + 1) * h, h)
            for observer in observers:
                observer.observe(k + 1, (k + 1) * h)
    # doSteps made (fmu_steps): the plant at every step, each sampled block at its instants, the final
    # point's sampling included.
    return {"steps": n_steps, "decimation": coupling.decimation}


def run_adaptive(stepper: AdaptiveStep, recorder: Recorder, end: float, pending) -> dict:
    """Attempts of the adaptive step until the end, then the exchange at the end for the last row."""
    t = 0.0
    while end - t > 1e-12 * max(1.0, end):
        pending.check()
        t += stepper.attempt(t, end)
    stepper.coupling.communicate(t, stepper.h)
    recorder.record(t)
    # doSteps made (fmu_steps): three trial steps of every FMU per attempt (the full step, then the two half
    # steps), accepted or rejected, and the final point's sampling.
    taken = stepper.steps_taken
    return {"steps": len(taken), "rejected_steps": stepper.rejected, "communication_points": 2 * len(taken) + 1,
            "step_size_min": min(taken) if taken else None, "step_size_max": max(taken) if taken else None}


def checked_fmus(fmu_dir, check_hash: bool) -> dict[str, Path]:
    """The FMUs' paths; each must exist and (check_hash) be built from the installed physics."""
    paths = fmus(fmu_dir)
    for path in paths.values():
        if not path.exists():
            raise CosimError(f"{path}: FMU not found; build the FMUs with `evesc build`")
    if check_hash:
        from ..fmi.provenance import check_fmu_hash
        for path in paths.values():
            check_fmu_hash(path)
    return paths


def checked_steps(scn: Scenario, realtime: bool, ecu: str | None, executor: str = "auto") -> int:
    """The number of fixed communication steps; refuses what the chosen algorithm cannot do."""
    if executor not in EXECUTORS:
        raise CosimError(f"executor {executor!r}: expected one of {', '.join(EXECUTORS)}")
    h, adaptive = scn.cosim.step, scn.cosim.adaptive
    n_steps = int(round(scn.duration / h))
    if not adaptive and abs(n_steps * h - scn.duration) > 1e-9 * max(1.0, scn.duration):
        raise CosimError(f"duration {scn.duration} s is not a whole number of steps H = {h} s")
    if adaptive and scn.cosim.coupling == "jacobi":
        raise CosimError("the adaptive step is implemented for Gauss-Seidel coupling only")
    if adaptive and realtime:
        raise CosimError("--realtime needs a fixed communication step")
    if adaptive and ecu:
        raise CosimError("the adaptive step rolls back FMU states, which a remote ECU does not offer")
    return n_steps


def component(fmu, path: Path, ecu: str | None, ecu_log: str | Path | None = None):
    """The FMU instance, or for the controller with `ecu` given, its stand-in on the ECU's CAN bus."""
    if fmu.name == CONTROLLER and ecu:
        from .can_ecu import CanController
        return CanController(ecu, log_path=ecu_log, fmu_path=path)
    return Component(fmu.name, path, fmu.inputs, fmu.outputs)


def make_coupling(scn: Scenario, comps: dict[str, Component], system: System) -> GaussSeidel | Jacobi:
    """The scenario's coupling over the instantiated components (the adaptive step: Gauss-Seidel with every
    block stepping at every point, which aligns its steps to their sample instants instead)."""
    cfg = scn.cosim
    every = {name: 1 for name in comps} if cfg.adaptive else decimations(scn, cfg.step, system.fmus)
    return (Jacobi if cfg.coupling == "jacobi" else GaussSeidel)(comps, cfg.extrapolation, every, cfg.step,
                                                                 system.fmus, system.connections)


def sample_periods(scn: Scenario, system: System) -> list[float]:
    """The sample periods of the sampled blocks."""
    return [fmu.sample_period(scn) for fmu in system.fmus if fmu.sample_period_key is not None]
