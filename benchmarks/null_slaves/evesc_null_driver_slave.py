"""Driver with the manoeuvres taken out (see evesc_null_vehicle_slave): it reports its outputs at every
step, as the real one does at its samples."""

from evesc_driver_slave import Driver


class NullDriver(Driver):
    def step(self, config, state, time, step_size, inputs):
        return state, self._real[self._out_lo:self._out_hi]
