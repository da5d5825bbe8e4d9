"""EvVehicle: the four in-wheel-motor car as an FMI 2.0 co-simulation slave.

Thin: the variables come from the parameter records and signals.SIGNALS, the
equations from evesc.vehicle, the solver from evesc.integrator (the plumbing is
evesc.fmi_slave). Outputs are not direct feedthrough: they change only at
exitInitializationMode and at the end of each doStep.
"""

import dataclasses
from typing import NamedTuple

from evesc import integrator, vehicle
from evesc.fmi_slave import INPUT, OUTPUT, PARAMETER, EvescSlave, Port, SlaveError, first_non_finite, \
    parameter_ports, signal_ports
from evesc.parameters import RoadParams, SolverParams, VehicleParams

VEHICLE_FIELDS = tuple(VehicleParams.flat_fields())
ROAD_FIELDS = tuple(f.name for f in dataclasses.fields(RoadParams))
SOLVER_FIELDS = tuple(f.name for f in dataclasses.fields(SolverParams))


class Config(NamedTuple):
    vehicle: VehicleParams
    road: RoadParams
    solver: SolverParams
    initial_speed: float


class Integration(NamedTuple):
    """The plant's state (STATE_NAMES order), the integrator's next step size (0: not chosen yet), and
    d(state)/dt at that state with the inputs it was evaluated for: the next step's first stage while the
    inputs stay the same."""
    y: list
    h: float
    dydt: list | None = None
    inputs: list | None = None


class EvVehicle(EvescSlave):
    """Four in-wheel-motor electric car: rigid body, Dugoff tyres, wheel spin, motor and brake lags."""

    description = ("Four in-wheel-motor electric car (Hasan, Mazumder, Ektesabi): planar rigid body with "
                   "lagged load transfer, Dugoff tyres, wheel spin, first-order motor and brake torque lags, "
                   "integrated by adaptive Dormand-Prince 5(4) between communication points")
    assumptions = (
        "Planar motion on a flat road with a constant grade; ISO 8855 axes (x forward, y left, z up), "
        "wheel order fl, fr, rl, rr.",
        "Inputs are held constant over each communication step (zero-order hold); extrapolate in the master.",
        "Outputs change only at exitInitializationMode and at the end of doStep (no direct feedthrough).",
        "The state starts in straight running at initial_speed with free-rolling wheels at the road origin.",
        "Parameters are fixed: changing them after initialisation is refused.",
        "A non-finite input, a solver failure or a non-finite state makes doStep return fmi2Discard with a "
        "logged reason; the instance keeps its state at the start of the failed step.",
    )
    state_type = Integration
    PORTS = (
        *parameter_ports(f for _, f in VehicleParams.flat_fields().values()),
        *parameter_ports(dataclasses.fields(RoadParams)),
        *parameter_ports(dataclasses.fields(SolverParams)),
        Port("initial_speed", float, PARAMETER, "m/s", "Initial speed of straight running; allowed: 0 <= value",
             22.22, "fixed"),
        *signal_ports(vehicle.INPUT_NAMES, INPUT),
        *signal_ports(vehicle.SIGNAL_NAMES, OUTPUT),
    )

    def configure(self, values):
        speed = values["initial_speed"]
        if not speed >= 0.0 or speed == float("inf"):
            raise SlaveError(f"invalid parameter initial_speed: {speed!r} m/s; allowed: 0 <= value, finite")
        return Config(VehicleParams.from_flat({n: values[n] for n in VEHICLE_FIELDS}),
                      RoadParams(**{n: values[n] for n in ROAD_FIELDS}),
                      SolverParams(**{n: values[n] for n in SOLVER_FIELDS}),
                      speed)

    def start(self, config, time, inputs):
        y = vehicle.initial_state(config.initial_speed, config.vehicle)
        return Integration(y, 0.0), vehicle.signals(y, inputs, config.vehicle, config.road)

    def step(self, config, model, time, step_size, inputs):
        p, road, solver = config.vehicle, config.road, config.solver

        def rhs(t, y):
            return vehicle.derivatives(y, inputs, p, road)

        def rhs_and_outputs(t, y):
            return vehicle.derivatives_and_signals(y, inputs, p, road)

        # The derivative the last step ended with is this step's first stage if the inputs have not changed.
        dydt = model.dydt if model.inputs == inputs else None
        try:
            result = integrator.integrate(rhs, time, model.y, time + step_size, model.h, solver.rtol, solver.atol,
                                          solver.max_step, dydt, rhs_and_outputs)
        except integrator.IntegrationError as exc:
            raise SlaveError(f"{exc}; fastest-changing state at t = {time!r} s: "
                             f"{_limiting_state(model.y, rhs(time, model.y), solver)}") from None
        y = result.y
        bad = first_non_finite(y, vehicle.STATE_NAMES)
        if bad:
            raise SlaveError(f"state {bad} at t = {time + step_size!r} s is not finite")
        outputs = result.output if result.output is not None else vehicle.signals(y, inputs, p, road)
        return Integration(y, result.h, result.dydt, inputs), outputs


def _limiting_state(y, dydt, solver):
    """The state whose rate, relative to its error tolerance, is largest: what drove the step size down."""
    bad = first_non_finite(dydt, (f"d({n})/dt" for n in vehicle.STATE_NAMES))
    if bad:
        return bad
    ratios = [abs(d) / (solver.atol + solver.rtol * abs(v)) for v, d in zip(y, dydt)]
    i = max(range(len(ratios)), key=ratios.__getitem__)
    return f"{vehicle.STATE_NAMES[i]} = {y[i]!r}, d/dt = {dydt[i]!r}"
