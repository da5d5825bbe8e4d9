"""Dugoff tyre (paper eqs 7-8): friction limit, symmetry, linear range, lock, standstill, reversing."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings, strategies as st

from evesc.tyre import dugoff_forces, friction, slip_ratio, tyre_forces

C_SIGMA = 20000.0   # N, paper Table 3
C_ALPHA = 80000.0   # N/rad, paper Table 3
FZ = 3900.0         # N, about a static front-wheel load of the paper's car
MU, MU_SLIDING = 0.8, 0.75
SLIDING_SPEED = 10.0
V_MIN = 0.5


def forces(v_long, v_lat, contact, fz=FZ, mu=MU, mu_sliding=MU_SLIDING):
    return tyre_forces(v_long, v_lat, contact, fz, mu, mu_sliding, C_SIGMA, C_ALPHA, SLIDING_SPEED, V_MIN)


finite = dict(allow_nan=False, allow_infinity=False)
speeds = st.floats(-40.0, 40.0, **finite)
loads = st.floats(0.0, 20000.0, **finite)
frictions = st.floats(0.05, 2.0, **finite)
stiffnesses = st.floats(1000.0, 200000.0, **finite)


# --------------------------------------------------------------------------- friction limit

@settings(max_examples=400, deadline=None)
@given(sigma=st.floats(-1.0, 1.0, **finite), tan_alpha=st.floats(-3.0, 3.0, **finite), fz=loads,
       mu=frictions, c_sigma=stiffnesses, c_alpha=stiffnesses)
def test_dugoff_force_never_exceeds_friction_circle(sigma, tan_alpha, fz, mu, c_sigma, c_alpha):
    fx, fy = dugoff_forces(sigma, tan_alpha, fz, mu, c_sigma, c_alpha)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert math.hypot(fx, fy) <= mu * fz * (1.0 + 1e-12) + 1e-9


def test_tyre_force_within_friction_circle_on_a_grid():
    """Every combination of travel speed, wheel speed, lateral slip and load: |F| <= mu(V_s) Fz <= mu_peak Fz."""
    checked = 0
    for v_long in (-30.0, -5.0, -0.3, 0.0, 0.2, 1.0, 10.0, 30.0):
        for contact_over_v in (-1.0, 0.0, 0.5, 0.9, 0.99, 1.0, 1.01, 1.2, 2.0):
            contact = contact_over_v * v_long if v_long else contact_over_v * 3.0
            for v_lat in (-10.0, -1.0, -0.05, 0.0, 0.05, 1.0, 10.0):
                for fz in (0.0, 500.0, 3900.0, 12000.0):
                    fx, fy = forces(v_long, v_lat, contact, fz)
                    slip_speed = math.hypot(contact - v_long, v_lat)
                    mu_now = friction(MU, MU_SLIDING, slip_speed, SLIDING_SPEED)
                    assert math.isfinite(fx) and math.isfinite(fy)
                    assert math.hypot(fx, fy) <= mu_now * fz * (1.0 + 1e-12) + 1e-9
                    assert mu_now <= MU
                    # Friction falls linearly from the peak to the sliding value at SLIDING_SPEED (computed here,
                    # not by the function under test), never below the sliding value.
                    mu_expected = MU - (MU - MU_SLIDING) * min(slip_speed / SLIDING_SPEED, 1.0)
                    assert mu_now == pytest.approx(mu_expected, rel=1e-12) and mu_now >= MU_SLIDING
                    # Friction dissipates: no force along the patch's sliding velocity.
                    assert fx * (v_long - contact) <= 1e-9 * max(fz, 1.0)
                    assert fy * v_lat <= 1e-9 * max(fz, 1.0)
                    if fz == 0.0:
                        assert (fx, fy) == (0.0, 0.0)              # no load, no force
                    elif slip_speed > 0.0:
                        assert math.hypot(fx, fy) > 0.0            # a loaded patch that slides is resisted
                    else:
                        assert (fx, fy) == (0.0, 0.0)              # rolling freely: no force
                    if fz > 0.0 and abs(v_long) >= V_MIN and contact_over_v == 0.0:
                        # a locked wheel (sigma = -1) slides fully: the force sits on the friction circle
                        assert math.hypot(fx, fy) == pytest.approx(mu_now * fz, rel=1e-9)
                    checked += 1
    assert checked == 8 * 9 * 7 * 4


@settings(max_examples=300, deadline=None)
@given(v_long=speeds, v_lat=speeds, contact=speeds, fz=loads)
def test_tyre_force_opposes_sliding_of_the_contact_patch(v_long, v_lat, contact, fz):
    """Friction dissipates: the force on the tyre never points along the patch's sliding velocity."""
    fx, fy = forces(v_long, v_lat, contact, fz)
    sliding_x, sliding_y = v_long - contact, v_lat
    assert fx * sliding_x <= 1e-9 * fz
    assert fy * sliding_y <= 1e-9 * fz


# --------------------------------------------------------------------------- symmetry

@settings(max_examples=300, deadline=None)
@given(sigma=st.floats(-1.0, 1.0, **finite), tan_alpha=st.floats(0.0, 3.0, **finite), fz=loads, mu=frictions)
def test_lateral_force_odd_and_longitudinal_force_even_in_slip_angle(sigma, tan_alpha, fz, mu):
    fx_pos, fy_pos = dugoff_forces(sigma, tan_alpha, fz, mu, C_SIGMA, C_ALPHA)
    fx_neg, fy_neg = dugoff_forces(sigma, -tan_alpha, fz, mu, C_SIGMA, C_ALPHA)
    assert fy_neg == pytest.approx(-fy_pos, rel=1e-12, abs=1e-9)
    assert fx_neg == pytest.approx(fx_pos, rel=1e-12, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(v_long=speeds, v_lat=st.floats(0.0, 40.0, **finite), contact=speeds, fz=loads)
def test_kinematic_tyre_forces_mirror_in_lateral_slip(v_long, v_lat, contact, fz):
    fx_pos, fy_pos = forces(v_long, v_lat, contact, fz)
    fx_neg, fy_neg = forces(v_long, -v_lat, contact, fz)
    assert fy_neg == pytest.approx(-fy_pos, rel=1e-12, abs=1e-9)
    assert fx_neg == pytest.approx(fx_pos, rel=1e-12, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(v_long=speeds, v_lat=speeds, contact=speeds, fz=loads)
@example(v_long=5.0, v_lat=0.0, contact=-5.0, fz=4000.0)    # spinning against its travel: the tie
@example(v_long=-5.0, v_lat=0.3, contact=5.0, fz=4000.0)
def test_reversing_mirrors_driving(v_long, v_lat, contact, fz):
    """Mirror x -> -x: travel and wheel speed reverse, Fx reverses, Fy (across the wheel) is unchanged;
    also at v_long + r w = 0, where the tie-break follows the ground."""
    fx, fy = forces(v_long, v_lat, contact, fz)
    fx_rev, fy_rev = forces(-v_long, v_lat, -contact, fz)
    assert fx_rev == pytest.approx(-fx, rel=1e-12, abs=1e-9)
    assert fy_rev == pytest.approx(fy, rel=1e-12, abs=1e-9)


def test_traction_drives_and_braking_retards():
    fx_drive, _ = forces(20.0, 0.0, 21.0)
    fx_brake, _ = forces(20.0, 0.0, 19.0)
    assert fx_drive > 0.0 > fx_brake
    fx_rev_drive, _ = forces(-20.0, 0.0, -21.0)   # reversing, wheel spun faster backwards
    assert fx_rev_drive < 0.0


def test_lateral_force_opposes_lateral_sliding():
    """Wheel centre sliding to its left (v_lat > 0) -> force to the right; so a left-steered wheel pulls left."""
    _, fy = forces(20.0, 1.0, 20.0)
    assert fy < 0.0
    _, fy = forces(20.0, -1.0, 20.0)
    assert fy > 0.0


# --------------------------------------------------------------------------- linear range

def test_slip_ratio_is_rajamanis_traction_and_braking_definitions():
    v = 20.0
    assert slip_ratio(v, 21.0, V_MIN) == pytest.approx((21.0 - v) / 21.0, rel=1e-14)   # traction: / (r w)
    assert slip_ratio(v, 19.0, V_MIN) == pytest.approx((19.0 - v) / v, rel=1e-14)      # braking: / v
    assert slip_ratio(v, 0.0, V_MIN) == -1.0                                          # locked
    assert slip_ratio(v, v, V_MIN) == 0.0


@pytest.mark.parametrize("fz", [1500.0, FZ, 8000.0])
def test_small_slip_ratio_slope_is_c_sigma(fz):
    h = 1e-4
    fx_plus, _ = dugoff_forces(h, 0.0, fz, MU, C_SIGMA, C_ALPHA)
    fx_minus, _ = dugoff_forces(-h, 0.0, fz, MU, C_SIGMA, C_ALPHA)
    assert (fx_plus - fx_minus) / (2 * h) == pytest.approx(C_SIGMA, rel=0.01)


@pytest.mark.parametrize("v_long", [5.0, 20.0, 35.0])
def test_small_slip_ratio_slope_from_wheel_kinematics(v_long):
    """Through tyre_forces: wheel spun 0.01 % faster / slower than free rolling."""
    h = 1e-4
    fx_drive, _ = forces(v_long, 0.0, v_long / (1.0 - h))   # traction: sigma = (r w - v) / (r w) = h
    fx_brake, _ = forces(v_long, 0.0, v_long * (1.0 - h))   # braking: sigma = (r w - v) / v = -h
    assert (fx_drive - fx_brake) / (2 * h) == pytest.approx(C_SIGMA, rel=0.01)


@pytest.mark.parametrize("v_long", [5.0, 20.0, 35.0])
def test_small_slip_angle_slope_is_minus_c_alpha(v_long):
    h = 1e-4  # rad
    _, fy_plus = forces(v_long, v_long * math.tan(h), v_long)
    _, fy_minus = forces(v_long, -v_long * math.tan(h), v_long)
    assert (fy_plus - fy_minus) / (2 * h) == pytest.approx(-C_ALPHA, rel=0.01)


# --------------------------------------------------------------------------- lock, standstill, friction fall-off

@pytest.mark.parametrize("tan_alpha", [0.0, 0.05, -0.3, 1.0])
def test_locked_wheel_is_finite_and_slides_at_full_friction(tan_alpha):
    fx, fy = dugoff_forces(-1.0, tan_alpha, FZ, MU, C_SIGMA, C_ALPHA)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert fx < 0.0
    assert math.hypot(fx, fy) == pytest.approx(MU * FZ, rel=1e-12)
    if tan_alpha == 0.0:
        assert fy == 0.0


def test_locked_wheel_at_20_mps_falls_to_sliding_friction():
    assert friction(MU, MU_SLIDING, 20.0, SLIDING_SPEED) == MU_SLIDING
    fx, fy = forces(20.0, 0.0, 0.0)
    assert fx == pytest.approx(-MU_SLIDING * FZ, rel=1e-12)
    assert fy == 0.0


def test_friction_falls_monotonically_from_peak_to_sliding():
    values = [friction(MU, MU_SLIDING, vs, SLIDING_SPEED) for vs in [0.0, 0.5, 2.0, 5.0, 9.99, 10.0, 30.0]]
    assert values[0] == MU
    assert values[-1] == MU_SLIDING
    assert all(a >= b for a, b in zip(values, values[1:]))
    assert min(values) >= MU_SLIDING


def test_friction_falls_linearly_with_slip_speed():
    """Dugoff: mu = mu_peak (1 - A_s V_s), A_s such that the sliding speed reaches mu_sliding."""
    a_s = (1.0 - MU_SLIDING / MU) / SLIDING_SPEED
    for slip_speed in (0.0, 1.0, 5.0, 9.0):
        assert friction(MU, MU_SLIDING, slip_speed, SLIDING_SPEED) == pytest.approx(
            MU * (1.0 - a_s * slip_speed), rel=1e-12)


def test_standstill_gives_zero_force():
    assert forces(0.0, 0.0, 0.0) == (0.0, 0.0)


@pytest.mark.parametrize("v_long, v_lat, contact", [
    (0.0, 0.0, 5.0),       # wheel spinning up from rest
    (0.0, 0.0, -5.0),      # spinning backwards from rest
    (1e-9, 0.0, 0.0),
    (0.0, 1e-9, 0.0),
    (0.0, 0.3, 0.0),       # pushed sideways at rest
    (-1e-3, 1e-3, 2e-3),
])
def test_low_speed_forces_are_finite_and_bounded(v_long, v_lat, contact):
    fx, fy = forces(v_long, v_lat, contact)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert math.hypot(fx, fy) <= MU * FZ * (1.0 + 1e-12)
    if contact > 0.0 and v_lat == 0.0 and v_long == 0.0:
        assert fx > 0.0   # a spinning wheel pushes the car forwards


def test_unloaded_wheel_gives_no_force():
    assert forces(20.0, 1.0, 25.0, fz=0.0) == (0.0, 0.0)
    assert dugoff_forces(0.1, 0.1, -10.0, MU, C_SIGMA, C_ALPHA) == (0.0, 0.0)
