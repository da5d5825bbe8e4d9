"""ABS and traction control on the in-wheel motors, under the yaw control: the braking and traction tests
engineers run, against the truth (scenarios/braking_and_traction.py prints them all).

d_lim, the stop of a car whose tyres give mu_peak m g through the brake's first-order lag with the plant's drag
and rolling resistance, is computed here from that definition, not by the code under test.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import scenario_scripts
from evesc import api
from evesc.analysis import criteria
from evesc.control import slip_control
from evesc.cosim.scenario import ScenarioError
from evesc.physics.parameters import SURFACES, EscParams, ParameterError

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


BT = scenario_scripts.load("braking_and_traction")


@pytest.fixture(scope="module")
def run(built_fmus):
    def run_one(path: str, overrides=()):
        scn = api.load_scenario(SCENARIOS / path, list(overrides))
        return scn, api.run(scn, mode="cosim", fmu_dir=built_fmus)
    return run_one


def d_lim(mu: float, v0: float) -> float:
    """The stop from v0 (m/s) at mu g (1 - exp(-t / 70 ms)) plus drag and rolling resistance, integrated here
    with the trapezoidal rule at 0.1 ms."""
    m, g, cd_a_rho, f_roll, tau = 1480.0, 9.8, 0.32 * 2.0 * 1.22, 0.013, 0.07
    v, x, t, dt = v0, 0.0, 0.0, 1e-4
    while v > 0.0:
        a = mu * g * (1 - math.exp(-t / tau)) + 0.5 * cd_a_rho * v * v / m + f_roll * g
        v_next = v - a * dt
        x += 0.5 * (v + max(v_next, 0.0)) * dt
        v, t = v_next, t + dt
    return x


def test_d_lim_against_the_ideal_stop_and_the_criterion():
    """From 100 km/h: about 1.01, 0.99, 0.90 and 0.82 times v^2 / (2 mu g) on dry, wet, snow and ice."""
    v = 100 / 3.6
    for surface, share in (("asphalt_dry", 1.01), ("asphalt_wet", 0.99), ("snow", 0.90), ("ice", 0.82)):
        mu = SURFACES[surface][0]
        assert d_lim(mu, v) / (v * v / (2 * mu * 9.8)) == pytest.approx(share, abs=0.01)
    scn = api.load_scenario(SCENARIOS / "straight_stop_abs.toml")
    assert criteria.limit_stopping_distance(scn, v) == pytest.approx(d_lim(0.85, v), rel=2e-3)


# --------------------------------------------------------------------------- the controller, open loop

def test_target_share_lowers_the_wheels_that_work_against_the_moment():
    p = EscParams()
    # A clockwise moment (< 0) is opposed by braking a left wheel and by driving a right one.
    assert slip_control.target_share(1.0, -5000.0, True, p) == pytest.approx(p.slip_target_min_share)
    assert slip_control.target_share(-1.0, -5000.0, True, p) == 1.0
    assert slip_control.target_share(-1.0, -5000.0, False, p) == pytest.approx(p.slip_target_min_share)
    assert slip_control.target_share(1.0, -5000.0, False, p) == 1.0
    half = slip_control.target_share(1.0, -0.5 * p.slip_target_moment, True, p)
    assert half == pytest.approx(1.0 - 0.5 * (1.0 - p.slip_target_min_share))
    assert slip_control.target_share(1.0, 0.0, True, p) == 1.0


def test_a_locking_wheel_is_released_and_a_rolling_one_left_alone(params):
    """Braked at 1500 N m a wheel: at 30 % slip ABS takes torque away (the motor drives against the lagging
    brake), at 5 % it leaves the driver's demand."""
    p = EscParams()
    motors, brakes = [0.0] * 4, [1500.0] * 4
    fz, omegas, no_relief = (4000.0,) * 4, (70.0,) * 4, (0.0,) * 4
    model = (1500.0,) * 4
    m1, b1, r1 = slip_control.control(list(motors), list(brakes), no_relief, (-0.3, -0.05, -0.05, -0.05), model,
                                      fz, omegas, 20.0, 0.8, 0.0, 1.0, 0.01, params, p)
    assert r1[0] > 0.0 and r1[1:] == (0.0, 0.0, 0.0)
    assert b1[0] < 1500.0 and m1[0] > 0.0                 # brake eased, motor drives the wheel back
    assert b1[0] <= p.abs_brake_base_share * 0.8 * 4000.0 * params.wheel.wheel_radius
    assert (m1[1], b1[1]) == (0.0, 1500.0)
    off = EscParams(abs_enabled=False)
    m2, b2, r2 = slip_control.control(list(motors), list(brakes), no_relief, (-0.3,) * 4, model, fz, omegas,
                                      20.0, 0.8, 0.0, 1.0, 0.01, params, off)
    assert (m2, b2, r2) == (motors, brakes, (0.0,) * 4)


def test_select_low_on_the_rear_axle(params):
    """Only the rear left wheel slips too much (split mu): both rear wheels brake as it may."""
    p = EscParams()
    fz, omegas, model = (4000.0,) * 4, (70.0,) * 4, (1000.0,) * 4
    motors, brakes, reliefs = slip_control.control([0.0] * 4, [1000.0] * 4, (0.0,) * 4, (-0.05, -0.05, -0.3, -0.05),
                                                   model, fz, omegas, 20.0, 0.8, 0.0, 1.0, 0.01, params, p)
    assert motors[2] - brakes[2] == pytest.approx(motors[3] - brakes[3])
    assert motors[3] - brakes[3] > -1000.0
    assert (motors[1], brakes[1]) == (0.0, 1000.0)       # the fronts are controlled one by one


@pytest.mark.parametrize("key, value", [("abs_slip_target", 0.0), ("abs_slip_target", 0.6),
                                        ("tcs_slip_target", -0.1), ("slip_control_bandwidth", 0.0),
                                        ("abs_brake_base_share", 1.5), ("slip_target_min_share", 2.0)])
def test_slip_calibration_out_of_range_is_refused_in_one_line(key, value, tmp_path):
    with pytest.raises(ParameterError, match=f"EscParams.{key}: .* out of range"):
        EscParams(**{key: value})
    path = tmp_path / "s.toml"
    path.write_text(f"[esc]\n{key} = {value}\n")
    with pytest.raises(ScenarioError) as info:
        api.load_scenario(path)
    assert f"esc.{key}" in str(info.value) and "\n" not in str(info.value)


# --------------------------------------------------------------------------- straight stops

@pytest.mark.parametrize("surface", BT.STOP_SURFACES)
def test_abs_stops_within_10_percent_of_the_limit_and_beats_locked_wheels(run, surface):
    """From 100 km/h with a full pedal: at most 1.10 d_lim from the pedal, and shorter than with ABS off."""
    mu = SURFACES[surface][0]
    base = [*BT.STRAIGHT, f'road.surface="{surface}"', f"duration={BT.stop_duration(mu)}"]
    scn, on = run("coast_down.toml", base)
    _, off = run("coast_down.toml", [*base, "esc.abs_enabled=false"])
    (distance_on, v0), (distance_off, _) = (criteria.stopping_distance(r, BT.BRAKE_START) for r in (on, off))
    assert distance_on <= 1.10 * d_lim(mu, v0)
    assert distance_on < distance_off
    assert criteria.longest_lock(on, scn) == 0.0


def test_abs_stop_with_the_steering_wheel_at_3_deg_keeps_its_heading(run):
    scn, res = run("coast_down.toml", [*BT.STRAIGHT, 'road.surface="asphalt_dry"', "duration=6",
                                       'driver.maneuver="ramp_steer"', "driver.start_time=0.0",
                                       "driver.ramp_rate=10.0", "driver.amplitude=0.05236"])
    braking = res.time >= BT.BRAKE_START
    psi = res["psi"][braking]
    assert math.degrees(np.max(np.abs(psi - psi[0]))) < 5.0


# --------------------------------------------------------------------------- in a turn, traction, split mu

@pytest.mark.parametrize("torque", [2000, 4000])
def test_braking_in_the_wet_turn_holds_the_sideslip_and_locks_no_wheel(run, torque):
    scn, res = run("braking_in_turn_wet.toml", [f"driver.brake_torque={torque}"])
    found = criteria.criteria(res, scn)
    assert found["max_sideslip"]["pass"], found
    assert found["wheel_lock"]["value"] <= 0.2
    # Without the slip layer the same stop locks the wheels and the sideslip passes its bound at 4000 N m.
    _, bare = run("braking_in_turn_wet.toml", [f"driver.brake_torque={torque}", "esc.abs_enabled=false"])
    assert criteria.longest_lock(bare, scn) > 1.0


@pytest.mark.parametrize("surface, share", [("snow", 0.82), ("ice", 0.76)])
def test_full_throttle_accelerates_near_the_friction_limit(run, surface, share):
    """From 20 km/h: at least 0.82 mu g on snow and 0.76 mu g on ice over the first 3 s, and no slip above 0.3
    after the first 0.5 s; without traction control far less, the wheels spinning."""
    scn, res = run(f"full_throttle_{surface}.toml")
    found = criteria.criteria(res, scn)
    assert found["traction"]["value"] >= share
    assert found["drive_slip"]["value"] <= 0.3
    _, spinning = run(f"full_throttle_{surface}.toml", ["esc.tcs_enabled=false"])
    bare = criteria.criteria(spinning, scn)
    assert bare["traction"]["value"] < found["traction"]["value"] - 0.1 and bare["drive_slip"]["value"] > 0.5


def test_full_throttle_in_the_snow_turn_holds_the_sideslip(run):
    scn, res = run("paper_understeer.toml", ['road.surface="snow"', "driver.speed=11.11", "driver.amplitude=0.344",
                                             'driver.speed_control="throttle"'])
    assert criteria.criteria(res, scn)["max_sideslip"]["pass"]


@pytest.mark.parametrize("yaw_control", [True, False])
def test_split_mu_braking_passes_ece_r13h_with_and_without_the_yaw_control(run, yaw_control):
    scn, res = run("split_mu_braking_r13h.toml", [f"esc.enabled={str(yaw_control).lower()}"])
    assert scn.esc.abs_enabled
    found = criteria.criteria(res, scn)
    assert found["wheel_lock"]["value"] == 0.0
    assert found["steering_correction_2s"]["value"] <= math.radians(120.0)
    assert found["steering_correction"]["value"] <= math.radians(240.0)


def test_esc_off_leaves_the_slip_layer_on_and_the_summary_says_so(run):
    scn, res = run("straight_stop_abs.toml", ["esc.enabled=false"])
    summary = api.summarize(res, scn)
    assert summary["esc"] is False and summary["abs"] is True and summary["tcs"] is True
    assert summary["criteria"]["wheel_lock"]["pass"]
    scn, res = run("straight_stop_abs.toml", ["esc.abs_enabled=false"])
    summary = api.summarize(res, scn)
    assert summary["abs"] is False and not summary["criteria"]["wheel_lock"]["pass"]


def test_iso7975_braking_in_a_turn_holds_the_sideslip_bound_at_every_level(built_fmus):
    """ISO 7975 on dry: the 100 m circle at 5 m/s^2 found by the procedure, then braking with the steering held
    from 2 m/s^2 in steps of at most 1 m/s^2 up to full ABS braking; the sideslip within the eq. 10 bound at the
    road's friction at every level, and no wheel locked."""
    iso = scenario_scripts.load("iso7975")
    rows = iso.levels("asphalt_dry", 5.0, fmu_dir=built_fmus)
    circle = rows[0]
    assert circle["lateral_acceleration"] == pytest.approx(5.0, rel=0.02)
    decelerations = [r["mean_deceleration"] for r in rows[1:]]
    assert 1.5 <= decelerations[0] <= 2.5
    assert all(later - earlier <= 1.0 for earlier, later in zip(decelerations, decelerations[1:]))
    # Full ABS braking: at least three quarters of what the friction circle leaves beside 5 m/s^2 of turning.
    assert decelerations[-1] >= 0.75 * 0.85 * 9.8 * math.sqrt(1.0 - (5.0 / (0.85 * 9.8)) ** 2)
    for r in rows:
        assert r["max_sideslip"] <= r["bound"], r
        assert r["longest_lock"] <= 0.2, r


def test_no_harm_on_the_ci_subset(built_fmus, tmp_path):
    """Every scenario of the library at its own values and with 0.05 less friction (32 points): everything on
    never ends with a larger sideslip than max(bound, everything off) + 2 % of the bound."""
    no_harm = scenario_scripts.load("no_harm")
    results = no_harm.run_map(out=tmp_path, workers=1, subset=True, fmu_dir=built_fmus, progress=False)
    assert len(results) <= 40 and len(results) == 2 * len(no_harm.LIBRARY)
    failing = [r for r in results if not r["pass"]]
    assert not failing, failing


def test_a_car_at_rest_has_no_sideslip_to_count(run):
    """A stop ends with the car rocking on its tyres at millimetres per second, whose direction, atan2(vy, vx),
    is anything: the sideslip criteria count only while the car moves (over 1 m/s)."""
    scn, res = run("straight_stop_abs.toml")
    assert float(np.max(np.abs(res["beta"]))) > 1.0            # at rest atan2 points anywhere
    assert api.summarize(res, scn)["metrics"]["max_sideslip"] < 0.01
