"""The DOPRI5 kernel: first same as last across calls, the final stage with outputs, dense output."""

import math

from evesc import integrator


def oscillator(t, y):
    return [y[1], -y[0]]


def test_reusing_the_end_derivative_changes_nothing_but_the_evaluations():
    y, t, h = [0.0, 1.0], 0.0, 0.0
    fresh, reused = [], []
    dydt = None
    for k in range(20):
        a = integrator.integrate(oscillator, t, y, t + 0.001, h, 1e-9, 1e-9, 0.01)
        b = integrator.integrate(oscillator, t, y, t + 0.001, h, 1e-9, 1e-9, 0.01, dydt)
        assert a.y == b.y and a.h == b.h          # bit for bit
        assert b.evaluations == a.evaluations - (dydt is not None)
        assert b.dydt == oscillator(t + 0.001, b.y)
        fresh.append(a.evaluations)
        reused.append(b.evaluations)
        y, h, dydt, t = b.y, b.h, b.dydt, t + 0.001
    assert sum(reused) < sum(fresh)


def test_the_final_stage_returns_the_outputs_at_the_end():
    def with_energy(t, y):
        return oscillator(t, y), 0.5 * (y[0] ** 2 + y[1] ** 2)
    result = integrator.integrate(oscillator, 0.0, [0.0, 1.0], 0.05, 0.0, 1e-9, 1e-9, 0.01, f_end=with_energy)
    assert result.output == 0.5 * (result.y[0] ** 2 + result.y[1] ** 2)
    assert result.t == 0.05
    assert result.y == integrator.advance(oscillator, 0.0, [0.0, 1.0], 0.05, 0.0, 1e-9, 1e-9, 0.01)[0]


def test_past_end_steps_over_the_end_and_interpolates_to_fourth_order():
    result = integrator.integrate(oscillator, 0.0, [0.0, 1.0], 0.3, 0.05, 1e-9, 1e-9, 0.5, past_end=True)
    dense = result.dense
    assert result.t > 0.3 and dense.t0 < 0.3 <= dense.t0 + dense.h
    assert result.t == dense.t0 + dense.h
    for t in (dense.t0, 0.3, 0.5 * (dense.t0 + result.t), result.t):
        y = integrator.interpolate(dense, t)
        assert abs(y[0] - math.sin(t)) < 1e-9 and abs(y[1] - math.cos(t)) < 1e-9
    assert integrator.interpolate(dense, dense.t0) == dense.y0
