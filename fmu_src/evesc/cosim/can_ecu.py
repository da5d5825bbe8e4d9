"""The bench ECU on a CAN bus: the controller FMU behind the frames of a DBC file (python-can, cantools).

`evesc ecu-serve --can INTERFACE:CHANNEL` runs EscController.fmu (through fmpy) as an ECU on the bus;
`evesc run --ecu can:INTERFACE:CHANNEL` has the master talk to it in place of the in-process controller.
The frames are those of ``dbc/evesc_ecu.dbc``: signals named as the controller's inputs and outputs, their
scaling the quantisation the ECU sees (the steering-angle sensor reads the steering-wheel angle; the ECU
divides it by the steering ratio, as the driver model relates the two). ``virtual`` carries the frames in
one process (the master then runs the ECU in this process too, fed from the bus, no thread), and
``udp_multicast`` between processes; any other python-can interface (``socketcan`` on a vcan device) works
the same way.

A cycle. The master sends the sensor and driver frames of ECU cycle n, each with its Session (random, per
run) and Counter (n mod 256), then EcuSync: the ECU steps on that frame, over the period the master names
(StepUs), at t = n h, with the inputs of the frames of that cycle, and answers with its command and status
frames, EcuState last, each with the Session, the Counter and its EcuId. The ECU is thus clocked by the
master's frames: the run is the same whatever the bus's timing. Before the first cycle the master sends the
controller's calibration (its parameters, as JSON in CalibrationData frames) and an EcuSync INIT; the ECU
checks it (``checked_init``) before it makes an FMU instance.

What the master takes for the ECU's frame: one of the DBC's ECU frames, of the right length, every signal
in its range, with this run's Session, the awaited Counter and the EcuId of the ECU that answered the INIT.
Anything else is dropped and counted (`summary.json`: ``run.remote_ecu``); an ECU frame of the run's Session with
another EcuId is a second ECU on the bus, and the run stops with that error. CAN has no sender address: a
process that reads the bus can copy the Session and the EcuId, so the bus itself must be closed (the
multicast runs in a private network namespace with only loopback; a real bench's CAN is a cable).

The hard cases. A frame with an unknown ID, a wrong length or a raw value out of its signal's range is
counted and logged (stderr, and the summary), never taken. A sensor frame missing from a cycle: the ECU
holds its last valid values; missing for more than ``INPUT_TIMEOUT_S`` it hands the actuators back to the
driver's commands, split as the controller splits them without a correction (esc.allocate with no yaw
moment), for the rest of the session (as an ESC that loses a sensor switches itself off until the next
ignition), and says so: EcuState.Fallback = 1, esc_active = 0. The master does the same when the ECU's
frames stop: a cycle without them holds the last commands; after ``INPUT_TIMEOUT_S`` of them the plant gets
the driver's commands, and the summary says from when (``fallback_at``). A second ECU: an ECU announces
itself when it starts (EcuState State 0); one already on the bus answers (State 2), and the newcomer refuses
to serve (SecondEcuError).
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import secrets
import sys
import time
from pathlib import Path

from .component import Component
from .system import BY_NAME

DBC_PATH = Path(__file__).with_name("dbc") / "evesc_ecu.dbc"
_INPUT_NAMES, _OUTPUT_NAMES = BY_NAME["EscController"].inputs, BY_NAME["EscController"].outputs
# The controller's inputs as the bus carries them: the steering-angle sensor reads the steering wheel.
BUS_INPUTS = tuple("steering_wheel_angle" if n == "delta" else n for n in _INPUT_NAMES)
COMMAND_STEP, COMMAND_INIT, COMMAND_STOP = 0, 1, 2
STATE_ANNOUNCE, STATE_RUNNING, STATE_PRESENT, STATE_REFUSED = 0, 1, 2, 3
ERROR_CALIBRATION, ERROR_NO_INPUTS, ERROR_CONTROLLER = 1, 2, 3
_ERRORS = {ERROR_CALIBRATION: "its calibration was refused", ERROR_NO_INPUTS: "sensor frames were missing at INIT",
           ERROR_CONTROLLER: "the controller failed"}
INPUT_TIMEOUT_S = 0.1      # inputs held this long at most, then the driver's commands (both sides)
PAYLOAD_BYTES = 5          # calibration bytes per CalibrationData frame
ANNOUNCE_WAIT_S = 0.3      # how long a starting ECU listens for one already on the bus

# The physical ranges the ECU needs each signal to hold (unit of the signal): a DBC whose range of a signal
# does not cover them is refused at load. Beyond them a sensor reading saturates (counted), as a sensor does.
NEEDED_RANGES: dict[str, tuple[float, float]] = {
    "steering_wheel_angle": (-4 * math.pi, 4 * math.pi),    # two turns each way
    "yaw_rate": (-3.0, 3.0), "ay": (-20.0, 20.0), "ax": (-20.0, 20.0),
    **{f"omega_{w}": (-50.0, 300.0) for w in ("fl", "fr", "rl", "rr")},
    "drive_torque_demand": (-3600.0, 3600.0), "brake_torque_demand": (0.0, 10000.0),
    **{f"motor_torque_cmd_{w}": (-900.0, 900.0) for w in ("fl", "fr", "rl", "rr")},
    **{f"brake_torque_cmd_{w}": (0.0, 2500.0) for w in ("fl", "fr", "rl", "rr")},
    "yaw_rate_ref": (-3.0, 3.0), "beta_ref": (-1.0, 1.0), "yaw_moment_cmd": (-20000.0, 20000.0),
    "esc_active": (0.0, 1.0), "beta_est": (-3.0, 3.0), "vx_est": (0.0, 100.0), "mu_est": (0.0, 2.0),
    "abs_active": (0.0, 4.0), "tcs_active": (0.0, 4.0),
    # the protocol's own
    "Session": (1.0, 255.0), "Counter": (0.0, 255.0), "EcuId": (1.0, 255.0), "Command": (0.0, 2.0),
    "StepUs": (1.0, 65535.0), "Segments": (0.0, 65535.0), "Segment": (0.0, 65535.0),
    "Payload": (0.0, 2.0 ** 40 - 1), "State": (0.0, 3.0), "Fallback": (0.0, 1.0), "Error": (0.0, 3.0),
    "Faults": (0.0, 65535.0),
}
_OUTPUT_SIGNALS = ("EcuId",)
_FRAME_SIGNALS = {"sync": ("Session", "Counter", "Command", "StepUs", "Segments"),
                  "calibration": ("Session", "Segment", "Payload"),
                  "state": ("Session", "Counter", "EcuId", "State", "Fallback", "Error", "Faults")}


class RemoteEcuError(RuntimeError):
    """The ECU on the bus did not answer, or refused."""


class DbcError(ValueError):
    """A DBC file the ECU cannot use: one line naming the signal."""


class SecondEcuError(RemoteEcuError):
    """Another ECU answers on the bus."""


class Dbc:
    """The DBC file, checked: which frame carries which signal, and which frames each side sends."""

    def __init__(self, path: str | Path = DBC_PATH):
        import cantools
        self.path = Path(path)
        try:
            self.db = cantools.database.load_file(str(self.path), strict=True)
        except Exception as exc:   # cantools' parse errors are of many kinds
            raise DbcError(f"{self.path}: not a DBC file cantools loads: {str(exc).splitlines()[0]}") from None
        by_signal: dict[str, list] = {}
        for message in self.db.messages:
            for signal in message.signals:
                by_signal.setdefault(signal.name, []).append(message)
        for name in (*BUS_INPUTS, *_OUTPUT_NAMES, *_OUTPUT_SIGNALS, *{s for f in _FRAME_SIGNALS.values() for s in f}):
            if name not in by_signal:
                raise DbcError(f"{self.path}: no signal {name!r}, which the ECU needs")
        for message in self.db.messages:
            for signal in message.signals:
                if signal.name in NEEDED_RANGES:
                    _check_range(self.path, message, signal, NEEDED_RANGES[signal.name])
        self.sensor_frames = _frames_with(self.db, BUS_INPUTS)
        self.command_frames = _frames_with(self.db, _OUTPUT_NAMES)
        self.sync = _frame_of(self.db, "Command")
        self.calibration = _frame_of(self.db, "Payload")
        self.state = _frame_of(self.db, "State")
        for message in (*self.sensor_frames, *self.command_frames, self.sync, self.state):
            for needed in ("Session", "Counter") + (("EcuId",) if message in self.command_frames else ()):
                if needed not in {s.name for s in message.signals}:
                    raise DbcError(f"{self.path}: frame {message.name} has no signal {needed!r}")
        self.master_ids = {m.frame_id for m in (*self.sensor_frames, self.sync, self.calibration)}
        self.ecu_ids = {m.frame_id for m in (*self.command_frames, self.state)}
        self.by_id = {m.frame_id: m for m in self.db.messages}

    def decode(self, frame, faults: dict, log) -> tuple[object, dict] | None:
        """(message, values) of a frame of this DBC, or None (counted in `faults` and logged) for one with an
        unknown ID, a wrong length or a raw value out of its signal's range."""
        message = self.by_id.get(frame.arbitration_id)
        if message is None:
            return _fault(faults, log, "unknown_id", f"frame ID 0x{frame.arbitration_id:X} is not in the DBC")
        if len(frame.data) != message.length:
            return _fault(faults, log, "wrong_length", f"{message.name}: {len(frame.data)} bytes, expected "
                                                       f"{message.length}")
        values = message.decode(bytes(frame.data), decode_choices=False, scaling=True)
        for signal in message.signals:
            value = values[signal.name]
            if (signal.minimum is not None and value < signal.minimum - 1e-9 * abs(signal.scale)) or \
                    (signal.maximum is not None and value > signal.maximum + 1e-9 * abs(signal.scale)):
                return _fault(faults, log, "out_of_range", f"{message.name}.{signal.name} = {value:g} outside "
                                                           f"[{signal.minimum:g}, {signal.maximum:g}]")
        return message, values

    def encode(self, message, values: dict, saturated: list[int]):
        """A python-can frame of `message` with `values`, each clipped to its signal's range (counted)."""
        import can
        clipped = {}
        for signal in message.signals:
            value = values[signal.name]
            low, high = signal.minimum, signal.maximum
            if value < low or value > high or value != value:
                saturated[0] += 1
                value = low if value != value else min(high, max(low, value))
            clipped[signal.name] = value
        data = message.encode(clipped, scaling=True, strict=True)
        return can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=message.is_extended_frame)


def _check_range(path: Path, message, signal, needed: tuple[float, float]) -> None:
    """Refuse a signal whose declared range does not cover what the ECU needs, or whose raw bits cannot hold
    its declared range."""
    low, high = signal.minimum, signal.maximum
    where = f"{path}: signal {signal.name!r} of {message.name}"
    if low is None or high is None:
        raise DbcError(f"{where} has no range; it must hold [{needed[0]:g}, {needed[1]:g}]")
    if low > needed[0] + 1e-12 or high < needed[1] - 1e-12:
        raise DbcError(f"{where}: its range [{low:g}, {high:g}] cannot hold [{needed[0]:g}, {needed[1]:g}], "
                       f"which the ECU needs")
    if signal.is_float:
        return
    raw_low, raw_high = ((-(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1) if signal.is_signed
                         else (0, 2 ** signal.length - 1))
    ends = sorted((raw_low * signal.scale + signal.offset, raw_high * signal.scale + signal.offset))
    tolerance = 1e-9 * max(1.0, abs(ends[0]), abs(ends[1]))
    if low < ends[0] - tolerance or high > ends[1] + tolerance:
        raise DbcError(f"{where}: its {signal.length} bits at scale {signal.scale:g}, offset {signal.offset:g} hold "
                       f"[{ends[0]:g}, {ends[1]:g}], not its range [{low:g}, {high:g}]")


def _frames_with(db, names) -> tuple:
    wanted = set(names)
    return tuple(m for m in db.messages if wanted & {s.name for s in m.signals})


def _frame_of(db, signal_name: str):
    return next(m for m in db.messages if signal_name in {s.name for s in m.signals})


def _fault(faults: dict, log, kind: str, text: str) -> None:
    faults[kind] = faults.get(kind, 0) + 1
    if faults[kind] <= 5:   # the first few of each kind; the counts have the rest
        log(f"bad frame ({kind}): {text}")
    return None


def checked_init(parameters, inputs, start_time) -> tuple[dict, list[float], float]:
    """An INIT's parameters, inputs and start time, refused (ValueError naming what is wrong) before an FMU
    instance is made for them. An instance whose initialisation fails is never freed (pythonfmu answers
    fmi2Fatal, and its free is not forwarded), and anything on the bus can send an INIT: so the ECU checks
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
    if not isinstance(inputs, list) or len(inputs) != len(_INPUT_NAMES):
        raise ValueError(f"INIT: inputs must be a list of the controller's {len(_INPUT_NAMES)} inputs")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in inputs):
        raise ValueError("INIT: every input must be a finite number")
    if not isinstance(start_time, (int, float)) or isinstance(start_time, bool) or not math.isfinite(start_time):
        raise ValueError("INIT: start_time must be a finite number")
    return values, [float(v) for v in inputs], float(start_time)


def parse_can(spec: str) -> tuple[str, str]:
    """`INTERFACE:CHANNEL` (or `can:INTERFACE:CHANNEL`) -> (interface, channel)."""
    body = spec[4:] if spec.startswith("can:") else spec
    interface, _, channel = body.partition(":")
    if not interface or not channel:
        raise ValueError(f"{spec!r}: expected can:INTERFACE:CHANNEL (e.g. can:virtual:bench, "
                         f"can:udp_multicast:239.74.163.2, can:socketcan:vcan0)")
    return interface, channel


def open_bus(interface: str, channel: str):
    import can
    try:
        return can.Bus(interface=interface, channel=channel)
    except Exception as exc:   # python-can raises many kinds for a bus it cannot open
        raise RemoteEcuError(f"CAN bus {interface}:{channel}: {str(exc).splitlines()[0] if str(exc) else exc!r}") \
            from None


def _stderr(text: str) -> None:
    print(f"evesc ecu: {text}", file=sys.stderr, flush=True)


def driver_commands(inputs, parameters: dict) -> list[float]:
    """The eight actuator commands of the driver's demand with no correction: the controller's own split
    (esc.allocate without a yaw moment) of the inputs (controller order)."""
    from ..control import esc
    vehicle, esc_params = _records(parameters)
    delta, yaw_rate, ay, ax, *omegas, drive, brake = inputs
    motors, brakes = esc.allocate(0.0, yaw_rate, ay, omegas, drive, brake, vehicle, esc_params, ax=ax)
    return [*motors, *brakes]


def fallback_outputs(outputs, inputs, parameters: dict) -> list[float]:
    """The controller's outputs with the actuators handed back to the driver: no correction, no intervention."""
    outputs = list(outputs)
    outputs[:8] = driver_commands(inputs, parameters)
    for name in ("yaw_moment_cmd", "esc_active", "abs_active", "tcs_active"):
        outputs[_OUTPUT_NAMES.index(name)] = 0.0
    return outputs


def _records(parameters: dict):
    from ..physics.parameters import EscParams, VehicleParams
    from .scenario import Scenario
    from .system import parameter_values
    merged = {**parameter_values(Scenario())["EscController"], **parameters}
    vehicle = VehicleParams.from_flat({name: merged[name] for name in VehicleParams.flat_fields()})
    return vehicle, EscParams(**{f.name: merged[f.name] for f in dataclasses.fields(EscParams)})


# --------------------------------------------------------------------------- the ECU

class CanEcu:
    """The controller FMU as an ECU on a bus; `poll` handles the frames that have come (no thread)."""

    def __init__(self, bus, fmu_dir: str | Path | None = None, dbc: Dbc | None = None, log=_stderr,
                 ecu_id: int | None = None, fmu_path: str | Path | None = None):
        from ..fmi.on_demand import fmus
        self.fmu_path = Path(fmu_path) if fmu_path is not None else fmus(fmu_dir)["EscController"]
        if not self.fmu_path.exists():
            raise FileNotFoundError(f"{self.fmu_path}: FMU not found; build the FMUs with `evesc build`")
        self.bus, self.dbc, self.log = bus, dbc or Dbc(), log
        self.ecu_id = ecu_id or 1 + secrets.randbelow(255)
        self.component = None
        self.session = 0
        self.faults: dict[str, int] = {}
        self.saturated = [0]
        self.segments: dict[int, int] = {}
        self.cycle: dict[str, dict] = {}        # this cycle's sensor frames, by frame name
        self.held: dict[str, float] = {}        # the last valid value of each input signal
        self.last_valid: dict[str, int] = {}    # the cycle each sensor frame last came in
        self.n = 0                              # the ECU cycles of the session
        self.h = 0.0                            # the period the master names in each EcuSync
        self.t = 0.0
        self.parameters: dict = {}
        self.fallback = False
        self.refused: str | None = None         # why this ECU will not serve (another ECU is on the bus)
        self.drop_commands_after: int | None = None   # a test's fault: no command frames from this cycle on

    # -- start
    def announce(self, wait_s: float = ANNOUNCE_WAIT_S, peers=()) -> None:
        """Say this ECU is on the bus, and refuse to serve (SecondEcuError) if another one answers."""
        self._send_state(0, 0, STATE_ANNOUNCE)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            for peer in peers:
                peer.poll()
            self.poll(timeout=0.01 if not peers else 0.0)
            if self.refused:
                raise SecondEcuError(self.refused)
            if peers:
                break

    def poll(self, timeout: float = 0.0) -> bool:
        """Handle every frame that has come (waiting up to `timeout` for the first); False once a STOP came."""
        frame = self.bus.recv(timeout=timeout)
        going = True
        while frame is not None:
            going = self.handle(frame) and going
            frame = self.bus.recv(timeout=0.0)
        return going

    def serve_forever(self, stop_after_session: bool = False) -> None:
        while True:
            if not self.poll(timeout=0.5) and stop_after_session:
                return

    def handle(self, frame) -> bool:
        decoded = self.dbc.decode(frame, self.faults, self.log)
        if decoded is None:
            return True
        message, values = decoded
        if message.frame_id in self.dbc.ecu_ids:
            if values["EcuId"] == self.ecu_id:
                return True                      # its own frame (multicast loops it back)
            if message is self.dbc.state and values["State"] == STATE_ANNOUNCE and self.refused is None:
                self._send_state(0, 0, STATE_PRESENT)   # another ECU starts: tell it this one is here
            elif message is self.dbc.state and values["State"] == STATE_PRESENT and self.component is None:
                self.refused = (f"another ECU (id {values['EcuId']}) is on this bus: one ECU per bus")
            else:
                self._count("other_ecu_frames")
            return True
        if message is self.dbc.calibration:
            if values["Session"] != self.session:
                self.segments, self.session = {}, values["Session"]
            self.segments[values["Segment"]] = values["Payload"]
            return True
        if values["Session"] != self.session:
            self._count("other_session_frames")
            return True
        if message is self.dbc.sync:
            return self._sync(values)
        self.cycle[message.name] = values
        return True

    def _sync(self, values: dict) -> bool:
        counter, command = values["Counter"], values["Command"]
        cycle, self.cycle = {n: v for n, v in self.cycle.items() if v["Counter"] == counter}, {}
        if command == COMMAND_STOP:
            self._free()
            self.session = 0
            return False
        if command == COMMAND_INIT:
            return self._init(values, cycle)
        if self.component is None or self.refused:
            return True
        self.n += 1
        self.h = values["StepUs"] / 1e6
        self._take(cycle)
        try:
            comp = self.component
            comp.in_buf[:] = self._inputs()
            comp.set_inputs()
            comp.step(self.t, self.h)
            self.t = self.n * self.h
            comp.get_outputs()
            outputs = list(comp.out_buf)
        except Exception as exc:  # the master hears of it in EcuState; the ECU keeps listening
            self.log(f"the controller failed at cycle {self.n}: {exc}")
            self._send_state(self.session, counter, STATE_REFUSED, ERROR_CONTROLLER)
            self._free()
            return True
        self._answer(counter, outputs)
        return True

    def _init(self, values: dict, cycle: dict) -> bool:
        self._free()
        self.fallback, self.n, self.t, self.held, self.last_valid = False, 0, 0.0, {}, {}
        try:
            blob = b"".join(self.segments[i].to_bytes(PAYLOAD_BYTES, "little") for i in range(values["Segments"]))
            parameters = json.loads(blob.rstrip(b"\0").decode("utf-8"))
            self.parameters, _, _ = checked_init(parameters, [0.0] * len(_INPUT_NAMES), 0.0)
        except Exception as exc:
            self.log(f"INIT refused: calibration: {exc}")
            self._send_state(self.session, values["Counter"], STATE_REFUSED, ERROR_CALIBRATION)
            return True
        self._take(cycle)
        if len(self.held) != len(BUS_INPUTS):
            self.log("INIT refused: sensor frames missing")
            self._send_state(self.session, values["Counter"], STATE_REFUSED, ERROR_NO_INPUTS)
            return True
        comp = Component("EscController", self.fmu_path, _INPUT_NAMES, _OUTPUT_NAMES)
        comp.call("fmi2Instantiate", comp.instantiate)
        self.component = comp
        comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
        comp.set_parameters(self.parameters)
        comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)
        comp.in_buf[:] = self._inputs()
        comp.set_inputs()
        comp.call("fmi2ExitInitializationMode", comp.slave.exitInitializationMode)
        comp.get_outputs()
        self._answer(values["Counter"], list(comp.out_buf))
        return True

    def _take(self, cycle: dict) -> None:
        """The cycle's sensor frames into the held inputs; the ECU falls back once one is missing too long."""
        for message in self.dbc.sensor_frames:
            values = cycle.get(message.name)
            if values is not None:
                self.held.update({s.name: values[s.name] for s in message.signals if s.name in BUS_INPUTS})
                self.last_valid[message.name] = self.n
            elif self.component is not None and not self.fallback and \
                    (self.n - self.last_valid.get(message.name, 0)) * self.h > INPUT_TIMEOUT_S + 1e-9:
                self.fallback = True
                self.log(f"no valid {message.name} frame for {INPUT_TIMEOUT_S * 1e3:g} ms at cycle {self.n}: "
                         f"the actuators go back to the driver's commands for the rest of the session")

    def _inputs(self) -> list[float]:
        values = [self.held[n] for n in BUS_INPUTS]
        values[_INPUT_NAMES.index("delta")] /= self.parameters.get("steering_ratio", _default_ratio())
        return values

    def _answer(self, counter: int, outputs: list[float]) -> None:
        if self.fallback:
            outputs = fallback_outputs(outputs, self._inputs(), self.parameters)
        if self.drop_commands_after is not None and self.n >= self.drop_commands_after:
            return
        named = dict(zip(_OUTPUT_NAMES, outputs))
        for message in self.dbc.command_frames:
            values = {s.name: named.get(s.name, 0.0) for s in message.signals}
            values.update(Session=self.session, Counter=counter, EcuId=self.ecu_id)
            self.bus.send(self.dbc.encode(message, values, self.saturated))
        self._send_state(self.session, counter, STATE_RUNNING)

    def _send_state(self, session: int, counter: int, state: int, error: int = 0) -> None:
        values = {s.name: 0 for s in self.dbc.state.signals}
        values.update(Session=session, Counter=counter, EcuId=self.ecu_id, State=state, Error=error,
                      Fallback=int(self.fallback), Faults=min(65535, sum(self.faults.values())))
        self.bus.send(self.dbc.encode(self.dbc.state, values, self.saturated))

    def _count(self, kind: str) -> None:
        self.faults[kind] = self.faults.get(kind, 0) + 1

    def _free(self) -> None:
        if self.component is not None:
            self.component.free()
            self.component = None

    def close(self) -> None:
        self._free()


def _default_ratio() -> float:
    from .scenario import Scenario
    return float(Scenario().driver.steering_ratio)


# --------------------------------------------------------------------------- the master's side

class _CanSlave:
    """The few fmpy FMU2Slave calls the master makes during set-up, answered over the bus."""

    def __init__(self, remote: "CanController"):
        self.remote = remote

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        if startTime != 0.0:
            raise RemoteEcuError(f"the CAN ECU starts at t = 0, not {startTime:g}")

    def enterInitializationMode(self):
        pass

    def exitInitializationMode(self):
        self.remote.initialise()

    def terminate(self):
        pass

    def freeInstance(self):
        self.remote.close()


class CanController:
    """Stands in for the EscController Component in the master: the same buffers and calls, the same count of
    doSteps made (`steps`), its inputs and outputs through the DBC's frames."""

    name = "EscController"

    def __init__(self, spec: str, log_path: str | Path | None = None, timeout_s: float = 1.0,
                 dbc: Dbc | None = None, peers=None, fmu_path: str | Path | None = None):
        self.interface, self.channel = parse_can(spec)
        self.url = f"can:{self.interface}:{self.channel}"
        self.dbc = dbc or Dbc()
        self.input_names, self.output_names = _INPUT_NAMES, _OUTPUT_NAMES
        self.in_buf = (ctypes.c_double * len(_INPUT_NAMES))()
        self.out_buf = (ctypes.c_double * len(_OUTPUT_NAMES))()
        self.log: list[str] = []
        self.parameters: dict = {}
        self.slave = _CanSlave(self)
        self.steps = 0
        self.timeout_s = timeout_s
        self.session = 1 + secrets.randbelow(255)
        self.counter = 0
        self.ecu_id: int | None = None
        self.faults: dict[str, int] = {}
        self.saturated = [0]
        self.dropped = 0          # well-formed frames not of this exchange: another session, a stale counter
        self.missed_cycles = 0
        self.silent_s = 0.0       # how long the ECU's frames have been missing
        self.fallback_at: float | None = None       # when this side gave the plant the driver's commands
        self.ecu_fallback_at: float | None = None   # when the ECU said it had (EcuState.Fallback)
        self.t = 0.0
        self.bus = open_bus(self.interface, self.channel)
        self.logger = None
        if log_path is not None:
            import can
            self.logger = can.Logger(str(log_path))
        # On `virtual` the bus lives in this process: so does the ECU, unless the caller brings its own.
        self.peers = list(peers) if peers is not None else []
        self.own_ecu = None
        if peers is None and self.interface == "virtual":
            self.own_ecu = CanEcu(open_bus(self.interface, self.channel), dbc=self.dbc, log=self._note,
                                  fmu_path=fmu_path)
            self.own_ecu.announce(peers=[])
            self.peers = [self.own_ecu]

    def _note(self, text: str) -> None:
        self.log.append(text)
        print(f"evesc: {self.url}: {text}", file=sys.stderr, flush=True)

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
        pass

    def get_outputs(self) -> None:
        pass

    def initialise(self) -> None:
        blob = json.dumps(self.parameters).encode("utf-8")
        segments = -(-len(blob) // PAYLOAD_BYTES)
        blob = blob.ljust(segments * PAYLOAD_BYTES, b"\0")
        for i in range(segments):
            payload = int.from_bytes(blob[i * PAYLOAD_BYTES:(i + 1) * PAYLOAD_BYTES], "little")
            self._send(self.dbc.calibration, {"Session": self.session, "Segment": i, "Payload": payload})
        self._cycle(COMMAND_INIT, 0.0, segments=segments)

    def step(self, t: float, h: float) -> None:
        self.steps += 1
        self.h, self.t = h, t
        self.counter = (self.counter + 1) % 256
        self._cycle(COMMAND_STEP, h)

    def _cycle(self, command: int, h: float, segments: int = 0) -> None:
        named = dict(zip(BUS_INPUTS, self.in_buf))
        named["steering_wheel_angle"] = self.in_buf[0] * self._ratio()
        for message in self.dbc.sensor_frames:
            values = {s.name: named.get(s.name, 0.0) for s in message.signals}
            values.update(Session=self.session, Counter=self.counter)
            self._send(message, values)
        self._send(self.dbc.sync, {"Session": self.session, "Counter": self.counter, "Command": command,
                                   "StepUs": round(h * 1e6) if command == COMMAND_STEP else 1, "Segments": segments})
        if self.fallback_at is not None:
            self.out_buf[:] = fallback_outputs(self.out_buf, list(self.in_buf), self.parameters)
            self._drain()
            return
        got = self._await(command == COMMAND_INIT)
        if got is None:
            if command == COMMAND_INIT:
                raise RemoteEcuError(f"no ECU answered on {self.url} within {self.timeout_s:g} s")
            self.missed_cycles += 1
            self.silent_s += h
            if self.silent_s > INPUT_TIMEOUT_S + 1e-9:
                self.fallback_at = self.t
                self._note(f"no frames from the ECU for {INPUT_TIMEOUT_S * 1e3:g} ms at t = {self.t:g} s: the plant "
                           f"gets the driver's commands for the rest of the run")
                self.out_buf[:] = fallback_outputs(self.out_buf, list(self.in_buf), self.parameters)
            return   # the last commands held
        self.silent_s = 0.0
        self.out_buf[:] = [got[name] for name in _OUTPUT_NAMES]
        if got["Fallback"] and self.ecu_fallback_at is None:
            self.ecu_fallback_at = self.t
            self._note(f"the ECU says at t = {self.t:g} s that it has handed the actuators back to the driver")

    def _ratio(self) -> float:
        return float(self.parameters.get("steering_ratio", _default_ratio()))

    def _send(self, message, values: dict) -> None:
        frame = self.dbc.encode(message, values, self.saturated)
        frame.timestamp = time.time()
        self.bus.send(frame)
        if self.logger is not None:
            self.logger(frame)

    def _receive(self, timeout: float):
        for peer in self.peers:
            peer.poll()
        frame = self.bus.recv(timeout=0.0 if self.peers else timeout)
        if frame is not None and self.logger is not None:
            self.logger(frame)
        return frame

    def _drain(self) -> None:
        while self._receive(0.0) is not None:
            pass

    def _await(self, init: bool) -> dict | None:
        """The outputs of the ECU's frames of this cycle, or None if they did not all come in time."""
        wanted = {m.frame_id for m in self.dbc.command_frames} | {self.dbc.state.frame_id}
        got: dict[int, dict] = {}
        deadline = time.monotonic() + self.timeout_s
        while wanted - set(got):
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            frame = self._receive(left)
            if frame is None:
                if self.peers:
                    return None   # the ECUs in this process have answered all they will (they were polled)
                continue
            decoded = self.dbc.decode(frame, self.faults, self._note)
            if decoded is None:
                continue
            message, values = decoded
            if message.frame_id in self.dbc.master_ids:
                continue   # the master's own frames (multicast loops them back), or another master's
            if values["Session"] != self.session:
                self.dropped += 1   # another session's, or ECUs announcing themselves to each other
                continue
            if self.ecu_id is None and init:
                self.ecu_id = values["EcuId"]
            if values["EcuId"] != self.ecu_id:
                raise SecondEcuError(f"two ECUs answer on {self.url} (ids {self.ecu_id} and {values['EcuId']}): "
                                     f"one ECU per bus")
            if values["Counter"] != self.counter:
                self.dropped += 1
                continue
            if message is self.dbc.state and values["State"] == STATE_REFUSED:
                raise RemoteEcuError(f"the ECU on {self.url} refused: "
                                     f"{_ERRORS.get(values['Error'], 'error %d' % values['Error'])}"
                                     + (f" ({self.log[-1]})" if self.own_ecu and self.log else " (see its log)"))
            got[message.frame_id] = values
        merged: dict = {}
        for values in got.values():
            merged.update(values)
        return merged

    def report(self) -> dict:
        """For the run's summary: the bus, the bad frames, the ones dropped, and whether the plant fell back."""
        ecu_faults = dict(self.own_ecu.faults) if self.own_ecu else None
        return {"url": self.url, "dbc": str(self.dbc.path), "ecu_id": self.ecu_id, "bad_frames": dict(self.faults),
                "dropped_frames": self.dropped, "missed_cycles": self.missed_cycles,
                "saturated_values": self.saturated[0], "fallback_at": self.fallback_at,
                "ecu_fallback_at": self.ecu_fallback_at,
                **({"ecu_bad_frames": ecu_faults} if ecu_faults is not None else {})}

    def free(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bus is None:
            return
        try:
            self._send(self.dbc.sync, {"Session": self.session, "Counter": self.counter, "Command": COMMAND_STOP,
                                       "StepUs": 1, "Segments": 0})
            self._drain()
        except Exception:   # the bus may be gone; the run's result does not depend on the STOP
            pass
        if self.own_ecu is not None:
            self.own_ecu.close()
            self.own_ecu.bus.shutdown()
        if self.logger is not None:
            self.logger.stop()
            self.logger = None
        self.bus.shutdown()
        self.bus = None

