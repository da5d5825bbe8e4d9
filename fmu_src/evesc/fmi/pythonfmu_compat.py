"""What evesc's slaves do only because of how pythonfmu's C++ wrapper treats them, in one place.

The wrapper is the C++ library pythonfmu puts into every FMU (the binary evesc's loader forwards to); each
workaround below names the function of it that it answers, in pythonfmu's repository (NTNU-IHB/PythonFMU)
``pythonfmu/pythonfmu-export/src/pythonfmu/PySlaveInstance.cpp`` (the same code is
``src/pythonfmu/PySlaveInstance.cpp`` on its main branch), and the pythonfmu releases it was read against
(CHECKED_VERSIONS: the code each answers is the same in both). The day a release no longer does what
a workaround says, that workaround goes; tests/test_pythonfmu_compat.py fails on a pythonfmu outside
CHECKED_VERSIONS and names what to re-read. The workarounds in C (the fatal quarantine, the order of the
runtime's exit) are the loader's, in fmi/loader/.

How the wrapper maps Python to FMI statuses: ``do_step`` returning False is fmi2Discard (fmi2.cpp:
fmi2DoStep); any exception leaving a call is fmi2Fatal (``handle_py_exception`` throws a fatal_error), so
there is no way to return fmi2Error. Run-time failures (bad inputs, solver failure) therefore make
``do_step`` return False with an error-level log message, and the instance stays usable; failures in the
other calls (invalid parameters at exitInitializationMode, a call the state table refuses) raise after
logging (``failed``). Raising into the wrapper is only safe as ``failed`` does it: with the references
``handle_py_exception`` drops given back first. A KeyboardInterrupt that Python's default SIGINT handler
raises at the very first instruction of a call, before its ``try``, cannot be caught in Python: the evesc
master replaces that handler by a flag while FMUs run (support/interrupts.py: deferred).
"""

from __future__ import annotations

import ctypes
import functools
import sys
import weakref
from abc import ABCMeta

from . import fmu_state
from .stepping import SlaveError

# The pythonfmu releases whose wrapper the workarounds were read against.
CHECKED_VERSIONS = ("0.6.9", "0.7.0")
WRAPPER = "pythonfmu/pythonfmu-export/src/pythonfmu/PySlaveInstance.cpp"
# Each workaround of this module and the wrapper code it answers (its docstring says how).
WORKAROUNDS = {
    "forget_resources_path": "PySlaveInstance::PySlaveInstance",
    "SlaveClass": "findClass",
    "value_reference": "PySlaveInstance::GetReal",
    "failed": "handle_py_exception",
    "give_back_references": "cleanPyObject",
    "keep_only_a_shell": "~PySlaveInstance",
    "class_entry_point": "PySlaveInstance::SerializeFMUstate",
}

# The instances the wrapper hosts in this process (the class-level entry points give back their references).
HOSTED: "weakref.WeakSet[object]" = weakref.WeakSet()


def forget_resources_path(resources: str) -> None:
    """Take away the sys.path entry the wrapper added for this instance (pythonfmu 0.6.9-0.7.0).

    PySlaveInstance::PySlaveInstance inserts the FMU's resources at sys.path[0] to import the slave script, at
    every fmi2Instantiate, and never takes them away: one entry more per instance. Called from the slave's
    constructor, the imports done (the evesc package's own modules come from its __path__). fmi2Reset makes a
    new slave without a new entry (PySlaveInstance::Reset calls initialize only): hence the check.
    """
    if sys.path and sys.path[0] == resources:
        del sys.path[0]


class SlaveClass(ABCMeta):
    """The slaves' metaclass: a slave script run again by the wrapper defines no new class (pythonfmu 0.6.9-0.7.0).

    findClass, at every fmi2Instantiate, imports the slave script's module and then runs the script once more,
    in the module's namespace with fresh local variables, to find the class. It then takes the class from the
    module, and the new one would be garbage with its table of ports, were it not kept alive by the list of its
    MRO findClass never releases. On that run the class statement therefore gives the module's class again.
    findClass also releases a reference to the module's namespace it never took (PyModule_GetDict's is
    borrowed); the same run gives one back, or the namespace would be freed under the module after as many
    instances as it had references.
    """

    def __new__(mcls, name, bases, namespace, **kwargs):
        frame = sys._getframe(1)   # the statement `class ...:` (the metaclass is called from C)
        rerun = frame.f_code.co_name == "<module>" and frame.f_locals is not frame.f_globals
        existing = frame.f_globals.get(name) if rerun else None
        if (isinstance(existing, SlaveClass) and existing.__module__ == namespace.get("__module__")
                and existing.__qualname__ == namespace.get("__qualname__")):
            if not frame.f_locals.get(_GIVEN_BACK):
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(frame.f_globals))
            # findClass also keeps a list and strings for every class among the run's local names (the
            # imported ones too). Without them the rest of the run finds the same objects in the module.
            frame.f_locals.clear()
            frame.f_locals[_GIVEN_BACK] = True   # once per run, however many classes it defines
            cell = namespace.get("__classcell__")
            if cell is not None:   # a body using super(): its cell must hold the class the statement gives
                cell.cell_contents = existing
            return existing
        return super().__new__(mcls, name, bases, namespace, **kwargs)


_GIVEN_BACK = "__evesc_namespace_reference_given_back__"


def value_reference(vr: int) -> int:
    """The value reference the host passed, from the one the slave got (pythonfmu 0.6.9-0.7.0).

    PySlaveInstance::GetReal, like every getter and setter of the wrapper, hands each fmi2ValueReference (an
    unsigned int) to Python as a C int (``Py_BuildValue("i", ...)``): 0xFFFFFFFF arrives as -1. A message names
    the host's number.
    """
    return vr % 2 ** 32


def reason(exc: BaseException) -> str:
    """An exception as the one-line reason a failed call logs."""
    if isinstance(exc, (SlaveError, fmu_state.FmuStateError)):
        return str(exc)
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (KeyboardInterrupt)"
    return f"{type(exc).__name__}: {exc}"


def failed(slave, call: str, exc: BaseException) -> SlaveError:
    """The SlaveError an entry point of `slave` raises into the wrapper in place of `exc`, after logging the
    failure and, for a hosted instance, giving the wrapper the references it will drop and shedding the rest
    (pythonfmu 0.6.9-0.7.0). Never raises itself.

    Every entry point catches every exception (BaseException: KeyboardInterrupt and SystemExit too) and raises
    this instead: the wrapper's handle_py_exception turns any exception into fmi2Fatal, and first calls
    cleanPyObject, which releases references without clearing the pointers (give_back_references).
    """
    why = reason(exc)
    try:
        slave._log_error(f"{call} failed: {why}")
    except BaseException:
        pass
    if slave._hosted:
        give_back_references(slave)
        keep_only_a_shell(slave)
    return SlaveError(f"{call} failed: {why}")


def give_back_references(slave) -> None:
    """Give the wrapper the references to `slave`, its class and its log queue it will drop once too often
    (pythonfmu 0.6.9-0.7.0).

    handle_py_exception calls cleanPyObject, which releases the wrapper's references to the instance
    (pInstance_), its class (pClass_) and its log queue (pMessages_) without clearing them, and
    ~PySlaveInstance (fmi2FreeInstance) calls cleanPyObject again: without these references, a host that frees
    the instance frees live objects.
    """
    for obj in (slave, type(slave), slave.log_queue):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


# What an instance that failed keeps: what the wrapper, the loader and the log of a later call need.
KEPT_WHEN_FAILED = frozenset(("instance_name", "resources", "visible", "log_queue", "_hosted", "_mode",
                              "_stepping_flag"))


def keep_only_a_shell(slave) -> None:
    """Drop everything but a shell (KEPT_WHEN_FAILED) from a hosted instance whose call failed (pythonfmu
    0.6.9-0.7.0).

    The wrapper reports the failure as fmi2Fatal, after which FMI 2.0 allows nothing but fmi2FreeInstance, and
    the evesc loader never forwards that free: ~PySlaveInstance would run cleanPyObject, whose references
    handle_py_exception has already released. The instance stays in memory for the process's life, so it keeps
    only what a refused later call needs to say so (its mode None: the slave refuses every call).
    """
    try:
        slave._stepping_flag.value = 0
        # A new, small namespace: a dict emptied key by key keeps its size.
        slave.__dict__ = {name: value for name, value in vars(slave).items() if name in KEPT_WHEN_FAILED}
        slave._mode = None
    except BaseException:
        pass


def class_entry_point(function: str):
    """A class-level entry point the wrapper calls on the class, not an instance: any failure raises a
    SlaveError after giving back the references the wrapper drops (pythonfmu 0.6.9-0.7.0).

    PySlaveInstance::SerializeFMUstate, SerializedFMUstateSize and DeSerializeFMUstate call the class's
    ``_fmu_state_to_bytes`` and ``_fmu_state_from_bytes`` (on pClass_) and, on an exception, run
    handle_py_exception for the calling instance. The call names no instance, so every live hosted instance of
    the class gets its references back: the caller exactly, any other by one leaked reference (a bounded leak
    on a failure path, where an uncompensated caller would crash).
    """
    def wrap(method):
        @functools.wraps(method)
        def call(cls, *args):
            try:
                return method(cls, *args)
            except BaseException as exc:
                why = reason(exc)
                for slave in list(HOSTED):
                    if type(slave) is cls:
                        give_back_references(slave)
                raise SlaveError(f"{function} failed: {why}") from None
        return classmethod(call)
    return wrap
