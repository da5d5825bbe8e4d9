"""Adaptive Dormand-Prince 5(4) integration in plain Python floats.

The same method and step-size control as scipy's ``RK45`` (Hairer, Norsett and
Wanner's DOPRI5), so the vehicle FMU and the monolithic solve_ivp run solve the
same equations with the same kind of solver. The kernel is pure: it takes and
returns (y, h), plus the derivative at the end of the step (``Step.dydt``), so the
caller's whole integrator state is those values.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final, NamedTuple

# f(t, y) -> dy/dt, and f_end(t, y) -> (dy/dt, something more about that state).
Derivative = Callable[[float, list[float]], list[float]]
DerivativeAndOutput = Callable[[float, list[float]], tuple[list[float], Any]]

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


class IntegrationError(Exception):
    """The step size fell below what floating point can resolve (a diverging or stiff system)."""


class Interpolant(NamedTuple):
    """One step's dense output: y(t0 + x h) = y0 + h (x q1 + x^2 q2 + x^3 q3 + x^4 q4) for 0 <= x <= 1,
    fourth-order accurate (the step itself is fifth-order)."""

    t0: float
    h: float
    y0: list[float]
    q: tuple[list[float], list[float], list[float], list[float]]


def interpolate(dense: Interpolant, t: float) -> list[float]:
    """The state at time t inside the step `dense` was made from."""
    x = (t - dense.t0) / dense.h
    hx = dense.h * x
    q1, q2, q3, q4 = dense.q
    return [y0 + hx * (a + x * (b + x * (c + x * d))) for y0, a, b, c, d in zip(dense.y0, q1, q2, q3, q4)]


class Step(NamedTuple):
    """What ``integrate`` returns: everything the caller needs for the next call."""

    y: list[float]        # the state at t_end (past_end: at t)
    h: float              # the step size the controller proposes next
    evaluations: int      # calls of the right-hand side
    dydt: list[float]     # f(t_end, y): the next call's first stage, as long as f stays the same
    output: Any           # what f_end returned beside the derivative at (t_end, y); None without f_end
    t: float | None = None             # the time y is at: t_end, or later with past_end
    dense: Interpolant | None = None   # past_end: the last step's interpolant, which covers t_end


def integrate(f: Derivative, t: float, y: list[float], t_end: float, h: float, rtol: float, atol: float,
              max_step: float, dydt: list[float] | None = None, f_end: DerivativeAndOutput | None = None,
              past_end: bool = False) -> Step:
    """Integrate dy/dt = f(t, y) from t to t_end.

    dydt: f(t, y) if the caller has it (the previous call's ``Step.dydt`` with the same f): DOPRI5's first
    stage is the last stage of the step before ("first same as last"), so a run of calls with an unchanged
    right-hand side costs six evaluations per step, not seven.
    f_end(t, y) -> (dy/dt, output): evaluates the last stage of the final step, which is the derivative at
    (t_end, y(t_end)), and returns something more about that state (the plant's output signals), so the
    caller needs no extra evaluation at t_end.
    past_end: the steps keep the size the controller chooses instead of being shortened to end on t_end;
    the last one ends at or after t_end, and ``Step.dense`` interpolates inside it (f_end is not used).

    The stages are written out (no loops over coefficient lists); each state component is summed in the
    same order as the tableau, term by term.
    """
    n = len(y)
    evaluations = 0
    dense = None
    if dydt is None:
        k1 = f(t, y)
        evaluations += 1
    else:
        k1 = dydt
    output = None
    if h <= 0.0:
        h = min(max_step, t_end - t)
    while t < t_end:
        h = min(h, max_step)
        last = t + h >= t_end - 1e-12 * max(1.0, abs(t_end))
        step = t_end - t if last and not past_end else h
        try:
            a = step * A21
            k2 = f(t + C2 * step, [y[i] + a * k1[i] for i in range(n)])
            a, b = step * A31, step * A32
            k3 = f(t + C3 * step, [y[i] + a * k1[i] + b * k2[i] for i in range(n)])
            a, b, c = step * A41, step * A42, step * A43
            k4 = f(t + C4 * step, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] for i in range(n)])
            a, b, c, d = step * A51, step * A52, step * A53, step * A54
            k5 = f(t + C5 * step, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] + d * k4[i] for i in range(n)])
            a, b, c, d, e = step * A61, step * A62, step * A63, step * A64, step * A65
            k6 = f(t + step, [y[i] + a * k1[i] + b * k2[i] + c * k3[i] + d * k4[i] + e * k5[i] for i in range(n)])
            a, c, d, e, g = step * B1, step * B3, step * B4, step * B5, step * B6
            y_new = [y[i] + a * k1[i] + c * k3[i] + d * k4[i] + e * k5[i] + g * k6[i] for i in range(n)]
            if last and f_end is not None and not past_end:
                k7, step_output = f_end(t + step, y_new)
            else:
                k7, step_output = f(t + step, y_new), None
        except (ValueError, OverflowError, ZeroDivisionError):
            # A trial state too far off for the model's math: treat it as an infinite error.
            evaluations += 6
            h = step * MIN_FACTOR
            if h < 1e-12 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow at t = {t:.6g} s") from None
            continue
        evaluations += 6
        err_sq = 0.0
        for i in range(n):
            e = step * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i])
            m0, m1 = abs(y[i]), abs(y_new[i])
            err_sq += (e / (atol + rtol * (m0 if m0 >= m1 else m1))) ** 2
        err = math.sqrt(err_sq / n)
        if not math.isfinite(err):
            err = math.inf
        if err <= 1.0:
            if past_end and last:
                dense = Interpolant(t, step, y, (
                    k1,
                    [P1[0] * d1 + P3[0] * d3 + P4[0] * d4 + P5[0] * d5 + P6[0] * d6 + P7[0] * d7
                     for d1, d3, d4, d5, d6, d7 in zip(k1, k3, k4, k5, k6, k7)],
                    [P1[1] * d1 + P3[1] * d3 + P4[1] * d4 + P5[1] * d5 + P6[1] * d6 + P7[1] * d7
                     for d1, d3, d4, d5, d6, d7 in zip(k1, k3, k4, k5, k6, k7)],
                    [P1[2] * d1 + P3[2] * d3 + P4[2] * d4 + P5[2] * d5 + P6[2] * d6 + P7[2] * d7
                     for d1, d3, d4, d5, d6, d7 in zip(k1, k3, k4, k5, k6, k7)]))
            t = t_end if last and not past_end else t + step
            y, k1, output = y_new, k7, step_output  # first same as last
            factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
            if not (last and step < h):
                # A clipped final step says little about the next one: keep the controller's h.
                h = step * factor
        else:
            factor = max(MIN_FACTOR, SAFETY * err ** ERROR_EXPONENT) if math.isfinite(err) else MIN_FACTOR
            h = step * factor
            if h < 1e-12 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow at t = {t:.6g} s")
    return Step(y, h, evaluations, k1, output, t, dense)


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


def advance(f, t: float, y: list[float], t_end: float, h: float, rtol: float, atol: float,
            max_step: float) -> tuple[list[float], float, int]:
    """Integrate dy/dt = f(t, y) from t to t_end; returns (y(t_end), next step size, evaluations)."""
    result = integrate(f, t, y, t_end, h, rtol, atol, max_step)
    return result.y, result.h, result.evaluations
