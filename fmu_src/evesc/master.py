"""evesc's co-simulation master: three FMI 2.0 co-simulation FMUs under fmpy, at a fixed step H.

The loop reads like the standard's sequence: instantiate, setupExperiment,
enterInitializationMode, parameters, a consistent initial exchange in
Gauss-Seidel order (vehicle, driver, controller, each leaving initialisation
once its inputs are set), then the communication steps, terminate and free.
Connections follow from the variable names (every input has the name of the
output that feeds it) and are held as explicit data. Inputs of the continuous
plant are extrapolated in the master (pythonfmu has no input derivatives) to the
middle of the step they are held over. A recorder beside the stepping keeps one
row per communication point, with the columns of the monolithic run.

The inner loop calls fmi2SetReal / fmi2DoStep / fmi2GetReal directly on
preallocated ctypes arrays (fmi.md: the floor cost of a pythonfmu FMU).
"""

from __future__ import annotations

import struct
import time as wallclock
from pathlib import Path

import numpy as np

from . import interrupts
from .component import Component, CosimError
from .fmu_build import fmu_paths
from .results import Result
from .scenario import Scenario
from .schedule import next_sample_time
from .signals import COLUMNS
from .system import CONNECTIONS, FMU_NAMES, BY_NAME, decimation, parameter_values

_SPIN_WINDOW = 0.0003  # s: the real-time pacer busy-waits the last part of each step


class Extrapolator:
    """Polynomial extrapolation of order 0, 1 or 2 of sampled values to a later time."""

    def __init__(self, order: int):
        self.order = order
        self.times: list[float] = []
        self.values: list[list[float]] = []

    def save(self) -> tuple[list[float], list[list[float]]]:
        """A copy of the sample history, for restore() when the FMU states are rolled back."""
        return list(self.times), [list(v) for v in self.values]

    def restore(self, saved: tuple[list[float], list[list[float]]]) -> None:
        """The history as save() returned it (copied again: one saved history may be restored twice)."""
        times, values = saved
        self.times, self.values = list(times), [list(v) for v in values]

    def push(self, t: float, values) -> None:
        self.times.append(t)
        self.values.append(list(values))
        if len(self.times) > self.order + 1:
            del self.times[0], self.values[0]

    def at(self, t: float) -> list[float]:
        n = len(self.times)
        order = min(self.order, n - 1)
        if order == 0:
            return self.values[-1]
        if order == 1:
            (t0, t1), (v0, v1) = self.times[-2:], self.values[-2:]
            w = (t - t1) / (t1 - t0)
            return [b + w * (b - a) for a, b in zip(v0, v1)]
        (t0, t1, t2), (v0, v1, v2) = self.times, self.values
        # Lagrange weights of the quadratic through the last three samples.
        l0 = (t - t1) * (t - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (t - t0) * (t - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (t - t0) * (t - t1) / ((t2 - t0) * (t2 - t1))
        return [l0 * a + l1 * b + l2 * c for a, b, c in zip(v0, v1, v2)]


_TIME = struct.Struct("d")


class Recorder:
    """Rows of (time, plant outputs, driver outputs, controller outputs), separate from the stepping.

    A row is kept as the raw bytes of the exchange buffers (one copy, no float objects, nothing for the
    garbage collector to traverse) and decoded once, at the end.
    """

    def __init__(self, components: dict[str, Component]):
        self.buffers = [components[n].out_buf for n in FMU_NAMES]
        self.width = 1 + sum(len(b) for b in self.buffers)
        self.rows: list[bytes] = []

    def snapshot(self, t: float) -> bytes:
        v, d, c = self.buffers
        return b"".join((_TIME.pack(t), v, d, c))

    def record(self, t: float) -> None:
        self.rows.append(self.snapshot(t))

    def result(self, wall_time_s: float, extra: dict) -> Result:
        data = np.frombuffer(bytearray(b"".join(self.rows)), dtype=float).reshape(len(self.rows), self.width)
        return Result(columns=COLUMNS, data=data, mode="cosim", wall_time_s=wall_time_s, extra=extra)


class RealtimePacer:
    """Holds every communication step to the wall clock, as a hardware-in-the-loop bench needs.

    Step k ends at start + k * H / factor; a step whose computation ends after that instant is an overrun
    (the pacer then does not sleep, and later steps try to catch up to the same schedule).
    """

    def __init__(self, wall_step: float, factor: float):
        if not factor > 0:
            raise ValueError(f"realtime factor must be positive, got {factor}")
        self.wall_step, self.factor = wall_step, factor
        self.start = self.last = wallclock.perf_counter()
        self.step_times: list[float] = []
        self.overruns = 0
        self.max_lateness = 0.0

    def wait(self, k: int) -> None:
        now = wallclock.perf_counter()
        self.step_times.append(now - self.last)
        deadline = self.start + k * self.wall_step
        delay = deadline - now
        if delay > 0:
            # The OS sleeps coarsely: sleep most of the way, then spin to the deadline.
            if delay > _SPIN_WINDOW:
                wallclock.sleep(delay - _SPIN_WINDOW)
            while wallclock.perf_counter() < deadline:
                pass
        else:
            self.overruns += 1
            self.max_lateness = max(self.max_lateness, -delay)
        self.last = wallclock.perf_counter()

    def report(self) -> dict:
        times = np.asarray(self.step_times)
        elapsed = self.last - self.start
        return {"factor": self.factor, "wall_time_s": elapsed,
                "simulated_s": len(times) * self.wall_step * self.factor,
                "overruns": self.overruns, "max_lateness_s": self.max_lateness,
                "step_time_s": {"mean": float(times.mean()), "p50": float(np.percentile(times, 50)),
                                "p95": float(np.percentile(times, 95)), "p99": float(np.percentile(times, 99)),
                                "max": float(times.max())} if len(times) else {}}


# Plant outputs whose step-doubling difference the adaptive step controls.
_ERROR_SIGNALS = ("vx", "vy", "yaw_rate", "x", "y", "psi")


def _adaptive_loop(scn, comps, communicate, recorder, vehicle_inputs, v_out, pending) -> dict:
    """Step doubling with rollback (as PyFMI's master does): one step of H against two of H/2 from the
    same saved FMU states; the difference estimates the coupling error of the half steps, which are kept
    when it is within the tolerance. The step never crosses the next sample instant of a sampled block,
    so the ECU and the steering robot sample on their own grids."""
    cfg = scn.cosim
    names = comps["EvVehicle"].output_names
    watched = [names.index(n) for n in _ERROR_SIGNALS]
    periods = [p for p in (scn.esc.sample_time, scn.driver.sample_time) if p > 0.0]
    t, h, end = 0.0, min(cfg.step, cfg.max_step), scn.duration
    accepted = rejected = 0
    steps_taken: list[float] = []

    def states():
        return {name: comp.call("fmi2GetFMUstate", comp.slave.getFMUstate) for name, comp in comps.items()}

    def restore(saved):
        for name, comp in comps.items():
            comp.call("fmi2SetFMUstate", comp.slave.setFMUstate, saved[name])
            comp.pull()  # the master's copy of the outputs goes back with the FMU
            comp.forget_inputs()

    def release(saved):
        for name, comp in comps.items():
            comp.slave.freeFMUstate(saved[name])

    def discard(_t):
        pass

    first = True
    while end - t > 1e-12 * max(1.0, end):
        pending.check()
        step = min(h, cfg.max_step, end - t)
        for period in periods:
            step = min(step, next_sample_time(t, period) - t)
        saved = states()
        extrapolation = vehicle_inputs.save()
        communicate(t, step, discard, first)
        coarse = [v_out[i] for i in watched]
        restore(saved)
        vehicle_inputs.restore(extrapolation)
        rows: list[tuple] = []

        def keep(row_time):
            rows.append(recorder.snapshot(row_time))
        communicate(t, 0.5 * step, keep, first)
        communicate(t + 0.5 * step, 0.5 * step, keep, False)
        fine = [v_out[i] for i in watched]
        # Error per unit step (per second of simulated time): held inputs make the local error go as H^2,
        # and what adds up over the run is the local error over the step, so this controls the global error.
        error = max(abs(a - b) / (cfg.tolerance * (1.0 + abs(b)) * step) for a, b in zip(coarse, fine))
        factor = 2.0 if error == 0.0 else min(2.0, max(0.2, 0.9 / error))
        if error <= 1.0:
            release(saved)
            recorder.rows.extend(rows)
            t += step
            first = False
            accepted += 1
            steps_taken.append(step)
            h = step * factor if step >= 0.999 * h else h  # a step clipped by a sample instant says little
        else:
            restore(saved)
            release(saved)
            vehicle_inputs.restore(extrapolation)
            rejected += 1
            h = step * factor
            if h < cfg.min_step:
                raise CosimError(f"the adaptive step fell below min_step = {cfg.min_step} s at t = {t:.6g} s "
                                 f"(error {error:.3g} times the tolerance)")
    communicate(t, h, recorder.record, first, True)
    # doSteps made, as the components counted them: three trial steps of every FMU per attempt (the full
    # step, then the two half steps), accepted or rejected, and the final point's sampling.
    return {"steps": accepted, "rejected_steps": rejected, "communication_points": 2 * accepted + 1,
            "fmu_steps": sum(comp.steps for comp in comps.values()),
            "step_size_min": min(steps_taken) if steps_taken else None,
            "step_size_max": max(steps_taken) if steps_taken else None}


def _route(connections, components, target: str, values_by_source: dict[str, object]) -> None:
    buf = components[target].in_buf
    for c in connections:
        if c.target == target:
            buf[c.target_index] = values_by_source[c.source][c.source_index]


def simulate(scn: Scenario, fmu_dir: str | Path | None = None, debug: bool = False, realtime: bool = False,
             realtime_factor: float = 1.0, check_hash: bool = True, ecu: str | None = None) -> Result:
    """Co-simulate the scenario; rows at every communication point k * H, as the monolithic run.

    ecu: `udp://HOST:PORT` of an `evesc ecu-serve` process that runs the controller instead of this one.
    Ctrl-C (and SIGTERM) only set a flag while the FMUs live: the loop stops between steps, the FMUs are
    freed, then the signal is delivered (interrupts.py; a KeyboardInterrupt inside a slave crashes pythonfmu).
    """
    with interrupts.deferred() as pending:
        return _simulate(scn, fmu_dir, debug, realtime, realtime_factor, check_hash, ecu, pending)


def _simulate(scn, fmu_dir, debug, realtime, realtime_factor, check_hash, ecu, pending) -> Result:
    paths = fmu_paths(fmu_dir)
    for path in paths.values():
        if not path.exists():
            raise CosimError(f"{path}: FMU not found; build the FMUs with `evesc build`")
    if check_hash:
        from .provenance import check_fmu_hash
        for path in paths.values():
            check_fmu_hash(path)
    h = scn.cosim.step
    adaptive = scn.cosim.adaptive
    n_steps = int(round(scn.duration / h))
    if not adaptive and abs(n_steps * h - scn.duration) > 1e-9 * max(1.0, scn.duration):
        raise CosimError(f"duration {scn.duration} s is not a whole number of steps H = {h} s")
    if adaptive and scn.cosim.coupling == "jacobi":
        raise CosimError("the adaptive step is implemented for Gauss-Seidel coupling only")
    if adaptive and realtime:
        raise CosimError("--realtime needs a fixed communication step")
    if adaptive and ecu:
        raise CosimError("the adaptive step rolls back FMU states, which a remote ECU does not offer")
    jacobi = scn.cosim.coupling == "jacobi"
    params = parameter_values(scn)

    comps: dict[str, Component] = {}
    try:
        for name in FMU_NAMES:
            if name == "EscController" and ecu:
                from .remote_ecu import RemoteController
                comps[name] = RemoteController(ecu)
            else:
                comps[name] = Component(name, paths[name], BY_NAME[name].inputs, BY_NAME[name].outputs)
        connections = CONNECTIONS
        if debug:
            for c in connections:
                print(f"  {c.source}.{c.name} -> {c.target}.{c.name}")
        veh, drv, ctl = comps["EvVehicle"], comps["Driver"], comps["EscController"]

        # Instantiation and setup.
        for comp in comps.values():
            comp.call("fmi2Instantiate", comp.instantiate)
            comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
            comp.set_parameters(params[comp.name])
            comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)

        # Consistent initial exchange, Gauss-Seidel order.
        outputs = {n: comps[n].out_buf for n in FMU_NAMES}
        veh.call("fmi2ExitInitializationMode", veh.slave.exitInitializationMode)
        veh.pull()
        _route(connections, comps, "Driver", outputs)
        drv.push()
        drv.call("fmi2ExitInitializationMode", drv.slave.exitInitializationMode)
        drv.pull()
        _route(connections, comps, "EscController", outputs)
        ctl.push()
        ctl.call("fmi2ExitInitializationMode", ctl.slave.exitInitializationMode)
        ctl.pull()

        recorder = Recorder(comps)
        vehicle_inputs = Extrapolator(scn.cosim.extrapolation)
        def wiring(target):
            """(source output buffer, its index, the target's input index) of every input of `target`."""
            return [(outputs[c.source], c.source_index, c.target_index) for c in connections if c.target == target]
        veh_conns, drv_conns, ctl_conns = wiring("EvVehicle"), wiring("Driver"), wiring("EscController")
        v_out, d_in, c_in, v_in = veh.out_buf, drv.in_buf, ctl.in_buf, veh.in_buf

        def gather_vehicle_inputs():
            return [buf[j] for buf, j, _ in veh_conns]

        # Zero-order hold: the plant is given the latest samples as they are, which is what the extrapolator
        # of order 0 returns; copying them straight across saves its bookkeeping on every step.
        hold = scn.cosim.extrapolation == 0

        def hold_vehicle_inputs():
            for buf, j, i in veh_conns:
                v_in[i] = buf[j]

        # Samples of the plant's inputs, time-stamped with the instant they were computed for.
        vehicle_inputs.push(0.0, gather_vehicle_inputs())
        pacer = RealtimePacer(h / realtime_factor, realtime_factor) if realtime else None

        # A diverging plant needs no check here: the vehicle slave refuses a non-finite output (fmi2Discard,
        # its log naming the signal and the time), which veh.step turns into a CosimError.

        # Multirate: the sampled blocks step once per period (fixed step only; the adaptive one aligns its steps
        # to their sample instants instead).
        drv_every = 1 if adaptive else decimation(scn.driver.sample_time, h)
        ctl_every = 1 if adaptive else decimation(scn.esc.sample_time, h)

        def due(every, t):
            return every == 1 or round(t / h) % every == 0

        def gauss_seidel(t, step, record, first, final=False):
            """Driver, then controller, sample the plant's outputs at t; the plant then steps with them."""
            if due(drv_every, t):
                for buf, j, i in drv_conns:
                    d_in[i] = buf[j]
                drv.push()
                drv.step(t, step * drv_every)
                drv.pull()
            if due(ctl_every, t):
                for buf, j, i in ctl_conns:
                    c_in[i] = buf[j]
                ctl.push()
                ctl.step(t, step * ctl_every)
                ctl.pull()
            record(t)
            if final:
                return
            if hold:
                hold_vehicle_inputs()
            else:
                if not first:
                    vehicle_inputs.push(t, gather_vehicle_inputs())
                for (_, _, i), value in zip(veh_conns, vehicle_inputs.at(t + 0.5 * step)):
                    v_in[i] = value
            veh.push()
            veh.step(t, step)
            veh.pull()

        def jacobi_step(t, step, record, first, final=False):
            """Every FMU steps from what the others said at the previous communication point."""
            if hold:
                hold_vehicle_inputs()   # the driver's and the controller's outputs at t, not yet stepped
            else:
                held = vehicle_inputs.at(t + 0.5 * step)
            record(t)
            if final:
                return
            drv_due, ctl_due = due(drv_every, t), due(ctl_every, t)
            if drv_due:
                for buf, j, i in drv_conns:
                    d_in[i] = buf[j]
                drv.push()
            if ctl_due:
                for buf, j, i in ctl_conns:
                    c_in[i] = buf[j]
                ctl.push()
            if not hold:
                for (_, _, i), value in zip(veh_conns, held):
                    v_in[i] = value
            veh.push()
            if drv_due:
                drv.step(t, step * drv_every)
            if ctl_due:
                ctl.step(t, step * ctl_every)
            veh.step(t, step)
            if drv_due:
                drv.pull()
            if ctl_due:
                ctl.pull()
            veh.pull()
            # Sampled at t from the outputs at t (at t = 0 the samples were taken at initialisation).
            if not first and not hold:
                vehicle_inputs.push(t, gather_vehicle_inputs())

        communicate = jacobi_step if jacobi else gauss_seidel
        start = wallclock.perf_counter()
        if adaptive:
            extra = _adaptive_loop(scn, comps, communicate, recorder, vehicle_inputs, v_out, pending)
        else:
            for k in range(n_steps + 1):  # the last point only samples and records: the run ends there
                pending.check()
                communicate(k * h, h, recorder.record, k == 0, k == n_steps)
                if pacer is not None and k < n_steps:
                    pacer.wait(k + 1)
            # doSteps made, as the components counted them: the plant at every step, each sampled block at its
            # instants (Gauss-Seidel: the final point too, where it samples for the last row).
            extra = {"steps": n_steps, "fmu_steps": sum(comp.steps for comp in comps.values()),
                     "decimation": {"Driver": drv_every, "EscController": ctl_every}}
        wall = wallclock.perf_counter() - start
        extra.update(coupling=scn.cosim.coupling, connections=len(connections))
        if pacer is not None:
            extra["realtime"] = pacer.report()
        return recorder.result(wall, extra)
    finally:
        for comp in comps.values():
            comp.free()
