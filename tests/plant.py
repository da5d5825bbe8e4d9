"""A bare plant run for the physics tests: vehicle.derivatives integrated by integrator.run_to.

The inputs are sampled at the start of each output step and held over it (zero-order hold, as a
co-simulation master would hold them), so the right-hand side is smooth inside every call to advance.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

from evesc.physics import integrator, vehicle
from evesc.physics.parameters import RoadParams, VehicleParams

STATE_INDEX = {name: i for i, name in enumerate(vehicle.STATE_NAMES)}
SIGNAL_INDEX = {name: i for i, name in enumerate(vehicle.SIGNAL_NAMES)}
N_INPUTS = len(vehicle.INPUT_NAMES)


# A healthy run needs about 7000-14000 right-hand-side evaluations per simulated second at 1 ms output
# steps; a run that needs many more has gone unstable or stiff, and is stopped instead of left to crawl.
EVALUATIONS_PER_SECOND_MAX = 50000


class EvaluationBudgetExceeded(RuntimeError):
    """The integrator needed far more evaluations than a healthy plant does (unstable or stiff dynamics)."""


class PlantRun(NamedTuple):
    """Samples on the output grid: times (s), states and signals (one tuple per sample)."""

    times: list[float]
    states: list[list[float]]
    signals: list[tuple[float, ...]]

    def signal(self, name: str) -> list[float]:
        i = SIGNAL_INDEX[name]
        return [s[i] for s in self.signals]

    def state(self, name: str) -> list[float]:
        i = STATE_INDEX[name]
        return [s[i] for s in self.states]


def inputs(delta: float = 0.0, motor: Sequence[float] = (0.0,) * 4,
           brake: Sequence[float] = (0.0,) * 4) -> list[float]:
    """An input vector in the order of vehicle.INPUT_NAMES."""
    return [float(delta), *map(float, motor), *map(float, brake)]


def simulate_plant(p: VehicleParams, road: RoadParams,
                   inputs_fn: Callable[[float, list[float]], Sequence[float]] | Sequence[float],
                   duration: float, speed: float, output_step: float = 0.001,
                   rtol: float = 1e-8, atol: float = 1e-8, max_step: float = 0.01,
                   state0: Sequence[float] | None = None) -> PlantRun:
    """Integrate the plant from straight running at `speed` (m/s) for `duration` (s).

    inputs_fn(t, state) -> inputs (vehicle.INPUT_NAMES order), or a constant input vector.
    Raises EvaluationBudgetExceeded if the run needs more than EVALUATIONS_PER_SECOND_MAX
    right-hand-side evaluations per simulated second.
    """
    if callable(inputs_fn):
        fn = inputs_fn
    else:
        constant = list(inputs_fn)
        fn = lambda t, y: constant  # noqa: E731
    y = list(state0) if state0 is not None else vehicle.initial_state(speed, p)
    n_steps = int(round(duration / output_step))
    t, h = 0.0, 0.0
    budget = EVALUATIONS_PER_SECOND_MAX * max(duration, 1.0)
    evaluations = 0

    def rhs(held):
        def f(_t, s):
            nonlocal evaluations
            evaluations += 1
            if evaluations > budget:
                raise EvaluationBudgetExceeded(f"more than {budget:.0f} evaluations at t = {t:.4f} s")
            return vehicle.derivatives(s, held, p, road)
        return f

    control = integrator.StepControl(rtol, atol, max_step)
    u = list(fn(t, y))
    times, states, sigs = [t], [list(y)], [vehicle.signals(y, u, p, road)]
    for k in range(1, n_steps + 1):
        t_end = k * output_step
        run = integrator.run_to(rhs(u), integrator.SolverState(y, h, None, t), t_end, control)
        y, h = run.state.y, run.state.h
        t = t_end
        if not all(math.isfinite(v) for v in y):
            raise FloatingPointError(f"non-finite state at t = {t:.4f} s: {y}")
        u = list(fn(t, y))
        times.append(t)
        states.append(list(y))
        sigs.append(vehicle.signals(y, u, p, road))
    return PlantRun(times, states, sigs)
