"""The scenario scripts (scenarios/*.py) as modules, for the tests that reuse their cases and measurements."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def load(name: str):
    """scenarios/NAME.py, imported."""
    spec = importlib.util.spec_from_file_location(name, SCENARIOS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
