"""What an evesc FMU's modelDescription.xml says: its variables, their units, and the XML pythonfmu writes.

A slave declares its variables as a table of ``Port`` records, built from the parameter records' metadata
(``parameter_ports``) and ``signals.SIGNALS`` (``signal_ports``). Value references are laid out by type
(TYPES: Real first, then Boolean, then String) and within a type by causality (CAUSALITIES), each port
declared once (``scalar_variable``); ``complete_xml`` adds what pythonfmu 0.7 does not write: the units
as FMI 2.0 base-unit exponents, the outputs' (empty) dependencies and the initial unknowns.

Only the slaves import this module (through evesc.fmi.slave): the physics never imports pythonfmu.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Iterable
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Variability, Real, String
from pythonfmu.variables import ScalarVariable

from ..physics.parameters import describe_range
from . import provenance
from .signals import SIGNALS

PARAMETER, INPUT, OUTPUT, LOCAL = "parameter", "input", "output", "local"
TYPES = (float, bool, str)   # value references are laid out Real first, then Boolean, then String
CAUSALITIES = (PARAMETER, INPUT, OUTPUT, LOCAL)
TYPE_NAME = {float: "Real", bool: "Boolean", str: "String"}
_VARIABLE_CLASS = {float: Real, bool: Boolean, str: String}


@dataclass(frozen=True)
class Port:
    """One FMU variable: name, Python type (float, bool, str), causality, unit, description, start value."""

    name: str
    type: type
    causality: str
    unit: str = ""
    description: str = ""
    start: Any = None            # outputs: computed at instantiation from the default parameters
    variability: str | None = None
    note: str | None = None      # a documented modelling choice (the parameter's "gap")

    def __post_init__(self):
        if self.type not in TYPES or self.causality not in CAUSALITIES:
            raise ValueError(f"port {self.name}: unsupported type {self.type} or causality {self.causality}")


def parameter_ports(fields: Iterable[dataclasses.Field]) -> tuple[Port, ...]:
    """Parameters from parameter-record fields: type, unit, description and allowed range; tunable where the
    field says so (`tunable` metadata: calibration an engineer changes between steps), else fixed."""
    ports = []
    for f in fields:
        meta = f.metadata
        kind = type(f.default)
        has_range = meta["choices"] is not None or meta["lo"] is not None or meta["hi"] is not None
        description = f"{meta['doc']}; allowed: {describe_range(meta)}" if has_range else meta["doc"]
        ports.append(Port(f.name, kind, PARAMETER, meta["unit"] if kind is float else "", description,
                          f.default, "tunable" if meta.get("tunable") else "fixed", meta.get("gap")))
    return tuple(ports)


def signal_ports(names: Iterable[str], causality: str, variability: str | None = None) -> tuple[Port, ...]:
    """Real inputs (start 0) or outputs, with the unit and description of signals.SIGNALS."""
    start = 0.0 if causality == INPUT else None
    return tuple(Port(n, float, causality, SIGNALS[n][0], SIGNALS[n][1], start, variability) for n in names)


HASH_PORT = Port(provenance.HASH_VARIABLE, str, LOCAL, "",
                 "sha256 of the evesc package sources this FMU was built from (compare with "
                 "evesc.fmi.provenance.physics_hash())", None, "constant")


def scalar_variable(port: Port) -> ScalarVariable:
    """The pythonfmu variable that declares `port`; the slave reads and writes it through its buffers."""
    kwargs = {"causality": getattr(Fmi2Causality, port.causality), "description": port.description}
    if port.variability is not None:
        kwargs["variability"] = getattr(Fmi2Variability, port.variability)
    if port.causality == OUTPUT:
        kwargs["initial"] = Fmi2Initial.calculated   # they follow the parameters and inputs
    elif port.variability == "constant":
        kwargs["initial"] = Fmi2Initial.exact
    # Accessors are the slave's get_*/set_* over its buffers; these keep pythonfmu from making lambdas.
    return _VARIABLE_CLASS[port.type](port.name, getter=_unused_accessor, setter=_unused_accessor, **kwargs)


def _unused_accessor(*args):
    raise RuntimeError("evesc slaves read and write variables through get_*/set_* over their buffers")


def complete_xml(root: Element, ports: Iterable[Port]) -> Element:
    """Add to pythonfmu's model description the units of `ports`, the outputs' dependencies and the initial
    unknowns."""
    add_units(root, {p.name: p.unit for p in ports if p.type is float and p.unit})
    # No output is direct feedthrough (they change only at exitInitializationMode and doStep): say so, since
    # an Unknown without `dependencies` is taken to depend on every input.
    for unknown in root.iterfind("ModelStructure/Outputs/Unknown"):
        unknown.set("dependencies", "")
    # After initialisation the outputs are calculated from the parameters and the inputs (initial_unknowns):
    # each an InitialUnknown; no `dependencies` attribute: it may depend on every known.
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs")
    if outputs is not None:
        initial = Element("InitialUnknowns")
        for unknown in outputs.iterfind("Unknown"):
            SubElement(initial, "Unknown", index=unknown.get("index"))
        structure.insert(list(structure).index(outputs) + 1, initial)
    return root


# --------------------------------------------------------------------------- units

# SI base-unit exponents (FMI 2.0 BaseUnit attributes) of the unit symbols the parameter records and signals use.
_SYMBOLS: dict[str, dict[str, int]] = {
    "1": {}, "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2}, "W": {"kg": 1, "m": 2, "s": -3}, "Hz": {"s": -1},
}
_TOKEN = re.compile(r"([A-Za-z]+|1)(\d*)")


def base_unit_exponents(unit: str) -> dict[str, int]:
    """'N.m.s/rad' -> {'kg': 1, 'm': 2, 's': -1, 'rad': -1}: products with '.', one '/', integer powers."""
    exponents: dict[str, int] = {}
    numerator, _, denominator = unit.partition("/")
    for sign, part in ((1, numerator), (-1, denominator)):
        for token in filter(None, part.split(".")):
            match = _TOKEN.fullmatch(token)
            if match is None or match.group(1) not in _SYMBOLS:
                raise ValueError(f"unit {unit!r}: unknown symbol {token!r}")
            power = int(match.group(2) or 1)
            for base, e in _SYMBOLS[match.group(1)].items():
                exponents[base] = exponents.get(base, 0) + sign * power * e
    return {base: e for base, e in exponents.items() if e}


def add_units(root: Element, units: dict[str, str]) -> None:
    """Add <UnitDefinitions> and unit="..." on the Real variables named in `units` (name -> unit)."""
    unit_definitions = Element("UnitDefinitions")
    for unit in sorted(set(units.values())):
        node = SubElement(unit_definitions, "Unit", name=unit)
        SubElement(node, "BaseUnit", {k: str(v) for k, v in base_unit_exponents(unit).items()})
    # Schema order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, DefaultExperiment, ...
    position = next(i for i, child in enumerate(root) if child.tag == "CoSimulation") + 1
    root.insert(position, unit_definitions)
    for variable in root.find("ModelVariables"):
        real = variable.find("Real")
        unit = units.get(variable.get("name"))
        if real is not None and unit:
            real.set("unit", unit)
