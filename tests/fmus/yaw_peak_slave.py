"""YawPeak: a small FMU for the tests only, a fourth block beside the system's three.

It reads the plant's yaw rate at its samples and outputs the largest magnitude seen so far, so that a run
with it has the three FMUs' results unchanged plus one column that the test can check against them.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class YawPeak(Fmi2Slave):
    author = "evesc tests"
    description = "The peak |yaw_rate| over the samples so far"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.yaw_rate = 0.0
        self.peak_yaw_rate = 0.0
        self.register_variable(Real("yaw_rate", causality=Fmi2Causality.input))
        self.register_variable(Real("peak_yaw_rate", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.peak_yaw_rate = abs(self.yaw_rate)

    def do_step(self, current_time, step_size):
        self.peak_yaw_rate = max(self.peak_yaw_rate, abs(self.yaw_rate))
        return True
