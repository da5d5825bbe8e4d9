"""The ECU's estimates of the car's speed and the road's friction, and its brake-force distribution, against
the truth: what a production ESC stands on when the driver brakes or drives hard at the limit.

The closed-loop cases are those of scenarios/ecu_at_the_limit.py (it runs and prints them all); their criteria
use the plant's true speed, sideslip and road friction, never the estimates'.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import scenario_scripts
from evesc import api
from evesc.control import esc, estimation
from evesc.physics.body import axle_loads
from evesc.physics.parameters import EscParams, ParameterError
from evesc.physics.tyre import dugoff_forces

ROOT = Path(__file__).resolve().parents[1]
G = 9.8


CASES = scenario_scripts.load("ecu_at_the_limit")


@pytest.fixture(scope="module")
def run_case(built_fmus):
    """Runs one of the cases in co-simulation on the session's FMUs: (scenario, result)."""
    def run(name: str, *extra: str):
        path, overrides = CASES.CASES[name]
        scn = api.load_scenario(ROOT / "scenarios" / path, [*overrides, *extra])
        return scn, api.run(scn, mode="cosim", fmu_dir=built_fmus)
    return run


# --------------------------------------------------------------------------- the speed estimate, open loop

def drive_ecu(params, seconds: float, vx_of_t, omega_of_t, ax: float, drive: float, brake: float):
    """The ECU sampled every 10 ms for `seconds` on a straight road: the car's true speed vx_of_t(t), its four
    wheels at omega_of_t(t, vx), the accelerometer reading ax; returns the (time, true vx, vx_est) samples."""
    p_esc = EscParams()
    state = esc.EcuState()
    rows = []
    for k in range(int(round(seconds / 0.01)) + 1):
        t = 0.01 * k
        vx = vx_of_t(t)
        omegas = omega_of_t(t, vx)
        state, out = esc.sample(state, t, (0.0, 0.0, 0.0, ax, *omegas, drive, brake), params, p_esc)
        rows.append((t, vx, dict(zip(esc.OUTPUT_NAMES, out))["vx_est"]))
    return rows


def test_speed_estimate_holds_through_full_lock(params):
    """All four wheels locked 0.1 s into a stop at 7 m/s^2 from 20 m/s: no wheel speed is the car's, and the
    estimate follows the accelerometer's integral (the middle two wheels would say 0)."""
    radius = params.wheel.wheel_radius
    rows = drive_ecu(params, 2.5, lambda t: 20.0 - 7.0 * t,
                     lambda t, vx: (vx / radius,) * 4 if t < 0.1 else (0.0,) * 4, -7.0, 0.0, 8000.0)
    for t, vx, vx_est in rows:
        assert abs(vx_est - vx) <= max(0.05 * vx, 0.3), (t, vx, vx_est)


def test_speed_estimate_holds_through_full_spin(params):
    """Full throttle with all four wheels spinning at three times the road speed while the car gains 1.5 m/s^2:
    the estimate follows the car, not the wheels."""
    radius = params.wheel.wheel_radius
    rows = drive_ecu(params, 3.0, lambda t: 10.0 + 1.5 * t,
                     lambda t, vx: (vx / radius,) * 4 if t < 0.1 else (3.0 * vx / radius,) * 4, 1.5, 3600.0, 0.0)
    for t, vx, vx_est in rows:
        assert abs(vx_est - vx) <= max(0.05 * vx, 0.3), (t, vx, vx_est)


def test_speed_estimate_is_pulled_up_by_a_rolling_wheel(params):
    """An accelerometer that reads 1 m/s^2 too much deceleration (a downhill grade it cannot see): while one
    wheel rolls freely, the wheels keep the estimate on the car's speed."""
    radius = params.wheel.wheel_radius
    rows = drive_ecu(params, 3.0, lambda t: 20.0 - 2.0 * t, lambda t, vx: (vx / radius,) * 4, -3.0, 0.0, 0.0)
    assert all(abs(vx_est - vx) < 0.05 for _, vx, vx_est in rows[20:])


def test_braked_wheels_bound_the_speed_from_below_and_driven_ones_from_above():
    """Two braked wheels at 18 and 17 m/s, two driven at 23 and 25: the car is between 18 and 23. A prediction
    just outside is pulled in; one inside stays (neither kind of wheel is the car's speed)."""
    p_esc = EscParams()
    speeds = (18.0, 23.0, 17.0, 25.0)
    torques = (-800.0, 600.0, -800.0, 600.0)
    assert 17.8 < estimation.reference_speed(17.8, 0.01, 0.0, 0.0, 0.0, speeds, torques, p_esc) <= 18.0
    assert 23.0 <= estimation.reference_speed(23.5, 0.01, 0.0, 0.0, 0.0, speeds, torques, p_esc) < 23.5
    assert estimation.reference_speed(20.0, 0.01, 0.0, 0.0, 0.0, speeds, torques, p_esc) == pytest.approx(20.0)


# --------------------------------------------------------------------------- the friction estimate, open loop

@pytest.mark.parametrize("mu", [0.1, 0.3, 0.5, 0.85])
@pytest.mark.parametrize("alpha", [0.05, 0.1])
def test_dugoff_inversion_recovers_the_friction_of_a_saturated_axle(mu, alpha):
    """An axle whose force is Dugoff's at friction mu, well past its linear range: the inversion gives mu back."""
    fz, c = 7000.0, 160000.0
    _, fy = dugoff_forces(0.0, math.tan(alpha), fz, mu, 40000.0, c)
    found, observed = estimation._axle_friction(fy, math.tan(alpha), c, fz)
    assert observed
    assert found == pytest.approx(mu, rel=1e-9)


def test_linear_tyres_prove_only_a_lower_bound():
    """A force equal to the linear one (lambda >= 1) says only mu Fz >= 2 C tan(alpha)."""
    fz, c, tan_alpha = 7000.0, 160000.0, 0.005
    found, observed = estimation._axle_friction(c * tan_alpha, tan_alpha, c, fz)
    assert not observed
    assert found == pytest.approx(2.0 * c * tan_alpha / fz)


def steady_friction_estimate(params, prior: float, start: float, seconds: float, ax: float, ay: float,
                             yaw_rate: float, delta: float) -> float:
    """The friction estimate after `seconds` of 10 ms samples of steady sensors at 20 m/s, no slip."""
    p_esc = EscParams(mu_estimate=prior)
    mu = start
    for _ in range(round(seconds / 0.01)):
        mu = estimation.friction_estimate(mu, 0.01, ax, ay, yaw_rate, 0.0, delta, 20.0, 0.0, (0.0,) * 4, params,
                                          p_esc)
    return mu


def test_friction_estimate_keeps_its_prior_far_from_the_limit(params):
    """Straight cruising and a gentle turn show nothing of the road: the estimate stays where it started."""
    assert steady_friction_estimate(params, 0.9, 0.9, 2.0, -0.2, 1.0, 0.05, 0.003) == 0.9


def test_friction_estimate_never_rises_above_its_prior(params):
    """A car using 0.9 g on a road the ECU began by thinking 0.6: the estimate rises to its prior, no further."""
    mu = steady_friction_estimate(params, 0.6, 0.3, 3.0, -3.0, 8.3, 0.4, 0.05)
    assert mu == pytest.approx(0.6, rel=1e-6)
    assert mu <= 0.6


@pytest.mark.parametrize("name,value", [("speed_correction_time", 0.0), ("speed_plausible_share", 1.5),
                                        ("friction_time_constant", -1.0), ("friction_slip_threshold", 0.0),
                                        ("sideslip_margin", 0.9), ("speed_free_torque", -5.0)])
def test_new_calibration_is_range_checked(name, value):
    with pytest.raises(ParameterError, match=f"EscParams.{name}: .* out of range"):
        EscParams(**{name: value})


# --------------------------------------------------------------------------- brake-force distribution

@pytest.mark.parametrize("mu", [0.3, 0.85])
def test_ebd_shares_the_brake_by_the_axle_loads_at_the_limit(params, mu):
    """At full braking (deceleration mu g) each axle brakes with the same share of its load: the ideal
    distribution, with which neither axle locks before the other."""
    b = params.body
    share = esc.brake_front_share(-mu * G, 10000.0, params, mu)
    front, rear = axle_loads(b, -mu * G, 0.0, 0.0)
    assert share / front == pytest.approx((1.0 - share) / rear, rel=1e-12)
    # More front share than the static load share: the load moves forward.
    assert share > b.lr / b.wheelbase


def test_no_correction_brakes_a_wheel_past_its_peak(params):
    """Against understeer the inner rear wheel is braked, unless it already slips past its friction peak."""
    p_esc = EscParams()
    omegas = (70.0,) * 4
    rolling = esc.allocate(3000.0, 0.3, 6.0, omegas, 0.0, 0.0, params, p_esc, 0.85, 0.0, (0.0,) * 4)
    locking = esc.allocate(3000.0, 0.3, 6.0, omegas, 0.0, 0.0, params, p_esc, 0.85, 0.0, (0.0, 0.0, -0.3, 0.0))
    assert rolling[1][2] > 0.0 or rolling[0][2] < 0.0      # a rolling inner rear wheel is braked
    assert locking[1][2] == 0.0 and locking[0][2] == 0.0   # a locking one is not


# --------------------------------------------------------------------------- closed loop, against the truth

def speed_error_share(result) -> float:
    vx = result["vx"]
    moving = vx > 2.0
    return float(np.max(np.abs(result["vx_est"] - vx)[moving] / np.maximum(0.05 * vx, 0.3)[moving]))


@pytest.mark.parametrize("esc_on", [True, False])
@pytest.mark.parametrize("name", [*CASES.LIBRARY, "wet_braking_turn_2000", "wet_braking_turn_4000",
                                  "snow_throttle_turn"])
def test_speed_estimate_within_5_percent(run_case, name, esc_on):
    """Within 5 % of the true speed, or 0.3 m/s where that is larger, while the car is above 2 m/s: the scenario
    library, a wet turn braked hard (2000 and 4000 N m) and a snow turn at full throttle, with the ESC and
    without it (the ECU estimates all the same, the car then sliding and spinning)."""
    _, result = run_case(name, f"esc.enabled={str(esc_on).lower()}")
    assert speed_error_share(result) <= 1.0


def test_friction_jump_from_dry_to_ice_in_a_turn(run_case):
    """Dry to ice in a turn at 80 km/h: from 1 s after the front wheels reach the ice the estimate is within 0.05
    of the ice's 0.1 and the sideslip within atan(0.02 mu g) at the ice's friction."""
    scn, result = run_case("friction_jump_dry_ice")
    m = CASES.measure(result, scn)
    assert m["mu_est_error_after"] <= 0.05
    assert m["sideslip_after"] <= m["patch_bound"]
    # On the dry part the estimate did not take the road for worse than it is.
    before = result["x"] + scn.vehicle.body.lf < scn.road.patch_x_start
    assert np.min(result["mu_est"][before]) >= 0.75


@pytest.mark.parametrize("name", ["steady_turn_ice", "steady_turn_snow", "ice_mu_0.08"])
def test_low_friction_turns_hold_the_sideslip_bound_without_being_told_the_friction(run_case, name):
    scn, result = run_case(name)
    m = CASES.measure(result, scn)
    assert scn.esc.mu_estimate == EscParams().mu_estimate      # told nothing of the road
    assert m["max_sideslip"] <= m["bound"]
    assert abs(result["mu_est"][-1] - scn.road.mu) <= 0.05


@pytest.mark.parametrize("torque", [3450, 3800])
def test_emergency_stop_with_a_slight_steer_keeps_its_heading(run_case, torque):
    """From 80 km/h on dry with the steering wheel at 2.75 deg and about 1.0 and 1.1 times the torque the road can
    take: less than 10 deg of heading change to standstill; no rear wheel locks before a front one."""
    scn, result = run_case(f"stop_dry_{torque}")
    psi = result["psi"]
    assert math.degrees(np.max(np.abs(psi - psi[0]))) < 10.0
    radius = scn.vehicle.wheel.wheel_radius
    t, vx = result.time, result["vx"]

    def first_lock(wheel):
        locked = (result[f"omega_{wheel}"] * radius < 0.05 * vx) & (vx > 5.0)
        return t[np.argmax(locked)] if locked.any() else math.inf
    assert min(first_lock("rl"), first_lock("rr")) >= min(first_lock("fl"), first_lock("fr"))



@pytest.mark.parametrize("name, esc_on", [("sine_with_dwell", True), ("lane_change", True), ("lane_change", False),
                                          ("lane_change_wet", True), ("lane_change_wet", False)])
def test_friction_estimate_does_not_take_a_transient_for_ice(built_fmus, name, esc_on):
    """The sine with dwell and the double lane changes swing the car from one limit to the other. The axles'
    forces reverse and the sideslip estimate lags: no reason to think the road slicker than it is. The estimate
    stays above three quarters of the road's friction throughout (without the ESC too: the ECU estimates all
    the same; not the sine with dwell without it, where the car spins on sliding tyres)."""
    scn = api.load_scenario(ROOT / "scenarios" / f"{name}.toml", [f"esc.enabled={str(esc_on).lower()}"])
    result = api.run(scn, mode="cosim", fmu_dir=built_fmus)
    assert np.min(result["mu_est"]) >= 0.75 * scn.road.mu
