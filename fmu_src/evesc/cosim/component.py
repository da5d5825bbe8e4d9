"""One FMU instance under evesc's master: fmpy's FMU2Slave for the set-up calls, and raw ctypes calls on
preallocated buffers for the three calls of every communication step.

fmpy wraps each FMI call in Python (argument checks, logging, status handling): right for set-up, several
microseconds too many on the hot path. The three calls made at every step (fmi2SetReal, fmi2DoStep,
fmi2GetReal) are bound here once with their FMI 2.0 C signatures, on the library fmpy loaded (docs/fmi_notes.md: the
floor cost of a pythonfmu FMU).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)

from ..support.extracted_fmus import unzipped

_FMI_WARNING = 1  # fmi2Warning: anything above it is a failed call

# fmi2Status fmi2SetReal/fmi2GetReal(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]) and
# fmi2Status fmi2DoStep(fmi2Component, fmi2Real currentCommunicationPoint, fmi2Real step, fmi2Boolean).
# PYFUNCTYPE: called with the GIL held. evesc's FMUs are Python slaves, which take the GIL at once
# (PyGILState_Ensure); a CFUNCTYPE call would release it first and both sides then hand it over twice more.
# The Real accesses declare no argument types: every argument is a ctypes object built once (Component:
# _component_arg, the arrays, the counts), which ctypes passes as it is. Declared pointer types would be
# checked against each argument at every call, which makes every fmi2GetReal of the plant's outputs
# markedly dearer (benchmarks/fmi_call_costs.py).
_REAL_ACCESS = ctypes.PYFUNCTYPE(ctypes.c_int)
_DO_STEP = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, fmi2Real, fmi2Real, ctypes.c_int)


def raw_functions(library: ctypes.CDLL):
    """fmi2SetReal, fmi2GetReal and fmi2DoStep of a loaded FMU library, as plain ctypes functions."""
    return (_REAL_ACCESS(("fmi2SetReal", library)), _REAL_ACCESS(("fmi2GetReal", library)),
            _DO_STEP(("fmi2DoStep", library)))


class CosimError(RuntimeError):
    """An FMU returned an error; the message carries its log."""


class Component:
    """One FMU instance with its value references and preallocated exchange buffers.

    `steps` counts the doSteps made (the run reports the total as fmu_steps).
    """

    def __init__(self, name: str, path: Path, inputs, outputs):
        self.name = name
        self.path = path
        self.unzipdir, self.md = unzipped(path)
        self.variables = {v.name: v for v in self.md.modelVariables}
        missing = [n for n in (*inputs, *outputs) if n not in self.variables]
        if missing:
            raise CosimError(f"{path}: missing variables {missing}; rebuild the FMUs with `evesc build`")
        self.input_names, self.output_names = tuple(inputs), tuple(outputs)
        self.in_vr = (fmi2ValueReference * len(inputs))(*(self.variables[n].valueReference for n in inputs))
        self.out_vr = (fmi2ValueReference * len(outputs))(*(self.variables[n].valueReference for n in outputs))
        self.in_buf = (fmi2Real * len(inputs))()
        self.out_buf = (fmi2Real * len(outputs))()
        self.log: list[str] = []
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self._set_real = self._do_step = self._get_real = None
        self._component = None   # the fmi2Component, once instantiated
        self._initialized = False   # fmi2ExitInitializationMode succeeded: fmi2Terminate is allowed
        self.steps = 0

    def instantiate(self) -> None:
        def logger(env, instance, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            self.log.append(f"[{category.decode() if category else ''}] {text}")
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        self._set_real, self._get_real, self._do_step = raw_functions(self.slave.dll)
        self._component = self.slave.component
        # The Real accesses' arguments as ctypes objects (raw_functions: no conversion at each call).
        self._component_arg = ctypes.c_void_p(self._component)
        self._in_count, self._out_count = ctypes.c_size_t(len(self.in_vr)), ctypes.c_size_t(len(self.out_vr))

    def set_parameters(self, values: dict[str, object]) -> None:
        for name, value in values.items():
            var = self.variables.get(name)
            if var is None:
                raise CosimError(f"{self.name}: no parameter {name!r}; rebuild the FMUs with `evesc build`")
            self.call(f"setting {name}", self._set_typed, var, value)

    def _set_typed(self, var, value):
        vr = [var.valueReference]
        if var.type == "Real":
            self.slave.setReal(vr, [float(value)])
        elif var.type == "Boolean":
            self.slave.setBoolean(vr, [bool(value)])
        elif var.type == "Integer":
            self.slave.setInteger(vr, [int(value)])
        elif var.type == "String":
            self.slave.setString(vr, [str(value)])
        else:  # pragma: no cover
            raise CosimError(f"{self.name}.{var.name}: unsupported type {var.type}")

    def call(self, what: str, function, *args):
        """A wrapped fmpy call; an FMI error becomes a CosimError with this FMU's log."""
        try:
            result = function(*args)
        except Exception as exc:
            raise self.error(f"{what} failed ({exc})") from None
        if function == self.slave.exitInitializationMode:
            self._initialized = True
        return result

    def error(self, what: str) -> CosimError:
        log = "\n    ".join(self.log[-20:]) or "(the FMU logged nothing)"
        return CosimError(f"{self.name}: {what}\n  FMU log:\n    {log}")

    # The lean path: raw calls on preallocated arrays.
    def set_inputs(self) -> None:
        if self._set_real(self._component_arg, self.in_vr, self._in_count, self.in_buf) > _FMI_WARNING:
            raise self.error("fmi2SetReal returned an error")

    def raw_calls(self) -> tuple[int, int, int, int]:
        """The fmi2Component and the addresses of its fmi2SetReal, fmi2GetReal and fmi2DoStep, for the master's
        C executor (c_executor.py), which calls them as set_inputs, get_outputs and step do."""
        def address(function) -> int:
            return ctypes.cast(function, ctypes.c_void_p).value
        return self._component, address(self._set_real), address(self._get_real), address(self._do_step)

    def step(self, t: float, h: float) -> None:
        self.steps += 1
        if self._do_step(self._component, t, h, 1) > _FMI_WARNING:
            raise self.error(f"fmi2DoStep at t = {t:.6g} s returned an error")

    def get_outputs(self) -> None:
        if self._get_real(self._component_arg, self.out_vr, self._out_count, self.out_buf) > _FMI_WARNING:
            raise self.error("fmi2GetReal returned an error")

    def free(self) -> None:
        """Terminate and free the instance; nothing to do if it was never instantiated (or is freed already)."""
        if self._component is None:
            return
        self._component = None
        if self._initialized:
            # Only then: fmi2Terminate in another state fails, and pythonfmu makes any failure fmi2Fatal,
            # after which the instance is never freed (the loader leaves it).
            try:
                self.slave.terminate()
            except Exception:
                pass
        try:
            self.slave.freeInstance()
        except Exception:
            pass
