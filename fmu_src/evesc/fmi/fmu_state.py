"""The FMU state of an evesc slave (canGetAndSetFMUstate, canSerializeFMUstate) and its bytes.

An FMU state holds everything of an instance that determines its future, as plain JSON-ready values: a
dict with KEYS, namely the life-cycle state's name ("mode"), the start time and the time (s), whether
the outputs are to be computed again ("dirty"), the value buffers (Real, Boolean, String) and the model
state as nested lists. A state comes from a host and is trusted in nothing: ``from_bytes`` and ``check``
refuse (FmuStateError, with the reason) what is not an FMU state of the model it is applied to, before
any of it is used. The slave decodes the model state itself (EvescSlave.decode_state).
"""

from __future__ import annotations

import copy
import json
import math
from typing import Any, Collection

KEYS = frozenset(("mode", "start_time", "time", "dirty", "buffers", "model"))
MAX_BYTES = 64 * 1024 * 1024


class FmuStateError(Exception):
    """Not an evesc FMU state, one of another model, or a damaged one."""


def capture(mode: str, start_time: float, time: float, dirty: bool, buffers: list[list], model: Any) -> dict:
    """The FMU state of an instance, unshared with it."""
    return {"mode": mode, "start_time": start_time, "time": time, "dirty": dirty,
            "buffers": [list(values) for values in buffers], "model": plain(model)}


def check(state: Any, kinds: Collection[tuple[type, int]], model: str, modes: Collection[str]) -> None:
    """Refuse `state` unless it is an FMU state of a model named `model` whose buffers hold (type, length)
    `kinds`, in one of the life-cycle states `modes`."""
    if not (isinstance(state, dict) and set(state) == KEYS):
        raise FmuStateError("not an evesc FMU state")
    buffers = state["buffers"]
    if not (isinstance(buffers, list) and len(buffers) == len(kinds)
            and all(isinstance(values, list) and len(values) == length
                    and all(type(v) is kind or (kind is float and type(v) is int) for v in values)
                    for (kind, length), values in zip(kinds, buffers))):
        raise FmuStateError(f"the FMU state belongs to another model than {model}")
    if not all(_double(v) for (kind, _), values in zip(kinds, buffers) if kind is float for v in values):
        raise FmuStateError("the FMU state is damaged (a Real beyond the range of a double)")
    times_finite = all(type(state[key]) in (int, float) and _double(state[key]) and math.isfinite(state[key])
                       for key in ("start_time", "time"))
    if not (isinstance(state["mode"], str) and state["mode"] in modes and type(state["dirty"]) is bool
            and times_finite):
        raise FmuStateError("the FMU state is damaged (mode, times)")


def _double(value: int | float) -> bool:
    """Whether a double holds the number: an integer may stand for a Real (JSON of a state made elsewhere may say
    1 for 1.0), but one beyond the range of a double cannot become the double the FMU's exchange reads."""
    if type(value) is float:
        return True
    try:
        float(value)
    except OverflowError:
        return False
    return True


def to_bytes(state: dict) -> bytes:
    return json.dumps(state).encode("utf-8")


def from_bytes(data: Any) -> dict:
    """The FMU state `data` holds; refuses anything but the bytes of one (not checked against a model yet)."""
    if not isinstance(data, bytes) or len(data) > MAX_BYTES:
        raise FmuStateError(f"not an evesc FMU state (over {MAX_BYTES} bytes)")
    try:
        state = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise FmuStateError(f"not an evesc FMU state (not JSON: {exc})") from None
    if not (isinstance(state, dict) and set(state) == KEYS):
        raise FmuStateError("not an evesc FMU state (other keys)")
    return state


def plain(obj: Any) -> Any:
    """Nested tuples, lists and records with ``as_tuple`` as fresh lists of plain values (JSON-ready, unshared)."""
    if isinstance(obj, (tuple, list)):
        return [plain(item) for item in obj]
    as_tuple = getattr(obj, "as_tuple", None)
    if as_tuple is not None:
        return plain(as_tuple())
    return copy.copy(obj)
