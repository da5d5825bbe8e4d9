"""Shared fixtures for the physics tests (the package is used as installed: `pip install -e .`)."""

from __future__ import annotations

import pytest

from evesc.physics.parameters import EscParams, RoadParams, VehicleParams


@pytest.fixture(scope="session", autouse=True)
def extracted_fmus_in_a_temporary_folder(tmp_path_factory):
    """The suite builds the FMUs some hundred times, each build another FMU: their extracted copies go to a
    folder of this test session (its subprocesses too), not into the user's cache."""
    import os

    from evesc.support import extracted_fmus
    folder = tmp_path_factory.mktemp("extracted-fmus")
    before = os.environ.get(extracted_fmus.EXTRACTED_VARIABLE)
    os.environ[extracted_fmus.EXTRACTED_VARIABLE] = str(folder)
    yield folder
    if before is None:
        del os.environ[extracted_fmus.EXTRACTED_VARIABLE]
    else:
        os.environ[extracted_fmus.EXTRACTED_VARIABLE] = before


@pytest.fixture(scope="session")
def dask_scheduler():
    """The address of a Dask cluster of two worker processes (what `--scheduler` connects to), for the
    session: its workers import evesc on their first task, as a remote cluster's would. It runs in a process
    of its own, as an existing cluster does, so that no thread of it runs inside the tests' process."""
    import os
    import subprocess
    import sys
    script = ("import sys\n"
              "from dask.distributed import LocalCluster\n"
              "with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:\n"
              "    print(c.scheduler_address, flush=True)\n"
              "    sys.stdin.read()\n")
    # The tests' own modules importable there too, as a user's are on the cluster they use.
    tests = os.path.dirname(os.path.abspath(__file__))
    path = os.pathsep.join(filter(None, [tests, os.environ.get("PYTHONPATH")]))
    cluster = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, env={**os.environ, "PYTHONPATH": path})
    try:
        address = cluster.stdout.readline().strip()
        assert address.startswith("tcp://"), f"no Dask scheduler started: {address!r}"
        yield address
    finally:
        cluster.stdin.close()   # the cluster closes and its process ends
        try:
            cluster.wait(timeout=30)
        except subprocess.TimeoutExpired:
            cluster.kill()
            cluster.wait()


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """The three FMUs, built once for the tests that only run them (never change this folder)."""
    from evesc.fmi.build import build_fmus
    dest = tmp_path_factory.mktemp("built-fmus")
    build_fmus(dest)
    return dest


@pytest.fixture(scope="session")
def checkout_fmus():
    """The checkout's own FMU folders (vehicle_fmu/, ...), built there where a clean clone has none, for the
    tests whose runs take the default folders as a user's command does (and the processes they start)."""
    from evesc.fmi.build import ensure_fmus
    return ensure_fmus()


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
