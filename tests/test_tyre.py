"""Dugoff tyre (paper eqs 7-8) with load-sensitive stiffness and friction and a slip-dependent friction fall:
friction limit, symmetry, slip definitions, linear range, load sensitivity, the mu-slip curves of every Table 1
surface, lock, standstill, reversing, parameter checks.

Every expected value is computed here from the formulas written out in this file, never by calling the
function under test.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from evesc.physics.parameters import SURFACES, ParameterError, TyreParams, VehicleParams
from evesc.physics.tyre import (
    cornering_stiffness,
    dugoff_forces,
    friction,
    friction_load_factor,
    slip_angle,
    slip_angle_tan,
    slip_ratio,
    slip_stiffness,
    transient_tyre_forces,
    tyre_forces,
)

pytestmark = pytest.mark.pure_python

TYRE = TyreParams()
FZ0 = VehicleParams().nominal_load          # N, m g / 4: the load at which the parameters hold exactly
C_SIGMA = TYRE.c_sigma                      # N
C_ALPHA = TYRE.c_alpha                      # N/rad, paper Table 3
P_KY2 = TYRE.cornering_stiffness_peak_load
P_KX3 = TYRE.slip_stiffness_load_exponent
P_D2 = TYRE.friction_load_sensitivity
FALL_SLIP = TYRE.friction_fall_slip
V_MIN = TYRE.slip_min_speed
MU, MU_SLIDING = SURFACES["paper"]          # 0.8 / 0.75
PAPER_C_SIGMA = 20000.0                     # N, paper Table 3


def forces(v_long, v_lat, contact, fz=FZ0, mu=MU, mu_sliding=MU_SLIDING, tyre=TYRE):
    return tyre_forces(v_long, v_lat, contact, fz, FZ0, mu, mu_sliding, tyre)


# --------------------------------------------------------------------------- the model, written out independently

def expected_load_factor(fz, p_d2=P_D2):
    """Pacejka 4.E13: mu(Fz) / mu(Fz0) = 1 + p_D2 (Fz - Fz0) / Fz0, never negative."""
    return max(0.0, 1.0 + p_d2 * (fz / FZ0 - 1.0))


def expected_friction(mu_peak, mu_sliding, s, fall=FALL_SLIP):
    """Peak up to s = fall, then 1 - 3u^2 + 2u^3 of the way from sliding to peak, sliding from s = 1 on."""
    if s <= fall:
        return mu_peak
    if s >= 1.0:
        return mu_sliding
    u = (s - fall) / (1.0 - fall)
    return mu_sliding + (mu_peak - mu_sliding) * (1.0 - 3.0 * u ** 2 + 2.0 * u ** 3)


def expected_mu(fz, s, mu_peak=MU, mu_sliding=MU_SLIDING):
    load = expected_load_factor(fz)
    return expected_friction(mu_peak * load, mu_sliding * load, s)


def expected_cornering_stiffness(fz, c_alpha=C_ALPHA, p_ky2=P_KY2):
    """Pacejka 4.E25 with sin(2 atan x) = 2x / (1 + x^2), normalised to c_alpha at Fz0."""
    def shape(x):
        return 2.0 * x / (1.0 + x * x)
    return c_alpha * shape(fz / (p_ky2 * FZ0)) / shape(1.0 / p_ky2)


def expected_slip_stiffness(fz, c_sigma=C_SIGMA, p_kx3=P_KX3):
    """Pacejka 4.E15 (p_Kx2 = 0): C_s Fz / Fz0 exp(p_Kx3 (Fz - Fz0) / Fz0)."""
    return c_sigma * fz / FZ0 * math.exp(p_kx3 * (fz / FZ0 - 1.0))


def expected_combined_slip(v_long, v_lat, contact):
    """sqrt(sigma^2 + tan^2 alpha) from the kinematics; |sigma| capped at 1 (lock / full spin)."""
    sigma = min(1.0, abs(contact - v_long) / max(abs(v_long), abs(contact), V_MIN))
    tan_alpha = v_lat / max(abs(v_long), V_MIN)
    return math.hypot(sigma, tan_alpha)


# --------------------------------------------------------------------------- curves at the nominal load

SLIPS = [i / 1000.0 for i in range(1001)]                       # braking / traction slip ratio 0 .. 1
ANGLES = [math.radians(i * 0.025) for i in range(1, 1201)]      # slip angle 0.025 .. 30 deg


def braking_curve(mu, mu_sliding, v, tyre=TYRE, fz=FZ0):
    """|Fx| / Fz against braking slip s = -sigma, wheel kinematics contact = (1 + sigma) v = (1 - s) v."""
    return [-forces(v, 0.0, (1.0 - s) * v, fz, mu, mu_sliding, tyre)[0] / fz for s in SLIPS]


def traction_curve(mu, mu_sliding, v, tyre=TYRE):
    """Fx / Fz against traction slip sigma = (r w - v) / (r w), contact = v / (1 - sigma), sigma < 1."""
    return [forces(v, 0.0, v / (1.0 - s), FZ0, mu, mu_sliding, tyre)[0] / FZ0 for s in SLIPS[:-1]]


def lateral_curve(mu, mu_sliding, v, fz=FZ0):
    """|Fy| / Fz against a pure slip angle (wheel rolling freely)."""
    return [-forces(v, v * math.tan(a), v, fz, mu, mu_sliding)[1] / fz for a in ANGLES]


finite = dict(allow_nan=False, allow_infinity=False)
speeds = st.floats(-40.0, 40.0, **finite)
# 0 or 1 mN up to the whole car's weight on one wheel; vanishing loads have their own test
loads = st.one_of(st.just(0.0), st.floats(1e-3, 4.0 * FZ0, **finite))
frictions = st.floats(0.05, 2.0, **finite)
stiffnesses = st.floats(1000.0, 200000.0, **finite)
surfaces = pytest.mark.parametrize("surface", sorted(SURFACES))
travel_speeds = pytest.mark.parametrize("v", [10.0, 20.0, 30.0])


# --------------------------------------------------------------------------- friction limit

@settings(max_examples=400, deadline=None)
@given(sigma=st.floats(-1.0, 1.0, **finite), tan_alpha=st.floats(-3.0, 3.0, **finite), fz=loads,
       mu=frictions, c_sigma=stiffnesses, c_alpha=stiffnesses)
def test_dugoff_force_never_exceeds_friction_circle(sigma, tan_alpha, fz, mu, c_sigma, c_alpha):
    fx, fy = dugoff_forces(sigma, tan_alpha, fz, mu, c_sigma, c_alpha)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert math.hypot(fx, fy) <= mu * fz * (1.0 + 1e-12) + 1e-9


@pytest.mark.parametrize("sigma, tan_alpha", [
    (0.01, 0.0), (-0.05, 0.0), (-0.3, 0.0), (-0.9, 0.0), (0.5, 0.0), (0.0, 0.02), (0.0, -0.2), (0.0, 1.0),
    (-0.1, 0.05), (-0.6, -0.4), (0.2, 0.3), (-0.99, 0.01)])
def test_dugoff_forces_are_the_papers_equations_7_and_8(sigma, tan_alpha):
    """The uncancelled law: Fx = C_s sigma / (1 + sigma) f, Fy = -C_a tan(alpha) / (1 + sigma) f,
    lambda = mu Fz (1 + sigma) / (2 sqrt((C_s sigma)^2 + (C_a tan alpha)^2)), f = lambda (2 - lambda) below 1."""
    lam = MU * FZ0 * (1.0 + sigma) / (2.0 * math.sqrt((C_SIGMA * sigma) ** 2 + (C_ALPHA * tan_alpha) ** 2))
    f = lam * (2.0 - lam) if lam < 1.0 else 1.0
    fx, fy = dugoff_forces(sigma, tan_alpha, FZ0, MU, C_SIGMA, C_ALPHA)
    assert fx == pytest.approx(C_SIGMA * sigma / (1.0 + sigma) * f, rel=1e-12, abs=1e-12)
    assert fy == pytest.approx(-C_ALPHA * tan_alpha / (1.0 + sigma) * f, rel=1e-12, abs=1e-12)


def test_tyre_force_within_load_and_slip_dependent_friction_circle_on_a_grid():
    """Every combination of travel speed, wheel speed, lateral slip and load: |F| <= mu(Fz, s) Fz, with
    mu(Fz, s) the load- and combined-slip-dependent friction written out above."""
    checked = 0
    for v_long in (-30.0, -5.0, -0.3, 0.0, 0.2, 1.0, 10.0, 30.0):
        for contact_over_v in (-1.0, 0.0, 0.5, 0.9, 0.99, 1.0, 1.01, 1.2, 2.0):
            contact = contact_over_v * v_long if v_long else contact_over_v * 3.0
            for v_lat in (-10.0, -1.0, -0.05, 0.0, 0.05, 1.0, 10.0):
                for fz in (0.0, 0.15 * FZ0, FZ0, 2.0 * FZ0, 4.0 * FZ0):
                    fx, fy = forces(v_long, v_lat, contact, fz)
                    s = expected_combined_slip(v_long, v_lat, contact)
                    mu_now = expected_mu(fz, s)
                    assert math.isfinite(fx) and math.isfinite(fy)
                    assert math.hypot(fx, fy) <= mu_now * fz * (1.0 + 1e-12) + 1e-9
                    # Friction dissipates: no force along the patch's sliding velocity.
                    assert fx * (v_long - contact) <= 1e-9 * max(fz, 1.0)
                    assert fy * v_lat <= 1e-9 * max(fz, 1.0)
                    if fz == 0.0:
                        assert (fx, fy) == (0.0, 0.0)              # no load, no force
                    elif s > 0.0:
                        assert math.hypot(fx, fy) > 0.0            # a loaded patch that slides is resisted
                    else:
                        assert (fx, fy) == (0.0, 0.0)              # rolling freely: no force
                    if fz > 0.0 and abs(v_long) >= V_MIN and contact_over_v == 0.0:
                        # a locked wheel (sigma = -1) slides fully: the force sits on the friction circle
                        # of the sliding friction at this load
                        assert s >= 1.0
                        assert math.hypot(fx, fy) == pytest.approx(
                            MU_SLIDING * expected_load_factor(fz) * fz, rel=1e-9)
                    checked += 1
    assert checked == 8 * 9 * 7 * 5


@settings(max_examples=300, deadline=None)
@given(v_long=speeds, v_lat=speeds, contact=speeds, fz=loads, mu=st.floats(0.05, 1.2, **finite),
       fraction=st.floats(0.5, 1.0, **finite))
def test_tyre_force_within_friction_circle_by_hypothesis(v_long, v_lat, contact, fz, mu, fraction):
    mu_sliding = fraction * mu
    fx, fy = forces(v_long, v_lat, contact, fz, mu, mu_sliding)
    assert math.isfinite(fx) and math.isfinite(fy)
    s = expected_combined_slip(v_long, v_lat, contact)
    bound = expected_mu(fz, s, mu, mu_sliding) * fz
    assert math.hypot(fx, fy) <= bound * (1.0 + 1e-12) + 1e-9


@settings(max_examples=300, deadline=None)
@given(v_long=speeds, v_lat=speeds, contact=speeds, fz=loads)
def test_tyre_force_opposes_sliding_of_the_contact_patch(v_long, v_lat, contact, fz):
    """Friction dissipates: the force on the tyre never points along the patch's sliding velocity."""
    fx, fy = forces(v_long, v_lat, contact, fz)
    sliding_x, sliding_y = v_long - contact, v_lat
    assert fx * sliding_x <= 1e-9 * max(fz, 1.0)
    assert fy * sliding_y <= 1e-9 * max(fz, 1.0)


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
    fx_rev_brake, _ = forces(-20.0, 0.0, -19.0)   # reversing, braked
    assert fx_rev_brake > 0.0


def test_lateral_force_opposes_lateral_sliding():
    """Wheel centre sliding to its left (v_lat > 0) -> force to the right; so a left-steered wheel pulls left."""
    _, fy = forces(20.0, 1.0, 20.0)
    assert fy < 0.0
    _, fy = forces(20.0, -1.0, 20.0)
    assert fy > 0.0


# --------------------------------------------------------------------------- slip definitions, linear range

def test_slip_ratio_is_rajamanis_traction_and_braking_definitions():
    v = 20.0
    assert slip_ratio(v, 21.0, V_MIN) == pytest.approx((21.0 - v) / 21.0, rel=1e-14)   # traction: / (r w)
    assert slip_ratio(v, 19.0, V_MIN) == pytest.approx((19.0 - v) / v, rel=1e-14)      # braking: / v
    assert slip_ratio(v, 0.0, V_MIN) == -1.0                                          # locked
    assert slip_ratio(v, v, V_MIN) == 0.0
    assert slip_ratio(0.0, 0.2, V_MIN) == pytest.approx(0.2 / V_MIN, rel=1e-14)         # regularised at rest
    assert slip_angle_tan(v, 2.0, V_MIN) == pytest.approx(2.0 / v, rel=1e-14)
    assert slip_angle(v, v, V_MIN) == pytest.approx(math.pi / 4.0, rel=1e-14)
    assert slip_angle(0.0, 1.0, V_MIN) == pytest.approx(math.atan(1.0 / V_MIN), rel=1e-14)


@pytest.mark.parametrize("fz", [1500.0, FZ0, 8000.0])
def test_small_slip_ratio_slope_of_dugoff_is_its_c_sigma(fz):
    h = 1e-4
    fx_plus, _ = dugoff_forces(h, 0.0, fz, MU, C_SIGMA, C_ALPHA)
    fx_minus, _ = dugoff_forces(-h, 0.0, fz, MU, C_SIGMA, C_ALPHA)
    assert (fx_plus - fx_minus) / (2 * h) == pytest.approx(C_SIGMA, rel=1e-6)


@pytest.mark.parametrize("v_long", [5.0, 20.0, 35.0])
@pytest.mark.parametrize("load", [0.5, 1.0, 2.0])
def test_small_slip_ratio_slope_is_the_load_dependent_slip_stiffness(v_long, load):
    """Through tyre_forces: wheel spun 0.01 % faster / slower than free rolling."""
    fz, h = load * FZ0, 1e-4
    fx_drive, _ = forces(v_long, 0.0, v_long / (1.0 - h), fz)   # traction: sigma = (r w - v) / (r w) = h
    fx_brake, _ = forces(v_long, 0.0, v_long * (1.0 - h), fz)   # braking: sigma = (r w - v) / v = -h
    assert (fx_drive - fx_brake) / (2 * h) == pytest.approx(expected_slip_stiffness(fz), rel=1e-6)


@pytest.mark.parametrize("v_long", [5.0, 20.0, 35.0])
@pytest.mark.parametrize("load", [0.5, 1.0, 2.0])
def test_small_slip_angle_slope_is_minus_the_load_dependent_cornering_stiffness(v_long, load):
    fz, h = load * FZ0, 1e-4  # rad
    _, fy_plus = forces(v_long, v_long * math.tan(h), v_long, fz)
    _, fy_minus = forces(v_long, -v_long * math.tan(h), v_long, fz)
    assert (fy_plus - fy_minus) / (2 * h) == pytest.approx(-expected_cornering_stiffness(fz), rel=1e-6)


def test_small_slip_slopes_at_the_nominal_load_are_exactly_c_sigma_and_c_alpha():
    h = 1e-5
    fx_drive, _ = forces(20.0, 0.0, 20.0 / (1.0 - h))
    fx_brake, _ = forces(20.0, 0.0, 20.0 * (1.0 - h))
    assert (fx_drive - fx_brake) / (2 * h) == pytest.approx(C_SIGMA, rel=1e-8)
    _, fy_plus = forces(20.0, 20.0 * h, 20.0)       # tan(alpha) = h
    assert fy_plus / h == pytest.approx(-C_ALPHA, rel=1e-12)


# --------------------------------------------------------------------------- load sensitivity

@pytest.mark.parametrize("fz0", [FZ0, 2000.0, 5000.0])
def test_stiffnesses_and_friction_at_the_nominal_load_are_exactly_the_parameters(fz0):
    for tyre in (TYRE, TyreParams(cornering_stiffness_peak_load=1.3, slip_stiffness_load_exponent=-1.0,
                                  friction_load_sensitivity=-0.3, c_sigma=55000.0, c_alpha=60000.0)):
        assert cornering_stiffness(fz0, fz0, tyre) == pytest.approx(tyre.c_alpha, rel=1e-14)
        assert slip_stiffness(fz0, fz0, tyre) == pytest.approx(tyre.c_sigma, rel=1e-14)
        assert friction_load_factor(fz0, fz0, tyre) == 1.0


@pytest.mark.parametrize("load", [0.0, 0.25, 0.5, 0.9, 1.1, 1.5, 2.0, 3.0, 4.0])
def test_stiffnesses_and_friction_follow_pacejkas_load_laws(load):
    fz = load * FZ0
    assert cornering_stiffness(fz, FZ0, TYRE) == pytest.approx(expected_cornering_stiffness(fz), rel=1e-12,
                                                               abs=1e-9)
    assert slip_stiffness(fz, FZ0, TYRE) == pytest.approx(expected_slip_stiffness(fz), rel=1e-12, abs=1e-9)
    assert friction_load_factor(fz, FZ0, TYRE) == pytest.approx(expected_load_factor(fz), rel=1e-12)


def test_cornering_stiffness_grows_less_than_proportionally_with_load():
    c1 = cornering_stiffness(FZ0, FZ0, TYRE)
    assert cornering_stiffness(2.0 * FZ0, FZ0, TYRE) < 2.0 * c1
    assert cornering_stiffness(0.5 * FZ0, FZ0, TYRE) > 0.5 * c1
    assert cornering_stiffness(1.5 * FZ0, FZ0, TYRE) > c1                 # still more grip stiffness per tyre
    # so per newton of load it falls: a loaded tyre needs a larger slip angle for the same Fy / Fz
    per_newton = [cornering_stiffness(x * FZ0, FZ0, TYRE) / (x * FZ0) for x in (0.25, 0.5, 1.0, 1.5, 2.0, 3.0)]
    assert all(a > b for a, b in zip(per_newton, per_newton[1:]))
    # the slip stiffness too (p_Kx3 < 0)
    assert slip_stiffness(2.0 * FZ0, FZ0, TYRE) < 2.0 * slip_stiffness(FZ0, FZ0, TYRE)
    assert slip_stiffness(0.5 * FZ0, FZ0, TYRE) > 0.5 * slip_stiffness(FZ0, FZ0, TYRE)


@pytest.mark.parametrize("p_ky2", [1.3, 2.0, 3.0])
def test_cornering_stiffness_peaks_at_p_ky2_times_the_nominal_load(p_ky2):
    tyre = dataclasses.replace(TYRE, cornering_stiffness_peak_load=p_ky2)
    peak_load = p_ky2 * FZ0
    peak = cornering_stiffness(peak_load, FZ0, tyre)
    # sin(2 atan 1) = 1: the peak is c_alpha / sin(2 atan(1 / p_Ky2)) = c_alpha (1 + p^-2) / (2 / p)
    assert peak == pytest.approx(C_ALPHA * (1.0 + p_ky2 ** -2) / (2.0 / p_ky2), rel=1e-12)
    for step in (0.9, 0.99, 0.999, 1.001, 1.01, 1.1, 1.5):
        assert cornering_stiffness(step * peak_load, FZ0, tyre) < peak
    below = [cornering_stiffness(x * peak_load, FZ0, tyre) for x in (0.2, 0.4, 0.6, 0.8, 1.0)]
    above = [cornering_stiffness(x * peak_load, FZ0, tyre) for x in (1.0, 1.2, 1.5, 2.0)]
    assert all(a < b for a, b in zip(below, below[1:]))
    assert all(a > b for a, b in zip(above, above[1:]))


def test_friction_coefficient_falls_with_load():
    factors = [friction_load_factor(x * FZ0, FZ0, TYRE) for x in (0.25, 0.5, 1.0, 1.5, 2.0, 4.0)]
    assert all(a > b for a, b in zip(factors, factors[1:]))
    assert friction_load_factor(2.0 * FZ0, FZ0, TYRE) == pytest.approx(1.0 + P_D2, rel=1e-14)
    # seen through the tyre: a locked wheel slides at mu_sliding (1 + p_D2 dfz) at each load
    locked = [(x, -forces(20.0, 0.0, 0.0, x * FZ0)[0] / (x * FZ0)) for x in (0.5, 1.0, 2.0)]
    for x, mu_x in locked:
        assert mu_x == pytest.approx(MU_SLIDING * (1.0 + P_D2 * (x - 1.0)), rel=1e-12)
    assert locked[0][1] > locked[1][1] > locked[2][1]


@pytest.mark.parametrize("transfer", [0.2, 0.5, 0.8])
def test_axle_grip_per_newton_falls_with_lateral_load_transfer(transfer):
    """Two tyres at Fz0 +- dF carry the same load as two at Fz0 but less total lateral force: both by their
    friction limits (sum of mu(Fz) Fz, written out) and by the peaks of their slip-angle curves."""
    mu, mu_sliding = SURFACES["asphalt_dry"]
    outer, inner = (1.0 + transfer) * FZ0, (1.0 - transfer) * FZ0

    def limit(fz):
        return mu * (1.0 + P_D2 * (fz / FZ0 - 1.0)) * fz

    assert limit(outer) + limit(inner) < 2.0 * limit(FZ0)

    def peak(fz):
        return max(lateral_curve(mu, mu_sliding, 20.0, fz)) * fz

    even, shifted = 2.0 * peak(FZ0), peak(outer) + peak(inner)
    assert shifted < even
    # and by about the limit's loss (2 mu p_D2 dF^2 / Fz0 of 2 mu Fz0), not by a rounding error
    assert 1.0 - shifted / even > 0.5 * (-P_D2) * transfer ** 2


# --------------------------------------------------------------------------- mu-slip curves

@surfaces
@travel_speeds
def test_braking_mu_slip_curve_reaches_the_peak_and_slides_at_lock(surface, v):
    mu, mu_sliding = SURFACES[surface]
    curve = braking_curve(mu, mu_sliding, v)
    assert curve[0] == 0.0                                      # free rolling
    assert max(curve) >= 0.97 * mu
    assert max(curve) <= mu * (1.0 + 1e-12)
    assert SLIPS[-1] == 1.0                                     # sigma = -1
    assert curve[-1] == pytest.approx(mu_sliding, rel=1e-12)


@surfaces
@travel_speeds
def test_traction_mu_slip_curve_reaches_the_peak(surface, v):
    mu, mu_sliding = SURFACES[surface]
    curve = traction_curve(mu, mu_sliding, v)
    assert max(curve) >= 0.95 * mu
    assert max(curve) <= mu * (1.0 + 1e-12)


@surfaces
@travel_speeds
def test_lateral_force_curve_reaches_the_peak(surface, v):
    mu, mu_sliding = SURFACES[surface]
    curve = lateral_curve(mu, mu_sliding, v)
    assert max(curve) >= 0.95 * mu
    assert max(curve) <= mu * (1.0 + 1e-12)
    # the optimum is a finite slip angle, not the end of the sweep
    assert curve.index(max(curve)) < len(curve) - 1


@surfaces
def test_braking_curve_has_an_interior_maximum_above_the_locked_value(surface):
    """Why ABS exists: the tyre brakes harder at some slip strictly between rolling and lock than locked."""
    mu, mu_sliding = SURFACES[surface]
    curve = braking_curve(mu, mu_sliding, 20.0)
    best = max(range(len(curve)), key=curve.__getitem__)
    assert 0.0 < SLIPS[best] < 1.0
    assert curve[best] > curve[-1]
    assert curve[best] - curve[-1] > 0.5 * (mu - mu_sliding)  # a real margin, the fall from peak to sliding
    # and the optimum is a moderate slip, where an ABS can hold the wheel (fall_slip .. 0.5)
    assert FALL_SLIP <= SLIPS[best] <= 0.5


@pytest.mark.parametrize("surface", sorted(k for k, (mu, _) in SURFACES.items() if mu >= 0.5))
def test_paper_slip_stiffness_cannot_reach_the_peak_below_30_percent_slip(surface):
    """With the paper's C_sigma = 20000 N (about 5.5 Fz0) Dugoff's tyre saturates too slowly to deliver the
    Table 1 peak at any slip an ABS would hold: why the default C_sigma departs from the paper. (On snow and
    ice, mu Fz is small enough that even 20000 N saturates in time; those are not asserted.)"""
    mu, mu_sliding = SURFACES[surface]
    paper = dataclasses.replace(TYRE, c_sigma=PAPER_C_SIGMA)
    curve = braking_curve(mu, mu_sliding, 20.0, tyre=paper)
    assert max(c for s, c in zip(SLIPS, curve) if s <= 0.3) < 0.97 * mu
    assert max(braking_curve(mu, mu_sliding, 20.0)[:301]) >= 0.97 * mu      # the default does


# --------------------------------------------------------------------------- parameters

def test_non_physical_friction_load_sensitivity_is_refused():
    """p_D2 = -0.5 makes the friction vanish at 3 Fz0, less than the whole car's weight on one wheel."""
    with pytest.raises(ParameterError, match="friction_load_sensitivity") as info:
        VehicleParams(tyre=TyreParams(friction_load_sensitivity=-0.5))
    assert info.value.name == "friction_load_sensitivity"
    VehicleParams(tyre=TyreParams(friction_load_sensitivity=-0.3))   # still positive at 4 Fz0: accepted


# --------------------------------------------------------------------------- lock, standstill, friction fall-off

@pytest.mark.parametrize("tan_alpha", [0.0, 0.05, -0.3, 1.0])
def test_locked_wheel_is_finite_and_slides_at_full_friction(tan_alpha):
    fx, fy = dugoff_forces(-1.0, tan_alpha, FZ0, MU, C_SIGMA, C_ALPHA)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert fx < 0.0
    assert math.hypot(fx, fy) == pytest.approx(MU * FZ0, rel=1e-12)
    if tan_alpha == 0.0:
        assert fy == 0.0


@pytest.mark.parametrize("v", [2.0, 20.0, 40.0])
@pytest.mark.parametrize("load", [0.5, 1.0, 2.0])
def test_locked_wheel_slides_at_the_sliding_friction_at_every_speed(v, load):
    fz = load * FZ0
    fx, fy = forces(v, 0.0, 0.0, fz)
    assert math.isfinite(fx)
    assert fx == pytest.approx(-MU_SLIDING * expected_load_factor(fz) * fz, rel=1e-12)
    assert fy == 0.0
    # locked while sliding sideways too: on the sliding friction circle
    fx, fy = forces(v, 0.2 * v, 0.0, fz)
    assert math.hypot(fx, fy) == pytest.approx(MU_SLIDING * expected_load_factor(fz) * fz, rel=1e-12)


def test_friction_holds_the_peak_then_falls_smoothly_to_sliding_at_lock():
    for s in (0.0, 0.05, FALL_SLIP, 0.2, 0.3, 0.5, 0.8, 0.99, 1.0, 1.5, 10.0):
        assert friction(MU, MU_SLIDING, s, FALL_SLIP) == pytest.approx(expected_friction(MU, MU_SLIDING, s),
                                                                       rel=1e-12)
    assert friction(MU, MU_SLIDING, FALL_SLIP, FALL_SLIP) == MU
    assert friction(MU, MU_SLIDING, 1.0, FALL_SLIP) == MU_SLIDING
    assert friction(MU, MU_SLIDING, 3.0, FALL_SLIP) == MU_SLIDING                # kept beyond lock
    grid = [i / 200.0 for i in range(401)]
    values = [friction(MU, MU_SLIDING, s, FALL_SLIP) for s in grid]
    assert all(a >= b for a, b in zip(values, values[1:]))
    assert min(values) == MU_SLIDING and max(values) == MU
    # strictly falling between the fall slip and lock
    inside = [v for s, v in zip(grid, values) if FALL_SLIP < s < 1.0]
    assert all(a > b for a, b in zip(inside, inside[1:]))
    # smooth (C1): flat where it leaves the peak and where it reaches the sliding value
    h = 1e-6
    for s in (FALL_SLIP, 1.0):
        left = (friction(MU, MU_SLIDING, s, FALL_SLIP) - friction(MU, MU_SLIDING, s - h, FALL_SLIP)) / h
        right = (friction(MU, MU_SLIDING, s + h, FALL_SLIP) - friction(MU, MU_SLIDING, s, FALL_SLIP)) / h
        assert abs(left) < 1e-4 and abs(right) < 1e-4
    # the steepest fall is the smoothstep's, 1.5 (mu - mu_sliding) / (1 - fall) at the midpoint
    mid = 0.5 * (FALL_SLIP + 1.0)
    slope = (friction(MU, MU_SLIDING, mid + h, FALL_SLIP) - friction(MU, MU_SLIDING, mid - h, FALL_SLIP)) / (2 * h)
    assert slope == pytest.approx(-1.5 * (MU - MU_SLIDING) / (1.0 - FALL_SLIP), rel=1e-6)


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
    assert math.hypot(fx, fy) <= MU * FZ0 * (1.0 + 1e-12)
    if contact > 0.0 and v_lat == 0.0 and v_long == 0.0:
        assert fx > 0.0   # a spinning wheel pushes the car forwards
    if contact < 0.0 and v_lat == 0.0 and v_long == 0.0:
        assert fx < 0.0   # and backwards when spun backwards


@pytest.mark.parametrize("fz", [1e-100, 1e-160, 1e-237, 1e-309, 5e-324])
@pytest.mark.parametrize("contact", [0.0, 19.0, 21.0])
def test_vanishing_load_gives_finite_vanishing_force(fz, contact):
    """A wheel lifting off passes through any small load; the stiffnesses scale with it, so the force must
    stay finite and within mu Fz (no 0/0 at lock when the stiffness times the slip squares to zero)."""
    fx, fy = forces(20.0, 0.5, contact, fz)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert math.hypot(fx, fy) <= MU * expected_load_factor(fz) * fz * (1.0 + 1e-9) + 1e-300  # subnormals round


def test_unloaded_wheel_gives_no_force():
    assert forces(20.0, 1.0, 25.0, fz=0.0) == (0.0, 0.0)
    assert forces(20.0, 1.0, 25.0, fz=-100.0) == (0.0, 0.0)
    assert dugoff_forces(0.1, 0.1, -10.0, MU, C_SIGMA, C_ALPHA) == (0.0, 0.0)


def test_lifted_tyre_carries_nothing_and_its_deflection_relaxes():
    """Off the ground there is no slip to feed the deflection: it decays with the rolling speed over the
    relaxation length, so a wheel spinning in the air lands undeflected (not wound up by its spin)."""
    tyre = TYRE
    for v, rw, u in ((20.0, 35.0, 0.05), (-5.0, -8.0, -0.02), (10.0, 10.0, 0.0)):
        fx, fy, rate = transient_tyre_forces(v, 0.3, rw, u, 0.0, FZ0, MU, MU_SLIDING, tyre)
        assert (fx, fy) == (0.0, 0.0)
        assert rate == pytest.approx(-max(abs(v), abs(rw)) / tyre.relaxation_length * u, rel=1e-12, abs=0.0)
        assert rate * u <= 0.0
