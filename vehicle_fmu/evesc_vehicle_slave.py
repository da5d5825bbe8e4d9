"""EvVehicle: the four in-wheel-motor car as an FMI 2.0 co-simulation slave.

Thin: the variables come from the parameter records and signals.SIGNALS, the
equations from evesc.physics.vehicle, the solver from evesc.physics.integrator (the plumbing is
evesc.fmi.slave and evesc.fmi.model_description). Outputs are not direct
feedthrough: they change only at exitInitializationMode and at the end of each
doStep.
"""

import dataclasses

from evesc.fmi import model_steps
from evesc.fmi.model_description import INPUT, OUTPUT, PARAMETER, Port, parameter_ports, signal_ports
from evesc.fmi.slave import EvescSlave, SlaveError
from evesc.physics import integrator, vehicle
from evesc.physics.parameters import RoadParams, SolverParams, VehicleParams

VEHICLE_FIELDS = tuple(VehicleParams.flat_fields())
ROAD_FIELDS = tuple(f.name for f in dataclasses.fields(RoadParams))
SOLVER_FIELDS = tuple(f.name for f in dataclasses.fields(SolverParams))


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
    state_type = model_steps.Integration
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
        return model_steps.VehicleConfig(VehicleParams.from_flat({n: values[n] for n in VEHICLE_FIELDS}),
                                         RoadParams(**{n: values[n] for n in ROAD_FIELDS}),
                                         SolverParams(**{n: values[n] for n in SOLVER_FIELDS}), speed)

    @classmethod
    def decode_state(cls, data):
        (y, h, dydt, t, dense), inputs = data
        if dense is not None:
            # q as the tuple Interpolant declares: the compiled interpolate refuses the list a JSON state holds.
            t0, step, y0, q = dense
            dense = integrator.Interpolant(t0, step, y0, tuple(q))
        return model_steps.Integration(integrator.SolverState(y, h, dydt, t, dense), inputs)

    # The equations' side of a step (compiled with the physics: evesc.fmi.model_steps).
    start = staticmethod(model_steps.vehicle_start)
    step = staticmethod(model_steps.vehicle_step)
