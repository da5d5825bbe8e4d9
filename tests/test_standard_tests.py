"""The standard tests as engineers run them: FMVSS 126, ISO 3888-2, ISO 7401, ISO 4138, split mu, the paper's turn."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from evesc import api, cli
from evesc.analysis import criteria
from evesc.control import driver
from evesc.control.esc import steady_yaw_rate
from evesc.cosim.results import Result
from evesc.cosim.scenario import Scenario
from evesc.fmi.build import build_fmus
from evesc.physics.parameters import DriverParams
from evesc.procedures import fmvss126

SCENARIOS = Path(__file__).parents[1] / "scenarios"


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


def esc_pair(name: str, mode: str = "mono", fmu_dir=None):
    """The scenario file run with the ESC on and off: {True: (scn, result), False: (scn, result)}."""
    runs = {}
    for esc in (True, False):
        scn = api.load_scenario(SCENARIOS / f"{name}.toml", {"esc.enabled": esc})
        runs[esc] = (scn, api.run(scn, mode=mode, fmu_dir=fmu_dir))
    return runs


# --------------------------------------------------------------------------- FMVSS 126

def test_sine_with_dwell_fails_without_esc_and_passes_with_it_in_cosimulation(fmu_dir, tmp_path):
    for esc, (scn, result) in esc_pair("sine_with_dwell", "cosim", fmu_dir).items():
        out = tmp_path / f"esc_{esc}"
        api.write_run(result, scn, out)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["passed"] is esc, summary["criteria"]
        c = summary["criteria"]
        # The summary agrees with the time series as written (raw, unfiltered columns of timeseries.csv).
        series = Result.read_csv(out / "timeseries.csv")
        t = series.time
        bos, cos = c["lateral_displacement"]["bos"], c["lateral_displacement"]["cos"]
        assert bos == pytest.approx(scn.driver.start_time, abs=0.01)   # the 5 deg crossing of a 200 deg sine
        assert cos == pytest.approx(driver.completion_of_steer(scn.driver), abs=0.03)
        lateral = np.interp(bos + 1.07, t, series["y"]) - np.interp(bos, t, series["y"])
        assert c["lateral_displacement"]["value"] == pytest.approx(lateral, abs=0.01)
        yaw = -series["yaw_rate"]   # the first steer is to the left: the peak after the reversal is negative
        window = (t >= bos + 0.5 / scn.driver.frequency) & (t <= cos + 1.75)
        # The standard's 6 Hz filter rings a little at the sharp corners of the ESC's corrections.
        assert c["yaw_ratio_1s"]["yaw_rate_peak"] == pytest.approx(np.max(yaw[window]), rel=0.05)
        for key, delay in (("yaw_ratio_1s", 1.0), ("yaw_ratio_1_75s", 1.75)):
            raw_ratio = np.interp(cos + delay, t, yaw) / np.max(yaw[window])
            assert c[key]["value"] == pytest.approx(raw_ratio, abs=0.02)
        if esc:
            assert c["yaw_ratio_1s"]["value"] <= 0.35 and c["yaw_ratio_1_75s"]["value"] <= 0.20
        else:
            assert c["yaw_ratio_1s"]["value"] > 0.35   # the car without ESC spins


def test_reference_angle_gives_0_3_g_in_steady_state():
    base = fmvss126.base_scenario()
    sis = fmvss126.slowly_increasing_steer(base, 1.0)
    fit = fmvss126.regress_reference_angle(api.run(sis, mode="mono"), sis)
    assert fit["r_squared"] > 0.999   # 0.1-0.375 g is the linear range
    # Hold the steering wheel at A: the steady lateral acceleration is 0.3 g. The 13.5 deg/s ramp makes the
    # lateral acceleration lag the steering (about 0.1 s), so A comes out a little large: within 10 %.
    hold = base.with_overrides({"driver.maneuver": "constant", "driver.steer": fit["rad"] / base.driver.steering_ratio,
                                "driver.speed_control": "cruise", "duration": 4.0})
    steady = api.run(hold, mode="mono")
    ay_g = float(np.mean(steady["ay"][steady.time > 3.0])) / base.vehicle.body.gravity
    assert ay_g == pytest.approx(0.3, rel=0.10)
    assert ay_g > 0.3


def test_amplitude_series_follows_the_standard():
    deg = math.radians
    series = fmvss126.amplitude_series(deg(18.0))
    assert series[0] == pytest.approx(deg(27.0))
    assert np.allclose(np.diff(series[:-1]), deg(9.0))
    assert series[-1] == pytest.approx(deg(270.0))   # 6.5A = 117 deg < 270 deg
    assert fmvss126.amplitude_series(deg(45.0))[-1] == pytest.approx(deg(292.5))   # 6.5A
    high = fmvss126.amplitude_series(deg(50.0))
    assert high[-1] == pytest.approx(deg(300.0)) and max(high) <= deg(300.0) + 1e-12


def test_fmvss126_command_on_a_reduced_series(tmp_path):
    out = tmp_path / "fmvss126"
    assert cli.main(["fmvss126", "--mode", "mono", "--amplitudes", "1.5,6.5", "--out", str(out)]) == 0
    report = json.loads((out / "fmvss126.json").read_text())
    ref = report["reference_angle"]
    assert 10.0 < ref["deg"] < 30.0 and ref["rad"] == pytest.approx(math.radians(ref["deg"]))
    assert len(report["runs"]) == 2 * 2 * 2   # amplitudes x directions x ESC states
    for run in report["runs"]:
        assert set(run["criteria"]) == {"yaw_ratio_1s", "yaw_ratio_1_75s", "lateral_displacement"}
        assert all({"value", "limit", "pass"} <= set(c) for c in run["criteria"].values())
        assert run["criteria"]["lateral_displacement"]["required"] is (run["amplitude_over_a"] >= 5.0)
    big = {(r["esc"], r["direction"]): r for r in report["runs"] if r["amplitude_over_a"] > 6.0}
    assert big[("on", "left")]["passed"] and big[("on", "right")]["passed"]
    assert not big[("off", "left")]["passed"]
    assert report["passed"] == {"on": True, "off": False, "overall": True}
    text = (out / "report.md").read_text()
    assert "| amplitude |" in text and "ESC off, right" in text
    for name in ("yaw_rate_ratios.png", "lateral_displacement.png", "reference_angle.png"):
        assert (out / name).stat().st_size > 0 and f"]({name})" in text


# --------------------------------------------------------------------------- the paper's turn, ISO 4138, ISO 7401

def path_radius(res, start: float) -> float:
    """Arc length over the change of course angle (psi + beta) from `start` on (m): the path's own radius."""
    use = res.time >= start
    x, y, course = res["x"][use], res["y"][use], (res["psi"] + res["beta"])[use]
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))) / abs(course[-1] - course[0]))


def test_paper_understeer_the_car_understeers_and_the_esc_slows_it_onto_a_tighter_path():
    """The paper's Figs 11-12. Without the ESC: the front axle at its limit first (front slip angles beyond the
    rear ones through the steady part of the turn), the sideslip within its eq. 10 bound, the car running wide of
    the driver's wish. With it: the car slows and follows a tighter path (at least 3 % smaller radius)."""
    runs = esc_pair("paper_understeer")
    steady = {}
    for esc, (scn, res) in runs.items():
        use = res.time >= 3.0
        front = 0.5 * (np.abs(res["slip_angle_fl"]) + np.abs(res["slip_angle_fr"]))[use]
        rear = 0.5 * (np.abs(res["slip_angle_rl"]) + np.abs(res["slip_angle_rr"]))[use]
        bound = criteria.sideslip_bound(scn.vehicle, scn.esc)
        steady[esc] = dict(front=front, rear=rear, max_beta=float(np.max(np.abs(res["beta"]))), bound=bound,
                           speed=float(res["speed"][-1]), radius=path_radius(res, 3.0))
    off, on = steady[False], steady[True]
    assert np.all(off["front"] > off["rear"])                 # understeer all through the steady turn
    assert off["max_beta"] <= off["bound"]                    # no drift
    scn, res = runs[False]
    wish = steady_yaw_rate(float(res["delta"][-1]), float(res["vx"][-1]), scn.vehicle)
    assert res["yaw_rate"][-1] < 0.5 * wish                   # it runs wide of the driver's desired yaw rate
    assert on["speed"] < 0.9 * off["speed"]                   # the ECU slows the car ...
    assert on["radius"] <= 0.97 * off["radius"], (on["radius"], off["radius"])   # ... onto a tighter path
    assert on["max_beta"] <= on["bound"]


@pytest.mark.parametrize("name", ["steady_turn_snow", "steady_turn_ice"])
def test_steady_turn_on_low_friction_esc_keeps_the_sideslip_within_its_bound(name):
    runs = esc_pair(name)
    for esc, (scn, res) in runs.items():
        found = criteria.criteria(res, scn)["max_sideslip"]
        assert found["pass"] is esc, (esc, found)


def test_iso4138_understeer_gradient_within_10_percent_of_the_analytic_one():
    scn = api.load_scenario(SCENARIOS / "circular_driving.toml")
    found = criteria.criteria(api.run(scn, mode="mono"), scn)["understeer_gradient_error"]
    b, tyre = scn.vehicle.body, scn.vehicle.tyre
    # K_v with the per-tyre cornering stiffness at the static loads, Pacejka's sin(2 atan(.)) law written out.
    fz0 = b.mass * b.gravity / 4.0

    def stiffness(fz):
        k = tyre.cornering_stiffness_peak_load
        return tyre.c_alpha * math.sin(2 * math.atan(fz / (k * fz0))) / math.sin(2 * math.atan(1 / k))

    length = b.lf + b.lr
    c_f, c_r = stiffness(b.mass * b.gravity * b.lr / (2 * length)), stiffness(b.mass * b.gravity * b.lf / (2 * length))
    assert c_f > tyre.c_alpha > c_r                      # the more loaded front tyres are stiffer
    analytic = b.mass * (b.lr * c_r - b.lf * c_f) / (2.0 * c_f * c_r * length)
    assert found["analytic_static_loads"] == pytest.approx(analytic)
    # The lateral load transfer adds understeer as the lateral acceleration grows (a load-sensitive tyre).
    assert found["analytic"] > analytic > 0.0
    assert found["understeer_gradient"] > 0.0            # an understeering car
    assert found["value"] <= 0.10 and found["pass"]


def test_iso7401_step_steer_response():
    scn = api.load_scenario(SCENARIOS / "step_steer.toml")
    found = criteria.criteria(api.run(scn, mode="mono"), scn)
    assert found["steady_lateral_acceleration"]["value"] == pytest.approx(4.0, rel=0.1)
    response = found["yaw_rate_response_time"]
    # Reaching 90 % of the steady yaw rate takes longer than the 57 ms steering ramp, and less than the peak.
    assert 0.057 < response["value"] < response["peak_response_time"] < 0.6
    assert 0.0 <= found["yaw_rate_overshoot"]["value"] < 0.25


# --------------------------------------------------------------------------- ISO 3888-2 cones

def path_result(x, y, psi, speed=20.0) -> Result:
    x, y, psi = (np.asarray(v, dtype=float) for v in (x, y, psi))
    t = x / speed
    columns = ("time", "x", "y", "psi", "speed")
    data = np.column_stack([t, x, y, psi, np.full_like(t, speed)])
    return Result(columns=columns, data=data, mode="synthetic", wall_time_s=0.0)


def test_lane_change_cones_catch_an_obviously_failing_path():
    scn = Scenario().with_overrides({"driver.maneuver": "double_lane_change"})
    x = np.linspace(0.0, 100.0, 2001)
    straight = criteria.lane_change(path_result(x, 0 * x, 0 * x), scn)
    gates = {g["gate"]: g for g in straight["cone_gates_hit"]["gates"]}
    assert not straight["cone_gates_hit"]["pass"]
    assert gates["side lane"]["hit"] and not gates["entry lane"]["hit"]
    # The centreline itself, heading along it, touches no cone (W + 1 m side lane: 0.5 m to spare).
    y = np.array([driver.lane_change_centerline(v, scn.driver) for v in x])
    centre = criteria.lane_change(path_result(x, y, np.arctan(np.gradient(y, x))), scn)
    assert centre["cone_gates_hit"]["value"] == 0 and centre["course_completed"]["pass"]
    # Half a metre off to the right in the entry lane (0.22 m to spare there) knocks its cones.
    shifted = criteria.lane_change(path_result(x, y - 0.5, np.arctan(np.gradient(y, x))), scn)
    assert {g["gate"] for g in shifted["cone_gates_hit"]["gates"] if g["hit"]} >= {"entry lane"}
    # Only the right-hand edge between the rear corner (inside the entry lane, clear of its cones) and the
    # front corner (past the lane's end) meets the entry lane's last cone.
    swerve = criteria.lane_change(path_result([33.0], [-0.7], [math.radians(-30.0)]), scn)
    gates = {g["gate"]: g for g in swerve["cone_gates_hit"]["gates"]}
    assert gates["entry lane"]["hit"] and gates["entry lane"]["max_intrusion"] == pytest.approx(0.05, abs=0.01)
    # A car that stops before the exit has not completed the course.
    short = criteria.lane_change(path_result(x[x < 60], y[x < 60], 0 * x[x < 60]), scn)
    assert not short["course_completed"]["pass"]


def test_lane_change_esc_clears_the_cones_the_car_without_it_hits():
    runs = esc_pair("lane_change")
    found = {esc: criteria.criteria(res, scn) for esc, (scn, res) in runs.items()}
    assert found[True]["cone_gates_hit"]["value"] == 0 and found[True]["course_completed"]["pass"]
    assert found[False]["cone_gates_hit"]["value"] >= 1
    assert found[True]["cone_gates_hit"]["entry_speed"] == pytest.approx(57 / 3.6, rel=0.02)


# --------------------------------------------------------------------------- split mu and the braking driver

def test_driver_brakes_and_gives_full_throttle_when_told():
    brake = DriverParams(maneuver="constant", speed_control="cruise", brake_torque=2000.0, brake_start_time=1.0)
    (_, _, drive, demand), rate = driver.evaluate(0.99, (20.0, 0.0, 0.0, 0.0), 0.0, brake)
    assert demand == 0.0 and drive > 0.0 and rate > 0.0   # cruising below its 22.22 m/s target
    (_, _, drive, demand), rate = driver.evaluate(1.0, (20.0, 0.0, 0.0, 0.0), 0.0, brake)
    assert demand == 2000.0 and drive == 0.0 and rate == 0.0   # foot off the throttle, the integral rests
    throttle = DriverParams(maneuver="constant", speed_control="throttle", start_time=0.5)
    assert driver.evaluate(0.4, (10.0, 0.0, 0.0, 0.0), 0.0, throttle)[0][2] == 0.0
    assert driver.evaluate(0.5, (10.0, 0.0, 0.0, 0.0), 0.0, throttle)[0][2] == throttle.drive_torque_max


def test_split_mu_braking_esc_keeps_the_car_straight():
    runs = esc_pair("split_mu_braking")
    found = {esc: criteria.criteria(res, scn) for esc, (scn, res) in runs.items()}
    on, abs_alone = found[True], found[False]
    assert all(c["pass"] for c in on.values()), on
    # The ESC-off button leaves ABS on: its select-low rear axle keeps the car straight too.
    assert all(c["pass"] for c in abs_alone.values()), abs_alone
    # With everything off the car spins, and the yaw control needs far less steering than the driver then.
    scn_bare = api.load_scenario(SCENARIOS / "split_mu_braking.toml", {"esc.enabled": False,
                                                                       "esc.abs_enabled": False})
    bare = criteria.criteria(api.run(scn_bare, mode="mono"), scn_bare)
    assert bare["heading_change"]["value"] > math.radians(90.0)
    assert on["steering_correction"]["value"] < 0.5 * bare["steering_correction"]["value"]
    scn, res = runs[True]
    # It did brake, to a fifth of its speed in 6 s (3.1 m/s^2 where the road's mean friction gives 4.9: ABS
    # holds the rear axle select-low, giving up the high side's rear braking for stability, as production ABS
    # does on split mu).
    assert res["speed"][-1] < 0.2 * scn.driver.speed


# --------------------------------------------------------------------------- coast-down

@pytest.mark.parametrize("name, overrides", [("coast_down", {}), ("coast_down_grade_wind", {}),
                                             ("coast_down", {"road.wind_speed": -35.0})])
def test_coast_down_against_the_plants_road_forces_over_the_effective_mass(name, overrides):
    # The last case: a tailwind faster than the car, whose air then pushes it forwards.
    scn = api.load_scenario(SCENARIOS / f"{name}.toml", overrides)
    c = criteria.criteria(api.run(scn, mode="mono"), scn)["coast_down_deceleration_error"]
    assert c["pass"] and c["value"] < 1e-3, c
    b, w, road = scn.vehicle.body, scn.vehicle.wheel, scn.road
    v_air = c["speed"] + road.wind_speed
    forces = (0.5 * b.air_density * b.drag_coefficient * b.frontal_area * v_air * abs(v_air)
              + b.mass * b.gravity * (b.rolling_resistance * math.cos(road.grade) + math.sin(road.grade)))
    assert c["expected"] == pytest.approx(forces / (b.mass + 4.0 * w.wheel_inertia / w.wheel_radius ** 2),
                                          rel=1e-12)
    if road.wind_speed < -c["speed"]:
        assert c["expected"] < b.rolling_resistance * b.gravity   # less than the rolling resistance alone


# --------------------------------------------------------------------------- the scenario library

def test_every_scenario_says_what_it_shows_and_has_criteria():
    for path in sorted(SCENARIOS.glob("*.toml")):
        scn = api.load_scenario(path)
        assert len(scn.description) > 40, path.name
        assert criteria.procedure_of(scn) in criteria.PROCEDURES, path.name


def test_run_writes_a_report_with_criteria_and_changed_parameters(tmp_path):
    out = tmp_path / "run"
    assert cli.main(["run", str(SCENARIOS / "step_steer.toml"), "--mode", "mono", "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "`yaw_rate_response_time`" in text and "](yaw_rate.png)" in text
    assert "| `driver.maneuver` | step_steer | sine_with_dwell |" in text
    assert "`esc.enabled`" not in text   # unchanged from the default


def test_lateral_displacement_of_a_run_shorter_than_bos_plus_1_07_s_is_not_a_value():
    """Not the last sample held by np.interp, which would read as a pass (2.573 m at 2.0 s)."""
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 2.0})
    found = criteria.fmvss126(api.run(scn, mode="mono"), scn)
    lateral = found["lateral_displacement"]
    assert lateral["time"] > 2.0
    assert lateral["value"] is None and lateral["pass"] is False and lateral["note"] == "run too short"
    assert found["yaw_ratio_1s"]["value"] is None   # as the yaw ratios already said


def test_limit_turn_oscillation_is_a_damped_mode(built_fmus):
    """paper_understeer without the ESC at constant steer, both axles near their friction: the yaw/sideslip
    mode's damping collapses with the tyres' effective stiffness, C lambda^2 in Dugoff's law, and the yaw rate
    rings at about 0.3 Hz (docs/limit_turn_oscillation.md; CommonRoad's single-track drift model shows the same
    mode at the limit). It dies out as a damped mode does, not a limit cycle: the swing from 14 s on is less
    than half the one from 6 to 12 s."""
    scn = api.load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper_understeer.toml",
                            ["esc.enabled=false", "duration=20"])
    result = api.run(scn, mode="cosim", fmu_dir=built_fmus)
    t, r = result.time, result["yaw_rate"]
    early, late = (t >= 6.0) & (t < 12.0), t >= 14.0
    assert np.ptp(r[late]) < 0.5 * np.ptp(r[early])
    # Below the limit the same car settles at once: a quarter of the steer, no ringing from 6 s on.
    gentle = api.run(scn.with_overrides(["driver.amplitude=0.375"]), mode="cosim", fmu_dir=built_fmus)
    r_g = gentle["yaw_rate"][t >= 6.0]
    assert np.ptp(r_g) < 0.01 * np.mean(r_g)
