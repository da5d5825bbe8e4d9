"""An evesc slave's doStep while it steps, compiled with the physics (evesc.native).

EvescSlave (fmi/slave.py) owns the FMI life cycle, and hands each communication step to its ``Stepping``:
the checks of the step's time and size, the inputs' check, the model's step hook, the outputs' check and
their write into the slave's Real buffer. A refused step leaves the model state, the time and the outputs
as they were, and tells the slave why (``report``), which logs it; doStep then returns fmi2Discard.

This is the per-step Python a co-simulation runs once per FMU and step, which is why it is compiled: the
FMU's loader (fmi/loader) calls ``Stepping.do_step`` itself at fmi2DoStep, with no Python frame between
the host and the model. Standard library only, as the physics: no pythonfmu here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final

# step(config, model_state, time, step_size, inputs) -> (model_state, outputs | None): None holds the outputs.
StepHook = Callable[[Any, Any, float, float, list[float]], tuple[Any, Any]]
# report(current_time, step_size, exception): why a step was refused.
FailureReport = Callable[[float, float, BaseException], None]

# The longest communication step a doStep accepts (s): the longest scenario duration. A step beyond it is
# refused rather than integrated (doStep(0, 1e308) would otherwise run for ever).
MAX_STEP_SIZE: Final = 3600.0

# math.isfinite bound once: mypyc would look it up in the math module at every call (physics/tyre.py).
_isfinite: Final = math.isfinite


class SlaveError(Exception):
    """A failure the slave reports to the master with a message (bad input, solver failure, bad file)."""


def first_non_finite(values: Sequence[float], names: Sequence[str]) -> str | None:
    """Name of the first value that is NaN or infinite, else None."""
    # Fast path (every step, every FMU): a NaN or an infinity makes the sum NaN or infinite. A finite sum
    # clears them all; an overflowing one is rare and falls through to the search, which then finds nothing.
    total = 0.0
    for value in values:
        total += value
    if _isfinite(total):
        return None
    for i in range(len(values)):
        if not _isfinite(values[i]):
            return f"{names[i]} = {values[i]!r}"
    return None


class Stepping:
    """The stepping part of one slave instance: its records (``config``), its model state and its time,
    over the slave's Real buffer, whose inputs are real[in_lo:in_hi] and outputs real[out_lo:out_hi]."""

    def __init__(self, real: list[float], in_lo: int, in_hi: int, out_lo: int, out_hi: int,
                 input_names: list[str], output_names: list[str], hook: StepHook, report: FailureReport) -> None:
        self.real = real   # the slave's own list: the loader reads and writes it too
        self.in_lo, self.in_hi, self.out_lo, self.out_hi = in_lo, in_hi, out_lo, out_hi
        self.input_names, self.output_names = input_names, output_names
        self.hook, self.report = hook, report
        self.config: Any = None
        self.model: Any = None
        self.time = 0.0   # s

    def do_step(self, current_time: float, step_size: float) -> bool:
        """One communication step; False (fmi2Discard), after ``report`` said why, leaves everything as it was.
        Nothing escapes it: KeyboardInterrupt and SystemExit too become a refused step."""
        try:
            self._step(current_time, step_size)
        except BaseException as exc:
            try:
                self.report(current_time, step_size, exc)
            except BaseException:
                pass
            return False
        return True

    def _step(self, current_time: float, step_size: float) -> None:
        if not (step_size > 0.0 and _isfinite(step_size)):
            raise SlaveError(f"communication step size {step_size!r} s must be positive and finite")
        if step_size > MAX_STEP_SIZE:
            raise SlaveError(f"communication step size {step_size!r} s is beyond the maximum {MAX_STEP_SIZE:g} s")
        if abs(current_time - self.time) > 1e-9 * max(1.0, abs(self.time)):
            raise SlaveError(f"out of time order: this instance is at t = {self.time!r} s")
        inputs = self.real[self.in_lo:self.in_hi]
        bad = first_non_finite(inputs, self.input_names)
        if bad is not None:
            raise SlaveError(f"input {bad} is not finite")
        model, outputs = self.hook(self.config, self.model, current_time, step_size, inputs)
        if outputs is not None:
            self.write_outputs(outputs, current_time + step_size)
        self.model = model
        self.time = current_time + step_size

    def write_outputs(self, outputs: Sequence[float], time: float) -> None:
        """The outputs into the Real buffer, refused (nothing written) unless there are as many as declared
        and all are finite."""
        if len(outputs) != self.out_hi - self.out_lo:
            raise SlaveError(f"the physics returned {len(outputs)} outputs, expected {self.out_hi - self.out_lo}")
        bad = first_non_finite(outputs, self.output_names)
        if bad is not None:
            raise SlaveError(f"output {bad} at t = {time!r} s is not finite")
        self.real[self.out_lo:self.out_hi] = outputs
