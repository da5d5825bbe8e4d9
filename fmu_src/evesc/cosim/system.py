"""The system table: the three FMUs, their exchanged variables, the connections between them and how often
each one steps.

One table for everything that wires the blocks together: evesc's master, the SSP export, the remote ECU
and the monolithic reference all read it, so the wiring is written once. Every input is fed by the output
of the same name (there is exactly one); the FMUs are listed in Gauss-Seidel order after the plant's
outputs, which is also the order of the recorded columns (signals.COLUMNS).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..control import driver, esc
from ..control.schedule import GRID_TOLERANCE
from ..physics import vehicle


@dataclass(frozen=True)
class Fmu:
    """One FMU of the system: its model name, exchanged inputs and outputs, and the scenario's sample
    period of the block it holds (0: it runs at every communication step)."""

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    sample_period_key: str | None   # "esc" / "driver": that section's sample_time; None: continuous

    def sample_period(self, scn: Any) -> float:
        return 0.0 if self.sample_period_key is None else getattr(scn, self.sample_period_key).sample_time


FMUS: tuple[Fmu, ...] = (
    Fmu("EvVehicle", vehicle.INPUT_NAMES, vehicle.SIGNAL_NAMES, None),
    Fmu("Driver", driver.INPUT_NAMES, driver.OUTPUT_NAMES, "driver"),
    Fmu("EscController", esc.INPUT_NAMES, esc.OUTPUT_NAMES, "esc"),
)
FMU_NAMES: tuple[str, ...] = tuple(f.name for f in FMUS)
BY_NAME: dict[str, Fmu] = {f.name: f for f in FMUS}
PLANT = "EvVehicle"   # the continuous block; the others are sampled
CONTROLLER = "EscController"   # the block that `--ecu` runs in another process (the remote ECU)


class WiringError(ValueError):
    """An input without a producer, or an output produced twice."""


@dataclass(frozen=True)
class Connection:
    """Output `name` of FMU `source` feeds the input of the same name of FMU `target`."""

    source: str
    target: str
    name: str
    source_index: int   # position in the source's outputs
    target_index: int   # position in the target's inputs


def connect(fmus: tuple[Fmu, ...] = FMUS) -> tuple[Connection, ...]:
    """Connect every input to the unique output of the same name."""
    producers: dict[str, tuple[str, int]] = {}
    for fmu in fmus:
        for j, name in enumerate(fmu.outputs):
            if name in producers:
                raise WiringError(f"output {name!r} is produced by both {producers[name][0]} and {fmu.name}")
            producers[name] = (fmu.name, j)
    connections = []
    for fmu in fmus:
        for i, name in enumerate(fmu.inputs):
            if name not in producers:
                raise WiringError(f"input {fmu.name}.{name} has no producer")
            source, j = producers[name]
            connections.append(Connection(source, fmu.name, name, j, i))
    return tuple(connections)


CONNECTIONS: tuple[Connection, ...] = connect()


@dataclass(frozen=True)
class System:
    """The FMUs a master co-simulates and their connections: by default this table's three. `paths`: where
    the FMUs that `evesc build` does not make are (name: path; not checked against the physics)."""

    fmus: tuple[Fmu, ...] = FMUS
    connections: tuple[Connection, ...] = CONNECTIONS
    paths: dict[str, Path] = field(default_factory=dict)

    @property
    def columns(self) -> tuple[str, ...]:
        """The recorded columns: the time, then every FMU's outputs in the table's order."""
        return ("time", *(name for fmu in self.fmus for name in fmu.outputs))


def feeding(target: str) -> tuple[Connection, ...]:
    """The connections into `target`, in the order of its inputs."""
    return tuple(c for c in CONNECTIONS if c.target == target)


def parameter_values(scn: Any) -> dict[str, dict[str, object]]:
    """Every FMU parameter the scenario sets, by FMU and variable name."""
    plant = scn.vehicle.as_flat()
    return {
        "EvVehicle": {**plant, **scn.road.as_dict(), **scn.solver.as_dict(), "initial_speed": scn.driver.speed},
        "EscController": {**plant, **scn.esc.as_dict()},
        "Driver": scn.driver.as_dict(),
    }


def decimation(period: float, step: float) -> int:
    """Communication steps per period of a sampled block, when that is a whole number; else 1.

    A block that samples only at the instants k * period and holds its outputs in between (the ECU, the
    steering robot) then needs a doStep only at those instants, over its whole period: multirate stepping,
    with the same results as stepping it at every point (where it would only hold).
    """
    if period <= 0.0:
        return 1
    every = round(period / step)
    return every if every >= 1 and abs(every * step - period) <= GRID_TOLERANCE * period else 1


def decimations(scn: Any, step: float, fmus: tuple[Fmu, ...] = FMUS) -> dict[str, int]:
    """The communication steps per doStep of every FMU at the fixed step `step`."""
    return {fmu.name: decimation(fmu.sample_period(scn), step) for fmu in fmus}
