"""Shared fixtures for the physics tests (the package is used as installed: `pip install -e .`)."""

from __future__ import annotations

import pytest

from evesc.physics.parameters import EscParams, RoadParams, VehicleParams


@pytest.fixture(scope="session", autouse=True)
def extracted_fmus_in_a_temporary_folder(tmp_path_factory):
    """The suite builds the FMUs some hundred times, each build another FMU: their extracted copies go to a
    folder of this session (its subprocesses too), not into the user's cache."""
    import os
    from evesc.cosim import component
    folder = tmp_path_factory.mktemp("extracted-fmus")
    before = os.environ.get(component.EXTRACTED_VARIABLE)
    os.environ[component.EXTRACTED_VARIABLE] = str(folder)
    yield folder
    if before is None:
        del os.environ[component.EXTRACTED_VARIABLE]
    else:
        os.environ[component.EXTRACTED_VARIABLE] = before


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
