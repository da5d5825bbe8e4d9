"""The step plan: what a coupling does in one communication step, built once, and its Python executor.

A plan is an ordered list of operations on the coupling's FMUs, given by their index in ``Plan.components``
(the plant first, then the sampled blocks in the system table's order). Each operation happens at the
step's start point (k H) or at its end point ((k + 1) H), and only at the points where round(t / H) is a
multiple of its decimation ``every``. A run is the end operations at 0 (the initial communication point,
its row), then for every step k the start operations at k H and the end operations at (k + 1) H.

The couplings (coupling.py) build the plans: the order of Gauss-Seidel and Jacobi is written there only.
This module runs any plan in Python; c_executor.py runs in C the plans without a Python-only operation
(the extrapolation of the plant's inputs) over FMUs whose calls are plain C functions (not the remote ECU's
stand-in).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

# The operations; the first five are the C executor's too (c_executor.c, same numbers).
ROUTE = 1         # the FMU's input buffer from the output buffers that feed it (the system's connections)
SET = 2           # fmi2SetReal of the inputs (Component.set_inputs: skipped when they are the ones set last)
STEP = 3          # fmi2DoStep from the point over `every` communication steps
GET = 4           # fmi2GetReal of the outputs
RECORD = 5        # the row of the point: its time and every recorded output buffer
SAMPLE = 101      # Python only: a sample of the FMU's inputs into the extrapolator (none at t = 0: initialize's)
EXTRAPOLATE = 102  # Python only: the FMU's inputs extrapolated to the middle of the step
PYTHON_ONLY = frozenset({SAMPLE, EXTRAPOLATE})
NAMES = {ROUTE: "route", SET: "set", STEP: "step", GET: "get", RECORD: "record", SAMPLE: "sample",
         EXTRAPOLATE: "extrapolate"}


class Op(NamedTuple):
    kind: int
    fmu: int          # index into Plan.components (RECORD: -1, it records them all)
    every: int = 1    # the decimation: at the points where round(t / H) % every == 0
    at_end: bool = False   # at the step's end point (k + 1) H, else at its start point k H

    def __repr__(self) -> str:
        return f"{NAMES[self.kind]}({self.fmu}, every={self.every}, {'end' if self.at_end else 'start'})"


@dataclass(frozen=True)
class Plan:
    """The operations of one communication step, over `components` wired by `wiring` (per component, the
    (source output buffer, its index, the input index) of each of its inputs)."""

    components: tuple
    wiring: tuple
    ops: tuple[Op, ...]
    grid: float                  # H: the step the decimations count
    extrapolator: object = None  # for SAMPLE and EXTRAPOLATE (extrapolation.Extrapolator)

    @property
    def start(self) -> tuple[Op, ...]:
        return tuple(op for op in self.ops if not op.at_end)

    @property
    def end(self) -> tuple[Op, ...]:
        return tuple(op for op in self.ops if op.at_end)

    @property
    def python_only(self) -> bool:
        return any(op.kind in PYTHON_ONLY for op in self.ops)


def compile_ops(plan: Plan, ops, record: Callable[[float], None] | None = None) -> Callable[[float, float], None]:
    """The operations as one Python function of (t, h): the point's time and the communication step.

    It is generated once per plan as straight-line code calling the components' bound methods (no per-operation
    dispatch on the hot path); consecutive operations of one decimation share one test of it. RECORD calls
    `record(t)`, or is left out without one (the adaptive step records its rows itself)."""
    names: dict[str, object] = {"round": round}
    lines, due_every = [], None

    def bind(value, prefix: str) -> str:
        name = f"{prefix}{len(names)}"
        names[name] = value
        return name

    body = []
    for op in ops:
        if op.kind == RECORD and record is None:
            continue
        comp = plan.components[op.fmu] if op.fmu >= 0 else None
        code = []
        if op.kind == ROUTE:
            buf = bind(comp.in_buf, "b")
            code = [f"{buf}[{i}] = {bind(source, 's')}[{j}]" for source, j, i in plan.wiring[op.fmu]]
        elif op.kind == SET:
            code = [f"{bind(comp.set_inputs, 'set')}()"]
        elif op.kind == STEP:
            code = [f"{bind(comp.step, 'step')}(t, {'h' if op.every == 1 else f'h * {op.every}'})"]
        elif op.kind == GET:
            code = [f"{bind(comp.get_outputs, 'get')}()"]
        elif op.kind == RECORD:
            code = [f"{bind(record, 'record')}(t)"]
        elif op.kind == SAMPLE:
            values = ", ".join(f"{bind(source, 's')}[{j}]" for source, j, _ in plan.wiring[op.fmu])
            code = ["if t != 0.0:", f"    {bind(plan.extrapolator.add_sample, 'sample')}(t, [{values}])"]
        elif op.kind == EXTRAPOLATE:
            buf = bind(comp.in_buf, "b")
            code = [f"v = {bind(plan.extrapolator.at, 'at')}(t + 0.5 * h)"]
            code += [f"{buf}[{i}] = v[{n}]" for n, (_, _, i) in enumerate(plan.wiring[op.fmu])]
        else:
            raise ValueError(f"unknown plan operation {op!r}")
        if op.every == 1:
            body += code
            due_every = None
            continue
        if due_every != op.every:
            body.append(f"if n % {op.every} == 0:")
            due_every = op.every
        body += [f"    {line}" for line in code]
    if any(op.every != 1 for op in ops):
        lines.append(f"n = round(t / {plan.grid!r})")
    lines += body or ["pass"]
    source = "def run(t, h):\n" + "".join(f"    {line}\n" for line in lines)
    exec(compile(source, "<step plan>", "exec"), names)
    run = names["run"]
    run.source = source   # what it does, for a reader (and a test)
    return run


class PythonExecutor:
    """Any plan, in Python: `start(t, h)` and `end(t, h)` are its operations at the two points of a step."""

    def __init__(self, plan: Plan, record: Callable[[float], None] | None = None):
        self.plan = plan
        self.start = compile_ops(plan, plan.start, record)
        self.end = compile_ops(plan, plan.end, record)
