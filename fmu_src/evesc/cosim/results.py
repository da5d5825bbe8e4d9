"""Run results: the time series, and writing them so a killed run never looks complete.

Files are written to a temporary name in the same directory and renamed into
place, and summary.json (the file that says a run finished) comes last.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..support.csv_rows import format_rows
from ..support.outputs import replacing


@dataclass
class Result:
    """One run: named columns on the communication grid, and how it was made."""

    columns: tuple[str, ...]
    data: np.ndarray                 # rows x columns
    mode: str                        # "mono" or "cosim"
    wall_time_s: float
    extra: dict[str, Any] = field(default_factory=dict)
    # Output files the run could not write though it finished (name: what happened), e.g. timeseries.csv
    # whose writer process died: write_run writes the rest and names these (support.outputs.PartialOutput).
    missing: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r} in the results") from None

    @property
    def time(self) -> np.ndarray:
        return self["time"]

    @classmethod
    def read_csv(cls, path: str | Path, mode: str = "") -> "Result":
        with open(path, newline="") as handle:
            reader = csv.reader(handle)
            header = tuple(next(reader))
            data = np.array([[float(v) for v in row] for row in reader], dtype=float)
        return cls(columns=header, data=data.reshape(-1, len(header)), mode=mode, wall_time_s=float("nan"))


def atomic_write(path: Path, write) -> None:
    """Write through `write(handle)` into a temporary file, then rename it to `path` (`replacing`)."""
    with replacing(path) as handle:
        write(handle)


def write_csv(result: Result, path: Path, every: int = 1) -> None:
    """timeseries.csv: the header, then every `every`-th row (the first and, on that grid, the last included)."""
    rows = result.data[::every]

    def write(handle):
        handle.write(",".join(result.columns) + "\n")
        handle.write(format_rows(rows.ravel().tolist(), rows.shape[1]))
    atomic_write(path, write)


def output_every(interval: float | None, step: float) -> int:
    """Rows per written row for an output interval (s) on the communication grid of step H; ValueError unless
    the interval is a whole number of steps."""
    if interval is None:
        return 1
    every = round(interval / step)
    if not (interval > 0 and every >= 1 and abs(every * step - interval) <= 1e-9 * interval):
        raise ValueError(f"output interval {interval!r} s is not a whole number of communication steps "
                         f"H = {step!r} s")
    return every


def write_json(obj: Any, path: Path) -> None:
    atomic_write(path, lambda handle: json.dump(obj, handle, indent=2, sort_keys=False, default=_json_default))


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
