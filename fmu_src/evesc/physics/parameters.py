"""Frozen parameter records, one per physical subsystem.

Every field carries its unit, a one-line description and its allowed range in
the dataclass metadata; the same table feeds the FMU variable declarations, the
scenario loader and the documentation. Defaults are the paper's Tables 2 and 3
(Hasan, Mazumder, Ektesabi); where the paper is silent the default is a
documented choice (``gap`` in the metadata says why).

Conventions: ISO 8855 axes (x forward, y left, z up, yaw positive
counter-clockwise), SI units, wheel order fl, fr, rl, rr.
Only the standard library is imported, so the FMUs can carry this module.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


class ParameterError(ValueError):
    """A parameter value is outside its allowed range or of the wrong type."""

    def __init__(self, record: str, name: str, message: str):
        super().__init__(f"{record}.{name}: {message}")
        self.record = record
        self.name = name


def param(default: Any, unit: str, doc: str, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False, choices: tuple[Any, ...] | None = None,
          gap: str | None = None, tunable: bool = False) -> Any:
    """A record field with its unit, description and allowed range."""
    return field(default=default, metadata={
        "unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open,
        "hi_open": hi_open, "choices": choices, "gap": gap, "tunable": tunable})


def describe_range(meta: Mapping[str, Any]) -> str:
    if meta["choices"] is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    left = "" if lo is None else f"{lo} {'<' if meta['lo_open'] else '<='} "
    right = "" if hi is None else f" {'<' if meta['hi_open'] else '<='} {hi}"
    return f"{left}value{right}"


def short_repr(value: Any) -> str:
    """A value for a one-line message: a huge integer by its size (its repr would be thousands of digits, or
    refused), anything else by its repr, cut short."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10 ** 18:
        return f"an integer of about {int(abs(value).bit_length() * 0.30103) + 1} digits"
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def _check_field(record: str, f: dataclasses.Field[Any], value: Any) -> None:
    """The value's kind must be the default's (bool is not a number here, a number not a flag), then its
    choices or range hold."""
    meta, default = f.metadata, f.default
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ParameterError(record, f.name, f"expected a string, got {type(value).__name__} {short_repr(value)}")
    elif isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(record, f.name, f"expected true or false, got {short_repr(value)}")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(record, f.name, f"expected an integer, got {type(value).__name__} {short_repr(value)}")
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(record, f.name, f"expected a number, got {type(value).__name__} {short_repr(value)}")
        if not math.isfinite(value):
            raise ParameterError(record, f.name, f"expected a finite number, got {value!r}")
    if meta["choices"] is not None:
        if value not in meta["choices"]:
            raise ParameterError(record, f.name, f"{short_repr(value)} is not allowed; expected {describe_range(meta)}")
        return
    if isinstance(default, (str, bool)):
        return
    lo, hi = meta["lo"], meta["hi"]
    bad = ((lo is not None and (value < lo or (meta["lo_open"] and value == lo)))
           or (hi is not None and (value > hi or (meta["hi_open"] and value == hi))))
    if bad:
        unit = f" {meta['unit']}" if meta["unit"] not in ("", "1") else ""
        raise ParameterError(record, f.name, f"{short_repr(value)}{unit} is out of range; allowed: "
                             f"{describe_range(meta)}")


class Record:
    """Mixin: range checks at construction (see checked), flat name/value access."""

    def _check_relations(self) -> None:
        """Checks that involve more than one field (overridden where needed)."""

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt through the constructor (checked again): also the way for compiled records, whose frozen
        # __setattr__ refuses the default slot-by-slot unpickling.
        return type(self), tuple(getattr(self, f.name) for f in dataclasses.fields(self))  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


def checked(cls: Any) -> Any:
    """Wrap the dataclass __init__ of a Record so every given value is checked (and an int for a float field
    converted) before it is stored, then the relations between fields. Called right below each record
    class: as a class decorator it would make mypyc compile the class as a non-extension class, which
    cannot inherit Record.

    Checking before, not in __post_init__: where these records are compiled (evesc.native), their typed
    slots would refuse a wrong type, or silently turn True into 1.0, before a post-init check saw it.
    """
    generated = cls.__init__
    table = dataclasses.fields(cls)
    names = [f.name for f in table]

    @functools.wraps(generated)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        given = dict(zip(names, args))
        if len(args) > len(names) or any(k in given or k not in names for k in kwargs):
            generated(self, *args, **kwargs)   # its own TypeError: too many, repeated or unknown arguments
        given.update(kwargs)
        for f in table:
            if f.name in given:
                value = given[f.name]
                if isinstance(f.default, float) and isinstance(value, int) and not isinstance(value, bool):
                    try:
                        value = given[f.name] = float(value)
                    except OverflowError:   # named here: the bare error names nothing
                        raise ParameterError(cls.__name__, f.name, f"{short_repr(value)} is beyond the range of "
                                             "a double (about 1.8e308)") from None
                _check_field(cls.__name__, f, value)
        generated(self, **given)
        self._check_relations()

    cls.__init__ = __init__
    return cls


# --------------------------------------------------------------------------- plant

@dataclass(frozen=True, slots=True)
class BodyParams(Record):
    """The rigid body, its geometry and the aerodynamic and rolling resistance (paper Table 2)."""

    mass: float = param(1480.0, "kg", "Vehicle mass", lo=100.0, hi=100000.0)   # 100 kg to 100 t
    yaw_inertia: float = param(1808.0, "kg.m2", "Yaw moment of inertia about the CG", lo=0.0, lo_open=True, hi=1e6)
    lf: float = param(1.22, "m", "Distance from the CG to the front axle", lo=0.0, lo_open=True, hi=10.0)
    lr: float = param(1.44, "m", "Distance from the CG to the rear axle", lo=0.0, lo_open=True, hi=10.0,
                      gap="Not in the paper; 1.44 m gives a 2.66 m wheelbase and 54 % front static load, "
                          "typical of a compact car of 1480 kg.")
    track_width: float = param(
        1.55, "m", "Track width (both axles)", lo=0.0, lo_open=True, hi=5.0,
        gap="Not usable from the paper: its 'wheel base Lw 0.90' read as the half track gives 1.80 m, wider than "
            "a 1.9 m wide car with 195 mm tyres allows. 1.55 m is the track of compact cars of about 1.5 t "
            "(1.8 m wide: VW Golf VII 1.55/1.52 m, Toyota Corolla 1.53 m).")
    cg_height: float = param(0.49, "m", "Height of the CG above the road", lo=0.0, hi=5.0)
    aero_height: float = param(0.5, "m", "Height at which the aerodynamic drag acts", lo=0.0, hi=10.0)
    drag_coefficient: float = param(0.32, "1", "Aerodynamic drag coefficient C_d", lo=0.0, hi=3.0)
    frontal_area: float = param(2.0, "m2", "Frontal area A_f", lo=0.0, hi=30.0)
    air_density: float = param(1.22, "kg/m3", "Air density rho", lo=0.0, hi=5.0)
    rolling_resistance: float = param(0.013, "1", "Rolling resistance coefficient f (on the body, counted once)",
                                      lo=0.0, hi=0.5)
    gravity: float = param(9.8, "m/s2", "Gravitational acceleration (the paper uses 9.8)", lo=1.0, hi=30.0)
    roll_stiffness_front_share: float = param(
        0.6, "1", "Share of the lateral load transfer carried by the front axle", lo=0.0, hi=1.0,
        gap="The paper splits loads per axle only. Passenger cars carry 55-70 % of the roll stiffness at the front "
            "(anti-roll bar sized for stable understeer); the usual starting point is the front static load share "
            "plus about 5 % (Milliken & Milliken, Race Car Vehicle Dynamics, ch. 18): 0.54 + 0.05, rounded.")
    load_transfer_time_constant: float = param(
        0.05, "s", "Lag of the load transfer behind the accelerations (pitch and roll of the sprung mass)",
        lo=0.0, lo_open=True, hi=2.0,
        gap="Breaks the algebraic loop between axle loads and dVx/dt (paper eqs 4-5) with a physical lag.")

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr


checked(BodyParams)


@dataclass(frozen=True, slots=True)
class TyreParams(Record):
    """Dugoff tyre (paper eqs 7-8, Table 3), one tyre on all four corners. Stiffnesses are per tyre at the nominal
    load Fz0 = m g / 4; they and the friction follow the wheel load (tyre.py, after Pacejka's Magic Formula)."""

    c_sigma: float = param(
        100000.0, "N", "Longitudinal slip stiffness C_sigma per tyre at the nominal load", lo=1000.0, hi=1e7,
        gap="Departs from the paper's 20000 N (about 5.5 Fz0), with which Dugoff's tyre cannot deliver the "
            "paper's own Table 1 peak at any plausible slip (0.77 mu Fz at 20 % slip). 100 kN = 27.6 Fz0 lies in "
            "the 15-30 Fz of passenger-car tyres of this size (Pacejka 2012, ch. 1 and 4; Wong, Theory of Ground "
            "Vehicles, ch. 1); --set vehicle.c_sigma=20000 restores the paper's value.")
    c_alpha: float = param(80000.0, "N/rad", "Cornering stiffness C_alpha per tyre at the nominal load",
                           lo=1000.0, hi=1e7)
    cornering_stiffness_peak_load: float = param(
        2.0, "1", "Load, in units of the nominal load, at which the cornering stiffness peaks (MF p_Ky2)",
        lo=0.5, hi=10.0,
        gap="Pacejka 2012 eq. 4.E25, C_a ~ sin(2 atan(Fz / (p_Ky2 Fz0))); p_Ky2 is about 1.5-2.5 for car tyres.")
    slip_stiffness_load_exponent: float = param(
        -0.4, "1", "Degression of the slip stiffness with load: C_s ~ Fz exp(p_Kx3 dfz) (MF p_Kx3)",
        lo=-2.0, hi=0.0,
        gap="Pacejka 2012 eq. 4.E15 with p_Kx2 = 0; car tyres have p_Kx3 of about -0.5 to 0.")
    friction_load_sensitivity: float = param(
        -0.1, "1", "Change of friction with load: mu(Fz) = mu (1 + p_D2 dfz), dfz = Fz / Fz0 - 1 (MF p_Dx2, p_Dy2)",
        lo=-1.0, hi=0.0,
        gap="Pacejka 2012 eq. 4.E13; p_D2 is typically -0.05 to -0.15. Makes a loaded axle grip less per newton, "
            "so lateral load transfer costs grip, as on a real car.")
    friction_fall_slip: float = param(
        0.15, "1", "Combined slip sqrt(sigma^2 + tan^2 alpha) up to which friction keeps its peak value; above it "
        "friction falls smoothly to the sliding value, reached at lock (slip 1)", lo=0.0, hi=0.9,
        gap="Dugoff's friction reduction written in slip instead of slip speed so that the Table 1 peak is what "
            "the tyre delivers at its optimum slip at every speed; 0.15 puts the braking optimum at 0.25-0.3 "
            "slip on dry roads and 0.15-0.2 on snow and ice (Dugoff's saturation is slower than a real tyre's).")
    relaxation_length: float = param(
        0.2, "m", "Longitudinal relaxation length: the tyre's deflection carries the slip, C_sigma / L is its "
        "stiffness at rest", lo=0.0, lo_open=True, hi=5.0,
        gap="Pacejka 2012 ch. 7: L = C_sigma / c_x with the longitudinal carcass stiffness c_x of car tyres of "
            "about 400-700 kN/m; 100 kN / 500 kN/m = 0.2 m.")
    low_speed_damping: float = param(
        8000.0, "N.s/m", "Damping of the tyre's longitudinal deflection at rest (faded out by "
        "low_speed_damping_speed)", lo=0.0, hi=1e6,
        gap="The relaxation model is undamped at rest (Pacejka 2012 ch. 7 adds low-speed damping); 8000 N s/m "
            "damps the car's 6 Hz fore-aft mode on its tyres to about 0.3 of critical.")
    low_speed_damping_speed: float = param(
        1.0, "m/s", "Speed (of the wheel centre or its contact) below which the low-speed damping fades in",
        lo=0.0, lo_open=True, hi=20.0, gap="Low-speed regularisation; not in the paper.")
    slip_min_speed: float = param(
        0.5, "m/s", "Smallest speed used in the slip denominators (keeps slip finite at standstill)",
        lo=0.0, lo_open=True, hi=20.0, gap="Low-speed regularisation; not in the paper.")


checked(TyreParams)


@dataclass(frozen=True, slots=True)
class WheelParams(Record):
    """Wheel spin dynamics (paper Table 3)."""

    wheel_radius: float = param(0.28, "m", "Effective rolling radius r_eff", lo=0.1, hi=2.0)
    wheel_inertia: float = param(1.85, "kg.m2", "Spin inertia of one wheel with its motor rotor J_w",
                                 lo=0.0, lo_open=True, hi=100.0)


checked(WheelParams)


@dataclass(frozen=True, slots=True)
class MotorParams(Record):
    """Four identical in-wheel motors. The paper gives no motor data."""

    motor_torque_max: float = param(900.0, "N.m", "Peak torque of one in-wheel motor (below base speed)",
                                    lo=0.0, lo_open=True, hi=1e5, gap="In-wheel motors of this class: 700-1250 N m.")
    motor_power_max: float = param(60000.0, "W", "Peak mechanical power of one motor (above base speed)",
                                   lo=0.0, lo_open=True, hi=1e7, gap="In-wheel motors of this class: 50-80 kW.")
    motor_time_constant: float = param(0.01, "s", "First-order lag of the torque response",
                                       lo=0.0, lo_open=True, hi=2.0, gap="Torque response of a few ms to 20 ms.")
    motor_efficiency: float = param(0.9, "1", "Motor and inverter efficiency, motoring and regenerating",
                                    lo=0.0, hi=1.0, lo_open=True, gap="Typical permanent-magnet motor.")


checked(MotorParams)


@dataclass(frozen=True, slots=True)
class BrakeParams(Record):
    """Friction brakes at each wheel. The paper gives no brake data."""

    brake_torque_max: float = param(2500.0, "N.m", "Largest friction brake torque at one wheel",
                                    lo=0.0, hi=1e5, gap="2000-3000 N m per wheel for a car of this mass.")
    brake_time_constant: float = param(0.07, "s", "First-order lag of the brake pressure build-up",
                                       lo=0.0, lo_open=True, hi=2.0, gap="Hydraulic brakes: 50-100 ms.")
    brake_hold_speed: float = param(
        0.1, "m/s", "Contact speed below which a brake sticks: it holds the wheel with whatever torque that takes, "
        "up to its own (Karnopp's static friction)", lo=0.0, lo_open=True, hi=10.0,
        gap="The stick band of Karnopp's friction model (Karnopp 1985, J. Dyn. Sys. Meas. Control 107).")


checked(BrakeParams)


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """The whole plant: body, tyres, wheels, motors and brakes."""

    body: BodyParams = field(default_factory=BodyParams)
    tyre: TyreParams = field(default_factory=TyreParams)
    wheel: WheelParams = field(default_factory=WheelParams)
    motor: MotorParams = field(default_factory=MotorParams)
    brake: BrakeParams = field(default_factory=BrakeParams)

    def __post_init__(self) -> None:
        # The tyre must stay physical at every load a wheel can carry, up to the whole car's weight (dfz = 3).
        p_d2 = self.tyre.friction_load_sensitivity
        if 1.0 + 3.0 * p_d2 <= 0.0:
            raise ParameterError(
                "TyreParams", "friction_load_sensitivity",
                f"{p_d2!r} makes the friction vanish at {1.0 - 1.0 / p_d2:.2f} times the nominal load m g / 4, "
                f"below the whole car's weight (4 times); allowed: value > -1/3")

    @property
    def nominal_load(self) -> float:
        """Fz0 = m g / 4 (N): the corner load at which the tyre has the parameters' stiffness and friction."""
        return 0.25 * self.body.mass * self.body.gravity

    @classmethod
    def part_types(cls) -> dict[str, type]:
        return {"body": BodyParams, "tyre": TyreParams, "wheel": WheelParams,
                "motor": MotorParams, "brake": BrakeParams}

    @classmethod
    def flat_fields(cls) -> dict[str, tuple[str, dataclasses.Field[Any]]]:
        """Every plant parameter by its flat (FMU and scenario) name -> (part, field)."""
        table = {}
        for part, typ in cls.part_types().items():
            for f in dataclasses.fields(typ):
                table[f.name] = (part, f)
        return table

    @classmethod
    def from_flat(cls, values: dict[str, Any]) -> "VehicleParams":
        table = cls.flat_fields()
        per_part: dict[str, dict[str, Any]] = {p: {} for p in cls.part_types()}
        for name, value in values.items():
            if name not in table:
                raise KeyError(name)
            per_part[table[name][0]][name] = value
        return cls(**{p: typ(**per_part[p]) for p, typ in cls.part_types().items()})

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), tuple(getattr(self, part) for part in self.part_types())

    def as_flat(self) -> dict[str, Any]:
        out = {}
        for part in self.part_types():
            out.update(getattr(self, part).as_dict())
        return out


# Paper Table 1 (Wong, Theory of Ground Vehicles): peak / sliding friction; ranges by their midpoint.
SURFACES: dict[str, tuple[float, float]] = {
    "paper": (0.8, 0.75),          # the paper's Table 3 value, sliding as dry asphalt
    "asphalt_dry": (0.85, 0.75),
    "concrete_dry": (0.85, 0.75),
    "concrete_wet": (0.8, 0.7),
    "asphalt_wet": (0.6, 0.525),
    "gravel": (0.6, 0.55),
    "earth_dry": (0.68, 0.65),
    "earth_wet": (0.55, 0.45),
    "snow": (0.2, 0.15),
    "ice": (0.1, 0.07),
}


@dataclass(frozen=True, slots=True)
class RoadParams(Record):
    """Road surface, grade and wind. Friction is looked up per wheel at its position on the road."""

    mu: float = param(0.8, "1", "Peak tyre-road friction", lo=0.0, hi=2.0, lo_open=True)
    mu_sliding: float = param(0.75, "1", "Sliding (locked-wheel) friction", lo=0.0, hi=2.0, lo_open=True)
    grade: float = param(0.0, "rad", "Road grade angle, positive uphill", lo=-0.5, hi=0.5)
    wind_speed: float = param(
        0.0, "m/s", "Wind speed along the vehicle's x axis, positive = headwind", lo=-60.0, hi=60.0,
        gap="The paper lists 'vWind 24' without a unit (24 m/s is a gale); the standard tests need still "
            "air, so the default is 0 and the paper's value can be set.")
    split_mu: float = param(0.0, "1", "Peak friction on the right half of the road (y < split_y); 0 = no split",
                            lo=0.0, hi=2.0)
    split_mu_sliding: float = param(0.0, "1", "Sliding friction on the split side; 0 = keep the peak/sliding ratio",
                                    lo=0.0, hi=2.0)
    split_y: float = param(0.0, "m", "Road y coordinate of the split-mu boundary", lo=-1e4, hi=1e4)
    patch_mu: float = param(0.0, "1", "Peak friction of a patch x_start <= x < x_end; 0 = no patch", lo=0.0, hi=2.0)
    patch_mu_sliding: float = param(0.0, "1", "Sliding friction of the patch; 0 = keep the peak/sliding ratio",
                                    lo=0.0, hi=2.0)
    patch_x_start: float = param(0.0, "m", "Road x coordinate where the friction patch begins", lo=-1e7, hi=1e7)
    patch_x_end: float = param(0.0, "m", "Road x coordinate where the friction patch ends", lo=-1e7, hi=1e7)

    def _check_relations(self) -> None:
        if self.mu_sliding > self.mu:
            raise ParameterError("RoadParams", "mu_sliding",
                                 f"{self.mu_sliding} exceeds the peak friction mu = {self.mu}")


checked(RoadParams)


# --------------------------------------------------------------------------- controller and driver

@dataclass(frozen=True, slots=True)
class EscParams(Record):
    """ESC upper controller (reference model and control law) and lower controller (allocation)."""

    enabled: bool = param(True, "", "Intervene (true) or only compute the references and pass the demand through",
                          tunable=True)
    sample_time: float = param(0.01, "s", "ECU period; 0 = evaluated continuously (every communication point)",
                               lo=0.0, hi=0.1)
    mu_estimate: float = param(
        0.8, "1", "Initial road friction estimate, and the most the ECU's friction estimator ever assumes (it is "
        "not told the road's friction: control.estimation finds it from the sensors at the limit)", lo=0.05, hi=2.0,
        gap="The paper's mu 0.8 (Table 3) as the prior: dry-road bounds until the car shows less.", tunable=True)
    yaw_rate_bound_factor: float = param(
        1.0, "1", "Desired yaw rate bounded by this times mu g / Vx (eq. 9), for understeer and oversteer alike",
        lo=0.0, lo_open=True, hi=2.0,
        gap="The paper (after Rajamani) bounds at 0.85 mu g / Vx, a margin for a reference to steer by; as the "
            "reference that detects understeer and oversteer it makes a car turning at 0.85-1.0 mu g read as "
            "oversteer and hides limit understeer, so the default is what the road gives, 1.0 (0.85 is one --set "
            "away).", tunable=True)
    sideslip_bound_factor: float = param(0.02, "s2/m", "Sideslip bound atan(factor mu g) (eq. 10)",
                                         lo=0.0, lo_open=True, hi=1.0, tunable=True)
    yaw_moment_gain: float = param(20000.0, "N.m.s/rad", "Corrective yaw moment per rad/s of sliding variable",
                                   lo=0.0, hi=1e7, gap="Tuned on the sine with dwell.", tunable=True)
    sideslip_weight: float = param(3.0, "1/s", "Weight xi of the sideslip excess in s = e_r + xi e_beta",
                                   lo=0.0, hi=100.0, tunable=True)
    dead_band: float = param(0.03, "rad/s", "No intervention while the car yaws less than this more than the "
                             "reference (oversteer side; silent in normal driving)", lo=0.0, hi=1.0, tunable=True)
    understeer_dead_band: float = param(
        0.02, "rad/s", "No intervention while the car yaws less than this less than the reference (understeer "
        "side)", lo=0.0, hi=1.0,
        gap="At the limit the car yaws (0.9-0.97) mu g / Vx against the bound of mu g / Vx: 0.02 rad/s lets the "
            "ECU see limit understeer at 80 km/h from mu 0.5 up, and keeps it silent below about 0.8 mu g.",
        tunable=True)
    understeer_torque_band: float = param(
        0.02, "rad/s", "How far the driver's yaw-rate wish (eq. 9 unbounded) may exceed the road's bound, near the "
        "limit, before the ECU has taken all the drive torque away (linearly from zero excess); 0 = never",
        lo=0.0, hi=1.0,
        gap="Production ESCs cut engine torque on understeer (van Zanten 2000); 0.02 rad/s is a tenth of "
            "the bound at 80 km/h on a wet road.", tunable=True)
    understeer_min_lateral_acceleration: float = param(
        0.6, "1", "Understeer is acted on only from this lateral acceleration on, as a share of mu g (below it the "
        "car lags the steer with grip to spare)", lo=0.0, hi=1.0,
        gap="Dugoff's tyre leaves its linear range at half its friction; 0.6 keeps the ECU silent in the ISO 7401 "
            "step steer (4 m/s^2 on dry asphalt, 0.51 mu g) and lets it act at the limit.", tunable=True)
    min_speed: float = param(5.0, "m/s", "No intervention below this estimated speed", lo=0.0, hi=70.0, tunable=True)
    yaw_moment_max: float = param(8000.0, "N.m", "Largest corrective yaw moment commanded", lo=0.0, hi=1e5,
                                  tunable=True)
    sideslip_margin: float = param(
        0.1, "1", "The sideslip term acts from this share below the eq. 10 bound on", lo=0.0, hi=0.5,
        gap="Room for the sideslip estimate's error at the limit (about 8 % in the ramp into a turn on ice, where "
            "the observer integrates the kinematics alone once the friction estimate has found the ice).",
        tunable=True)
    sideslip_preview_time: float = param(
        0.3, "s", "The sideslip term acts on the estimate this far ahead, beta + T d(beta)/dt (phase-plane "
        "control: a growing drift is met before it passes the bound); 0 = on beta alone", lo=0.0, hi=2.0,
        gap="Phase-plane (beta, d beta/dt) stability control, after Inagaki et al., AVEC 1994; 0.3 s keeps the "
            "sideslip of the ramp into a turn on snow and ice within the eq. 10 bound.", tunable=True)
    sideslip_model_time: float = param(
        0.5, "s", "Sideslip observer: time constant with which the kinematic integral is pulled towards the "
        "single-track model's sideslip where the tyres are linear", lo=0.0, lo_open=True, hi=10.0,
        gap="Blended kinematic/model-based observer (Piyabongkarn et al. 2009); replaces a leak to zero that "
            "forgot steady drift.", tunable=True)
    sideslip_model_weight_min: float = param(
        0.0, "1", "Sideslip observer: weight of the model from 0.8 mu g on (1 up to 0.5 mu g, linear between)",
        lo=0.0, hi=1.0, gap="0: at the limit the observer integrates the kinematics alone, which the plant's "
                            "ideal sensors allow (0.01 already lets the steady drift on snow be underestimated "
                            "by 10 %); with sensor offsets a small weight keeps the integral from drifting.",
        tunable=True)
    drive_front_share: float = param(
        0.55, "1", "Share of the driver's drive torque demand on the front motors", lo=0.0, hi=1.0,
        gap="The static front load share (l_r / L = 0.54, rounded): each axle then uses the same share of its grip "
            "in traction, as the torque split of four-wheel-drive cars is set for traction (e.g. electric AWD "
            "with equal front and rear motors run near 50/50).", tunable=True)
    abs_enabled: bool = param(True, "", "ABS: hold each braked wheel at abs_slip_target (on with the yaw control "
                              "off, as the ESC-off button of a car leaves ABS on)", tunable=True)
    tcs_enabled: bool = param(True, "", "Traction control: hold each driven wheel at tcs_slip_target",
                              tunable=True)
    abs_slip_target: float = param(
        0.14, "1", "ABS: the braking slip ratio each braked wheel is held at", lo=0.0, lo_open=True, hi=0.5,
        gap="Just on the stable side of the friction peak of the ECU's tyre model (combined slip 0.15, "
            "tyre.friction_fall_slip), where Dugoff's force is within 1 % of its peak on every surface; the yaw "
            "control lowers it on the wheels that work against its moment.", tunable=True)
    tcs_slip_target: float = param(
        0.12, "1", "Traction control: the drive slip ratio each driven wheel is held at", lo=0.0, lo_open=True,
        hi=0.5, gap="A little further from the peak than ABS's: drive slip at the rear costs the car its lateral "
                    "grip at full throttle in a turn, and 0.12 still gives 98 % of the peak force.", tunable=True)
    slip_control_bandwidth: float = param(
        15.0, "1/s", "ABS and traction control: proportional gain, as the bandwidth of the loop on the wheel's "
        "spin (K_p = bandwidth J v / r per unit slip)", lo=0.0, lo_open=True, hi=100.0,
        gap="Well below what the loop's delays allow: the 10 ms motor lag (100 rad/s) and the ECU's 10 ms "
            "sample; on dry and on ice alike it holds the slip without cycling (scenarios/braking_and_traction.py).",
        tunable=True)
    slip_integral_time: float = param(0.05, "s", "ABS and traction control: integral time of the PI controller",
                                      lo=0.0, lo_open=True, hi=10.0, tunable=True)
    slip_control_min_speed: float = param(
        2.0, "m/s", "ABS and traction control rest below this estimated speed (the wheels may lock to stop)",
        lo=0.0, hi=20.0, tunable=True)
    abs_brake_base_share: float = param(
        0.8, "1", "ABS: while it acts, the friction brake carries at most this share of the wheel's estimated grip "
        "torque mu Fz r; the motor modulates the rest", lo=0.0, hi=1.0,
        gap="Room for the motor to modulate both ways around the friction brake's base.", tunable=True)
    slip_target_moment: float = param(
        3000.0, "N.m", "ABS and traction control: a corrective yaw moment this large holds the wheels that work "
        "against it at slip_target_min_share of their slip target (linearly from 0); 0 = never", lo=0.0, hi=1e5,
        gap="About 40 % of the largest corrective moment (yaw_moment_max): at the slip limit a wheel gives no "
            "more force, so the yaw control acts by taking force away.", tunable=True)
    slip_target_min_share: float = param(0.25, "1", "ABS and traction control: see slip_target_moment", lo=0.0,
                                         hi=1.0, tunable=True)
    speed_correction_time: float = param(
        0.03, "s", "Speed estimate: time constant with which the accelerometer's prediction is pulled into the "
        "interval the wheel speeds allow", lo=0.0, lo_open=True, hi=1.0,
        gap="Three ECU periods: quick enough to follow free-rolling wheels, slow enough to ride over a sample's "
            "wheel-speed jitter.", tunable=True)
    speed_free_torque: float = param(
        100.0, "N.m", "Speed estimate: a wheel whose delivered torque (the ECU's model of its motor less its brake) "
        "is within +-this rolls freely and bounds the speed both ways; beyond it a braked wheel bounds it from "
        "below only, a driven one from above only", lo=0.0, hi=2000.0,
        gap="About four times the torque of cruising at 80 km/h (26 N m a wheel), a tenth of a locking torque.",
        tunable=True)
    speed_free_grip_share: float = param(
        0.2, "1", "Speed estimate: on a slippery road a wheel rolls freely only within this share of a static "
        "corner's grip torque mu m g r / 4 (the friction estimate's), where that is less than speed_free_torque",
        lo=0.0, lo_open=True, hi=1.0,
        gap="A fifth of the grip keeps a wheel's slip below about 1 % on every surface (Dugoff's linear range "
            "ends at half the grip); on ice it is 20 N m.", tunable=True)
    speed_plausible_share: float = param(
        0.03, "1", "Speed estimate: a wheel more than this share (plus speed_plausible_margin) below the prediction "
        "is recovering from lock, or above it from spin, and bounds nothing", lo=0.0, hi=1.0, tunable=True)
    speed_plausible_margin: float = param(0.2, "m/s", "Speed estimate: see speed_plausible_share", lo=0.0, hi=10.0,
                                          tunable=True)
    friction_time_constant: float = param(
        0.05, "s", "Friction estimate: time constant with which it follows the friction observed at the limit",
        lo=0.0, lo_open=True, hi=10.0, tunable=True)
    friction_slip_threshold: float = param(
        0.15, "1", "Friction estimate: two or more wheels slipping beyond this slip ratio are at the road's limit, "
        "and the car's utilisation |a| / g is the friction", lo=0.0, lo_open=True, hi=1.0,
        gap="The friction peak of the ECU's tyre model (tyre.friction_fall_slip).", tunable=True)


checked(EscParams)


MANEUVERS = ("constant", "step_steer", "ramp_steer", "slowly_increasing_steer", "sine_with_dwell",
             "double_lane_change", "lane_keeping", "table")
SPEED_CONTROLS = ("coast", "cruise", "throttle")


@dataclass(frozen=True, slots=True)
class DriverParams(Record):
    """Steering robot and speed control: the standard manoeuvres."""

    maneuver: str = param("sine_with_dwell", "", "Steering manoeuvre", choices=MANEUVERS)
    speed: float = param(22.22, "m/s", "Initial speed, and the cruise target", lo=0.0, hi=70.0, tunable=True)
    speed_control: str = param("coast", "", "coast: no drive torque; cruise: hold `speed`; throttle: demand "
                               "drive_torque_max from start_time on (full throttle)", choices=SPEED_CONTROLS)
    steer: float = param(0.0, "rad", "Road-wheel angle held by 'constant'", lo=-0.7, hi=0.7, tunable=True)
    amplitude: float = param(3.5, "rad", "Steering-wheel amplitude (sine_with_dwell, step_steer, ramp_steer "
                             "end value)", lo=0.0, hi=12.0)
    direction: float = param(1.0, "1", "Direction of the first steer: 1 = left, -1 = right", choices=(1.0, -1.0))
    steering_ratio: float = param(16.0, "1", "Steering-wheel angle over road-wheel angle", lo=1.0, hi=50.0,
                                  gap="Not in the paper; 16 is typical for a passenger car.")
    start_time: float = param(1.0, "s", "Beginning of steer (BOS)", lo=0.0, hi=3600.0)
    frequency: float = param(0.7, "Hz", "Sine frequency (FMVSS 126: 0.7 Hz)", lo=0.0, lo_open=True, hi=10.0)
    dwell: float = param(0.5, "s", "Dwell at the second peak (FMVSS 126: 0.5 s)", lo=0.0, hi=10.0)
    steer_rate: float = param(6.98, "rad/s", "Steering-wheel rate of the step and ramp (ISO 7401: 200-500 deg/s)",
                              lo=0.0, lo_open=True, hi=100.0)
    ramp_rate: float = param(0.2356, "rad/s", "Slowly increasing steer rate (FMVSS 126: 13.5 deg/s)",
                             lo=0.0, lo_open=True, hi=100.0)
    table_file: str = param("", "", "CSV file with columns time [s], steering_wheel_angle [rad] (maneuver table)")
    lane_change_start: float = param(20.0, "m", "Road x of the ISO 3888-2 entry gate", lo=0.0, hi=1e6)
    vehicle_width: float = param(1.9, "m", "Vehicle width W that sizes the ISO 3888-2 lanes", lo=0.5, hi=3.0)
    wheelbase: float = param(2.66, "m", "Wheelbase the path follower assumes for the car", lo=0.5, hi=10.0)
    preview_time: float = param(0.7, "s", "Look-ahead time of the path follower (pure pursuit)",
                                lo=0.05, hi=5.0)
    steering_wheel_max: float = param(8.0, "rad", "Largest steering-wheel angle the robot commands", lo=0.0,
                                      lo_open=True, hi=50.0)
    cruise_gain: float = param(800.0, "N.m.s/m", "Proportional gain of the cruise control (total wheel torque)",
                               lo=0.0, hi=1e6, tunable=True)
    cruise_integral_gain: float = param(200.0, "N.m/m", "Integral gain of the cruise control", lo=0.0, hi=1e6,
                                        tunable=True)
    drive_torque_max: float = param(3600.0, "N.m", "Largest total drive torque the driver demands", lo=0.0, hi=1e5)
    brake_torque: float = param(0.0, "N.m", "Total friction brake torque the driver demands from brake_start_time "
                                "on, throttle released (0 = no braking)", lo=0.0, hi=1e5)
    brake_start_time: float = param(1.0, "s", "Time the driver starts braking (with brake_torque > 0)", lo=0.0,
                                    hi=3600.0)
    sample_time: float = param(0.001, "s", "Period of the steering robot and speed control; 0 = evaluated "
                               "continuously (every communication point)", lo=0.0, hi=0.1,
                               gap="A steering robot commands at about 1 kHz.")


checked(DriverParams)


@dataclass(frozen=True, slots=True)
class CosimParams(Record):
    """Co-simulation master settings (also the output grid of the monolithic run)."""

    step: float = param(0.001, "s", "Communication step H (and output grid)", lo=1e-5, hi=0.1)
    coupling: str = param("gauss-seidel", "", "Coupling scheme", choices=("gauss-seidel", "jacobi"))
    extrapolation: int = param(0, "", "Input extrapolation order", choices=(0, 1, 2))
    adaptive: bool = param(False, "", "Adaptive communication step (step doubling with rollback); `step` is then "
                           "the first step")
    tolerance: float = param(1e-3, "1", "Adaptive step: error tolerance on the plant's outputs (relative to "
                             "1 + |value|)", lo=1e-9, hi=1.0)
    max_step: float = param(0.02, "s", "Adaptive step: largest communication step", lo=1e-5, hi=1.0)
    min_step: float = param(1e-5, "s", "Adaptive step: smallest communication step before the run fails",
                            lo=1e-9, hi=0.1)


checked(CosimParams)


@dataclass(frozen=True, slots=True)
class SolverParams(Record):
    """Integration of the continuous plant (the FMU's own solver and the monolithic solve_ivp)."""

    rtol: float = param(1e-7, "1", "Relative tolerance of the adaptive Dormand-Prince 5(4) integrator",
                        lo=1e-12, hi=1e-2)
    atol: float = param(1e-7, "1", "Absolute tolerance (state in SI units)", lo=1e-12, hi=1e-2)
    max_step: float = param(0.01, "s", "Largest internal step", lo=1e-6, hi=1.0)
    dense_output: bool = param(False, "", "Vehicle FMU only: while its inputs stay the same, let the solver's steps "
                               "run past communication points and interpolate the state there (faster, "
                               "accurate to the tolerance instead of the communication grid); the monolithic "
                               "reference always steps to every communication point")


checked(SolverParams)
