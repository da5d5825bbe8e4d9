"""The bench ECU's CAN bus: its frames in a DBC file (dbc/evesc_ecu.dbc), loaded and checked with cantools.

The DBC names every signal as the controller's input or output (control/esc.py), with the steering-angle
sensor's steering-wheel angle in place of the road-wheel angle; its scaling is the quantisation the ECU
sees. Besides them, each frame carries the protocol's Session and Counter, each ECU frame the ECU's EcuId.
A DBC that lacks a signal the ECU needs, or whose range of a signal cannot hold the values the ECU needs
(NEEDED_RANGES), or whose bits cannot hold its own declared range, is refused at load (DbcError, one line
naming the signal). Frames are decoded only if their ID is the DBC's, their length its and every value in
its range; anything else is counted and logged.
"""

from __future__ import annotations

import math
from pathlib import Path

from .system import BY_NAME

DBC_PATH = Path(__file__).with_name("dbc") / "evesc_ecu.dbc"
_INPUT_NAMES, _OUTPUT_NAMES = BY_NAME["EscController"].inputs, BY_NAME["EscController"].outputs
# The controller's inputs as the bus carries them: the steering-angle sensor reads the steering wheel.
BUS_INPUTS = tuple("steering_wheel_angle" if n == "delta" else n for n in _INPUT_NAMES)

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


class DbcError(ValueError):
    """A DBC file the ECU cannot use: one line naming the signal."""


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
