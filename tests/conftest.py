"""Shared fixtures for the physics tests (the package is used as installed: `pip install -e .`)."""

from __future__ import annotations

import pytest

from evesc.physics.parameters import EscParams, RoadParams, VehicleParams


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """The three FMUs, built once for the tests that only run them (never change this folder)."""
    from evesc.fmi.build import build_fmus
    dest = tmp_path_factory.mktemp("built-fmus")
    build_fmus(dest)
    return dest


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
