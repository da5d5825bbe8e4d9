"""An external ECU over UDP (loopback only): the same run as the in-process controller, and clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from evesc import api
from evesc.cosim.remote_ecu import (
    _INPUTS,
    _REPLY,
    _REQUEST,
    MAGIC,
    NO_TOKEN,
    OP_FREE,
    OP_INIT,
    OP_STEP,
    EcuServer,
    RemoteController,
    RemoteEcuError,
)
from evesc.cosim.remote_ecu import _N_IN as N_IN
from evesc.cosim.scenario import Scenario
from evesc.cosim.system import parameter_values
from evesc.fmi.build import build_fmus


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
        assert b"STEP before INIT" in server.handle(_REQUEST.pack(MAGIC, OP_STEP, 1, NO_TOKEN, 0.0, 0.001)
                                                    + bytes(8 * N_IN))
        assert b"malformed" in server.handle(b"junk")
    finally:
        server.close()


A, B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)   # two masters, by their addresses


def init_request(seq, token=NO_TOKEN):
    payload = json.dumps({"parameters": parameter_values(Scenario())["EscController"], "inputs": [0.0] * N_IN,
                          "start_time": 0.0}).encode()
    return _REQUEST.pack(MAGIC, OP_INIT, seq, token, 0.0, 0.0) + payload


def step_request(seq, token, t, yaw_rate=0.0):
    inputs = [0.0] * N_IN
    inputs[1] = yaw_rate
    return _REQUEST.pack(MAGIC, OP_STEP, seq, token, t, 0.01) + _INPUTS.pack(*inputs)


def reply_of(data):
    magic, op, seq, status, token = _REPLY.unpack_from(data)
    return status, token, data[_REPLY.size:]


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_one_master_at_a_time_each_datagram_carrying_its_session_token(fmus):
    clock = Clock()
    server = EcuServer(fmu_dir=fmus, idle_timeout_s=30.0, clock=clock)
    try:
        status, token, _ = reply_of(server.handle(init_request(1), A))
        assert status == 0 and token != NO_TOKEN
        status, _, body = reply_of(server.handle(init_request(1), B))            # a second master
        assert status == 1 and body.startswith(b"busy: another master's session is open")
        for forged in (NO_TOKEN, bytes(range(16))):                              # any local sender
            for request in (step_request(2, forged, 0.0), _REQUEST.pack(MAGIC, OP_FREE, 2, forged, 0.0, 0.0)):
                status, _, body = reply_of(server.handle(request, B))
                assert status == 1 and b"not this session's token" in body
        assert server.component is not None and server.component.steps == 0   # nothing changed
        first = server.handle(step_request(2, token, 0.0), A)
        assert reply_of(first)[0] == 0 and server.component.steps == 1
        server.handle(step_request(2, NO_TOKEN, 0.0), B)                          # something comes between
        assert server.handle(step_request(2, token, 0.0), A) == first            # the resend: same reply
        assert server.component.steps == 1                                       # not stepped twice
        status, _, body = reply_of(server.handle(step_request(2, token, 0.0, yaw_rate=0.5), A))
        assert status == 1 and b"sequence number 2 reused with other content" in body
        assert server.component.steps == 1
        # The same master may start over; its FREE ends the session, and another master may come.
        status, token2, _ = reply_of(server.handle(init_request(3, token), A))
        assert status == 0 and token2 != token
        assert reply_of(server.handle(_REQUEST.pack(MAGIC, OP_FREE, 4, token2, 0.0, 0.0), A))[0] == 0
        status, token_b, _ = reply_of(server.handle(init_request(1), B))
        assert status == 0
        # A master that vanished without FREE: its session ends after idle_timeout_s without a datagram.
        clock.now += 31.0
        status, _, _ = reply_of(server.handle(init_request(1), A))
        assert status == 0
    finally:
        server.close()


def test_a_resent_init_keeps_its_session(fmus):
    server = EcuServer(fmu_dir=fmus)
    try:
        first = server.handle(init_request(7), A)
        assert reply_of(first)[0] == 0
        assert server.handle(init_request(7), A) == first    # the reply was lost: the same token again
    finally:
        server.close()


# --------------------------------------------------------------------------- forged replies

def _forged_step_reply(seq, token, outputs=None):
    from evesc.cosim.remote_ecu import _N_OUT, _OUTPUTS
    return _REPLY.pack(MAGIC, OP_STEP, seq, 0, token) + _OUTPUTS.pack(*(outputs or (0.0,) * _N_OUT))


def test_replies_from_another_sender_are_never_taken_for_the_ecus(fmus, server, monkeypatch):
    """A local process spraying well-formed STEP replies (right magic, sequence numbers and op, even the
    session's token) at the master's port changes nothing: the run is the clean one, bit for bit."""
    import socket
    import threading
    import time

    from evesc.cosim import remote_ecu

    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 3.0})
    clean = api.run(scn, mode="cosim", fmu_dir=fmus, ecu=server)
    controllers = []
    made = remote_ecu.RemoteController.__init__

    def recording(self, *args, **kwargs):
        made(self, *args, **kwargs)
        controllers.append(self)
    monkeypatch.setattr(remote_ecu.RemoteController, "__init__", recording)
    done, sent = threading.Event(), [0]

    def forge():
        forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not done.is_set():
            try:   # the master's socket may close at any moment
                ctrl = controllers[0]
                target = ctrl.sock.getsockname()
                for seq in range(ctrl._seq, ctrl._seq + 3):   # the one awaited and the next ones
                    forger.sendto(_forged_step_reply(seq, ctrl.token), target)
                    sent[0] += 1
            except (IndexError, AttributeError, OSError):
                time.sleep(0.001)
        forger.close()
    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        forged = api.run(scn, mode="cosim", fmu_dir=fmus, ecu=server)
    except RemoteEcuError as exc:   # failing with a named error is allowed, a wrong result never
        forged = exc
    finally:
        done.set()
        thread.join(timeout=10)
    assert sent[0] > 100, "the forger sent nothing during the run"
    assert not isinstance(forged, RemoteEcuError), forged
    assert np.array_equal(clean.data, forged.data)


class FakeServer:
    """A UDP socket standing in for the ECU: the test decides what each request gets back."""

    def __init__(self):
        import socket
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.url = "udp://127.0.0.1:%d" % self.sock.getsockname()[1]

    def receive(self):
        data, client = self.sock.recvfrom(65536)
        return _REQUEST.unpack_from(data), client

    def close(self):
        self.sock.close()


def test_a_reply_without_the_sessions_token_is_dropped_and_counted():
    """From the ECU's own address, a STEP reply carrying another token than the session's is junk: it is
    dropped and counted, costs no try, and the session's reply is the one taken."""
    import threading

    from evesc.cosim.remote_ecu import _N_OUT, _OUTPUTS
    fake = FakeServer()
    session = bytes(range(1, 17))
    good = tuple(float(i) for i in range(_N_OUT))

    def serve():
        (_, op, seq, _, _, _), client = fake.receive()
        fake.sock.sendto(_REPLY.pack(MAGIC, OP_INIT, seq, 0, session) + _OUTPUTS.pack(*good), client)
        (_, op, seq, token, _, _), client = fake.receive()
        assert token == session
        for wrong in (NO_TOKEN, bytes(16 * [7])):
            fake.sock.sendto(_forged_step_reply(seq, wrong), client)
        fake.sock.sendto(b"EVE", client)                                   # cut short
        fake.sock.sendto(_REPLY.pack(MAGIC, OP_STEP, seq, 1, NO_TOKEN) + b"forged error", client)
        fake.sock.sendto(_forged_step_reply(seq, session, good), client)
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    remote = RemoteController(fake.url, timeout_s=2.0, retries=0)
    try:
        remote.initialise()
        remote.step(0.0, 0.01)
        assert tuple(remote.out_buf) == good
        assert remote.dropped == 4
    finally:
        thread.join(timeout=10)
        remote.sock.close()
        fake.close()
