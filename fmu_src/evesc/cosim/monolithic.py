"""The monolithic single-tool reference: plant, ESC and driver as one system under scipy.

The sampled blocks (the ECU every ``esc.sample_time``, the steering robot every
``driver.sample_time``) run at their own instants with zero-order hold, exactly
as the co-simulation FMUs do (``schedule.sample_due``). Between instants the
continuous plant is integrated by scipy's RK45 (Dormand-Prince 5(4), the method
the vehicle FMU uses) at ``solver.rtol``/``solver.atol``, restarted at every
instant because its inputs jump there. With ``esc.sample_time = 0`` the ECU is
part of the continuous system: its sideslip estimator is an extra state and its
law is evaluated inside the right-hand side.

Recording follows the co-simulation's Gauss-Seidel semantics, so the two runs
can be diffed column by column: the row at t holds the plant's outputs as the
sensors read them at t (with the inputs of the interval that just ended) and
the driver's and the ECU's outputs sampled at t.
"""

from __future__ import annotations

import math
import time as wallclock

import numpy as np
from scipy.integrate import RK45

from ..control import driver as driver_model
from ..control import esc as esc_model
from ..control.schedule import sample_due
from ..fmi.signals import COLUMNS
from ..physics import integrator, vehicle
from .results import Result
from .scenario import Scenario
from .system import feeding

_N_PLANT = len(vehicle.STATE_NAMES)
# The blocks are wired by the system table, as the master connects the FMUs; the continuous driver reads
# the plant's states of its inputs' names instead of the sampled signals.
_DRIVER_SENSORS = tuple(c.source_index for c in feeding("Driver"))
_DRIVER_STATES = tuple(vehicle.STATE_NAMES.index(n) for n in driver_model.INPUT_NAMES)
# (from the driver?, index into the driver's outputs or else the plant's signals / the ECU's outputs)
_ECU_SOURCES = tuple((c.source == "Driver", c.source_index) for c in feeding("EscController"))
_PLANT_SOURCES = tuple((c.source == "Driver", c.source_index) for c in feeding("EvVehicle"))
_NO_COMMANDS = (0.0,) * len(esc_model.OUTPUT_NAMES)


class DivergenceError(RuntimeError):
    """The simulation produced a non-finite value; the message names the time and the signal."""


def _grid(period: float, duration: float) -> np.ndarray:
    n = int(math.floor(duration / period + 1e-9))
    return np.arange(n + 1) * period


def event_times(scn: Scenario) -> np.ndarray:
    """Every instant at which some sampled block samples or a row is recorded, up to the duration."""
    grids = [_grid(scn.cosim.step, scn.duration)]
    for period in (scn.driver.sample_time, scn.esc.sample_time):
        if period > 0.0:
            grids.append(_grid(period, scn.duration))
    return np.unique(np.round(np.concatenate(grids), 12))


def _ecu_sensors(plant_signals, driver_out) -> tuple:
    return tuple(driver_out[i] if from_driver else plant_signals[i] for from_driver, i in _ECU_SOURCES)


def _plant_inputs(driver_out, ecu_out) -> list[float]:
    return [driver_out[i] if from_driver else ecu_out[i] for from_driver, i in _PLANT_SOURCES]


def _fastest_state(solver, names, rtol: float, atol: float) -> str:
    rates = solver.f.tolist() if getattr(solver, "f", None) is not None else None
    return integrator.limiting_state(names, solver.y.tolist(), rates, rtol, atol)


def _check_finite(t: float, state) -> None:
    for name, value in zip(vehicle.STATE_NAMES, state):
        if not math.isfinite(value):
            raise DivergenceError(f"the run diverged at t = {t:.4f} s: {name} = {value}")


def simulate(scn: Scenario) -> Result:
    """Run the scenario monolithically; rows on the grid k * cosim.step."""
    p, road, esc_p, drv = scn.vehicle, scn.road, scn.esc, scn.driver
    rtol, atol, max_step = scn.solver.rtol, scn.solver.atol, scn.solver.max_step
    table = driver_model.steering_table(drv)
    continuous_ecu = esc_p.sample_time == 0.0
    continuous_driver = drv.sample_time == 0.0
    record_step = scn.cosim.step

    # State: the plant, then the continuous blocks' own states (sideslip estimate, cruise integral).
    state = vehicle.initial_state(drv.speed, p)
    i_beta = i_cruise = None
    if continuous_ecu:
        i_beta = len(state)
        state.append(0.0)
    if continuous_driver:
        i_cruise = len(state)
        state.append(0.0)
    state_names = [*vehicle.STATE_NAMES, *(["beta_est"] if continuous_ecu else []),
                   *(["cruise_integral"] if continuous_driver else [])]
    inputs = [0.0] * len(vehicle.INPUT_NAMES)  # what the plant saw before t0: the FMU start values
    driver_state, driver_out = driver_model.DriverState(), (0.0, 0.0, 0.0, 0.0)
    ecu_state = esc_model.EcuState()
    ecu_out = None

    def driver_now(t, y_list):
        """The continuous driver's outputs and integral rate (it reads vx, x, y, psi: plant states)."""
        sensors = tuple(y_list[i] for i in _DRIVER_STATES)
        return driver_model.evaluate(t, sensors, y_list[i_cruise], drv, table)

    def ecu_now(y_list, drv_out):
        """The continuous ECU's outputs and sideslip-estimate rate."""
        sig = vehicle.signals(y_list[:_N_PLANT], _plant_inputs(drv_out, _NO_COMMANDS), p, road)  # ay ignores them
        return esc_model.evaluate_held(ecu_state, y_list[i_beta], _ecu_sensors(sig, drv_out), p, esc_p)

    def rhs(t, y):
        y_list = y.tolist()
        drv_out = driver_out
        extra = []
        if continuous_driver:
            drv_out, cruise_rate = driver_now(t, y_list)
        ctl_out = ecu_out
        if continuous_ecu:
            ctl_out, beta_rate = ecu_now(y_list, drv_out)
            extra.append(beta_rate)
        if continuous_driver:
            extra.append(cruise_rate)
        d = vehicle.derivatives(y_list[:_N_PLANT], _plant_inputs(drv_out, ctl_out), p, road)
        d.extend(extra)
        if not non_finite and not math.isfinite(sum(d)):  # the first thing that blew up, for the message
            non_finite[:] = [f"d({n})/dt = {v}" for n, v in zip(state_names, d) if not math.isfinite(v)][:1]
        return d

    non_finite: list[str] = []
    rows = []
    times = event_times(scn)
    record_every = {round(k * record_step, 12) for k in range(len(_grid(record_step, scn.duration)))}
    h_abs = None
    evaluations = 0
    start = wallclock.perf_counter()
    for i, t in enumerate(times):
        t = float(t)
        plant_y = vehicle.signals(state[:_N_PLANT], inputs, p, road)
        if continuous_driver:
            driver_out = driver_now(t, state)[0]
        elif sample_due(t, driver_state.last_time, drv.sample_time):
            driver_state, driver_out = driver_model.sample(
                driver_state, t, tuple(plant_y[j] for j in _DRIVER_SENSORS), drv, table)
        if continuous_ecu:
            # The estimators advance here; the sideslip is the integrated state.
            ecu_state = esc_model.sample(ecu_state._replace(beta_est=state[i_beta], beta_rate=0.0), t,
                                         _ecu_sensors(plant_y, driver_out), p, esc_p)[0]
            ecu_out = ecu_now(state, driver_out)[0]
        elif sample_due(t, ecu_state.last_time, esc_p.sample_time):
            ecu_state, ecu_out = esc_model.sample(ecu_state, t, _ecu_sensors(plant_y, driver_out), p, esc_p)
        if round(t, 12) in record_every:
            rows.append((t, *plant_y, *driver_out, *ecu_out))
        if i == len(times) - 1:
            break
        t_next = float(times[i + 1])
        solver = RK45(rhs, t, np.asarray(state), t_next, rtol=rtol, atol=atol, max_step=max_step,
                      first_step=min(h_abs, t_next - t) if h_abs else None)
        while solver.status == "running":
            try:
                message = solver.step()   # scipy's reason when the step failed (the solver keeps no copy)
            except (ValueError, OverflowError, ZeroDivisionError) as exc:
                # A non-finite trial state reached a math function: the run has diverged.
                culprit = non_finite[0] if non_finite else _fastest_state(solver, state_names, rtol, atol)
                raise DivergenceError(f"the run diverged at t = {solver.t:.4f} s: {culprit} ({exc})") from None
            if solver.status == "failed":
                culprit = non_finite[0] if non_finite else _fastest_state(solver, state_names, rtol, atol)
                raise DivergenceError(f"the run diverged at t = {solver.t:.4f} s: {culprit} ({message})")
            if solver.t < t_next:
                h_abs = solver.h_abs  # keep the controller's step, not the clipped last one
        evaluations += solver.nfev
        state = solver.y.tolist()
        _check_finite(t_next, state)
        # The plant's inputs over the interval, as its sensors see them at the next instant.
        inputs = _plant_inputs(driver_out, ecu_out)
    wall = wallclock.perf_counter() - start
    return Result(columns=COLUMNS, data=np.asarray(rows, dtype=float), mode="mono", wall_time_s=wall,
                  extra={"rhs_evaluations": evaluations})
