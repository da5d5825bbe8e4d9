"""One communication step of each evesc model, as its FMU makes it: the step hooks of the three slaves.

- the plant: its Dormand-Prince integration over the step with the inputs held (``vehicle_step``);
- the steering robot and the ECU: a sample when a new period of their grid begins, else their outputs held
  (``driver_step``, ``ecu_step``).

With the records each slave's ``configure`` builds. Compiled with the physics (evesc.native), so that the
whole doStep of an FMU (fmi/stepping.py) runs without a Python frame; standard library only.
"""

from __future__ import annotations

from typing import Any

from ..control import driver, esc, schedule
from ..physics import integrator, vehicle
from ..physics.parameters import DriverParams, EscParams, RoadParams, SolverParams, VehicleParams
from .stepping import SlaveError, first_non_finite

# --------------------------------------------------------------------------- the plant

class VehicleConfig:
    """The plant's records: the car, the road, its solver and the initial speed of straight running."""

    def __init__(self, vehicle: VehicleParams, road: RoadParams, solver: SolverParams, initial_speed: float) -> None:
        self.vehicle = vehicle
        self.road = road
        self.solver = solver
        self.initial_speed = initial_speed   # m/s
        self.step_control = integrator.StepControl(solver.rtol, solver.atol, solver.max_step)


class Integration:
    """Where the plant's integration stands (its state in STATE_NAMES order, evesc.physics.integrator.SolverState),
    and the inputs its derivative there was evaluated for: the right-hand side stays the same while they do."""

    def __init__(self, solver: integrator.SolverState, inputs: list[float] | None = None) -> None:
        self.solver = solver
        self.inputs = inputs

    def as_tuple(self) -> tuple[integrator.SolverState, list[float] | None]:
        """The fields in order (an FMU state serialises them)."""
        return (self.solver, self.inputs)


def vehicle_start(config: VehicleConfig, time: float, inputs: list[float]) -> tuple[Integration, tuple[float, ...]]:
    """Straight running at the initial speed at `time`, and the outputs there."""
    y = vehicle.initial_state(config.initial_speed, config.vehicle)
    return Integration(integrator.SolverState(y, 0.0, t=time)), vehicle.signals(y, inputs, config.vehicle, config.road)


def vehicle_step(config: VehicleConfig, model: Integration, time: float, step_size: float,
                 inputs: list[float]) -> tuple[Integration, Any]:
    """The plant integrated from `time` over `step_size` with `inputs` held; SlaveError naming the state that
    drove the solver's step down, or the first non-finite one."""
    plant = vehicle.Plant(inputs, config.vehicle, config.road)
    control = config.step_control
    try:
        run = integrator.integrate(plant.derivatives, model.solver, time, time + step_size, control,
                                   config.solver.dense_output, model.inputs == inputs, plant.derivatives_and_signals)
    except integrator.IntegrationError as exc:
        culprit = integrator.limiting_state(vehicle.STATE_NAMES, exc.y, plant.derivatives(exc.t, exc.y),
                                            control.rtol, control.atol)
        raise SlaveError(f"{exc}; fastest-changing state at t = {exc.t!r} s: {culprit}") from None
    bad = first_non_finite(run.state.y, vehicle.STATE_NAMES)
    if bad is not None:
        raise SlaveError(f"state {bad} at t = {run.state.t!r} s is not finite")
    outputs = run.output if run.output is not None else vehicle.signals(run.y_end, inputs, config.vehicle, config.road)
    return Integration(run.state, inputs), outputs


# --------------------------------------------------------------------------- the sampled blocks

class DriverConfig:
    """The steering robot's records, and the table its manoeuvre "table" replays (None for any other)."""

    def __init__(self, driver: DriverParams, table: driver.SteeringTable | None) -> None:
        self.driver = driver
        self.table = table


def driver_step(config: DriverConfig, state: driver.DriverState, time: float, step_size: float,
                inputs: list[float]) -> tuple[driver.DriverState, Any]:
    """A sample at `time` if a new period begins there, else the outputs held (None)."""
    if schedule.sample_due(time, state.last_time, config.driver.sample_time):
        return driver.sample(state, time, inputs, config.driver, config.table)
    return state, None


class EcuConfig:
    """The ECU's records: its nominal model of the car and its calibration."""

    def __init__(self, vehicle: VehicleParams, esc: EscParams) -> None:
        self.vehicle = vehicle
        self.esc = esc


def ecu_step(config: EcuConfig, state: esc.EcuState, time: float, step_size: float,
             inputs: list[float]) -> tuple[esc.EcuState, Any]:
    """A sample at `time` if a new period begins there, else the outputs held (None)."""
    if schedule.sample_due(time, state.last_time, config.esc.sample_time):
        return esc.sample(state, time, inputs, config.vehicle, config.esc)
    return state, None
