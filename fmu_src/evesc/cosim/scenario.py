"""Scenario files (TOML, see docs/interface.md): loading, overrides and validation.

A scenario is data, never code. Every key is checked against the parameter
records; a mistake gives one ScenarioError naming the file, the key and its
line. Keys may carry a unit suffix where the record's unit is rad or m/s:
``amplitude_deg = 200``, ``speed_kmh = 80``.
"""

from __future__ import annotations

import contextvars
import copy
import csv
import dataclasses
import difflib
import math
import os
import re
import reprlib
import stat
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..physics.parameters import (
    SURFACES,
    CosimParams,
    DriverParams,
    EscParams,
    ParameterError,
    RoadParams,
    SolverParams,
    VehicleParams,
    short_repr,
)
from . import scenario_library

TOP_LEVEL_KEYS = ("name", "description", "duration")
# Section -> record type; "vehicle" is the flat union of the plant's part records.
SECTIONS = {"vehicle": VehicleParams, "road": RoadParams, "driver": DriverParams, "esc": EscParams,
            "cosim": CosimParams, "solver": SolverParams}
UNIT_SUFFIXES = {"_deg": ("rad", math.pi / 180.0), "_kmh": ("m/s", 1.0 / 3.6)}
# If only the peak friction is given, the sliding value keeps the paper surface's ratio.
DEFAULT_SLIDING_RATIO = SURFACES["paper"][1] / SURFACES["paper"][0]


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the file, key and line."""


# Limits checked before anything is parsed: a scenario is a small text file.
MAX_SCENARIO_BYTES = 1 << 20
MAX_LINE_CHARS = 10_000      # tomllib's time grows with the square of a dotted key's length
MAX_TABLE_BYTES = 16 << 20
MIN_SAMPLE_TIME = 1e-5       # s: the smallest communication step (cosim.step); 0 = continuous
_SHOWN_KEY_CHARS = 60

# The dotted keys the current overrides set: a mistake in one is the command line's, not the file's.
_OVERRIDDEN: contextvars.ContextVar[frozenset] = contextvars.ContextVar("overridden", default=frozenset())


def section_fields(section: str) -> dict[str, dataclasses.Field]:
    if section == "vehicle":
        return {name: f for name, (_, f) in VehicleParams.flat_fields().items()}
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario: every default filled in, every value checked."""

    name: str = "scenario"
    description: str = ""
    duration: float = 6.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    road: RoadParams = field(default_factory=RoadParams)
    driver: DriverParams = field(default_factory=DriverParams)
    esc: EscParams = field(default_factory=EscParams)
    cosim: CosimParams = field(default_factory=CosimParams)
    solver: SolverParams = field(default_factory=SolverParams)
    source: str = ""
    # The keys as the file and the overrides gave them; everything else is a default or derived from them
    # (mu_sliding from mu). Overrides apply here, so derived values follow.
    document: dict = field(default_factory=dict, compare=False, repr=False)

    def parameters(self) -> dict[str, Any]:
        """The resolved scenario as a TOML-shaped dictionary (what summary.json records)."""
        return {"name": self.name, "description": self.description, "duration": self.duration,
                "vehicle": self.vehicle.as_flat(), "road": self.road.as_dict(), "driver": self.driver.as_dict(),
                "esc": self.esc.as_dict(), "cosim": self.cosim.as_dict(), "solver": self.solver.as_dict()}

    def with_overrides(self, overrides: list[str] | dict[str, Any]) -> "Scenario":
        """A copy with `SECTION.KEY=VALUE` overrides applied to the given keys, then resolved and checked."""
        doc = copy.deepcopy(self.document) if self.document else self._given()
        _apply_overrides(doc, overrides, self.source or "<scenario>")
        token = _OVERRIDDEN.set(_override_keys(overrides))
        try:
            return from_document(doc, self.source or "<scenario>", text="")
        finally:
            _OVERRIDDEN.reset(token)

    def differences_from_defaults(self) -> dict[str, dict[str, tuple[Any, Any]]]:
        """{section: {key: (value, default)}} of every resolved parameter that differs from the built-in
        default (sections without any left out)."""
        mine, defaults = self.parameters(), Scenario().parameters()
        out: dict[str, dict[str, tuple[Any, Any]]] = {}
        for section in SECTIONS:
            changed = {k: (v, defaults[section][k]) for k, v in mine[section].items() if defaults[section][k] != v}
            if changed:
                out[section] = changed
        return out

    def _given(self) -> dict[str, Any]:
        """For a scenario built in code, not from a document: its values that differ from the defaults."""
        mine = self.parameters()
        doc: dict[str, Any] = {key: mine[key] for key in TOP_LEVEL_KEYS}
        for section, changed in self.differences_from_defaults().items():
            doc[section] = {k: value for k, (value, _) in changed.items()}
        return doc


def _line_of(text: str, section: str | None, key: str) -> int | None:
    """Line number (1-based) of `key =` inside [section] (or at top level), for messages."""
    current = None
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        header = re.match(r"^\[([^\]]+)\]", stripped)
        if header:
            current = header.group(1).strip()
            continue
        if current == section and re.match(rf"^[\"']?{re.escape(key)}[\"']?\s*=", stripped):
            return number
    return None


def _where(source: str, text: str, section: str | None, key: str) -> str:
    if (f"{section}.{key}" if section else key) in _OVERRIDDEN.get():
        return f"--set {_shown(section, key)}"
    line = _line_of(text, section, key) if text else None
    dotted = _shown(section, key)
    return f"{source}:{line}: {dotted}" if line else f"{source}: {dotted}"


def _shown(section: str | None, key: str) -> str:
    """The key as a message shows it: one visible line, at most _SHOWN_KEY_CHARS characters."""
    if len(key) > _SHOWN_KEY_CHARS:
        key = key[:_SHOWN_KEY_CHARS - 20] + f"... ({len(key)} characters)"
    shown = key if key.isprintable() and key.strip() == key and key else repr(key)
    return f"{section}.{shown}" if section else shown


def _unknown(source: str, text: str, section: str | None, key: str, valid) -> ScenarioError:
    home = [other for other in SECTIONS if other != section and key in section_fields(other)]
    near = difflib.get_close_matches(key, list(valid), n=1) if len(key) <= 100 else []
    hint = f"; {key} belongs in [{home[0]}]" if home else f"; did you mean '{near[0]}'?" if near else ""
    return ScenarioError(f"{_where(source, text, section, key)}: unknown key{hint}")


def _table_for_value(source: str, text: str, section: str | None, key: str) -> ScenarioError:
    # Caught before anything formats the value: a dotted key of 1000 parts nests as deep, beyond repr's reach.
    return ScenarioError(f"{_where(source, text, section, key)}: expected a value, got a table (a dotted key "
                         f"such as {_printable(key, 40)}.x = 1 makes one)")


def _convert_suffix(section: str, key: str, value: Any, fields: dict, source: str, text: str):
    for suffix, (unit, factor) in UNIT_SUFFIXES.items():
        base = key[: -len(suffix)]
        if key.endswith(suffix) and base in fields and fields[base].metadata["unit"] == unit:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ScenarioError(f"{_where(source, text, section, key)}: expected a number, got "
                                    f"{_short(value)}")
            if isinstance(value, int) and abs(value) > sys.float_info.max:
                raise ScenarioError(f"{_where(source, text, section, key)}: {short_repr(value)} is beyond the "
                                    f"range of a double (about 1.8e308)")
            return base, value * factor
    return key, value


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_value(text: str) -> Any:
    """A command-line value as TOML (numbers, booleans, quoted strings), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except ValueError:   # TOMLDecodeError, or an integer of more digits than Python converts
        return text


def _apply_overrides(doc: dict, overrides, source: str) -> None:
    items = list(overrides.items()) if isinstance(overrides, dict) else []
    if not isinstance(overrides, dict):
        parsed = []
        for item in overrides:
            if "=" not in item:
                raise ScenarioError(f"--set {item!r}: expected SECTION.KEY=VALUE")
            key, value = item.split("=", 1)
            parsed.append((key.strip(), parse_value(value.strip())))
        items = parsed
    explicit = {dotted for dotted, _ in items}
    for dotted, value in items:
        if "." in dotted:
            section, key = dotted.split(".", 1)
            if section not in SECTIONS:
                near = difflib.get_close_matches(section, list(SECTIONS), n=1)
                hint = f"; did you mean '{near[0]}'?" if near else ""
                raise ScenarioError(f"--set {dotted}: unknown section '{section}'{hint}")
            doc.setdefault(section, {})[key] = value
            # A new surface replaces the file's friction values, and a new peak friction the file's sliding
            # value, unless those are overridden too (a sweep over road.mu must not trip over mu_sliding).
            replaced = {"surface": ("mu", "mu_sliding"), "mu": ("mu_sliding",)}.get(key, ()) \
                if section == "road" else ()
            for name in replaced:
                if f"road.{name}" not in explicit:
                    doc["road"].pop(name, None)
            # An override replaces the file's value whatever unit form either gives it in (--set driver.speed
            # over a file's speed_kmh), unless both forms are overridden, which is still an error below.
            base = next((key[:-len(s)] for s in UNIT_SUFFIXES if key.endswith(s)), key)
            for form in (base, *(base + s for s in UNIT_SUFFIXES)):
                if form != key and f"{section}.{form}" not in explicit:
                    doc[section].pop(form, None)
        else:
            doc[dotted] = value


def from_document(doc: dict, source: str = "<scenario>", text: str = "") -> Scenario:
    """Build a Scenario from a TOML-shaped dictionary, checking every key and value."""
    top = {}
    for key, value in doc.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise ScenarioError(f"{_where(source, text, None, key)}: expected a [{key}] table")
            for name, inner in value.items():
                if isinstance(inner, dict):
                    raise _table_for_value(source, text, key, name)
            continue
        if key not in TOP_LEVEL_KEYS:
            raise _unknown(source, text, None, key, [*TOP_LEVEL_KEYS, *SECTIONS])
        if isinstance(value, dict):
            raise _table_for_value(source, text, None, key)
        top[key] = value
    for key in ("name", "description"):
        if key in top and not isinstance(top[key], str):
            raise ScenarioError(f"{_where(source, text, None, key)}: expected a string, got {top[key]!r}")
        allowed = "" if key == "name" else "\n\t"
        if key in top and any(not c.isprintable() and c not in allowed for c in top[key]):
            raise ScenarioError(f"{_where(source, text, None, key)}: control characters (terminal escapes) "
                                f"are not allowed")
    duration = top.get("duration", 6.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (0 < duration <= 3600):
        raise ScenarioError(f"{_where(source, text, None, 'duration')}: expected a number of seconds in "
                            f"0 < value <= 3600, got {duration!r}")

    values: dict[str, dict[str, Any]] = {}
    for section in SECTIONS:
        raw = dict(doc.get(section, {}))
        fields = section_fields(section)
        clean: dict[str, Any] = {}
        surface = None
        for key, value in raw.items():
            if section == "road" and key == "surface":
                if not isinstance(value, str) or value not in SURFACES:
                    raise ScenarioError(f"{_where(source, text, section, key)}: unknown surface "
                                        f"{_short(value)}; one of {', '.join(SURFACES)}")
                surface = value
                continue
            name, value = _convert_suffix(section, key, value, fields, source, text)
            if name not in fields:
                extra = ["surface"] if section == "road" else []
                raise _unknown(source, text, section, key, [*fields, *extra])
            if name in clean:
                raise ScenarioError(f"{_where(source, text, section, key)}: given twice (with and without "
                                    f"a unit suffix)")
            clean[name] = value   # a TOML integer for a float: the record's checked __init__ converts it
        if section == "road":
            if surface is not None:
                peak, sliding = SURFACES[surface]
                clean.setdefault("mu", peak)
                if _is_number(clean["mu"]):   # else the record names the wrong value below
                    clean.setdefault("mu_sliding", sliding if clean["mu"] == peak else clean["mu"] * sliding / peak)
            elif "mu" in clean and "mu_sliding" not in clean and _is_number(clean["mu"]):
                clean["mu_sliding"] = clean["mu"] * DEFAULT_SLIDING_RATIO
        values[section] = clean


    records = {}
    for section, typ in SECTIONS.items():
        try:
            if section == "vehicle":
                records[section] = VehicleParams.from_flat(values[section])
            else:
                records[section] = typ(**values[section])
        except ParameterError as exc:
            key = exc.name
            detail = str(exc).split(": ", 1)[1]
            raise ScenarioError(f"{_where(source, text, section, key)}: {detail}") from None
        except TypeError as exc:  # pragma: no cover - guarded by the field checks above
            raise ScenarioError(f"{source}: [{section}]: {exc}") from None
    records["driver"] = _resolve_table_file(records["driver"], source, text)
    _check_grid(float(duration), records["cosim"], records["esc"], records["driver"], source, text)
    return Scenario(name=top.get("name", Path(source).stem if source.endswith(".toml") else "scenario"),
                    description=top.get("description", ""), duration=float(duration), source=source,
                    document=copy.deepcopy(doc), **records)


def _check_grid(duration: float, cosim, esc, driver, source: str, text: str) -> None:
    """A fixed communication step must divide the duration (both modes record on that grid): a run of
    0.05 s at 0.1 s, or of 1 s at 0.0007 s, is refused rather than cut short."""
    for section, period in (("esc", esc.sample_time), ("driver", driver.sample_time)):
        if 0.0 < period < MIN_SAMPLE_TIME:
            raise ScenarioError(f"{_where(source, text, section, 'sample_time')}: {period!r} s is below the "
                                f"smallest period {MIN_SAMPLE_TIME:g} s (0 = evaluated continuously)")
    if cosim.adaptive:
        return
    steps = round(duration / cosim.step)
    if steps < 1 or abs(steps * cosim.step - duration) > 1e-9 * max(1.0, duration):
        raise ScenarioError(f"{_where(source, text, 'cosim', 'step')}: the duration {duration!r} s is not a "
                            f"whole number of steps of {cosim.step!r} s")


def _resolve_table_file(drv: DriverParams, source: str, text: str) -> DriverParams:
    """The 'table' manoeuvre names one CSV file, relative to the scenario file; it must exist."""
    if drv.maneuver != "table":
        return drv
    if not drv.table_file:
        raise ScenarioError(f"{_where(source, text, 'driver', 'maneuver')}: maneuver 'table' needs "
                            f"driver.table_file (a CSV of time, steering_wheel_angle)")
    path = Path(drv.table_file)
    if not path.is_absolute() and source.endswith(".toml"):
        path = Path(source).parent / path
    where = _where(source, text, 'driver', 'table_file')
    if path.suffix.lower() != ".csv":
        raise ScenarioError(f"{where}: {_short(str(path))} is not a .csv file (time, steering_wheel_angle)")
    try:
        info = os.stat(path)
    except OSError:
        raise ScenarioError(f"{where}: no such file {_short(str(path))}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ScenarioError(f"{where}: {_short(str(path))} is not a regular file")
    if info.st_size > MAX_TABLE_BYTES:
        raise ScenarioError(f"{where}: {_short(str(path))} is larger than {MAX_TABLE_BYTES >> 20} MiB")
    from ..control.driver import load_steering_table
    try:
        load_steering_table(str(path))   # its mistakes are the scenario's, named now (exit 2), not mid-run
    except (OSError, ValueError, UnicodeDecodeError, csv.Error) as exc:
        # The reader quotes the offending row: the file's contents are not echoed (it may be any file).
        reason = re.sub(r"(, got | in )\[.*\]$", "", str(exc))
        raise ScenarioError(f"{where}: {_printable(reason, 200)}") from None
    return dataclasses.replace(drv, table_file=str(path.resolve()))


def _short(value: Any, limit: int = 80) -> str:
    return _printable(reprlib.repr(value), limit)   # reprlib: bounded in depth and length, never recursing out


def _printable(text: str, limit: int) -> str:
    """One visible line of at most `limit` characters (no terminal escapes)."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load(path: str | Path, overrides: list[str] | dict[str, Any] = ()) -> Scenario:
    """Read a scenario file, or the library's scenario of that name (scenario_library), and apply
    `SECTION.KEY=VALUE` overrides."""
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        path = scenario_library.find(path) or path
    source = str(path)
    text = _read_scenario(path, source)
    for number, line in enumerate(text.splitlines(), start=1):
        if len(line) > MAX_LINE_CHARS:
            raise ScenarioError(f"{source}:{number}: a line of {len(line)} characters (at most "
                                f"{MAX_LINE_CHARS})")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: malformed TOML: {exc}") from None
    except ValueError:   # int() refuses the digits before tomllib can say where
        raise ScenarioError(f"{source}: an integer of more than {sys.get_int_max_str_digits()} digits") from None
    except RecursionError:
        raise ScenarioError(f"{source}: malformed TOML: arrays or tables nested too deeply") from None
    _apply_overrides(doc, overrides, source)
    token = _OVERRIDDEN.set(_override_keys(overrides))
    try:
        return from_document(doc, source, text)
    finally:
        _OVERRIDDEN.reset(token)


def _read_scenario(path: Path, source: str) -> str:
    """The file's text: a regular file of at most MAX_SCENARIO_BYTES, UTF-8 (a byte-order mark allowed)."""
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        with open(fd, "rb") as handle:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise ScenarioError(f"{source}: not a regular file")
            data = handle.read(MAX_SCENARIO_BYTES + 1)
    except FileNotFoundError:
        library = scenario_library.names()
        raise ScenarioError(f"{source}: no such scenario file, nor a name in the scenario library"
                            + (f" ({', '.join(library)})" if library else " (there is none here)")) from None
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read the scenario file ({exc.__class__.__name__})") from None
    if len(data) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{source}: larger than {MAX_SCENARIO_BYTES >> 20} MiB: not a scenario file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{source}: cannot read the scenario file (not UTF-8 at byte {exc.start})") from None


def _override_keys(overrides) -> frozenset:
    if isinstance(overrides, dict):
        return frozenset(overrides)
    return frozenset(item.split("=", 1)[0].strip() for item in overrides if "=" in item)

