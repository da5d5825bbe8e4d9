"""What one FMI call costs on the master's hot path (docs/fmi_notes.md, benchmarks/NOTES.md).

    .venv/bin/python benchmarks/fmi_call_costs.py [--calls 20000]

1. fmi2GetReal of the plant's 44 outputs, as the master makes it (prebuilt ctypes arguments, no declared
   argument types: cosim/component.py) and with declared argument types, converted at every call.
2. fmi2DoStep of the Driver FMU through the FMI call (ctypes, the loader, the slave's do_step), and the
   slave's do_step called directly in Python: the difference is what the call adds.
Fastest of five repetitions each, in microseconds. Printed figures; nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
import timeit

from fmpy.fmi2 import fmi2Real, fmi2ValueReference

from evesc.cosim.component import Component
from evesc.cosim.system import FMUS
from evesc.fmi.build import ensure_fmus, fmu_paths
from evesc.fmi.slave import EvescSlave

STEP = 0.001


def stepping(name: str) -> Component:
    """The FMU `name` instantiated under evesc's Component and initialised with its defaults."""
    fmu = next(f for f in FMUS if f.name == name)
    comp = Component(fmu.name, fmu_paths(None)[fmu.name], fmu.inputs, fmu.outputs)
    comp.instantiate()
    comp.slave.setupExperiment(startTime=0.0)
    comp.slave.enterInitializationMode()
    comp.slave.exitInitializationMode()
    return comp


def fastest(call, calls: int) -> float:
    return min(timeit.repeat(call, number=calls, repeat=5)) / calls * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args(argv)
    ensure_fmus()

    plant = stepping("EvVehicle")
    declared = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(fmi2ValueReference),
                                 ctypes.c_size_t, ctypes.POINTER(fmi2Real))(("fmi2GetReal", plant.slave.dll))
    n = len(plant.out_vr)
    print(f"fmi2GetReal of the plant's {n} outputs:")
    print(f"  prebuilt arguments, no declared types (the master's) {fastest(plant.pull, args.calls):6.2f} us")
    print(f"  declared argument types                            "
          f"{fastest(lambda: declared(plant._component, plant.out_vr, n, plant.out_buf), args.calls):6.2f} us")
    plant.free()

    driver = stepping("Driver")
    slave = next(s for s in list(EvescSlave._hosted_instances) if s.instance_name == "Driver")
    clock = [0.0]

    def through_fmi():
        driver.step(clock[0], STEP)
        clock[0] += STEP

    def direct():
        slave.do_step(clock[0], STEP)
        clock[0] += STEP

    calls = max(1, args.calls // 4)
    print("fmi2DoStep of the Driver FMU:")
    print(f"  through the FMI call (ctypes, loader, do_step)     {fastest(through_fmi, calls):6.2f} us")
    print(f"  its do_step called directly                        {fastest(direct, calls):6.2f} us")
    driver.free()
    return 0


if __name__ == "__main__":
    sys.exit(main())
