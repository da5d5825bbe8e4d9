"""An external ECU over UDP (loopback only): the same run as the in-process controller, and clear errors."""

import subprocess
import sys

import numpy as np
import pytest

from evesc import api
from evesc.fmu_build import build_fmus
from evesc.remote_ecu import OP_STEP, RemoteController, RemoteEcuError, _REQUEST, EcuServer, MAGIC
from evesc.scenario import Scenario


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


@pytest.fixture
def server(fmus):
    process = subprocess.Popen([sys.executable, "-m", "evesc.cli", "ecu-serve", "--fmu-dir", str(fmus),
                                "--port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline()
        assert "udp://127.0.0.1:" in line, line
        yield line.split()[-1]
    finally:
        process.kill()
        process.wait(timeout=10)


def test_a_remote_ecu_gives_the_same_run(fmus, server):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 3.0})
    local = api.run(scn, mode="cosim", fmu_dir=fmus)
    remote = api.run(scn, mode="cosim", fmu_dir=fmus, ecu=server)
    # doubles travel exactly: the two runs are bitwise equal
    assert np.array_equal(local.data, remote.data)
    assert remote.extra["fmu_steps"] == local.extra["fmu_steps"]   # the remote ECU's doSteps are counted too
    assert np.max(np.abs(remote["yaw_moment_cmd"])) > 0  # the remote ECU really intervened


def test_an_unreachable_ecu_is_a_clear_error():
    remote = RemoteController("udp://127.0.0.1:9", timeout_s=0.05, retries=1)
    with pytest.raises(RemoteEcuError, match="no answer"):
        remote.step(0.0, 0.001)


def test_the_server_answers_errors_and_keeps_serving(fmus):
    server = EcuServer(fmu_dir=fmus)
    try:
        assert b"STEP before INIT" in server.handle(_REQUEST.pack(MAGIC, OP_STEP, 1, 0.0, 0.001) + bytes(72))
        assert b"malformed" in server.handle(b"junk")
    finally:
        server.close()
