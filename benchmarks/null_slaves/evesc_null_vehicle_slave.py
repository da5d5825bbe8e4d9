"""EvVehicle with the physics taken out, for measuring what the master and FMI cost on their own.

Same variables, value references, parameters, life cycle and per-step bookkeeping (input and output checks,
buffer writes) as the real slave; the step integrates nothing and reports the outputs it already has.
"""

from evesc_vehicle_slave import EvVehicle


class NullEvVehicle(EvVehicle):
    def step(self, config, model, time, step_size, inputs):
        return model, self._real[self._out_lo:self._out_hi]
