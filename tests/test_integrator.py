"""The DOPRI5 kernel and stepper: first same as last across calls, the final stage with outputs, dense output."""

import math

import pytest

from evesc.physics import integrator
from evesc.physics.integrator import SolverState, StepControl

pytestmark = pytest.mark.pure_python

TIGHT = StepControl(rtol=1e-9, atol=1e-9, max_step=0.01)


def oscillator(t, y):
    return [y[1], -y[0]]


def test_reusing_the_end_derivative_changes_nothing_but_the_evaluations():
    y, t, h = [0.0, 1.0], 0.0, 0.0
    fresh, reused = [], []
    dydt = None
    for k in range(20):
        a = integrator.run_to(oscillator, SolverState(y, h, None, t), t + 0.001, TIGHT)
        b = integrator.run_to(oscillator, SolverState(y, h, dydt, t), t + 0.001, TIGHT)
        assert a.state.as_tuple() == b.state.as_tuple()          # bit for bit
        assert b.evaluations == a.evaluations - (dydt is not None)
        assert b.state.dydt == oscillator(t + 0.001, b.state.y)
        fresh.append(a.evaluations)
        reused.append(b.evaluations)
        y, h, dydt, t = b.state.y, b.state.h, b.state.dydt, t + 0.001
    assert sum(reused) < sum(fresh)


def test_the_final_stage_returns_the_outputs_at_the_end():
    def with_energy(t, y):
        return oscillator(t, y), 0.5 * (y[0] ** 2 + y[1] ** 2)
    start = SolverState([0.0, 1.0], 0.0)
    run = integrator.run_to(oscillator, start, 0.05, TIGHT, f_end=with_energy)
    assert run.output == 0.5 * (run.y_end[0] ** 2 + run.y_end[1] ** 2)
    assert run.state.t == 0.05 and run.y_end is run.state.y
    assert run.y_end == integrator.run_to(oscillator, start, 0.05, TIGHT).y_end


def test_run_past_steps_over_the_end_and_interpolates_to_fourth_order():
    run = integrator.run_past(oscillator, SolverState([0.0, 1.0], 0.05), 0.3, StepControl(TIGHT.rtol, TIGHT.atol, 0.5))
    state, dense = run.state, run.state.dense
    assert state.t > 0.3 and dense.t0 < 0.3 <= dense.t0 + dense.h
    assert state.t == dense.t0 + dense.h
    assert run.y_end == integrator.interpolate(dense, 0.3)
    for t in (dense.t0, 0.3, 0.5 * (dense.t0 + state.t), state.t):
        y = integrator.interpolate(dense, t)
        assert abs(y[0] - math.sin(t)) < 1e-9 and abs(y[1] - math.cos(t)) < 1e-9
    assert integrator.interpolate(dense, dense.t0) == dense.y0


def test_integrate_with_dense_output_goes_on_while_f_stays_and_restarts_when_it_changes():
    control = StepControl(TIGHT.rtol, TIGHT.atol, 0.5)
    first = integrator.integrate(oscillator, SolverState([0.0, 1.0], 0.0), 0.0, 0.01, control, dense_output=True)
    assert first.state.t == 0.01 and first.state.dense is None      # the first call ends on its end time
    on = integrator.integrate(oscillator, first.state, 0.01, 0.02, control, dense_output=True)
    assert on.state.t > 0.02 and on.y_end == integrator.interpolate(on.state.dense, 0.02)
    inside = integrator.integrate(oscillator, on.state, 0.02, 0.03, control, dense_output=True)
    if on.state.t >= 0.03:                                          # inside the step already made: no evaluation
        assert inside.evaluations == 0 and inside.state is on.state
    restarted = integrator.integrate(oscillator, on.state, 0.02, 0.03, control, dense_output=True, same_f=False)
    assert restarted.state.t == 0.03 and restarted.state.dense is None
    assert restarted.evaluations % 6 == 1                            # the first stage evaluated afresh
    assert abs(restarted.y_end[0] - math.sin(0.03)) < 1e-9


def test_the_step_factor_stays_within_its_bounds():
    assert integrator.step_factor(0.0) == integrator.MAX_FACTOR
    assert integrator.step_factor(math.inf) == integrator.MIN_FACTOR
    assert integrator.step_factor(1e-30) == integrator.MAX_FACTOR
    assert integrator.step_factor(1e30) == integrator.MIN_FACTOR
    assert integrator.step_factor(1.0) == integrator.SAFETY


def test_an_underflowing_step_names_where_the_run_started():
    def blows_up(t, y):
        return [1.0 / (0.01 - t) ** 3]
    try:
        integrator.run_to(blows_up, SolverState([0.0], 0.0, None, 0.0), 0.02, TIGHT)
    except integrator.IntegrationError as exc:
        assert "step size underflow" in str(exc) and exc.t == 0.0 and exc.y == [0.0]
    else:
        raise AssertionError("no IntegrationError")
