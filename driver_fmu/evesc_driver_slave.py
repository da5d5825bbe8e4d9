"""Driver: the steering robot and speed control as an FMI 2.0 co-simulation slave.

Thin: the variables come from DriverParams and signals.SIGNALS, the manoeuvres
from evesc.control.driver, the sampling rule from evesc.control.schedule. The driver samples at
exitInitializationMode (start time) and then in doStep(t, H) whenever a new
period of its grid k * sample_time begins at t, from the inputs set at t; its
outputs are held until the next sample.
"""

import dataclasses

from evesc.control import driver
from evesc.fmi import model_steps
from evesc.fmi.model_description import INPUT, OUTPUT, parameter_ports, signal_ports
from evesc.fmi.slave import EvescSlave, SlaveError
from evesc.physics.parameters import DriverParams


class Driver(EvescSlave):
    """Steering robot for the standard manoeuvres (FMVSS 126 sine with dwell, ISO 3888-2, ...) and speed control."""

    description = ("Driver: steering robot for the standard manoeuvres (constant, step, ramp, slowly increasing, "
                   "FMVSS 126 sine with dwell, ISO 3888-2 double lane change, lane keeping, table), coast, cruise "
                   "or full-throttle speed control and a brake demand; sampled with period sample_time")
    assumptions = (
        "Open-loop manoeuvres are functions of time from start_time; the double lane change and lane keeping "
        "are pure-pursuit path followers closed over the car's position and heading.",
        "With brake_torque > 0 the driver demands that total brake torque from brake_start_time on, and no "
        "drive torque.",
        "The road-wheel angle delta is the steering-wheel angle over steering_ratio (no steering compliance).",
        "It samples at the start time and at the first communication point of each new period k * sample_time, "
        "using the inputs set at that point; outputs are held in between.",
        "maneuver = table reads table_file (CSV: time s, steering-wheel angle rad) once, at "
        "exitInitializationMode; a relative path is relative to the host's working directory.",
        "The speed target, the held steer and the cruise gains are tunable: set between doSteps they take effect "
        "at the next sample and are part of the FMU state; the other parameters are fixed: changing them after "
        "initialisation is refused.",
    )
    state_type = driver.DriverState
    PORTS = (
        *parameter_ports(dataclasses.fields(DriverParams)),
        *signal_ports(driver.INPUT_NAMES, INPUT),
        *signal_ports(driver.OUTPUT_NAMES, OUTPUT, "discrete"),
    )

    def configure(self, values):
        p = DriverParams(**values)
        try:
            table = driver.steering_table(p)
        except ValueError as exc:
            raise SlaveError(f"invalid parameter table_file: {exc}") from None
        return model_steps.DriverConfig(p, table)

    def start(self, config, time, inputs):
        return driver.sample(driver.DriverState(), time, inputs, config.driver, config.table)

    # A sample when a period begins, else the outputs held (compiled with the physics: evesc.fmi.model_steps).
    step = staticmethod(model_steps.driver_step)
