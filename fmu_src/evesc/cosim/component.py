"""One FMU instance under evesc's master: fmpy's FMU2Slave for the set-up calls, and raw ctypes calls on
preallocated buffers for the three calls of every communication step.

fmpy wraps each FMI call in Python (argument checks, logging, status handling): right for set-up, several
microseconds too many on the hot path. The three calls made at every step (fmi2SetReal, fmi2DoStep,
fmi2GetReal) are bound here once with their FMI 2.0 C signatures, on the library fmpy loaded (docs/fmi_notes.md: the
floor cost of a pythonfmu FMU).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import sys
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:   # Windows: extracted FMUs are pruned by age alone
    fcntl = None  # type: ignore[assignment]

from fmpy import extract, read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real, fmi2ValueReference)

_FMI_WARNING = 1  # fmi2Warning: anything above it is a failed call

# fmi2Status fmi2SetReal/fmi2GetReal(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]) and
# fmi2Status fmi2DoStep(fmi2Component, fmi2Real currentCommunicationPoint, fmi2Real step, fmi2Boolean).
# PYFUNCTYPE: called with the GIL held. evesc's FMUs are Python slaves, which take the GIL at once
# (PyGILState_Ensure); a CFUNCTYPE call would release it first and both sides then hand it over twice more.
# The Real accesses declare no argument types: every argument is a ctypes object built once (Component:
# _component_arg, the arrays, the counts), which ctypes passes as it is. Declared pointer types would be
# checked against each argument at every call (0.65 against 1.14 us per fmi2GetReal of the plant's outputs:
# benchmarks/fmi_call_costs.py).
_REAL_ACCESS = ctypes.PYFUNCTYPE(ctypes.c_int)
_DO_STEP = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, fmi2Real, fmi2Real, ctypes.c_int)


def raw_functions(library: ctypes.CDLL):
    """fmi2SetReal, fmi2GetReal and fmi2DoStep of a loaded FMU library, as plain ctypes functions."""
    return (_REAL_ACCESS(("fmi2SetReal", library)), _REAL_ACCESS(("fmi2GetReal", library)),
            _DO_STEP(("fmi2DoStep", library)))


class CosimError(RuntimeError):
    """An FMU returned an error; the message carries its log."""


_UNZIPPED: dict[tuple, tuple[str, object]] = {}
# Where extracted FMUs are kept: $EVESC_FMU_CACHE_DIR, else the user cache's fmus/ (evesc.native.cache_root()).
EXTRACTED_VARIABLE = "EVESC_FMU_CACHE_DIR"
EXTRACTED_KEPT = 16          # extracted FMUs always kept (the most recently used) ...
EXTRACTED_MIN_AGE_S = 3600   # ... and beyond them those used within the hour (a running sweep may use them) ...
EXTRACTED_MAX = 64           # ... up to this many in all: every build is another FMU (pythonfmu's new GUID)


def unzipped(path: Path) -> tuple[str, object]:
    """The FMU extracted (once per process: a sweep worker runs many scenarios), with its model description.

    Keyed by path, size and modification time, so a rebuilt FMU is extracted anew. The folder is the user
    cache's copy of this FMU's content (``extracted``), so that the next command finds it extracted; a
    temporary folder, removed at exit, where the cache cannot be written.
    """
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _UNZIPPED:
        try:
            folder = extracted(path)
        except OSError:
            folder = tempfile.mkdtemp(prefix=f"evesc-{path.stem}-")
            atexit.register(shutil.rmtree, folder, True)
            extract(str(path), unzipdir=folder)
        _UNZIPPED[key] = (folder, read_model_description(str(path)))
    return _UNZIPPED[key]


def extracted(path: Path) -> str:
    """The folder in the user cache (evesc.native.cache_root()/fmus, or $EVESC_FMU_CACHE_DIR) that holds this
    FMU's files, extracted there first if no earlier command did.

    Named by the FMU's content (every member's name, size and CRC-32, from the zip's directory), so an FMU
    built anew from other sources gets its own. Made whole or not at all (extracted beside it, then renamed),
    so commands starting at once agree on it. Trusted by its content, not its name: every file is checked
    against the zip's size and CRC-32 before use, since a library cut short kills the process that maps it
    (SIGBUS) and a slave script missing crashes pythonfmu; a damaged folder is extracted anew, with a note.
    Held (a shared lock) for as long as this process lives, so that no other command prunes it meanwhile.
    """
    import hashlib
    import zipfile

    from .. import native
    with zipfile.ZipFile(path) as archive:
        infos = archive.infolist()
    identity = hashlib.sha256("\n".join(sorted(f"{i.filename}\0{i.file_size}\0{i.CRC}" for i in infos)).encode())
    members = [(i.filename, i.file_size, i.CRC) for i in infos if not i.is_dir()]
    root = Path(os.environ.get(EXTRACTED_VARIABLE) or Path(native.cache_root()) / "fmus")
    folder = root / f"{path.stem}-{identity.hexdigest()[:24]}"
    root.mkdir(parents=True, exist_ok=True)
    _hold(root, folder.name)
    damage = _damage(folder, members) if folder.is_dir() else "not extracted"
    if damage is not None:
        if folder.exists():
            print(f"evesc: the extracted {path.stem} in {folder} is damaged ({damage}); extracting it anew",
                  file=sys.stderr)
        staging = tempfile.mkdtemp(prefix=f".{folder.name}.", dir=root)
        aside = staging + ".damaged"
        try:
            extract(str(path), unzipdir=staging)
            if folder.exists():
                os.rename(folder, aside)   # a process that maps its files keeps them
            os.rename(staging, folder)
        except OSError:
            if _damage(folder, members) is not None:
                raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)   # still there if another command renamed its copy first
            shutil.rmtree(aside, ignore_errors=True)
        _prune(root, keep=folder)
    os.utime(folder)   # recently used: pruning by age leaves it
    return str(folder)


def _damage(folder: Path, members) -> str | None:
    """What differs between an extracted folder and the zip's members (name, size, CRC-32), or None. The sizes
    first: a file cut short is told without reading anything."""
    import zlib
    try:
        for name, size, _ in members:
            actual = os.stat(folder / name).st_size
            if actual != size:
                return f"{name} has {actual} bytes, not {size}"
        for name, _, crc in members:
            with open(folder / name, "rb") as handle:
                if zlib.crc32(handle.read()) != crc:
                    return f"{name} differs from the FMU's"
    except FileNotFoundError:
        return f"{name} is missing"
    except OSError as exc:
        return f"{name} cannot be read ({exc.strerror or exc})"
    return None


# Which extracted FMUs this process uses: one open lock file each, locked shared until the process ends
# (the OS lets go of it even after a SIGKILL). _prune takes the lock exclusively, without waiting, before
# it removes a folder, so what a running command uses is never pruned.
_HELD: dict[str, object] = {}
_LOCKS = ".locks"


def _hold(root: Path, name: str) -> None:
    lock = root / _LOCKS / f"{name}.lock"
    if str(lock) in _HELD or fcntl is None:
        return
    lock.parent.mkdir(exist_ok=True)
    while True:
        handle = open(lock, "a+b")
        fcntl.flock(handle, fcntl.LOCK_SH)
        try:
            same = os.fstat(handle.fileno()).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:   # not a lock file that a pruning command removed while this one waited for it
            _HELD[str(lock)] = handle
            return
        handle.close()


def _prune(root: Path, keep: Path) -> None:
    """Remove extracted FMUs beyond the EXTRACTED_KEPT most recently used, unless used within the hour and
    among the EXTRACTED_MAX most recent; never one that a running process holds (_hold)."""
    import time
    folders = sorted((f for f in root.iterdir() if f.is_dir() and not f.name.startswith(".") and f != keep),
                     key=lambda f: f.stat().st_mtime, reverse=True)
    for rank, folder in enumerate(folders, start=2):   # `keep` is the first
        recent = time.time() - folder.stat().st_mtime <= EXTRACTED_MIN_AGE_S
        if rank > EXTRACTED_MAX or (rank > EXTRACTED_KEPT and not recent):
            _remove_unless_held(root, folder)


def _remove_unless_held(root: Path, folder: Path) -> None:
    if fcntl is None:
        shutil.rmtree(folder, ignore_errors=True)
        return
    lock = root / _LOCKS / f"{folder.name}.lock"
    try:
        handle = open(lock, "a+b")
    except OSError:
        return
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return   # in use by a running command
        shutil.rmtree(folder, ignore_errors=True)
        lock.unlink(missing_ok=True)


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
        self._pushed = None   # the input values last set, as bytes: unchanged inputs need no fmi2SetReal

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
    def push(self) -> None:
        values = bytes(self.in_buf)
        if values == self._pushed:
            return   # an FMU keeps its inputs until they are set again (FMI 2.0)
        if self._set_real(self._component_arg, self.in_vr, self._in_count, self.in_buf) > _FMI_WARNING:
            raise self.error("fmi2SetReal returned an error")
        self._pushed = values

    def raw_calls(self) -> tuple[int, int, int, int]:
        """The fmi2Component and the addresses of its fmi2SetReal, fmi2GetReal and fmi2DoStep, for the master's
        loop in C (fixed_loop.py), which calls them as push, pull and step do."""
        def address(function) -> int:
            return ctypes.cast(function, ctypes.c_void_p).value
        return self._component, address(self._set_real), address(self._get_real), address(self._do_step)

    @property
    def pushed(self) -> bytes | None:
        """The input values last set (None: unknown, set them next time); the C loop reads and hands it back."""
        return self._pushed

    @pushed.setter
    def pushed(self, values: bytes | None) -> None:
        self._pushed = values

    def forget_inputs(self) -> None:
        """The FMU's inputs may differ from the last ones set (its state was restored): set them next time."""
        self._pushed = None

    def step(self, t: float, h: float) -> None:
        self.steps += 1
        if self._do_step(self._component, t, h, 1) > _FMI_WARNING:
            raise self.error(f"fmi2DoStep at t = {t:.6g} s returned an error")

    def pull(self) -> None:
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
