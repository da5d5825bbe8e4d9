"""Parameter records: the paper's values by default, and clear errors for values outside their ranges."""

from __future__ import annotations

import dataclasses
import math

import pytest

from evesc.physics.parameters import (
    MANEUVERS,
    SURFACES,
    BodyParams,
    BrakeParams,
    CosimParams,
    DriverParams,
    EscParams,
    MotorParams,
    ParameterError,
    RoadParams,
    SolverParams,
    TyreParams,
    VehicleParams,
    WheelParams,
)

pytestmark = pytest.mark.pure_python

RECORDS = (BodyParams, TyreParams, WheelParams, MotorParams, BrakeParams, RoadParams, EscParams, DriverParams,
           CosimParams, SolverParams)


def test_defaults_are_the_papers_tables_2_and_3():
    p = VehicleParams()
    b, t, w = p.body, p.tyre, p.wheel
    assert (b.mass, b.yaw_inertia, b.lf, b.cg_height, b.aero_height) == (1480.0, 1808.0, 1.22, 0.49, 0.5)
    assert (b.drag_coefficient, b.frontal_area, b.air_density, b.rolling_resistance) == (0.32, 2.0, 1.22, 0.013)
    assert b.gravity == 9.8
    assert (w.wheel_radius, w.wheel_inertia) == (0.28, 1.85)
    assert t.c_alpha == 80000.0
    # The one departure from Table 3 (the paper's own Table 1 peak cannot hold with 20000 N): see TyreParams.
    assert t.c_sigma == 100000.0 and "20000" in dataclasses.fields(TyreParams)[0].metadata["gap"]
    assert RoadParams().mu == 0.8
    # A track the car's width allows: the 1.9 m wide car (the ISO 3888-2 lanes' W) on about 195 mm tyres has
    # at most W - tyre width - body overhang; the paper's "Lw 0.90" read as a half track (1.80 m) did not fit.
    assert b.track_width + 0.195 < DriverParams().vehicle_width
    assert b.wheelbase == pytest.approx(b.lf + b.lr)
    # The documented geometry (lr is not in the paper: chosen for a 2.66 m wheelbase), and the path
    # follower assumes the same car.
    assert b.lr == 1.44
    assert b.wheelbase == pytest.approx(2.66, abs=1e-12)
    assert DriverParams().wheelbase == pytest.approx(b.wheelbase, abs=1e-12)


@pytest.mark.parametrize("record", RECORDS)
def test_every_default_record_is_valid_and_documented(record):
    instance = record()
    for f in dataclasses.fields(record):
        assert f.metadata["doc"], f.name
        assert "unit" in f.metadata, f.name
    assert instance == record(**instance.as_dict())


@pytest.mark.parametrize("mass", [0.0, -1.0, -1480.0, 1e-308, 99.9, 100000.1, 1e308])
def test_a_mass_outside_100_kg_to_100_t_is_rejected(mass):
    with pytest.raises(ParameterError) as info:
        BodyParams(mass=mass)
    message = str(info.value)
    assert "mass" in message
    assert "100.0 <= value <= 100000.0" in message   # the allowed range: 100 kg to 100 t
    assert info.value.name == "mass" and info.value.record == "BodyParams"
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("mu", [0.0, -0.1, 2.0001, 3.0])
def test_friction_outside_zero_to_two_is_rejected(mu):
    with pytest.raises(ParameterError) as info:
        RoadParams(mu=mu, mu_sliding=min(0.05, abs(mu)) or 0.05)
    message = str(info.value)
    assert "RoadParams.mu:" in message
    assert "0.0 < value <= 2.0" in message


def test_friction_of_two_is_allowed():
    assert RoadParams(mu=2.0, mu_sliding=1.9).mu == 2.0


def test_sliding_friction_above_peak_is_rejected():
    with pytest.raises(ParameterError) as info:
        RoadParams(mu=0.5, mu_sliding=0.6)
    message = str(info.value)
    assert "mu_sliding" in message
    assert "0.5" in message   # the bound it exceeds: the peak friction
    assert info.value.name == "mu_sliding"


def test_sliding_equal_to_peak_is_allowed():
    assert RoadParams(mu=0.6, mu_sliding=0.6).mu_sliding == 0.6


def test_unknown_maneuver_is_rejected_with_the_allowed_names():
    with pytest.raises(ParameterError) as info:
        DriverParams(maneuver="slalom")
    message = str(info.value)
    assert "maneuver" in message and "'slalom'" in message
    for name in MANEUVERS:
        assert repr(name) in message


@pytest.mark.parametrize("record, field, value", [
    (BodyParams, "mass", "heavy"),
    (BodyParams, "mass", True),
    (BodyParams, "mass", math.nan),
    (BodyParams, "mass", math.inf),
    (EscParams, "enabled", 1),
    (DriverParams, "maneuver", 3),
    (DriverParams, "direction", 0.5),
    (DriverParams, "direction", True),      # True == 1.0, but a flag is not a direction
    (CosimParams, "extrapolation", 1.0),    # an order is an integer
    (CosimParams, "extrapolation", True),
    (TyreParams, "c_alpha", 0.0),
    (BodyParams, "roll_stiffness_front_share", 1.2),
    (RoadParams, "grade", 0.6),
])
def test_wrong_type_or_value_is_rejected_and_named(record, field, value):
    with pytest.raises(ParameterError) as info:
        record(**{field: value})
    assert field in str(info.value)
    assert info.value.name == field


def test_integers_become_floats():
    body = BodyParams(mass=1500)
    assert body.mass == 1500.0 and isinstance(body.mass, float)


def test_records_are_frozen():
    body = BodyParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        body.mass = 1.0  # type: ignore[misc]


def test_flat_names_round_trip_and_unknown_name_fails():
    p = VehicleParams()
    assert VehicleParams.from_flat(p.as_flat()) == p
    heavier = VehicleParams.from_flat({"mass": 1600.0, "c_alpha": 70000.0})
    assert heavier.body.mass == 1600.0 and heavier.tyre.c_alpha == 70000.0
    with pytest.raises(KeyError):
        VehicleParams.from_flat({"mas": 1600.0})
    with pytest.raises(ParameterError, match="mass"):
        VehicleParams.from_flat({"mass": -1.0})


@pytest.mark.parametrize("surface", sorted(SURFACES))
def test_surface_table_is_physical(surface):
    peak, sliding = SURFACES[surface]
    assert 0.0 < sliding <= peak <= 2.0
    RoadParams(mu=peak, mu_sliding=sliding)
