"""An external ECU over the network: the controller FMU in its own process behind a small UDP protocol.

`evesc ecu-serve` runs EscController.fmu (through fmpy) and answers one master at a time;
`evesc run --ecu udp://HOST:PORT` uses it in place of the in-process controller, as a bench ECU
would be used. Loopback in the tests.

Protocol (little-endian). A request is ``MAGIC, op (u8), seq (u32), token (16 bytes), time (f64),
step (f64)`` and a payload: for INIT a JSON object ``{"parameters": {...}, "inputs": [...],
"start_time": t}``, for STEP the controller's inputs as f64, for FREE nothing. The reply is ``MAGIC, op,
seq, status (u8), token`` and the outputs as f64 (status 0) or a UTF-8 error message (status 1).

One master at a time: INIT opens a session and its reply carries the session's random token (from
`secrets`), which every later STEP and FREE must carry; a datagram without it changes nothing and gets an
error. Every other reply carries the token of the request it answers, so that the master tells its
session's replies from any other datagram. A second INIT is refused while a session is open (the same
master may re-INIT with its token), until its FREE or `idle_timeout_s` without a datagram of that session.
The reply cache is keyed by (token, seq, the whole datagram): the session's last request resent gets the
same reply again, without stepping twice, whatever came between; its sequence number reused with other
content is refused.

What the master takes for the ECU's reply (RemoteController._accepted): a datagram from the server's
address (the socket is connected to it, so the kernel hands it nothing from another sender; the sender is
checked again), with this protocol's magic, the request's op and sequence number, and the session's token
(for an INIT, the new token; for an error, the request's). Anything else is junk: dropped, counted
(`dropped`, in the run's summary `run.remote_ecu.dropped_datagrams`) and costing no try: a try ends only
when `timeout_s` has passed without the reply. After `retries` resends without one the run fails with
RemoteEcuError naming the address, the tries and the junk dropped; a forged datagram never becomes the
controller's output. Whatever replaces this transport (a CAN bus, say) must keep that property: no frame
from another sender is taken for the ECU's.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import math
import secrets
import socket
import struct
import time
from pathlib import Path
from urllib.parse import urlparse

from ..support import interrupts
from .component import Component
from .system import BY_NAME

MAGIC = b"EVE3"   # EVE2 answered errors without the request's token
OP_INIT, OP_STEP, OP_FREE = 1, 2, 3
_REQUEST = struct.Struct("<4sBI16sdd")
_REPLY = struct.Struct("<4sBIB16s")
NO_TOKEN = bytes(16)
SESSION_IDLE_S = 30.0
_INPUT_NAMES, _OUTPUT_NAMES = BY_NAME["EscController"].inputs, BY_NAME["EscController"].outputs
_N_IN, _N_OUT = len(_INPUT_NAMES), len(_OUTPUT_NAMES)
_INPUTS = struct.Struct(f"<{_N_IN}d")
_OUTPUTS = struct.Struct(f"<{_N_OUT}d")
MAX_DATAGRAM = 65000


class RemoteEcuError(RuntimeError):
    """The remote ECU did not answer, or answered with an error."""


def parse_address(url: str) -> tuple[str, int]:
    """`udp://HOST:PORT` -> (host, port)."""
    parsed = urlparse(url)
    if parsed.scheme != "udp" or not parsed.hostname or not parsed.port:
        raise ValueError(f"{url!r}: expected udp://HOST:PORT")
    return parsed.hostname, parsed.port


# --------------------------------------------------------------------------- server

class EcuServer:
    """Serves the controller FMU; one instance at a time, created anew by every INIT."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, fmu_dir: str | Path | None = None,
                 idle_timeout_s: float = SESSION_IDLE_S, clock=time.monotonic):
        from ..fmi.on_demand import fmus
        self.fmu_path = fmus(fmu_dir)["EscController"]
        if not self.fmu_path.exists():
            raise FileNotFoundError(f"{self.fmu_path}: FMU not found; build the FMUs with `evesc build`")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.address = self.sock.getsockname()
        self.component = None
        self.idle_timeout_s, self.clock = idle_timeout_s, clock
        self.token: bytes | None = None      # the open session's, or None
        self.last_seen = 0.0                 # clock() of the session's last datagram
        self._last: tuple[int, bytes, bytes] | None = None       # (seq, digest, reply) of the session's last
        self._init: tuple[object, int, bytes, bytes] | None = None  # (client, seq, digest, reply) of its INIT

    def _fresh(self, parameters: dict, inputs: list[float], start_time: float) -> tuple[float, ...]:
        parameters, inputs, start_time = checked_init(parameters, inputs, start_time)
        self._free()
        comp = Component("EscController", self.fmu_path, _INPUT_NAMES, _OUTPUT_NAMES)
        comp.call("fmi2Instantiate", comp.instantiate)
        self.component = comp
        comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, start_time, None)
        comp.set_parameters(parameters)
        comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)
        comp.in_buf[:] = inputs
        comp.set_inputs()
        comp.call("fmi2ExitInitializationMode", comp.slave.exitInitializationMode)
        comp.get_outputs()
        return tuple(comp.out_buf)

    def _free(self) -> None:
        if self.component is not None:
            self.component.free()
            self.component = None

    def handle(self, data: bytes, client=None) -> bytes:
        """One request from `client` -> its reply (the server loop's work, testable without a socket)."""
        if len(data) < _REQUEST.size or data[:4] != MAGIC:
            return _error(0, 0, NO_TOKEN, "malformed request")
        magic, op, seq, token, t, h = _REQUEST.unpack_from(data)
        payload = data[_REQUEST.size:]
        digest = hashlib.sha256(data).digest()
        now = self.clock()
        if self.token is not None and now - self.last_seen > self.idle_timeout_s:
            self._end_session()   # its master is gone without a FREE
        if op == OP_INIT:
            if self._init is not None and self._init[:3] == (client, seq, digest) and self.token is not None:
                return self._init[3]   # a resent INIT: the same session, the same token
            if self.token is not None and token != self.token:
                return _error(op, seq, token, f"busy: another master's session is open (it ends with its FREE, or "
                                       f"{self.idle_timeout_s:g} s after its last datagram)")
            try:
                request = json.loads(payload.decode("utf-8"))
                if not isinstance(request, dict):
                    raise ValueError("INIT: expected a JSON object")
                outputs = self._fresh(request.get("parameters"), request.get("inputs"), request.get("start_time"))
            except Exception as exc:
                self._end_session()
                return _error(op, seq, token, str(exc))
            self.token, self.last_seen, self._last = secrets.token_bytes(16), now, None
            reply = _REPLY.pack(MAGIC, op, seq, 0, self.token) + _OUTPUTS.pack(*outputs)
            self._init = (client, seq, digest, reply)
            return reply
        if op not in (OP_STEP, OP_FREE):
            return _error(op, seq, token, f"unknown operation {op}")
        if self.token is None:
            return _error(op, seq, token, "STEP before INIT" if op == OP_STEP else "no session is open")
        if token != self.token:
            return _error(op, seq, token, "not this session's token: another master's session is open")
        self.last_seen = now
        if self._last is not None and self._last[0] == seq:
            if self._last[1] == digest:
                return self._last[2]   # the last request resent: its reply again, no second step
            return _error(op, seq, token, f"sequence number {seq} reused with other content")
        try:
            if op == OP_STEP:
                comp = self.component
                comp.in_buf[:] = _INPUTS.unpack(payload)
                comp.set_inputs()
                comp.step(t, h)
                comp.get_outputs()
                outputs = tuple(comp.out_buf)
            else:
                self._end_session()
                outputs = (0.0,) * _N_OUT
        except Exception as exc:  # the reply carries the error; the server keeps serving
            reply = _error(op, seq, token, str(exc))
        else:
            reply = _REPLY.pack(MAGIC, op, seq, 0, token) + _OUTPUTS.pack(*outputs)
        self._init = None
        if op == OP_STEP:
            self._last = (seq, digest, reply)
        return reply

    def _end_session(self) -> None:
        self._free()
        self.token, self._last, self._init = None, None, None

    def serve_forever(self, stop_after_free: bool = False) -> None:
        while True:
            data, client = self.sock.recvfrom(MAX_DATAGRAM)
            with interrupts.deferred():   # no KeyboardInterrupt inside the controller FMU's code
                reply = self.handle(data, client)
            self.sock.sendto(reply, client)
            if stop_after_free and len(data) > 4 and data[4] == OP_FREE and _REPLY.unpack_from(reply)[3] == 0:
                return

    def close(self) -> None:
        self._free()
        self.sock.close()


def checked_init(parameters, inputs, start_time) -> tuple[dict, list[float], float]:
    """An INIT's parameters, inputs and start time, refused (ValueError naming what is wrong) before an FMU
    instance is made for them. An instance whose initialisation fails is never freed (pythonfmu answers
    fmi2Fatal, and its free is not forwarded), and any local process can send an INIT: so the server checks
    here what the controller's initialisation would refuse, with the same records."""
    from ..physics.parameters import EscParams, VehicleParams
    from .scenario import Scenario
    from .system import parameter_values
    if not isinstance(parameters, dict):
        raise ValueError("INIT: parameters must be a JSON object")
    defaults = parameter_values(Scenario())["EscController"]
    unknown = sorted(name for name in parameters if name not in defaults)
    if unknown:
        raise ValueError(f"INIT: EscController has no parameter {unknown[0]!r}")
    values = {}
    for name, value in parameters.items():
        kind = type(defaults[name])
        if kind is bool:
            ok = isinstance(value, bool)
        elif kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            ok = isinstance(value, kind) and not isinstance(value, bool)
        try:
            converted = kind(value) if ok else None
        except OverflowError:
            converted = None
        if converted is None or (kind is float and not math.isfinite(converted)):
            raise ValueError(f"INIT: parameter {name} must be a finite {kind.__name__}, not {value!r:.40}")
        values[name] = converted
    merged = {**defaults, **values}
    VehicleParams.from_flat({name: merged[name] for name in VehicleParams.flat_fields()})
    EscParams(**{field.name: merged[field.name] for field in dataclasses.fields(EscParams)})
    if not isinstance(inputs, list) or len(inputs) != _N_IN:
        raise ValueError(f"INIT: inputs must be a list of the controller's {_N_IN} inputs")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in inputs):
        raise ValueError("INIT: every input must be a finite number")
    if not isinstance(start_time, (int, float)) or isinstance(start_time, bool) or not math.isfinite(start_time):
        raise ValueError("INIT: start_time must be a finite number")
    return values, [float(v) for v in inputs], float(start_time)


def _error(op: int, seq: int, token: bytes, message: str) -> bytes:
    """An error reply; it carries the request's own token, which tells its sender nothing new."""
    return _REPLY.pack(MAGIC, op, seq, 1, token) + message.encode("utf-8")[:MAX_DATAGRAM - 64]


# --------------------------------------------------------------------------- client (for the master)

class _RemoteSlave:
    """The few fmpy FMU2Slave calls the master makes during set-up, answered by the remote ECU."""

    def __init__(self, remote: "RemoteController"):
        self.remote = remote

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        self.remote.start_time = startTime

    def enterInitializationMode(self):
        pass

    def exitInitializationMode(self):
        self.remote.initialise()

    def terminate(self):
        pass

    def freeInstance(self):
        self.remote.close()


class RemoteController:
    """Stands in for the EscController Component in the master: same buffers, same set_inputs/step/get_outputs/free,
    the same count of doSteps made (`steps`)."""

    name = "EscController"

    def __init__(self, url: str, timeout_s: float = 1.0, retries: int = 3):
        self.host, self.port = parse_address(url)
        self.url = url
        self.input_names, self.output_names = _INPUT_NAMES, _OUTPUT_NAMES
        # ctypes arrays, as the FMU components have: the master's recorder copies their raw bytes.
        self.in_buf = (ctypes.c_double * _N_IN)()
        self.out_buf = (ctypes.c_double * _N_OUT)()
        self.log: list[str] = []
        self.parameters: dict = {}
        self.start_time = 0.0
        self.slave = _RemoteSlave(self)
        self.steps = 0
        self._seq = 0
        self.token = NO_TOKEN   # the session's, from the INIT reply
        self.timeout_s, self.retries = timeout_s, retries
        self.dropped = 0        # datagrams that were not the awaited reply (junk, stale or forged)
        self.timed_out = 0      # tries that ended without the reply
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Connected: the kernel delivers to this socket only datagrams from the server's address, so that a
        # flood from any other sender neither reaches the master nor fills its receive buffer.
        try:
            self.sock.connect((self.host, self.port))
        except OSError as exc:
            self.sock.close()
            raise RemoteEcuError(f"{url}: {exc.strerror or exc}") from None
        self.server = self.sock.getpeername()

    # The Component interface the master uses.
    def instantiate(self) -> None:
        pass

    def set_parameters(self, values: dict) -> None:
        self.parameters = dict(values)

    def call(self, what, function, *args):
        try:
            return function(*args)
        except RemoteEcuError as exc:
            raise RemoteEcuError(f"EscController at {self.url}: {what} failed: {exc}") from None

    def set_inputs(self) -> None:
        pass                                  # the inputs travel with the STEP request

    def get_outputs(self) -> None:
        pass                                  # the outputs came back with the reply

    def step(self, t: float, h: float) -> None:
        self.steps += 1
        self.out_buf[:] = self._request(OP_STEP, t, h, _INPUTS.pack(*self.in_buf))

    def initialise(self) -> None:
        payload = json.dumps({"parameters": self.parameters, "inputs": list(self.in_buf),
                              "start_time": self.start_time}).encode("utf-8")
        self.out_buf[:] = self._request(OP_INIT, self.start_time, 0.0, payload)

    def free(self) -> None:
        self.close()   # the socket is open from construction on, so the master frees this one in any case

    def close(self) -> None:
        if self.sock is not None:
            try:
                self._request(OP_FREE, 0.0, 0.0, b"", retries=0)
            except (RemoteEcuError, OSError):
                pass
            self.sock.close()
            self.sock = None

    def report(self) -> dict:
        """For the run's summary: where the ECU was, the junk dropped and the tries that timed out."""
        return {"url": self.url, "dropped_datagrams": self.dropped, "timed_out_tries": self.timed_out}

    def _request(self, op: int, t: float, h: float, payload: bytes, retries: int | None = None):
        self._seq = (self._seq + 1) % 2 ** 32
        datagram = _REQUEST.pack(MAGIC, op, self._seq, self.token, t, h) + payload
        tries = 1 + (self.retries if retries is None else retries)
        refused = False
        for _ in range(tries):
            try:
                self.sock.send(datagram)
                reply = self._await(op, time.monotonic() + self.timeout_s)
            except ConnectionRefusedError:   # ICMP port unreachable: nothing listens there (yet)
                refused, reply = True, None
            if reply is None:
                self.timed_out += 1
                continue
            status, token, body = reply
            if status != 0:
                raise RemoteEcuError(body.decode("utf-8", "replace"))
            if op == OP_INIT:
                self.token = token
            return _OUTPUTS.unpack(body)
        each = "refused: nothing listens at that port" if refused else f"of {self.timeout_s:g} s each"
        junk = f"; {self.dropped} other datagrams dropped" if self.dropped else ""
        raise RemoteEcuError(f"no answer from {self.url} after {tries} tries ({each}){junk}")

    def _await(self, op: int, deadline: float):
        """The reply to request (op, self._seq) before `deadline`, as (status, token, body); None if none came.
        Whatever else arrives meanwhile is dropped and counted, and does not extend the wait."""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                reply, sender = self.sock.recvfrom(MAX_DATAGRAM)
            except socket.timeout:
                return None
            accepted = self._accepted(reply, sender, op)
            if accepted is not None:
                return accepted
            self.dropped += 1

    def _accepted(self, reply: bytes, sender, op: int):
        """(status, token, body) if `reply` is the server's answer to request (op, self._seq), else None: from
        the server's address, with the session's token (an INIT's success reply brings the new one)."""
        if sender[:2] != self.server[:2] or len(reply) < _REPLY.size:
            return None
        magic, r_op, r_seq, status, token = _REPLY.unpack_from(reply)
        if magic != MAGIC or r_op != op or r_seq != self._seq:
            return None   # also a stale reply to an earlier resend
        if token != self.token and not (op == OP_INIT and status == 0):
            return None
        if status == 0 and len(reply) != _REPLY.size + _OUTPUTS.size:
            return None
        return status, token, reply[_REPLY.size:]
