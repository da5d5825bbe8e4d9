"""When a sampled block (ECU, steering robot) takes a new sample.

One rule for the monolithic run and the FMUs: a block samples at the first
instant of each new period of its absolute grid k * period. With a
communication step that divides the period, that is exactly the grid.
"""

from __future__ import annotations

import math
from typing import Final

# Tolerance on t / period so that k * H == j * Ts in floating point still counts as the grid point
# (relative: the master's decimation uses it to tell whether H divides a period).
GRID_TOLERANCE: Final = 1e-9


def sample_due(time: float, last_sample_time: float, period: float) -> bool:
    """True if a block with this period, last sampled at last_sample_time (nan: never), samples at time."""
    if math.isnan(last_sample_time) or period <= 0.0:
        return True
    return math.floor(time / period + GRID_TOLERANCE) > math.floor(last_sample_time / period + GRID_TOLERANCE)


def next_sample_time(time: float, period: float) -> float:
    """The first grid instant k * period after time (time itself on the grid, within the tolerance, excluded)."""
    return (math.floor(time / period + GRID_TOLERANCE) + 1) * period
