"""The assembled plant against physics: rest, symmetry, steady cornering, coast-down, grade, braking, yaw moments."""

from __future__ import annotations

import math

import pytest

from evesc.control import driver
from evesc.physics import vehicle
from evesc.physics.body import axle_loads, wheel_loads
from evesc.physics.parameters import RoadParams, VehicleParams
from plant import SIGNAL_INDEX, STATE_INDEX, inputs, simulate_plant

pytestmark = pytest.mark.pure_python

OMEGAS = slice(STATE_INDEX["omega_fl"], STATE_INDEX["omega_rr"] + 1)


def effective_mass(p: VehicleParams) -> float:
    """Mass plus the rotating inertia of four wheels seen at the contact patch: m + 4 J_w / r^2."""
    return p.body.mass + 4.0 * p.wheel.wheel_inertia / p.wheel.wheel_radius ** 2


def drag_force(p: VehicleParams, v: float) -> float:
    b = p.body
    return 0.5 * b.air_density * b.drag_coefficient * b.frontal_area * v * v


def rolling_force(p: VehicleParams, grade: float = 0.0) -> float:
    b = p.body
    return b.rolling_resistance * b.mass * b.gravity * math.cos(grade)


def static_cornering_stiffness(p: VehicleParams, fz: float) -> float:
    """Pacejka's load-dependent cornering stiffness, written out here: C_alpha at Fz0 = m g / 4,
    C(Fz) = C_alpha sin(2 atan(Fz / (p_Ky2 Fz0))) / sin(2 atan(1 / p_Ky2))."""
    fz0 = p.body.mass * p.body.gravity / 4.0
    k = p.tyre.cornering_stiffness_peak_load
    return p.tyre.c_alpha * math.sin(2.0 * math.atan(fz / (k * fz0))) / math.sin(2.0 * math.atan(1.0 / k))


def axle_stiffnesses(p: VehicleParams) -> tuple[float, float]:
    """Per-tyre cornering stiffness front and rear at the static loads m g l_r / (2 L), m g l_f / (2 L)."""
    b = p.body
    weight = b.mass * b.gravity
    return (static_cornering_stiffness(p, weight * b.lr / (2.0 * b.wheelbase)),
            static_cornering_stiffness(p, weight * b.lf / (2.0 * b.wheelbase)))


def bicycle_understeer_gradient(p: VehicleParams) -> float:
    """Rajamani: K_v = m (l_r C_r - l_f C_f) / (2 C_f C_r L), per-tyre stiffnesses at the static loads."""
    b = p.body
    c_f, c_r = axle_stiffnesses(p)
    return b.mass * (b.lr * c_r - b.lf * c_f) / (2.0 * c_f * c_r * b.wheelbase)


def derivative(values, times, k):
    return (values[k + 1] - values[k - 1]) / (times[k + 1] - times[k - 1])


# --------------------------------------------------------------------------- at rest and starting

@pytest.mark.parametrize("delta", [0.0, 0.3])
def test_car_at_rest_stays_at_rest(params, road, delta):
    run = simulate_plant(params, road, inputs(delta), 5.0, 0.0, output_step=0.005)
    for state in run.states:
        assert max(abs(v) for v in state) <= 1e-9


def test_static_loads_carry_the_weight_split_by_the_cg_position(params, road):
    state = vehicle.initial_state(0.0, params)
    sig = vehicle.signals(state, inputs(), params, road)
    fz = [sig[SIGNAL_INDEX[f"fz_{w}"]] for w in vehicle.WHEELS]
    b = params.body
    weight = b.mass * b.gravity
    assert sum(fz) == pytest.approx(weight, rel=1e-12)
    assert fz[0] + fz[1] == pytest.approx(weight * b.lr / b.wheelbase, rel=1e-12)
    assert fz[0] == pytest.approx(fz[1], rel=1e-12) and fz[2] == pytest.approx(fz[3], rel=1e-12)


def test_motor_torque_starts_the_car_forwards(params, road):
    torque = 200.0  # N m per wheel, well inside the grip
    run = simulate_plant(params, road, inputs(0.0, [torque] * 4), 2.0, 0.0)
    vx = run.signal("vx")
    assert all(math.isfinite(v) for s in run.states for v in s)
    assert min(vx) >= 0.0
    assert all(b >= a - 1e-12 for a, b in zip(vx, vx[1:]))   # accelerates monotonically, no chatter
    assert max(abs(v) for v in run.signal("vy")) <= 1e-9
    assert max(abs(v) for v in run.signal("yaw_rate")) <= 1e-9
    # Newton with the wheels' inertia: a = (4 T / r - f m g - drag) / (m + 4 J / r^2), drag negligible here.
    r = params.wheel.wheel_radius
    accel = (4.0 * torque / r - rolling_force(params)) / effective_mass(params)
    assert vx[-1] == pytest.approx(accel * 2.0, rel=0.02)
    # The driven wheels turn a little faster than they roll (traction slip).
    assert run.signal("omega_fl")[-1] * r > vx[-1]


@pytest.mark.parametrize("speed, brake_torque", [(10.0, 500.0), (20.0, 2500.0)])
def test_braked_car_stops_and_rests_without_rolling_back(params, road, speed, brake_torque):
    duration = 5.0
    run = simulate_plant(params, road, inputs(0.0, brake=[brake_torque] * 4), duration, speed)
    vx, x = run.signal("vx"), run.signal("x")
    stop = next(k for k, v in enumerate(vx) if v <= 0.0)
    # Once stopped, the car rocks back on its tyres (their deflection under the braking force springs back,
    # a few millimetres), the brakes holding the wheels: no rolling back.
    assert min(x[stop:]) >= x[stop] - 0.01
    radius = params.wheel.wheel_radius
    for w in range(4):
        omegas = [s[OMEGAS][w] for s in run.states[stop:]]
        assert min(omegas) * radius >= -0.05           # at most the brake slipping in the rebound
    assert abs(vx[-1]) <= 1e-6
    # At rest for the last second: no creeping either way.
    last_second = run.states[-1000:]
    assert max(abs(s[STATE_INDEX["vx"]]) for s in last_second) <= 1e-4
    assert abs(x[-1] - x[-1000]) <= 1e-4


def test_moderate_braking_deceleration_and_load_transfer(params, road):
    """No lock: a = -(4 T_b / r + drag + rolling) / (m + 4 J / r^2); the front axle gains m h |a| / L."""
    brake_torque = 500.0
    run = simulate_plant(params, road, inputs(0.0, brake=[brake_torque] * 4), 1.2, 15.0)
    k = 1000   # t = 1 s: brake lag (70 ms) and pitch lag (50 ms) have settled
    vx = run.signal("vx")
    v = vx[k]
    r = params.wheel.wheel_radius
    expected = -(4.0 * brake_torque / r + drag_force(params, v) + rolling_force(params)) / effective_mass(params)
    measured = derivative(vx, run.times, k)
    assert measured == pytest.approx(expected, rel=0.02)
    b = params.body
    front = run.signal("fz_fl")[k] + run.signal("fz_fr")[k]
    expected_front = (b.mass * b.gravity * b.lr - drag_force(params, v) * b.aero_height
                      - b.mass * b.cg_height * measured) / b.wheelbase
    assert front == pytest.approx(expected_front, rel=0.01)
    assert front > b.mass * b.gravity * b.lr / b.wheelbase   # nose dives


def test_locked_wheels_decelerate_at_sliding_friction(params, road):
    """Brakes far beyond the grip lock all four wheels: a = -(sum mu_sliding(Fz) Fz + drag) / m, with the
    friction falling with load, mu(Fz) = mu (1 + p_D2 (Fz / Fz0 - 1)), and no rolling resistance (nothing rolls)."""
    run = simulate_plant(params, road, inputs(0.0, brake=[2500.0] * 4), 1.0, 22.0)
    vx = run.signal("vx")
    k = min(range(len(vx)), key=lambda i: abs(vx[i] - 16.0))
    assert 15.0 < vx[k] < 17.0
    for w in vehicle.WHEELS:   # locked: the contact patch slides at (almost) the full travel speed
        assert run.signal(f"slip_ratio_{w}")[k] <= -0.99
    b = params.body
    v = vx[k]
    fz0 = b.mass * b.gravity / 4.0
    p_d2 = params.tyre.friction_load_sensitivity
    friction = sum(road.mu_sliding * (1.0 + p_d2 * (fz / fz0 - 1.0)) * fz
                   for fz in (run.signal(f"fz_{w}")[k] for w in vehicle.WHEELS))
    assert friction < road.mu_sliding * b.mass * b.gravity   # the nose-dive costs grip
    expected = -(friction + drag_force(params, v)) / b.mass
    assert derivative(vx, run.times, k) == pytest.approx(expected, rel=0.01)


# --------------------------------------------------------------------------- symmetry

def test_left_and_right_steer_mirror(params, road):
    """Sine with dwell to the left and to the right, coasting from 22 m/s: mirrored lateral motion, same vx."""
    amplitude = 0.1   # road-wheel rad: well into the tyres' nonlinear range

    def steer(sign):
        return lambda t, y: inputs(sign * driver.sine_with_dwell(t - 0.5, amplitude, 0.7, 0.5))

    left = simulate_plant(params, road, steer(1.0), 3.5, 22.0)
    right = simulate_plant(params, road, steer(-1.0), 3.5, 22.0)
    assert max(left.signal("yaw_rate")) > 0.1     # it really turned
    for name in ("yaw_rate", "vy", "y", "psi", "ay", "beta"):
        a, b = left.signal(name), right.signal(name)
        scale = max(abs(v) for v in a)
        assert max(abs(u + w) for u, w in zip(a, b)) <= 1e-9 * scale, name
    for name in ("vx", "x"):
        a, b = left.signal(name), right.signal(name)
        scale = max(abs(v) for v in a)
        assert max(abs(u - w) for u, w in zip(a, b)) <= 1e-9 * scale, name
    # The wheels swap sides.
    for l_name, r_name in (("omega_fl", "omega_fr"), ("omega_rl", "omega_rr"), ("fz_fl", "fz_fr")):
        a, b = left.signal(l_name), right.signal(r_name)
        scale = max(abs(v) for v in a)
        assert max(abs(u - w) for u, w in zip(a, b)) <= 1e-9 * scale, l_name


# --------------------------------------------------------------------------- steady-state cornering

@pytest.mark.parametrize("speed", [10.0, 20.0, 25.0])
def test_steady_cornering_matches_linear_bicycle_model(params, road, speed):
    """0.1 g steady turn (linear tyre range), speed held by drive torque: Rajamani's yaw rate and sideslip."""
    b = params.body
    length = b.wheelbase
    k_v = bicycle_understeer_gradient(params)
    delta = 0.1 * b.gravity * (length + k_v * speed ** 2) / speed ** 2
    hold = (drag_force(params, speed) + rolling_force(params)) * params.wheel.wheel_radius / 4.0
    run = simulate_plant(params, road, inputs(delta, [hold] * 4), 8.0, speed, output_step=0.01)
    vx = run.signal("vx")[-1]
    yaw_rate = run.signal("yaw_rate")[-1]
    # Steady: the yaw rate has stopped changing.
    assert run.signal("yaw_rate")[-100] == pytest.approx(yaw_rate, rel=2e-3)
    assert vx == pytest.approx(speed, rel=0.01)
    expected = vx * delta / (length + k_v * vx ** 2)
    assert yaw_rate > 0.0   # a left-steered car turns left
    assert yaw_rate == pytest.approx(expected, rel=0.02)
    assert run.signal("ay")[-1] == pytest.approx(vx * yaw_rate, rel=0.01)
    if speed == 10.0:
        # Low speed: the CG velocity points into the turn; Rajamani's steady sideslip.
        beta = run.signal("beta")[-1]
        expected_beta = ((b.lr - b.lf * b.mass * vx ** 2 / (2.0 * axle_stiffnesses(params)[1] * length)) * delta
                         / (length + k_v * vx ** 2))
        assert beta == pytest.approx(expected_beta, rel=0.02)
        assert beta > 0.0
    # Lateral load transfer to the outer (right) wheels: total m ay h / t per side.
    ay = run.signal("ay")[-1]
    right = run.signal("fz_fr")[-1] + run.signal("fz_rr")[-1]
    left = run.signal("fz_fl")[-1] + run.signal("fz_rl")[-1]
    assert right - left == pytest.approx(2.0 * b.mass * ay * b.cg_height / b.track_width, rel=0.01)


# --------------------------------------------------------------------------- coast-down and grade

def test_coast_down_deceleration(params, road):
    """Straight, no torque, from 25 m/s: a = -(0.5 rho C_d A v^2 + f m g) / (m + 4 J_w / r^2)."""
    run = simulate_plant(params, road, inputs(), 3.0, 25.0, output_step=0.01)
    vx = run.signal("vx")
    for k in (100, 250):
        v = vx[k]
        expected = -(drag_force(params, v) + rolling_force(params)) / effective_mass(params)
        assert derivative(vx, run.times, k) == pytest.approx(expected, rel=0.02)
    assert max(abs(v) for v in run.signal("y")) <= 1e-12


def test_headwind_adds_drag(params):
    """Drag acts on the air speed: a 10 m/s headwind at 20 m/s is drag at 30 m/s."""
    windy = simulate_plant(params, RoadParams(wind_speed=10.0), inputs(), 1.0, 20.0, output_step=0.01)
    k = 50
    v = windy.signal("vx")[k]
    expected = -(drag_force(params, v + 10.0) + rolling_force(params)) / effective_mass(params)
    assert derivative(windy.signal("vx"), windy.times, k) == pytest.approx(expected, rel=0.02)
    assert windy.signal("drag_force")[k] == pytest.approx(drag_force(params, v + 10.0), rel=1e-12)


@pytest.mark.parametrize("grade", [0.05, -0.05, 0.15])
def test_grade_adds_gravity_component(params, grade):
    """Coasting on a grade: extra deceleration g sin(theta) / (1 + 4 J_w / (m r^2)) over the level road."""
    run = simulate_plant(params, RoadParams(grade=grade), inputs(), 2.0, 25.0, output_step=0.01)
    vx = run.signal("vx")
    b, w = params.body, params.wheel
    k = 150
    v = vx[k]
    measured = derivative(vx, run.times, k)
    level = -(drag_force(params, v) + rolling_force(params)) / effective_mass(params)
    extra = measured - level
    expected_extra = -b.gravity * math.sin(grade) / (1.0 + 4.0 * w.wheel_inertia / (b.mass * w.wheel_radius ** 2))
    assert extra == pytest.approx(expected_extra, rel=0.02)
    # Total, with the rolling resistance of the reduced normal load m g cos(theta).
    total = -(drag_force(params, v) + rolling_force(params, grade)
              + b.mass * b.gravity * math.sin(grade)) / effective_mass(params)
    assert measured == pytest.approx(total, rel=0.02)
    # The accelerometer reads specific force: kinematic acceleration plus g sin(theta).
    assert run.signal("ax")[k] == pytest.approx(measured + b.gravity * math.sin(grade), rel=0.02, abs=1e-3)
    # The normal loads carry m g cos(theta).
    fz = sum(run.signal(f"fz_{wh}")[k] for wh in vehicle.WHEELS)
    assert fz == pytest.approx(b.mass * b.gravity * math.cos(grade), rel=1e-9)


# --------------------------------------------------------------------------- track-width yaw moment

@pytest.mark.parametrize("name, motor, brake, turns", [
    ("more drive on the right", [0.0, 200.0, 0.0, 200.0], [0.0] * 4, "left"),
    ("more drive on the left", [200.0, 0.0, 200.0, 0.0], [0.0] * 4, "right"),
    ("brake the left wheels", [0.0] * 4, [300.0, 0.0, 300.0, 0.0], "left"),
    ("brake the right wheels", [0.0] * 4, [0.0, 300.0, 0.0, 300.0], "right"),
    ("brake the front left only", [0.0] * 4, [400.0, 0.0, 0.0, 0.0], "left"),
    ("brake the rear right only", [0.0] * 4, [0.0, 0.0, 0.0, 400.0], "right"),
])
def test_left_right_force_difference_yaws_the_car(params, road, name, motor, brake, turns):
    run = simulate_plant(params, road, inputs(0.0, motor, brake), 1.0, 20.0, output_step=0.01)
    sign = 1.0 if turns == "left" else -1.0
    assert sign * run.signal("yaw_rate")[-1] > 0.01, name
    assert sign * run.signal("psi")[-1] > 0.0, name
    assert sign * run.signal("y")[-1] > 0.0, name


def test_yaw_acceleration_is_the_moment_of_the_tyre_forces(params, road):
    """Newton-Euler of the reported tyre forces, with the track term, steered front wheels, asymmetric torques."""
    delta = 0.06
    run = simulate_plant(params, road, inputs(delta, [50.0, 300.0, -100.0, 250.0], [150.0, 0.0, 0.0, 0.0]),
                         0.6, 18.0, output_step=0.01)
    state = run.states[-1]
    u = inputs(delta, [50.0, 300.0, -100.0, 250.0], [150.0, 0.0, 0.0, 0.0])
    sig = vehicle.signals(state, u, params, road)
    d = vehicle.derivatives(state, u, params, road)
    fx = {w: sig[SIGNAL_INDEX[f"fx_{w}"]] for w in vehicle.WHEELS}
    fy = {w: sig[SIGNAL_INDEX[f"fy_{w}"]] for w in vehicle.WHEELS}
    b = params.body
    c, s = math.cos(delta), math.sin(delta)
    front_x = (fx["fl"] + fx["fr"]) * c - (fy["fl"] + fy["fr"]) * s
    front_y = (fx["fl"] + fx["fr"]) * s + (fy["fl"] + fy["fr"]) * c
    m_track = 0.5 * b.track_width * ((fx["fr"] - fx["fl"]) * c + (fy["fl"] - fy["fr"]) * s
                                     + (fx["rr"] - fx["rl"]))
    moment = b.lf * front_y - b.lr * (fy["rl"] + fy["rr"]) + m_track
    assert abs(m_track) > 100.0   # the torques really are asymmetric
    assert d[STATE_INDEX["yaw_rate"]] * b.yaw_inertia == pytest.approx(moment, rel=1e-9, abs=1e-6)
    vx, vy, r = state[0], state[1], state[2]
    v_air = vx
    resistance = drag_force(params, v_air) + b.rolling_resistance * sum(
        sig[SIGNAL_INDEX[f"fz_{w}"]] for w in vehicle.WHEELS)
    dvx = vy * r + (front_x + fx["rl"] + fx["rr"] - resistance) / b.mass
    dvy = -vx * r + (front_y + fy["rl"] + fy["rr"]) / b.mass
    assert d[STATE_INDEX["vx"]] == pytest.approx(dvx, rel=1e-9, abs=1e-9)
    assert d[STATE_INDEX["vy"]] == pytest.approx(dvy, rel=1e-9, abs=1e-9)


def test_wheel_spin_balances_motor_brake_and_tyre_torques(params, road):
    u = inputs(0.0, [300.0, 0.0, 0.0, 0.0], [0.0, 400.0, 0.0, 0.0])
    run = simulate_plant(params, road, u, 0.3, 15.0, output_step=0.01)
    state = run.states[-1]
    sig = vehicle.signals(state, u, params, road)
    d = vehicle.derivatives(state, u, params, road)
    j, r = params.wheel.wheel_inertia, params.wheel.wheel_radius
    fl = (state[STATE_INDEX["motor_torque_fl"]] - r * sig[SIGNAL_INDEX["fx_fl"]]) / j
    fr = (-state[STATE_INDEX["brake_torque_fr"]] - r * sig[SIGNAL_INDEX["fx_fr"]]) / j
    assert d[STATE_INDEX["omega_fl"]] == pytest.approx(fl, rel=1e-9)
    assert d[STATE_INDEX["omega_fr"]] == pytest.approx(fr, rel=1e-9)


def test_axle_loads_sum_to_weight_under_any_acceleration(params):
    b = params.body
    for ax in (-8.0, 0.0, 3.0):
        for ay in (-6.0, 0.0, 6.0):
            front, rear = axle_loads(b, ax, 0.0, 0.0)
            fz = wheel_loads(b, front, rear, ay)
            assert sum(fz) == pytest.approx(b.mass * b.gravity, rel=1e-12)
            if ax < 0.0:
                assert front > b.mass * b.gravity * b.lr / b.wheelbase
            if ay > 0.0:   # left turn: right wheels gain load
                assert fz[1] > fz[0] and fz[3] > fz[2]


# --------------------------------------------------------------------------- standing on a grade

def test_braked_car_holds_on_a_grade_without_creeping(params):
    """2000 N m per wheel on a 0.15 rad grade: once the brakes have built up, less than 1 mm in 20 s."""
    road = RoadParams(grade=0.15)
    run = simulate_plant(params, road, inputs(0.0, brake=[2000.0] * 4), 22.0, 0.0, output_step=0.01)
    x = run.signal("x")
    k = min(range(len(run.times)), key=lambda i: abs(run.times[i] - 2.0))
    assert abs(x[-1] - x[k]) < 1e-3
    assert max(abs(v) for v in x) < 0.01          # it only settled onto its tyres' deflection


def test_brakes_release_on_a_grade_below_the_holding_torque(params):
    """The holding torque is m g sin(theta) r_eff over four wheels; a little less and the car rolls back."""
    b, grade = params.body, 0.15
    road = RoadParams(grade=grade)
    hold = b.mass * b.gravity * math.sin(grade) * params.wheel.wheel_radius / 4.0
    held = simulate_plant(params, road, inputs(0.0, brake=[1.1 * hold] * 4), 10.0, 0.0, output_step=0.01)
    assert abs(held.signal("x")[-1]) < 0.05
    slips = simulate_plant(params, road, inputs(0.0, brake=[0.5 * hold] * 4), 10.0, 0.0, output_step=0.01)
    assert slips.signal("x")[-1] < -1.0


def test_car_without_brakes_rolls_back_as_the_grade_asks(params):
    """Free wheels on a 0.04 rad grade: a = -(m g sin(theta) + rolling) / (m + 4 J / r^2)."""
    grade = 0.04
    run = simulate_plant(params, RoadParams(grade=grade), inputs(), 4.0, 0.0, output_step=0.01)
    vx = run.signal("vx")
    k = min(range(len(run.times)), key=lambda i: abs(run.times[i] - 3.0))
    b = params.body
    expected = -(b.mass * b.gravity * math.sin(grade) - rolling_force(params, grade)) / effective_mass(params)
    assert derivative(vx, run.times, k) == pytest.approx(expected, rel=0.02)
