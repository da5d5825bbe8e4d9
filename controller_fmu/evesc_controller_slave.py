"""EscController: the ESC electronic control unit as an FMI 2.0 co-simulation slave.

Thin: the variables come from the parameter records and signals.SIGNALS, the
control law from evesc.control.esc, the sampling rule from evesc.control.schedule. The ECU
samples at exitInitializationMode (start time) and then in doStep(t, H) whenever
a new period of its grid k * sample_time begins at t, from the inputs set at t;
its outputs are held until the next sample.
"""

import dataclasses

from evesc.control import esc
from evesc.fmi import model_steps
from evesc.fmi.model_description import INPUT, OUTPUT, parameter_ports, signal_ports
from evesc.fmi.slave import EvescSlave
from evesc.physics.parameters import EscParams, VehicleParams

VEHICLE_FIELDS = tuple(VehicleParams.flat_fields())
ESC_FIELDS = tuple(f.name for f in dataclasses.fields(EscParams))


class EscController(EvescSlave):
    """ESC upper controller (reference model, sliding-mode yaw moment) and lower controller (allocation)."""

    description = ("Electronic stability control ECU: desired yaw rate and sideslip (paper eqs 9-10), "
                   "sliding-mode corrective yaw moment with dead bands, allocation to in-wheel motor torque "
                   "differences and one friction brake, drive torque taken away on limit understeer; sampled "
                   "with period sample_time")
    assumptions = (
        "The ECU sees sensor signals only: steering angle, yaw rate, lateral and longitudinal acceleration, "
        "wheel speeds and the driver's torque demands; the sideslip is estimated by a blended observer (the "
        "planar kinematics integrated, pulled towards the single-track model where the tyres are linear).",
        "Its model of the car (the vehicle parameters here) defaults to the plant's values: a perfectly "
        "calibrated ECU.",
        "It samples at the start time and at the first communication point of each new period k * sample_time "
        "(every point if sample_time = 0), using the inputs set at that point; outputs are held in between.",
        "With enabled = false it still computes its references and commands only the driver's demand.",
        "The ESC calibration (gains, bounds, thresholds, dead bands, enabled) is tunable: set between doSteps it "
        "takes effect at the next ECU sample and is part of the FMU state; the vehicle parameters (the ECU's "
        "model of the car) and sample_time are fixed: changing them after initialisation is refused.",
    )
    state_type = esc.EcuState
    PORTS = (
        *parameter_ports(f for _, f in VehicleParams.flat_fields().values()),
        *parameter_ports(dataclasses.fields(EscParams)),
        *signal_ports(esc.INPUT_NAMES, INPUT),
        *signal_ports(esc.OUTPUT_NAMES, OUTPUT, "discrete"),
    )

    def configure(self, values):
        return model_steps.EcuConfig(VehicleParams.from_flat({n: values[n] for n in VEHICLE_FIELDS}),
                                     EscParams(**{n: values[n] for n in ESC_FIELDS}))

    def start(self, config, time, inputs):
        return esc.sample(esc.EcuState(), time, inputs, config.vehicle, config.esc)

    # A sample when a period begins, else the outputs held (compiled with the physics: evesc.fmi.model_steps).
    step = staticmethod(model_steps.ecu_step)
