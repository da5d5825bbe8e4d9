"""The FMI plumbing the three evesc co-simulation slaves share (pythonfmu 0.7, FMI 2.0).

A slave declares its variables as a table of ``Port`` records (built from the
parameter records' metadata and ``signals.SIGNALS``) and implements three hooks:

- ``configure(values) -> config``: parameter values by name -> the frozen records;
- ``start(config, time, inputs) -> (model_state, outputs)``: the state and outputs at the start time;
- ``step(config, model_state, time, step_size, inputs) -> (model_state, outputs | None)``:
  one communication step, inputs held; ``None`` holds the previous outputs. An instance binds its hook
  when it is made; the three evesc slaves' hooks are compiled functions (evesc.fmi.model_steps).

While an instance steps, its doStep is evesc.fmi.stepping (the checks, the hook, the outputs), compiled
with the physics. This module is the rest of the run-time: value references over one flat buffer per type
(the per-variable lambdas of pythonfmu are slow, docs/fmi_notes.md), the life cycle with its allowed-state
table, statuses and log messages, getting and setting the complete FMU state (its format and bytes:
evesc.fmi.fmu_state) and the build-time physics hash. What the model description says of the variables
(ports, units, the XML) is evesc.fmi.model_description.

What the slaves do only because of how pythonfmu's C++ wrapper treats them (its FMI statuses, the
references it drops, its rerun of the slave script) is evesc.fmi.pythonfmu_compat, each workaround naming the
wrapper code it answers.

Only the slaves import this module: the physics never imports pythonfmu.
"""

from __future__ import annotations

import _ctypes
import ctypes
import functools
import math
import os
import sys
import weakref
from enum import Enum
from typing import Any

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave
from pythonfmu.enums import Fmi2Status

# Every physics module a slave uses (the control and physics modules here, their step hooks in model_steps),
# imported with the first FMU a host loads: later FMUs share this `evesc` from sys.modules, and its folder (the
# first FMU's unzipped resources) may be gone by then. Hence the imports of names this module does not use.
from .. import __version__
from ..control import driver, esc, schedule  # noqa: F401
from ..physics import integrator, vehicle  # noqa: F401
from ..physics.parameters import ParameterError
from . import fmu_state, model_steps, provenance, pythonfmu_compat  # noqa: F401
from .model_description import (
    CAUSALITIES,
    HASH_PORT,
    INPUT,
    LOCAL,
    OUTPUT,
    PARAMETER,
    TYPE_NAME,
    TYPES,
    Port,
    complete_xml,
    scalar_variable,
)

# The compiled part of a step (stepping.py); SlaveError, first_non_finite and MAX_STEP_SIZE live there, for the
# slave scripts and the compiled step hooks alike.
from .stepping import MAX_STEP_SIZE, SlaveError, Stepping, first_non_finite  # noqa: F401


class Mode(Enum):
    """Life cycle of an instance (FMI 2.0 co-simulation state machine, the part pythonfmu reaches)."""

    INSTANTIATED = "instantiated"
    INITIALIZATION = "initialization"
    STEPPING = "stepping"
    TERMINATED = "terminated"


INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = Mode
_EVERY_STATE = frozenset(Mode)
_SETTABLE = frozenset((INSTANTIATED, INITIALIZATION, STEPPING))
_MODE_NAMES = frozenset(mode.value for mode in Mode)   # as an FMU state stores them

# The states in which each FMI call is allowed, as the Reference FMUs check them (their MASK_fmi2* table),
# checked in one place (EvescSlave._enter). One deliberate widening: fmi2Get* also in the instantiated state,
# where it returns the start values (a host reads the constant physics_hash before initialising).
# fmi2DoStep is refused beyond MAX_STEP_SIZE.
ALLOWED: dict[str, frozenset[Mode]] = {
    "fmi2SetupExperiment": frozenset((INSTANTIATED,)),
    "fmi2EnterInitializationMode": frozenset((INSTANTIATED,)),
    "fmi2ExitInitializationMode": frozenset((INITIALIZATION,)),
    "fmi2DoStep": frozenset((STEPPING,)),
    "fmi2Terminate": frozenset((STEPPING,)),
    **{f"fmi2Get{kind}": _EVERY_STATE for kind in ("Real", "Integer", "Boolean", "String")},
    **{f"fmi2Set{kind}": _SETTABLE for kind in ("Real", "Integer", "Boolean", "String")},
    "fmi2GetFMUstate": _EVERY_STATE,
    "fmi2SetFMUstate": _EVERY_STATE,
}


# The evesc package this process runs: the first one imported, which the interpreter keeps for every FMU loaded
# later. Its build hash is read now, while an FMU's temporary folder holding it still exists.
_RUNNING_FROM = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # evesc/, above fmi/
_running_build = provenance.build_hash(os.path.dirname(_RUNNING_FROM))   # unknown: not from an FMU


def running_build() -> str:
    """The physics hash of the evesc package this process runs (UNKNOWN_HASH if its sources are gone)."""
    global _running_build
    if _running_build == provenance.UNKNOWN_HASH:
        try:
            _running_build = provenance.physics_hash(_RUNNING_FROM)
        except OSError:
            pass
    return _running_build


def share_reals(slave: "EvescSlave") -> bool:
    """Offer the slave's Real buffer to its FMU's loader (fmi/loader/shared_buffers.c: evesc_share_buffers), which
    then answers fmi2GetReal, and fmi2SetReal of the inputs, while the instance steps, without calling Python,
    and calls do_step itself at fmi2DoStep (pythonfmu flushes the log queue when do_step left messages in it).
    With it go the value references of each type, so that the loader refuses, in any state, a get or set of a
    value reference that names no variable of its type, with fmi2Error (pythonfmu would pass it to Python as a
    C int, and make any exception fmi2Fatal).

    Called from the constructor, inside the host's fmi2Instantiate. False where the FMU's binary is not evesc's
    loader (pythonfmu's wrapper alone, another platform) or the host loaded it from elsewhere: pythonfmu then
    answers every call, with the same values.
    """
    if not (sys.platform.startswith("linux") and slave.resources):
        return False
    library = os.path.join(os.path.dirname(os.path.abspath(slave.resources)), "binaries",
                           provenance.LOADER_PLATFORM, f"{type(slave).__name__}.so")
    try:
        # RTLD_NOLOAD: only the copy the host loaded; PyDLL: called with the GIL held (it takes references)
        loader = ctypes.PyDLL(library, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
    except OSError:
        return False
    # [lo, hi) of each FMI type's value references, Real, Integer, Boolean, String (an evesc slave has no Integer)
    refs = (ctypes.c_size_t * 8)()
    for i, kind in enumerate((float, int, bool, str)):
        lo = slave._offsets.get(kind, 0)
        refs[2 * i], refs[2 * i + 1] = lo, lo + len(slave._buffers.get(kind, ()))
    try:
        # Another name than the older evesc_share_reals, which took no value references: a loader and a slave of
        # different evesc versions share nothing.
        share = loader.evesc_share_buffers
        share.restype = ctypes.c_int
        share.argtypes = (ctypes.py_object, ctypes.py_object, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t,
                          ctypes.py_object, ctypes.py_object, ctypes.c_void_p)
        return share(slave._real, slave._stepping_flag, ctypes.addressof(slave._stepping_flag), slave._in_lo,
                     slave._in_hi, slave._stepping.do_step, slave.log_queue, ctypes.addressof(refs)) == 1
    except AttributeError:
        return False   # the loader of another evesc version
    finally:
        _ctypes.dlclose(loader._handle)   # the reference RTLD_NOLOAD took: the host decides when to unload


# --------------------------------------------------------------------------- the slave base class

# The FMI function that calls each Python method, for log messages.
_FMI_FUNCTIONS = {
    "setup_experiment": "fmi2SetupExperiment", "enter_initialization_mode": "fmi2EnterInitializationMode",
    "exit_initialization_mode": "fmi2ExitInitializationMode", "terminate": "fmi2Terminate",
    "get_real": "fmi2GetReal", "set_real": "fmi2SetReal", "get_integer": "fmi2GetInteger",
    "set_integer": "fmi2SetInteger", "get_boolean": "fmi2GetBoolean", "set_boolean": "fmi2SetBoolean",
    "get_string": "fmi2GetString", "set_string": "fmi2SetString",
    "_get_fmu_state": "fmi2GetFMUstate", "_set_fmu_state": "fmi2SetFMUstate",
}


def _fmi_call(method):
    """An FMI entry point other than doStep: checked against ALLOWED; any failure (any BaseException) is
    logged, then raised as a SlaveError pythonfmu can take (pythonfmu_compat.failed: fmi2Fatal)."""
    function = _FMI_FUNCTIONS[method.__name__]

    @functools.wraps(method)
    def call(self, *args):
        try:
            self._enter(function)
            return method(self, *args)
        except BaseException as exc:
            raise pythonfmu_compat.failed(self, function, exc) from None
    return call


class EvescSlave(Fmi2Slave, metaclass=pythonfmu_compat.SlaveClass):
    """Base of the evesc slaves: flat buffers, the FMI life cycle, status and log, the FMU state."""

    PORTS: tuple[Port, ...] = ()
    state_type: type = tuple          # the model state's type; decoded from a list in FMU states
    assumptions: tuple[str, ...] = () # for documentation/index.html
    author = "evesc"
    license = "MIT"
    version = __version__
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.001)
    # The instances pythonfmu hosts in this process (the class-level entry points give back their references).
    _hosted_instances: "weakref.WeakSet[EvescSlave]" = pythonfmu_compat.HOSTED

    # -- the hooks a slave implements
    def configure(self, values: dict[str, Any]) -> Any:
        raise NotImplementedError

    def start(self, config, time: float, inputs: list[float]) -> tuple[Any, Any]:
        raise NotImplementedError

    def step(self, config, model_state, time: float, step_size: float, inputs: list[float]) -> tuple[Any, Any]:
        raise NotImplementedError

    @classmethod
    def all_ports(cls) -> tuple[Port, ...]:
        return (*cls.PORTS, HASH_PORT)

    @classmethod
    def decode_state(cls, data):
        return cls.state_type(*data)

    # -- construction: the variable table
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Instantiated by the pythonfmu binary (it passes its logger), not by the builder or a test.
        self._hosted = "logger" in kwargs
        if self._hosted:
            pythonfmu_compat.forget_resources_path(self.resources)
        # Nonzero while stepping: the FMU's loader then answers fmi2GetReal and fmi2SetReal (share_reals).
        self._stepping_flag = ctypes.c_int(0)
        self._become(INSTANTIATED)
        ports = self.all_ports()
        names = [p.name for p in ports]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"{type(self).__name__}: variables declared twice: {duplicates}")
        self._buffers: dict[type, list] = {}
        self._offsets: dict[type, int] = {}
        self._ranges: dict[type, dict[str, tuple[int, int]]] = {}
        self._tunable: dict[type, frozenset[int]] = {}   # buffer indices of the tunable parameters
        vr = 0
        for kind in TYPES:
            self._offsets[kind] = vr
            buffer, ranges, tunable = [], {}, set()
            for causality in CAUSALITIES:
                group = [p for p in ports if p.type is kind and p.causality == causality]
                ranges[causality] = (len(buffer), len(buffer) + len(group))
                for port in group:
                    self.register_variable(scalar_variable(port), nested=False)
                    if port.causality == PARAMETER and port.variability == "tunable":
                        tunable.add(len(buffer))
                    buffer.append(port.start if port.start is not None else kind())
                vr += len(group)
            self._buffers[kind] = buffer
            self._ranges[kind] = ranges
            self._tunable[kind] = frozenset(tunable)
        self._real = self._buffers[float]   # Reals come first: their value reference is their index
        self._parameter_ports = [p for p in ports if p.causality == PARAMETER]
        self._input_names = [p.name for p in ports if p.causality == INPUT]
        self._output_names = [p.name for p in ports if p.causality == OUTPUT]
        if any(p.type is not float for p in ports if p.causality in (INPUT, OUTPUT)):
            raise ValueError(f"{type(self).__name__}: inputs and outputs must be Real")
        self._in_lo, self._in_hi = self._ranges[float][INPUT]
        self._out_lo, self._out_hi = self._ranges[float][OUTPUT]
        # A master exchanging all inputs and all outputs in declaration order (as evesc's does every step)
        # gets a slice instead of a per-variable loop.
        self._all_inputs = list(range(self._in_lo, self._in_hi))
        self._all_outputs = list(range(self._out_lo, self._out_hi))
        # The records, the model state and the time live here (compiled): the step's own part of the slave.
        self._stepping = Stepping(self._real, self._in_lo, self._in_hi, self._out_lo, self._out_hi,
                                  self._input_names, self._output_names, self.step, self._step_failed)
        self._reals_shared = self._hosted and share_reals(self)
        hash_index = self._ranges[str][LOCAL][0]
        self._buffers[str][hash_index] = own = provenance.build_hash(self.resources)
        if self._hosted and own != provenance.UNKNOWN_HASH and running_build() not in (own, provenance.UNKNOWN_HASH):
            raise SlaveError(
                f"{type(self).__name__}: this FMU bundles evesc build {own}, but this process already runs evesc "
                f"build {running_build()} (from {_RUNNING_FROM}): a Python interpreter keeps the first evesc it "
                f"imports, so FMUs of two builds cannot share a process. Build them from the same sources "
                f"(`evesc build`) or run this one in another process")

        self._start_time = 0.0
        self._dirty = True
        # The outputs before initialisation: what exitInitializationMode gives with the default parameters.
        self._initial_unknowns()
        if self._hosted:
            EvescSlave._hosted_instances.add(self)

    def _become(self, mode: Mode) -> None:
        self._mode = mode
        self._stepping_flag.value = mode is STEPPING

    def to_xml(self, model_options=dict()):
        root = complete_xml(super().to_xml(model_options), self.all_ports())
        # FMI 2.0 gives a model description two free-text attributes for this: `version` (the FMU's version,
        # the class attribute above) and `generationTool`, which tools show beside it; the full hash is the
        # constant physics_hash variable, which a host can also read through fmi2GetString.
        root.set("generationTool", f"{provenance.version_text(provenance.build_hash(self.resources))}, "
                                   f"{root.get('generationTool')}")
        return root

    # -- get/set over the buffers
    def get_real(self, vrs):
        try:
            # fmi2GetReal is allowed in every state (ALLOWED): nothing to check on this hot path.
            if self._dirty and self._mode is INITIALIZATION:
                self._initial_unknowns()  # outputs follow the parameters and inputs set so far
            buffer = self._real
            if vrs == self._all_outputs:
                return buffer[self._out_lo:self._out_hi]
            # pythonfmu passes a value reference as a C int: 0xFFFFFFFF arrives as -1, an index from the end.
            if vrs and not (min(vrs) >= 0 and max(vrs) < len(buffer)):
                bad = next(vr for vr in vrs if not 0 <= vr < len(buffer))
                raise SlaveError(f"value reference {pythonfmu_compat.value_reference(bad)} is not a Real "
                                 f"variable")
            return [buffer[vr] for vr in vrs]
        except BaseException as exc:
            raise pythonfmu_compat.failed(self, "fmi2GetReal", exc) from None

    def set_real(self, vrs, values):
        try:
            if self._mode not in _SETTABLE:
                self._enter("fmi2SetReal")
            if vrs == self._all_inputs and len(values) == len(vrs):
                self._real[self._in_lo:self._in_hi] = values
                self._dirty = True
                return
            # Parameters before exitInitializationMode, then the tunable ones; inputs always.
            self._set(float, vrs, values)
        except BaseException as exc:
            raise pythonfmu_compat.failed(self, "fmi2SetReal", exc) from None

    def _get(self, kind, vrs):
        if self._dirty and self._mode is INITIALIZATION:
            self._initial_unknowns()
        buffer, offset = self._buffers[kind], self._offsets[kind]
        values = []
        for vr in vrs:
            if not 0 <= vr - offset < len(buffer):
                raise SlaveError(f"value reference {pythonfmu_compat.value_reference(vr)} is not a "
                                 f"{TYPE_NAME[kind]} variable")
            values.append(buffer[vr - offset])
        return values

    def _set(self, kind, vrs, values):
        buffer, offset = self._buffers[kind], self._offsets[kind]
        ranges = self._ranges[kind]
        stepping = self._mode is STEPPING
        lo = ranges[INPUT][0] if stepping else 0
        hi = ranges[INPUT][1]
        tunable = self._tunable[kind] if stepping else frozenset()
        retuned: dict[int, Any] = {}   # tunable parameters set while stepping: their values before
        try:
            for vr, value in zip(vrs, values):
                index = vr - offset
                if index in tunable:
                    retuned.setdefault(index, buffer[index])
                elif not lo <= index < hi:
                    raise SlaveError(self._not_settable(vr))
                buffer[index] = value
            if retuned:
                # New records at once, checked as at initialisation: the ECU's or driver's next sample uses them.
                self._stepping.config = self._configure()
        except BaseException:
            for index, before in retuned.items():   # nothing half-set: the records and buffers as they were
                buffer[index] = before
            raise
        self._dirty = True

    @_fmi_call
    def get_boolean(self, vrs):
        return self._get(bool, vrs)

    @_fmi_call
    def set_boolean(self, vrs, values):
        self._set(bool, vrs, [bool(v) for v in values])

    @_fmi_call
    def get_string(self, vrs):
        return self._get(str, vrs)

    @_fmi_call
    def set_string(self, vrs, values):
        self._set(str, vrs, [str(v) for v in values])

    @_fmi_call
    def get_integer(self, vrs):
        if vrs:
            raise SlaveError(f"{type(self).__name__} has no Integer variables")
        return []

    @_fmi_call
    def set_integer(self, vrs, values):
        if vrs:
            raise SlaveError(f"{type(self).__name__} has no Integer variables")

    def _not_settable(self, vr) -> str:
        var = self.vars.get(vr)
        if var is None:
            return f"no variable has value reference {vr}"
        if var.causality == Fmi2Causality.parameter:
            return (f"parameter {var.name} is fixed: it cannot be set after exitInitializationMode (only the "
                    f"tunable calibration parameters can)")
        return f"{var.causality.name} {var.name} cannot be set"

    def parameter_values(self) -> dict[str, Any]:
        """Every parameter by name, as set now."""
        values = {}
        by_kind = {kind: iter(range(*self._ranges[kind][PARAMETER])) for kind in TYPES}
        for port in self._parameter_ports:
            values[port.name] = self._buffers[port.type][next(by_kind[port.type])]
        return values

    # -- life cycle
    @_fmi_call
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        # The tolerance is not used: the vehicle's rtol/atol parameters govern its solver. The FMU's loader
        # refuses these with fmi2Error before they get here; this is for a binary without it.
        for name, value in (("startTime", start_time), ("stopTime", stop_time), ("tolerance", tolerance)):
            if value is not None and not math.isfinite(value):
                raise SlaveError(f"{name} = {value!r} is not finite")
        self._start_time = self._stepping.time = float(start_time)
        self._dirty = True

    @_fmi_call
    def enter_initialization_mode(self):
        self._become(INITIALIZATION)
        self._dirty = True

    @_fmi_call
    def exit_initialization_mode(self):
        self._initial_unknowns()
        self._stepping.time = self._start_time
        self._become(STEPPING)

    @_fmi_call
    def terminate(self):
        self._become(TERMINATED)

    def _configure(self):
        try:
            return self.configure(self.parameter_values())
        except ParameterError as exc:
            raise SlaveError(f"invalid parameter {exc.name}: {exc}") from None

    def _initial_unknowns(self) -> None:
        """Records from the parameters, then the model state and outputs at the start time."""
        config = self._configure()
        inputs = self._real[self._in_lo:self._in_hi]
        bad = first_non_finite(inputs, self._input_names)
        if bad:
            raise SlaveError(f"input {bad} at t = {self._start_time!r} s is not finite")
        model, outputs = self.start(config, self._start_time, inputs)
        self._stepping.write_outputs(outputs, self._start_time)
        self._stepping.config, self._stepping.model, self._dirty = config, model, False

    def do_step(self, current_time, step_size):
        """One communication step (Stepping.do_step, which the loader calls itself while the instance steps);
        False (fmi2Discard) with a logged reason leaves the instance unchanged."""
        try:
            if self._mode is not STEPPING:
                self._enter("fmi2DoStep")
            return self._stepping.do_step(current_time, step_size)
        except BaseException as exc:   # KeyboardInterrupt and SystemExit too: nothing may reach pythonfmu
            self._step_failed(current_time, step_size, exc)
            return False

    def _step_failed(self, current_time, step_size, exc: BaseException) -> None:
        """Why a doStep was refused, logged (never raises)."""
        try:
            self._log_error(f"fmi2DoStep from t = {current_time!r} s over {step_size!r} s failed: "
                            f"{pythonfmu_compat.reason(exc)}")
        except BaseException:
            pass

    # -- status and log
    def _log_error(self, message: str) -> None:
        # The FMI logger takes a printf format: a literal % must be doubled.
        self.log(f"{type(self).__name__} {self.instance_name}: {message}".replace("%", "%%"), Fmi2Status.error)

    def _enter(self, call: str) -> None:
        """Refuse `call` unless the FMI state machine allows it in this instance's state (ALLOWED)."""
        if self._mode is None:
            raise SlaveError(f"{call} is not allowed: this instance failed before (fmi2Fatal), after which "
                             f"FMI 2.0 allows only fmi2FreeInstance")
        if self._mode not in ALLOWED[call]:
            allowed = " or ".join(sorted(mode.value for mode in ALLOWED[call]))
            raise SlaveError(f"{call} is not allowed in the {self._mode.value} state (only {allowed})")

    # -- FMU state: everything that determines the future, JSON-ready (evesc.fmi.fmu_state)
    @_fmi_call
    def _get_fmu_state(self):
        return fmu_state.capture(self._mode.value, self._start_time, self._stepping.time, self._dirty,
                                 [self._buffers[kind] for kind in TYPES], self._stepping.model)

    @_fmi_call
    def _set_fmu_state(self, state):
        model = self._check_state(state)
        parameters_before = self.parameter_values()
        for kind, values in zip(TYPES, state["buffers"]):
            # in place: self._real aliases the Real buffer, which holds floats only (the compiled step's type)
            self._buffers[kind][:] = [float(v) for v in values] if kind is float else values
        self._become(Mode(state["mode"]))
        self._start_time, self._dirty = state["start_time"], state["dirty"]
        self._stepping.time, self._stepping.model = float(state["time"]), model
        # The records follow from the (fixed) parameters; rebuild them only if those differ.
        if self._mode is STEPPING and (self._stepping.config is None or self.parameter_values() != parameters_before):
            self._stepping.config = self._configure()

    def _check_state(self, state):
        """The decoded model state of `state`; refuses anything but an FMU state of this model (before any of
        it is applied)."""
        fmu_state.check(state, [(kind, len(self._buffers[kind])) for kind in TYPES], type(self).__name__,
                        _MODE_NAMES)
        if state["model"] is None:
            return None
        try:
            return self.decode_state(fmu_state.plain(state["model"]))
        except Exception as exc:
            raise SlaveError(f"the FMU state's model state is damaged ({type(exc).__name__}: {exc})") from None

    @pythonfmu_compat.class_entry_point("fmi2SerializeFMUstate")
    def _fmu_state_to_bytes(cls, state) -> bytes:
        return fmu_state.to_bytes(state)

    @pythonfmu_compat.class_entry_point("fmi2DeSerializeFMUstate")
    def _fmu_state_from_bytes(cls, data) -> dict:
        return fmu_state.from_bytes(data)
