"""Extrapolation of the sampled inputs of the continuous plant over the step they are held for.

pythonfmu has no input derivatives, so the master extrapolates: a polynomial of order 0 (zero-order hold),
1 or 2 through the last samples, evaluated at the middle of the step.
"""

from __future__ import annotations


class Extrapolator:
    """Polynomial extrapolation of order 0, 1 or 2 of sampled values to a later time."""

    def __init__(self, order: int):
        self.order = order
        self.times: list[float] = []
        self.values: list[list[float]] = []

    def save(self) -> tuple[list[float], list[list[float]]]:
        """A copy of the sample history, for restore() when the FMU states are rolled back."""
        return list(self.times), [list(v) for v in self.values]

    def restore(self, saved: tuple[list[float], list[list[float]]]) -> None:
        """The history as save() returned it (copied again: one saved history may be restored twice)."""
        times, values = saved
        self.times, self.values = list(times), [list(v) for v in values]

    def add_sample(self, t: float, values) -> None:
        self.times.append(t)
        self.values.append(list(values))
        if len(self.times) > self.order + 1:
            del self.times[0], self.values[0]

    def at(self, t: float) -> list[float]:
        n = len(self.times)
        order = min(self.order, n - 1)
        if order == 0:
            return self.values[-1]
        if order == 1:
            (t0, t1), (v0, v1) = self.times[-2:], self.values[-2:]
            w = (t - t1) / (t1 - t0)
            return [b + w * (b - a) for a, b in zip(v0, v1)]
        (t0, t1, t2), (v0, v1, v2) = self.times, self.values
        # Lagrange weights of the quadratic through the last three samples.
        l0 = (t - t1) * (t - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (t - t0) * (t - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (t - t0) * (t - t1) / ((t2 - t0) * (t2 - t1))
        return [l0 * a + l1 * b + l2 * c for a, b, c in zip(v0, v1, v2)]
