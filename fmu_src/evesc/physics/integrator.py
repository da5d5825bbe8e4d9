"""Adaptive Dormand-Prince 5(4) integration in plain Python floats.

The same method and step-size control as scipy's ``RK45`` (Hairer, Norsett and
Wanner's DOPRI5), so the vehicle FMU and the monolithic solve_ivp run solve the
same equations with the same kind of solver. In three layers, as in scipy's
``_ivp/rk.py``:

- ``dopri5_step``: the kernel, one step of a given size (no step control);
- ``error_norm``, ``step_factor``, ``dense_output``: what the stages give the controller and the interpolant;
- ``run_to``, ``run_past`` and ``integrate``: the stepper, which owns the step-size control, first same as
  last and dense output. Its whole state between calls is a ``SolverState`` value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final, NamedTuple

# f(t, y) -> dy/dt, and f_end(t, y) -> (dy/dt, something more about that state).
Derivative = Callable[[float, list[float]], list[float]]
DerivativeAndOutput = Callable[[float, list[float]], tuple[list[float], Any]]

# math.isfinite bound once: mypyc would look it up in the math module at every call (physics/tyre.py).
_isfinite: Final = math.isfinite

# Butcher tableau of DOPRI5. Final: constants the compiled build (evesc.native) folds into its code.
C2: Final = 1 / 5
C3: Final = 3 / 10
C4: Final = 4 / 5
C5: Final = 8 / 9
A21: Final = 1 / 5
A31: Final = 3 / 40
A32: Final = 9 / 40
A41: Final = 44 / 45
A42: Final = -56 / 15
A43: Final = 32 / 9
A51: Final = 19372 / 6561
A52: Final = -25360 / 2187
A53: Final = 64448 / 6561
A54: Final = -212 / 729
A61: Final = 9017 / 3168
A62: Final = -355 / 33
A63: Final = 46732 / 5247
A64: Final = 49 / 176
A65: Final = -5103 / 18656
B1: Final = 35 / 384
B3: Final = 500 / 1113
B4: Final = 125 / 192
B5: Final = -2187 / 6784
B6: Final = 11 / 84
# Error weights: 5th minus embedded 4th order solution.
E1: Final = 71 / 57600
E3: Final = -71 / 16695
E4: Final = 71 / 1920
E5: Final = -17253 / 339200
E6: Final = 22 / 525
E7: Final = -1 / 40

# Dense output: Shampine's quartic interpolant of a DOPRI5 step (the one scipy's RK45 uses), as weights of the
# stages k1, k3..k7 for the powers x^2, x^3, x^4 of x = (t - t0) / h; the weight of x is k1 alone.
P1: Final = (-8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432)
P3: Final = (131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799)
P4: Final = (-1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072)
P5: Final = (127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632)
P6: Final = (-282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844)
P7: Final = (40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423)

SAFETY: Final = 0.9        # Multiply the optimal step by this to stay on the accepted side.
MIN_FACTOR: Final = 0.2    # Minimum allowed decrease in a step size.
MAX_FACTOR: Final = 10.0   # Maximum allowed increase in a step size.
ERROR_EXPONENT: Final = -1 / 5
# A step that ends this close to the end time (relative to it, at least 1) ends on it.
END_TOLERANCE: Final = 1e-12
# A step size below this (relative to the time, at least 1) is beyond what floating point resolves.
MIN_STEP_RELATIVE: Final = 1e-12


class IntegrationError(Exception):
    """The step size fell below what floating point can resolve (a diverging or stiff system); ``t`` and
    ``y`` are where the failing run of steps started."""

    def __init__(self, message: str, t: float, y: list[float]) -> None:
        super().__init__(message)
        self.t = t
        self.y = y


# The records of the hot path are plain classes, not NamedTuples: mypyc compiles them to native classes,
# which are built without a call into Python (a NamedTuple's __new__ is Python code, and a communication
# step builds several).

class StepControl:
    """The step-size controller's tolerances and its largest step."""

    def __init__(self, rtol: float, atol: float, max_step: float) -> None:
        self.rtol = rtol
        self.atol = atol
        self.max_step = max_step   # s


class Stages:
    """One Dormand-Prince step from (t, y) over h, as ``dopri5_step`` returns it."""

    def __init__(self, y_new: list[float], f_new: list[float],
                 k: tuple[list[float], list[float], list[float], list[float], list[float], list[float]],
                 output: Any) -> None:
        self.y_new = y_new
        self.f_new = f_new    # f(t + h, y_new): the seventh stage, and the next step's first (first same as last)
        self.k = k            # stages k1..k6
        self.output = output  # what f_end returned beside f_new; None without f_end


class Interpolant(NamedTuple):
    """One step's dense output: y(t0 + x h) = y0 + h (x q1 + x^2 q2 + x^3 q3 + x^4 q4) for 0 <= x <= 1,
    fourth-order accurate (the step itself is fifth-order)."""

    t0: float
    h: float
    y0: list[float]
    q: tuple[list[float], list[float], list[float], list[float]]


class SolverState:
    """Where an integration stands: the state y at time t, the step size the controller proposes next (0: not
    chosen yet), f(t, y) if known (the next step's first stage while f stays the same: first same as last),
    and after a run past a requested time the interpolant of the step that ended at t (dense output)."""

    def __init__(self, y: list[float], h: float, dydt: list[float] | None = None, t: float = 0.0,
                 dense: Interpolant | None = None) -> None:
        self.y = y
        self.h = h
        self.dydt = dydt
        self.t = t
        self.dense = dense

    def as_tuple(self) -> tuple[list[float], float, list[float] | None, float, Interpolant | None]:
        """The fields in order (an FMU state serialises them; ``SolverState(*fields)`` rebuilds it)."""
        return (self.y, self.h, self.dydt, self.t, self.dense)


class Run:
    """What a run of steps returns."""

    def __init__(self, state: SolverState, y_end: list[float], output: Any, evaluations: int) -> None:
        self.state = state              # where the integration stands after it: at t_end, or later after run_past
        self.y_end = y_end              # the state at t_end
        self.output = output            # what f_end returned beside the derivative at (t_end, y_end); None without it
        self.evaluations = evaluations  # calls of the right-hand side


# --------------------------------------------------------------------------- the kernel

def dopri5_step(f: Derivative, t: float, y: list[float], k1: list[float], h: float,
                f_end: DerivativeAndOutput | None = None) -> Stages:
    """One DOPRI5 step of size h from (t, y), k1 = f(t, y); no step control (scipy's ``rk_step``).

    f_end(t, y) -> (dy/dt, output), if given, evaluates the seventh stage at (t + h, y_new) in place of f and
    returns something more about that state (the plant's output signals): no extra evaluation for them.
    The stages are written out (no loops over coefficient lists); each state component is summed in the
    same order as the tableau, term by term.
    """
    n = len(y)
    a = h * A21
    k2 = f(t + C2 * h, [y[i] + a * k1[i] for i in range(n)])
    a, b = h * A31, h * A32
    k3 = f(t + C3 * h, [y[i] + a * k1[i] + b * k2[i] for i in range(n)])
    a, b, c = h * A41, h * A42, h * A43
    k4 = f(t + C4 * h, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] for i in range(n)])
    a, b, c, d = h * A51, h * A52, h * A53, h * A54
    k5 = f(t + C5 * h, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] + d * k4[i] for i in range(n)])
    a, b, c, d, e = h * A61, h * A62, h * A63, h * A64, h * A65
    k6 = f(t + h, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] + d * k4[i] + e * k5[i] for i in range(n)])
    a, c, d, e, g = h * B1, h * B3, h * B4, h * B5, h * B6
    y_new = [y[i] + a * k1[i] + c * k3[i] + d * k4[i] + e * k5[i] + g * k6[i] for i in range(n)]
    if f_end is not None:
        k7, output = f_end(t + h, y_new)
    else:
        k7, output = f(t + h, y_new), None
    return Stages(y_new, k7, (k1, k2, k3, k4, k5, k6), output)


def error_norm(stages: Stages, h: float, y: list[float], rtol: float, atol: float) -> float:
    """RMS of the step's error estimate (5th minus embedded 4th order) over atol + rtol max(|y|, |y_new|);
    infinite where it is not finite. At most 1: the step is accepted."""
    k1, _, k3, k4, k5, k6 = stages.k
    k7, y_new = stages.f_new, stages.y_new
    n = len(y)
    err_sq = 0.0
    for i in range(n):
        e = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i])
        m0, m1 = abs(y[i]), abs(y_new[i])
        # math.pow, not **: mypyc compiles ** on floats as a generic boxed power; both call the C pow.
        err_sq += math.pow(e / (atol + rtol * (m0 if m0 >= m1 else m1)), 2.0)
    err = math.sqrt(err_sq / n)
    return err if _isfinite(err) else math.inf


def step_factor(err: float) -> float:
    """What the next step size is, relative to a step of error norm `err`: within [MIN_FACTOR, MAX_FACTOR]."""
    if err == 0.0:
        return MAX_FACTOR
    if not _isfinite(err):
        return MIN_FACTOR
    return min(MAX_FACTOR, max(MIN_FACTOR, SAFETY * math.pow(err, ERROR_EXPONENT)))   # pow: see error_norm


def dense_output(t: float, h: float, y: list[float], stages: Stages) -> Interpolant:
    """The interpolant of the step of size h from (t, y) that `stages` made."""
    k1, _, k3, k4, k5, k6 = stages.k
    k7 = stages.f_new
    n = len(y)
    # Indexed, not zip: the compiled build iterates a zip of lists generically, boxing every element.
    return Interpolant(t, h, y, (
        k1,
        [P1[0] * k1[i] + P3[0] * k3[i] + P4[0] * k4[i] + P5[0] * k5[i] + P6[0] * k6[i] + P7[0] * k7[i]
         for i in range(n)],
        [P1[1] * k1[i] + P3[1] * k3[i] + P4[1] * k4[i] + P5[1] * k5[i] + P6[1] * k6[i] + P7[1] * k7[i]
         for i in range(n)],
        [P1[2] * k1[i] + P3[2] * k3[i] + P4[2] * k4[i] + P5[2] * k5[i] + P6[2] * k6[i] + P7[2] * k7[i]
         for i in range(n)]))


def interpolate(dense: Interpolant, t: float) -> list[float]:
    """The state at time t inside the step `dense` was made from."""
    x = (t - dense.t0) / dense.h
    hx = dense.h * x
    q1, q2, q3, q4 = dense.q
    y0 = dense.y0
    return [y0[i] + hx * (q1[i] + x * (q2[i] + x * (q3[i] + x * q4[i]))) for i in range(len(y0))]


# --------------------------------------------------------------------------- the stepper

def _state_at(state: SolverState, t: float) -> list[float]:
    """y(t): state.y at state.t, else interpolated inside the step state.dense holds."""
    dense = state.dense
    return state.y if t == state.t or dense is None else interpolate(dense, t)


def _trial(f: Derivative, t: float, y: list[float], k1: list[float], h: float, control: StepControl,
           f_end: DerivativeAndOutput | None) -> tuple[Stages | None, float]:
    """A step of size h and its error norm; (None, inf) where a trial state is too far off for the model's
    math (the step is rejected as if its error were infinite)."""
    try:
        stages = dopri5_step(f, t, y, k1, h, f_end)
    except (ValueError, OverflowError, ZeroDivisionError):
        return None, math.inf
    return stages, error_norm(stages, h, y, control.rtol, control.atol)


def _retry_size(h: float, err: float, t: float, start: SolverState) -> float:
    """The size to retry a rejected step of size h at t with; IntegrationError once it underflows."""
    h = h * step_factor(err)
    if h < MIN_STEP_RELATIVE * max(1.0, abs(t)):
        raise IntegrationError(f"step size underflow at t = {t:.6g} s", start.t, start.y)
    return h


def _ends(t: float, h: float, t_end: float) -> bool:
    """Whether a step of size h from t reaches t_end (to END_TOLERANCE)."""
    return t + h >= t_end - END_TOLERANCE * max(1.0, abs(t_end))


def _first_stage(f: Derivative, start: SolverState) -> tuple[list[float], int]:
    """f at the start and the evaluations that took: none where the state already has it."""
    if start.dydt is None:
        return f(start.t, start.y), 1
    return start.dydt, 0


def _first_size(start: SolverState, t_end: float, max_step: float) -> float:
    """The step size to begin with: the controller's, or at the very start the whole way (at most max_step)."""
    return min(max_step, t_end - start.t) if start.h <= 0.0 else start.h


def run_to(f: Derivative, start: SolverState, t_end: float, control: StepControl,
           f_end: DerivativeAndOutput | None = None) -> Run:
    """Steps from `start` to exactly t_end, the last one shortened to end there. f_end(t, y) -> (dy/dt, output)
    evaluates the last stage of the final step, which is the derivative at (t_end, y(t_end)), and returns
    something more about that state (``Run.output``), so the caller needs no extra evaluation at t_end."""
    t, y, max_step = start.t, start.y, control.max_step
    k1, evaluations = _first_stage(f, start)
    h = _first_size(start, t_end, max_step)
    output = None
    while t < t_end:
        h = min(h, max_step)
        last = _ends(t, h, t_end)
        step = t_end - t if last else h
        stages, err = _trial(f, t, y, k1, step, control, f_end if last else None)
        evaluations += 6
        if stages is not None and err <= 1.0:
            t = t_end if last else t + step
            y, k1, output = stages.y_new, stages.f_new, stages.output   # first same as last
            if not (last and step < h):
                # A clipped final step says little about the next one: keep the controller's h.
                h = step * step_factor(err)
        else:
            h = _retry_size(step, err, t, start)
    return Run(SolverState(y, h, k1, t), y, output, evaluations)


def run_past(f: Derivative, start: SolverState, t_end: float, control: StepControl) -> Run:
    """Steps from `start` with the sizes the controller chooses, not shortened to end on t_end: the last one
    ends at or after t_end, and ``Run.state.dense`` interpolates inside it (``Run.y_end`` is y(t_end))."""
    t, y, max_step = start.t, start.y, control.max_step
    k1, evaluations = _first_stage(f, start)
    h = _first_size(start, t_end, max_step)
    dense = start.dense
    while t < t_end:
        h = min(h, max_step)
        last = _ends(t, h, t_end)
        stages, err = _trial(f, t, y, k1, h, control, None)
        evaluations += 6
        if stages is not None and err <= 1.0:
            if last:
                dense = dense_output(t, h, y, stages)
            t = t + h
            y, k1 = stages.y_new, stages.f_new   # first same as last
            h = h * step_factor(err)
        else:
            h = _retry_size(h, err, t, start)
    state = SolverState(y, h, k1, t, dense)
    return Run(state, _state_at(state, t_end), None, evaluations)


def integrate(f: Derivative, state: SolverState, t: float, t_end: float, control: StepControl,
              dense_output: bool = False, same_f: bool = True, f_end: DerivativeAndOutput | None = None) -> Run:
    """Integrate dy/dt = f(t, y) over one communication step, from t (state.t, or before it inside state.dense
    after a run past t) to t_end.

    same_f: f is the right-hand side state.dydt was evaluated with (a caller holding inputs over a step knows):
    DOPRI5's first stage is then the last stage of the step before ("first same as last"), so a run of
    calls with an unchanged right-hand side costs six evaluations per step, not seven.
    dense_output: while f stays the same, the steps go on from where the solver is, with their own sizes, and
    y(t_end) is interpolated inside the step that covers it; otherwise (and at the first call, or once f
    changed) the run starts at t and ends exactly on t_end, where f_end gives the outputs (``run_to``).
    """
    if dense_output and same_f and (state.dense is not None or state.dydt is not None):
        if t_end > state.t:
            return run_past(f, state, t_end, control)
        return Run(state, _state_at(state, t_end), None, 0)
    if state.t == t or state.dense is None:
        start = SolverState(state.y, state.h, state.dydt if same_f else None, t)
    else:   # after a run past t: from the state interpolated at t
        start = SolverState(_state_at(state, t), state.h, None, t)
    return run_to(f, start, t_end, control, f_end)


def limiting_state(names: Sequence[str], y: Sequence[float], dydt: Sequence[float] | None, rtol: float,
                   atol: float) -> str:
    """For a failure message, what drove the step size down: the first non-finite state, else the first
    non-finite rate, else the state changing fastest relative to its error tolerance atol + rtol |y|."""
    for name, value in zip(names, y):
        if not math.isfinite(value):
            return f"{name} = {value!r}"
    if dydt is None:
        return "(no rates known)"
    for name, rate in zip(names, dydt):
        if not math.isfinite(rate):
            return f"d({name})/dt = {rate!r}"
    ratios = [abs(d) / (atol + rtol * abs(v)) for v, d in zip(y, dydt)]
    i = max(range(len(ratios)), key=ratios.__getitem__)
    return f"{names[i]} = {y[i]!r}, d/dt = {dydt[i]!r}"
