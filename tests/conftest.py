"""Shared fixtures for the physics tests (the package is used as installed: `pip install -e .`)."""

from __future__ import annotations

import pytest

from evesc.physics.parameters import EscParams, RoadParams, VehicleParams


@pytest.fixture(scope="session")
def params() -> VehicleParams:
    """The paper's car (Tables 2 and 3 plus the documented gap fillers)."""
    return VehicleParams()


@pytest.fixture(scope="session")
def road() -> RoadParams:
    """Dry, level road in still air."""
    return RoadParams()


@pytest.fixture(scope="session")
def esc_params() -> EscParams:
    return EscParams()
