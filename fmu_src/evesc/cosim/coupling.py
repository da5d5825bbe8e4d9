"""Co-simulation algorithms: how the system's FMUs exchange values and advance, as strategies of the master.

Every coupling has the same three calls:
- ``initialize()``: the consistent initial exchange, in Gauss-Seidel order (the plant, then each sampled
  block in the system table's order, each leaving initialisation once its inputs are set);
- ``communicate(t, h)``: the exchange at communication point t, after which every output buffer describes t
  (what the plan's row records);
- ``advance(t, h)``: the system from t to t + h.

Both run the coupling's step plan (plan.py), which each coupling builds once from its order of operations:
that order is written nowhere else (the C executor of c_executor.py runs the same plan).

The sampled blocks (here the steering robot and the ECU) step once per period (multirate: ``decimation`` steps of
the plant), sampling their inputs at its start. The plant's inputs are extrapolated to the middle of the
step they are held over (extrapolation.py); order 0 copies the latest samples straight across.
"""

from __future__ import annotations

from ..control.schedule import next_sample_time
from .component import Component, CosimError
from .extrapolation import Extrapolator
from .plan import EXTRAPOLATE, GET, RECORD, ROUTE, SAMPLE, SET, STEP, Op, Plan, PythonExecutor
from .system import CONNECTIONS, FMUS, Connection, Fmu


class _Coupling:
    """The wiring, the initial exchange and the plan both couplings share.

    The roles come from the system table, not from names: its one continuous FMU (no sample period) is the
    plant, and every other FMU is a sampled block, in the table's (Gauss-Seidel) order. What a coupling does
    in a step is its plan (plan.py), built once by ``operations``; ``communicate`` and ``advance`` run the
    plan's operations at the end and at the start point of a step.
    """

    def __init__(self, comps: dict[str, Component], extrapolation: int, every: dict[str, int], step: float,
                 fmus: tuple[Fmu, ...] = FMUS, connections: tuple[Connection, ...] = CONNECTIONS):
        continuous = [fmu.name for fmu in fmus if fmu.sample_period_key is None]
        if len(continuous) != 1:
            raise CosimError(f"a coupling needs exactly one continuous FMU, the system has {continuous}")
        self.plant = comps[continuous[0]]
        outputs = {name: comp.out_buf for name, comp in comps.items()}
        # (source output buffer, its index, the target's input index) of every input of each FMU
        self.wiring = {name: [(outputs[c.source], c.source_index, c.target_index)
                              for c in connections if c.target == name] for name in comps}
        self.plant_inputs = Extrapolator(extrapolation)
        self.hold = extrapolation == 0
        self.step = step
        # The sampled blocks in Gauss-Seidel order with their periods in steps and their wiring: looked up
        # once here, not at every communication point.
        self.sampled = tuple((comps[fmu.name], every[fmu.name], self.wiring[fmu.name])
                             for fmu in fmus if fmu.name != self.plant.name)
        components = (self.plant, *(block for block, _, _ in self.sampled))
        self.plan = Plan(components, tuple(tuple(self.wiring[comp.name]) for comp in components),
                         tuple(self.operations()), step, self.plant_inputs)
        self.steps = PythonExecutor(self.plan)   # without the rows: the master's run records them (RECORD)

    def operations(self):
        """The plan's operations, in order (FMU 0: the plant, 1 + i: sampled block i)."""
        raise NotImplementedError

    def communicate(self, t: float, h: float) -> None:
        """The exchange at communication point t: every output buffer then describes t (the plan's end
        operations, without its row)."""
        self.steps.end(t, h)

    def advance(self, t: float, h: float) -> None:
        """The system from t to t + h (the plan's start operations)."""
        self.steps.start(t, h)

    def blocks(self):
        """(plan index, decimation) of every sampled block."""
        return [(1 + n, every) for n, (_, every, _) in enumerate(self.sampled)]

    @property
    def decimation(self) -> dict[str, int]:
        """Communication steps per doStep of each sampled block."""
        return {block.name: every for block, every, _ in self.sampled}

    def initialize(self) -> None:
        self.plant.call("fmi2ExitInitializationMode", self.plant.slave.exitInitializationMode)
        self.plant.get_outputs()
        for block, _, _ in self.sampled:
            self.route(block)
            block.set_inputs()
            block.call("fmi2ExitInitializationMode", block.slave.exitInitializationMode)
            block.get_outputs()
        # Samples of the plant's inputs, time-stamped with the instant they were computed for.
        self.plant_inputs.add_sample(0.0, self.sampled_plant_inputs())

    def route(self, target: Component) -> None:
        buf = target.in_buf
        for source, j, i in self.wiring[target.name]:
            buf[i] = source[j]

    def sampled_plant_inputs(self) -> list[float]:
        return [source[j] for source, j, _ in self.wiring[self.plant.name]]


class GaussSeidel(_Coupling):
    """The plant steps with its inputs held (or extrapolated) from k H; then at (k + 1) H the driver, then the
    controller, each when its period begins there, sample the outputs just made and step over their period."""

    def operations(self):
        if self.hold:
            yield Op(ROUTE, 0)
        else:
            yield Op(SAMPLE, 0)
            yield Op(EXTRAPOLATE, 0)
        yield from (Op(SET, 0), Op(STEP, 0), Op(GET, 0))
        for n, every in self.blocks():
            yield from (Op(kind, n, every, at_end=True) for kind in (ROUTE, SET, STEP, GET))
        yield Op(RECORD, -1, at_end=True)


class Jacobi(_Coupling):
    """Every FMU steps from what the others said at the previous communication point."""

    def operations(self):
        blocks = self.blocks()
        if self.hold:
            yield Op(ROUTE, 0)   # the driver's and the controller's outputs at t, not yet stepped
        for n, every in blocks:
            yield from (Op(ROUTE, n, every), Op(SET, n, every))
        if not self.hold:
            yield Op(EXTRAPOLATE, 0)
        yield Op(SET, 0)
        yield from (Op(STEP, n, every) for n, every in blocks)
        yield Op(STEP, 0)
        yield from (Op(GET, n, every) for n, every in blocks)
        yield Op(GET, 0)
        if not self.hold:
            yield Op(SAMPLE, 0)   # sampled at t from the outputs at t
        yield Op(RECORD, -1, at_end=True)   # the blocks' outputs of the last step stand for t + h


# Plant outputs whose step-doubling difference the adaptive step controls.
ERROR_SIGNALS = ("vx", "vy", "yaw_rate", "x", "y", "psi")


class SavedStates:
    """Every FMU's state (fmi2GetFMUstate) and the extrapolation history, to roll a trial step back."""

    def __init__(self, coupling: GaussSeidel, comps: dict[str, Component]):
        self.coupling, self.comps = coupling, comps
        self.states = {name: comp.call("fmi2GetFMUstate", comp.slave.getFMUstate) for name, comp in comps.items()}
        self.history = coupling.plant_inputs.save()

    def restore(self) -> None:
        for name, comp in self.comps.items():
            comp.call("fmi2SetFMUstate", comp.slave.setFMUstate, self.states[name])
            comp.get_outputs()  # the master's copy of the outputs goes back with the FMU
        self.coupling.plant_inputs.restore(self.history)

    def release(self) -> None:
        for name, comp in self.comps.items():
            comp.slave.freeFMUstate(self.states[name])


def coupling_error(coarse: list[float], fine: list[float], step: float, tolerance: float) -> float:
    """The step-doubling difference in units of the tolerance, per unit step (per second of simulated time):
    held inputs make the local error go as H^2, and what adds up over the run is the local error over the
    step, so this controls the global error."""
    return max(abs(a - b) / (tolerance * (1.0 + abs(b)) * step) for a, b in zip(coarse, fine))


class AdaptiveStep:
    """Step doubling with rollback (as PyFMI's master does) over a Gauss-Seidel coupling: one step of H
    against two of H/2 from the same saved FMU states; the difference estimates the coupling error of the
    half steps, which are kept when it is within the tolerance. A step never crosses the next sample
    instant of a sampled block, so the ECU and the steering robot sample on their own grids."""

    def __init__(self, coupling: GaussSeidel, comps: dict[str, Component], cosim, sample_periods, recorder):
        self.coupling, self.comps, self.cfg, self.recorder = coupling, comps, cosim, recorder
        self.periods = [p for p in sample_periods if p > 0.0]
        self.watched = [coupling.plant.output_names.index(n) for n in ERROR_SIGNALS]
        self.h = min(cosim.step, cosim.max_step)
        self.rejected = 0
        self.steps_taken: list[float] = []   # the accepted steps

    def attempt(self, t: float, end: float) -> float:
        """One attempt from t: the step kept (its rows recorded), or 0.0 when it was rejected."""
        step = min(self.h, self.cfg.max_step, end - t)
        for period in self.periods:
            step = min(step, next_sample_time(t, period) - t)
        saved = SavedStates(self.coupling, self.comps)
        coarse = self.trial(t, [step], [])
        saved.restore()
        rows: list[bytes] = []
        fine = self.trial(t, [0.5 * step, 0.5 * step], rows)
        error = coupling_error(coarse, fine, step, self.cfg.tolerance)
        factor = 2.0 if error == 0.0 else min(2.0, max(0.2, 0.9 / error))
        if error > 1.0:
            saved.restore()
        saved.release()
        # A kept step clipped by a sample instant says little about the next one.
        self.h = step * factor if error > 1.0 or step >= 0.999 * self.h else self.h
        if error > 1.0:
            self.rejected += 1
            if self.h < self.cfg.min_step:
                raise CosimError(f"the adaptive step fell below min_step = {self.cfg.min_step} s at t = {t:.6g} s "
                                 f"(error {error:.3g} times the tolerance)")
            return 0.0
        self.recorder.add_rows(rows)
        self.steps_taken.append(step)
        return step

    def trial(self, t: float, steps: list[float], rows: list[bytes]) -> list[float]:
        """The steps from t, each after the exchange at its start (recorded into `rows`): the watched outputs."""
        for step in steps:
            self.coupling.communicate(t, step)
            rows.append(self.recorder.snapshot(t))
            self.coupling.advance(t, step)
            t += step
        v_out = self.coupling.plant.out_buf
        return [v_out[i] for i in self.watched]
