"""YawPeak: a small FMU for the tests only, a fourth block beside the system's three.

It reads the plant's yaw rate at its samples and outputs the largest magnitude seen so far, so that a run
with it has the three FMUs' results unchanged plus one column that the test can check against them. It is
an evesc slave, built by evesc's build (build_fmus(slaves=...)), so that it has what evesc's own FMUs have:
the loader, and its fast path for fmi2SetReal, fmi2GetReal and fmi2DoStep.
"""

from typing import NamedTuple

from evesc.fmi.model_description import INPUT, OUTPUT, Port
from evesc.fmi.slave import EvescSlave


class PeakState(NamedTuple):
    peak_yaw_rate: float   # rad/s


class YawPeak(EvescSlave):
    author = "evesc tests"
    description = "YawPeak: the peak |yaw_rate| over the samples so far"
    assumptions = ("It samples the yaw rate set before each doStep and at exitInitializationMode.",)
    state_type = PeakState
    PORTS = (
        Port("yaw_rate", float, INPUT, "rad/s", "the plant's yaw rate", 0.0),
        Port("peak_yaw_rate", float, OUTPUT, "rad/s", "the largest |yaw_rate| sampled so far",
             variability="discrete"),
    )

    def configure(self, values):
        return None

    def start(self, config, time, inputs):
        peak = abs(inputs[0])
        return PeakState(peak), (peak,)

    def step(self, config, model_state, time, step_size, inputs):
        peak = max(model_state.peak_yaw_rate, abs(inputs[0]))
        return PeakState(peak), (peak,)
