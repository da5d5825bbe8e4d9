"""The C executor of the step plans (c_executor.c): the master's own Python off the hot path.

At 1 ms a good part of a communication step of the three FMUs would be the master's Python between the FMI calls:
routing the outputs to the inputs, the calls through ctypes, the recorder.
``run`` executes a coupling's plan (plan.py) as the Python executor does, the same calls in the same order
on the same buffers (tests/test_cosim.py holds the two to the same bits), in blocks of steps, between which
it checks for a deferred Ctrl-C, hands the rows to the recorder and lets the observers look (the CSV
stream). It runs the plans without a Python-only operation (the extrapolation) over FMUs whose calls are C
functions (``raw_calls``; not the remote ECU's stand-in): ``runs``.

The C file is compiled once per source, with the C compiler the FMUs' loader is built with, into the user
cache (evesc.native.cache_root()/master); where that cannot be done, or with EVESC_NATIVE=0, ``available()``
is None and the master runs the Python executor (plan.py), with the same results.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .. import native
from .component import CosimError

SOURCE = Path(__file__).with_name("c_executor.c")
BLOCK_STEPS = 256   # steps per call into C: a Ctrl-C waits at most this many (a few ms at 1 ms)
_CALLS = {1: "fmi2SetReal", 2: "fmi2DoStep", 3: "fmi2GetReal"}


# The three records below are the C file's structs, written again for ctypes: a C struct has no other way
# into Python without a compiler at run time. The C file reports its own layout (evesc_layout), and a
# library whose layout is not this one is never called (available(): `layout_mismatch`).
class Fmu(ctypes.Structure):
    """One FMU instance as the C executor sees it (evesc_fmu in c_executor.c)."""

    _fields_ = [("component", ctypes.c_void_p), ("set_real", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("in_vr", ctypes.c_void_p), ("n_in", ctypes.c_size_t),
                ("in_buf", ctypes.c_void_p), ("out_vr", ctypes.c_void_p), ("n_out", ctypes.c_size_t),
                ("out_buf", ctypes.c_void_p), ("sources", ctypes.c_void_p), ("steps", ctypes.c_long)]


class Op(ctypes.Structure):
    """One operation of a plan (evesc_op in c_executor.c; the kinds are plan.py's)."""

    _fields_ = [("kind", ctypes.c_int), ("fmu", ctypes.c_int), ("every", ctypes.c_long)]


class Failure(ctypes.Structure):
    _fields_ = [("k", ctypes.c_long), ("fmu", ctypes.c_int), ("call", ctypes.c_int), ("status", ctypes.c_int),
                ("time", ctypes.c_double)]


_loaded: list = []   # [the library's executor, or None], once per process
_ENTRY_POINTS = ("evesc_run_plan", "evesc_layout")


def available():
    """The C executor (its entry point), compiled first if needed; None where it cannot be (then a note on
    stderr, once) or with EVESC_NATIVE=0."""
    if not _loaded:
        _loaded.append(_load())
    return _loaded[0]


def _load():
    if os.environ.get(native.DISABLE_VARIABLE, "1") == "0":
        return None
    try:
        library = ctypes.PyDLL(str(_compiled()))   # PyDLL: called with the GIL held, as the FMUs' slaves want it
        run_plan = library.evesc_run_plan
        mismatch = layout_mismatch(library)
        if mismatch:
            raise CosimError(f"its records differ from c_executor.py's: {mismatch}")
    except (OSError, AttributeError, CosimError) as exc:
        print(f"note: the master runs its Python executor ({exc})", file=sys.stderr)
        return None
    run_plan.restype = ctypes.c_int
    run_plan.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t,
                         ctypes.c_void_p, ctypes.c_size_t, ctypes.c_long, ctypes.c_long, ctypes.c_double,
                         ctypes.c_double, ctypes.c_void_p, ctypes.POINTER(ctypes.c_long), ctypes.POINTER(Failure))
    return run_plan


def python_layout() -> list[int]:
    """Each record's size and its fields' offsets, as ctypes lays them out (evesc_layout's order)."""
    layout = []
    for record in (Fmu, Op, Failure):
        layout += [ctypes.sizeof(record), *(getattr(record, name).offset for name, _ in record._fields_)]
    return layout


def c_layout(library) -> list[int]:
    """The same figures as the compiled C file has them."""
    layout = library.evesc_layout
    layout.restype = ctypes.c_size_t
    layout.argtypes = (ctypes.POINTER(ctypes.c_size_t), ctypes.c_size_t)
    n = layout(None, 0)
    out = (ctypes.c_size_t * n)()
    layout(out, n)
    return list(out)


def layout_mismatch(library) -> str | None:
    """None if the library's records are laid out as the ctypes ones, else what differs."""
    ours, theirs = python_layout(), c_layout(library)
    if ours == theirs:
        return None
    return f"ctypes {ours}, C {theirs} (sizes and offsets of Fmu, Op and Failure)"


# Run in a fresh interpreter before a compiled library enters the cache: one that cannot be loaded into a
# plain Python process (a sanitizer's runtime that must come first, another architecture, missing entry
# points) would otherwise end every later run that finds it.
_LOAD_CHECK = ("import ctypes, sys\n"
               "library = ctypes.PyDLL(sys.argv[1])\n"
               "for name in sys.argv[2:]: getattr(library, name)\n")


def _compiler_identity() -> str:
    """What the cache key must hold of the compiler: its command as given (with any flags in $CC) and the
    binary it resolves to, with that file's size and time (an upgraded compiler builds anew)."""
    from ..fmi.build import c_compiler
    command = c_compiler() or []
    found = shutil.which(command[0]) if command else None
    stat = os.stat(os.path.realpath(found)) if found else None
    return repr((command, os.path.realpath(found) if found else None,
                 (stat.st_size, stat.st_mtime_ns) if stat else None))


def _compiled() -> Path:
    """The shared library of this source and compiler, in the user cache; compiled there first if it is not
    yet, or if the cached one is not the one recorded (cut short, replaced). Its SHA-256 is kept beside it."""
    from ..fmi.build import compile_shared_library
    key = hashlib.sha256(SOURCE.read_bytes() + f"{sys.platform} {platform.machine()}".encode()
                         + _compiler_identity().encode()).hexdigest()[:24]
    target = Path(native.cache_root()) / "master" / key / "c_executor.so"
    recorded = target.with_name(target.name + ".sha256")
    if target.is_file():
        try:
            if recorded.read_text().strip() == hashlib.sha256(target.read_bytes()).hexdigest():
                return target
        except OSError:
            pass
        print(f"note: the master's compiled C executor {target} is damaged; compiling it anew", file=sys.stderr)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".c_executor.", suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        why = compile_shared_library(SOURCE, Path(tmp), libraries=("-lm",))
        if why is not None:
            raise CosimError(why)
        check = subprocess.run([sys.executable, "-c", _LOAD_CHECK, tmp, *_ENTRY_POINTS],
                               capture_output=True, text=True, env={**os.environ, native.DISABLE_VARIABLE: "0"})
        if check.returncode != 0:
            said = (check.stderr.strip().splitlines() or [f"exit status {check.returncode}"])[-1]
            raise CosimError(f"the compiled C executor does not load in a Python process ({said[:200]}); "
                             f"compiler {_compiler_identity()}")
        digest = hashlib.sha256(Path(tmp).read_bytes()).hexdigest()
        os.replace(tmp, target)   # whole or not at all: processes compiling at once each rename their own
        fd, sums = tempfile.mkstemp(prefix=".c_executor.", suffix=".sha256", dir=target.parent)
        with os.fdopen(fd, "w") as handle:
            handle.write(digest + "\n")
        os.replace(sums, recorded)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


class _Fmus:
    """The Fmu records of a plan's components, and the buffers they point into (kept alive here)."""

    def __init__(self, plan):
        self.components = plan.components
        self.records = (Fmu * len(plan.components))()
        self._keep = []
        for n, (comp, wiring) in enumerate(zip(plan.components, plan.wiring)):
            sources = (ctypes.c_void_p * max(1, len(wiring)))()
            for source, j, i in wiring:
                sources[i] = ctypes.addressof(source) + j * ctypes.sizeof(ctypes.c_double)
            self.records[n] = Fmu(*comp.raw_calls(), ctypes.addressof(comp.in_vr), len(comp.in_buf),
                                  ctypes.addressof(comp.in_buf), ctypes.addressof(comp.out_vr), len(comp.out_buf),
                                  ctypes.addressof(comp.out_buf), ctypes.addressof(sources), 0)
            self._keep.append(sources)

    def count_steps(self) -> None:
        """The doSteps the executor made, onto the components' counts (fmu_steps)."""
        for comp, record in zip(self.components, self.records):
            comp.steps += record.steps
            record.steps = 0


def runs(plan) -> bool:
    """Whether the C executor can run this plan: no Python-only operation, and every FMU's calls are C
    functions (raw_calls; the remote ECU's stand-in has none)."""
    return not plan.python_only and all(callable(getattr(comp, "raw_calls", None)) for comp in plan.components)


def _ops(ops):
    from .plan import RECORD
    return (Op * max(1, len(ops)))(*(Op(op.kind, 0 if op.kind == RECORD else op.fmu, op.every) for op in ops))


def run(c_executor, plan, recorder, observers, n_steps: int, h: float, pending) -> None:
    """run_fixed's steps from the first on (after the end operations at 0): n_steps steps of h, the plan's
    rows into `recorder`; the observers (such as the CSV stream) see each block of steps.
    c_executor: available()'s."""
    from .plan import RECORD
    fmus = _Fmus(plan)
    start, end = _ops(plan.start), _ops(plan.end)
    by_buffer = {ctypes.addressof(comp.out_buf): n for n, comp in enumerate(plan.components)}
    recorded = [by_buffer[ctypes.addressof(b)] for b in recorder.buffers]
    recorded_array = (ctypes.c_size_t * len(recorded))(*recorded)
    width = recorder.width
    row_bytes = width * ctypes.sizeof(ctypes.c_double)
    per_step = sum(op.kind == RECORD for op in plan.ops)
    rows = (ctypes.c_double * max(1, BLOCK_STEPS * per_step * width))()
    n_rows, failure = ctypes.c_long(), Failure()
    try:
        for k0 in range(0, n_steps, BLOCK_STEPS):
            pending.check()
            k1 = min(n_steps, k0 + BLOCK_STEPS)
            status = c_executor(fmus.records, start, len(plan.start), end, len(plan.end), recorded_array,
                                len(recorded), k0, k1, h, plan.grid, rows, ctypes.byref(n_rows),
                                ctypes.byref(failure))
            raw = ctypes.string_at(rows, n_rows.value * row_bytes)
            recorder.add_rows(raw[i:i + row_bytes] for i in range(0, len(raw), row_bytes))
            if status:
                comp = plan.components[failure.fmu]
                what = (f"fmi2DoStep at t = {failure.time:.6g} s returned an error" if failure.call == 2
                        else f"{_CALLS[failure.call]} returned an error")
                raise comp.error(what)
            for observer in observers:
                observer.observe(k1, k1 * h)
    finally:
        fmus.count_steps()
