"""Adaptive Dormand-Prince 5(4) integration in plain Python floats.

The same method and step-size control as scipy's ``RK45`` (Hairer, Norsett and
Wanner's DOPRI5), so the vehicle FMU and the monolithic solve_ivp run solve the
same equations with the same kind of solver. The kernel is pure: it takes and
returns (y, h) so the caller's whole integrator state is two values.
"""

from __future__ import annotations

import math

# Butcher tableau of DOPRI5.
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# Error weights: 5th minus embedded 4th order solution.
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40

SAFETY = 0.9        # Multiply the optimal step by this to stay on the accepted side.
MIN_FACTOR = 0.2    # Minimum allowed decrease in a step size.
MAX_FACTOR = 10.0   # Maximum allowed increase in a step size.
ERROR_EXPONENT = -1 / 5


class IntegrationError(RuntimeError):
    """The step size fell below what floating point can resolve (a diverging or stiff system)."""


def _axpy(y, h, coeffs, ks):
    n = len(y)
    out = list(y)
    for c, k in zip(coeffs, ks):
        if c:
            hc = h * c
            for j in range(n):
                out[j] += hc * k[j]
    return out


def advance(f, t: float, y: list[float], t_end: float, h: float, rtol: float, atol: float,
            max_step: float) -> tuple[list[float], float, int]:
    """Integrate dy/dt = f(t, y) from t to t_end; returns (y(t_end), next step size, evaluations)."""
    n = len(y)
    evaluations = 0
    k1 = f(t, y)
    evaluations += 1
    if h <= 0.0:
        h = min(max_step, t_end - t)
    while t < t_end:
        h = min(h, max_step)
        last = t + h >= t_end - 1e-12 * max(1.0, abs(t_end))
        step = t_end - t if last else h
        try:
            k2 = f(t + C2 * step, _axpy(y, step, (A21,), (k1,)))
            k3 = f(t + C3 * step, _axpy(y, step, (A31, A32), (k1, k2)))
            k4 = f(t + C4 * step, _axpy(y, step, (A41, A42, A43), (k1, k2, k3)))
            k5 = f(t + C5 * step, _axpy(y, step, (A51, A52, A53, A54), (k1, k2, k3, k4)))
            k6 = f(t + step, _axpy(y, step, (A61, A62, A63, A64, A65), (k1, k2, k3, k4, k5)))
            y_new = _axpy(y, step, (B1, 0.0, B3, B4, B5, B6), (k1, k2, k3, k4, k5, k6))
            k7 = f(t + step, y_new)
        except (ValueError, OverflowError, ZeroDivisionError):
            # A trial state too far off for the model's math: treat it as an infinite error.
            evaluations += 6
            h = step * MIN_FACTOR
            if h < 1e-12 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow at t = {t:.6g} s") from None
            continue
        evaluations += 6
        err_sq = 0.0
        for j in range(n):
            e = step * (E1 * k1[j] + E3 * k3[j] + E4 * k4[j] + E5 * k5[j] + E6 * k6[j] + E7 * k7[j])
            scale = atol + rtol * max(abs(y[j]), abs(y_new[j]))
            err_sq += (e / scale) ** 2
        err = math.sqrt(err_sq / n)
        if not math.isfinite(err):
            err = math.inf
        if err <= 1.0:
            t = t_end if last else t + step
            y, k1 = y_new, k7  # first same as last
            factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
            if not (last and step < h):
                # A clipped final step says little about the next one: keep the controller's h.
                h = step * factor
        else:
            factor = max(MIN_FACTOR, SAFETY * err ** ERROR_EXPONENT) if math.isfinite(err) else MIN_FACTOR
            h = step * factor
            if h < 1e-12 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow at t = {t:.6g} s")
    return y, h, evaluations
