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
    """The plant's state (STATE_NAMES order) at time t, the integrator's next step size (0: not chosen yet),
    d(state)/dt there with the inputs it was evaluated for (the next step's first stage while the inputs
    stay the same), and with solver.dense_output the interpolant of the step that ended at t.

    Without dense output t is always the communication point just reached; with it, t may be later (the
    last step ran past the point, which is then inside `dense`)."""
    y: list
    h: float
    dydt: list | None = None
    inputs: list | None = None
    t: float = 0.0
    dense: integrator.Interpolant | None = None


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

    @classmethod
    def decode_state(cls, data):
        model = Integration(*data)
        if model.dense is None:
            return model
        t0, h, y0, q = model.dense
        # q as the tuple Interpolant declares: the compiled interpolate refuses the list a JSON state holds.
        return model._replace(dense=integrator.Interpolant(t0, h, y0, tuple(q)))

    def start(self, config, time, inputs):
        y = vehicle.initial_state(config.initial_speed, config.vehicle)
        return Integration(y, 0.0, t=time), vehicle.signals(y, inputs, config.vehicle, config.road)

    def step(self, config, model, time, step_size, inputs):
        p, road, solver = config.vehicle, config.road, config.solver
        plant = vehicle.Plant(inputs, p, road)
        rhs, rhs_and_outputs = plant.derivatives, plant.derivatives_and_signals
        t_end = time + step_size
        same_inputs = model.inputs == inputs
        if solver.dense_output and same_inputs and (model.dense is not None or model.dydt is not None):
            # Unchanged inputs: the trajectory goes on from where the integrator is, with its own step sizes;
            # the communication point falls inside the step that covers it.
            if t_end > model.t:
                model, _ = _integrate(rhs, None, model.t, model.y, t_end, model.h, model.dydt, solver, inputs,
                                      past_end=True)
            y = model.y if t_end == model.t else integrator.interpolate(model.dense, t_end)
            return model, vehicle.signals(y, inputs, p, road)
        # From the state at `time` (inside the last step if that ran past it), exactly to t_end.
        if model.t == time or model.dense is None:
            y, dydt = model.y, (model.dydt if same_inputs else None)   # first same as last
        else:
            y, dydt = integrator.interpolate(model.dense, time), None
        model, outputs = _integrate(rhs, rhs_and_outputs, time, y, t_end, model.h, dydt, solver, inputs)
        return model, outputs if outputs is not None else vehicle.signals(model.y, inputs, p, road)


def _integrate(rhs, rhs_and_outputs, time, y, t_end, h, dydt, solver, inputs, past_end=False):
    """One call of the integrator as an Integration record, with the outputs evaluated at its end (or None)."""
    try:
        result = integrator.integrate(rhs, time, y, t_end, h, solver.rtol, solver.atol, solver.max_step,
                                      dydt, rhs_and_outputs, past_end)
    except integrator.IntegrationError as exc:
        culprit = integrator.limiting_state(vehicle.STATE_NAMES, y, rhs(time, y), solver.rtol, solver.atol)
        raise SlaveError(f"{exc}; fastest-changing state at t = {time!r} s: {culprit}") from None
    t = t_end if result.t is None else result.t
    bad = first_non_finite(result.y, vehicle.STATE_NAMES)
    if bad:
        raise SlaveError(f"state {bad} at t = {t!r} s is not finite")
    return Integration(result.y, result.h, result.dydt, inputs, t, result.dense), result.output

