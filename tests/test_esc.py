"""ESC: reference model (paper eqs 9-10), control law, torque allocation, and the closed loop on the plant."""

from __future__ import annotations

import math

import pytest

from evesc import driver, esc, vehicle
from evesc.parameters import BodyParams, EscParams, MotorParams, VehicleParams

from plant import SIGNAL_INDEX, simulate_plant

G = 9.8


def k_v(p: VehicleParams) -> float:
    b = p.body
    return b.mass * (b.lr - b.lf) / (2.0 * p.tyre.c_alpha * b.wheelbase)


def wheel_y(p: VehicleParams) -> tuple[float, float, float, float]:
    """Lateral position of each wheel (fl, fr, rl, rr): left at +t/2."""
    half = 0.5 * p.body.track_width
    return (half, -half, half, -half)


def yaw_moment_of(p: VehicleParams, motors, brakes, base) -> float:
    """Yaw moment (N m) of the extra longitudinal forces: sum of -y_i dF_i, dF = (T_motor - base - T_brake) / r."""
    r = p.wheel.wheel_radius
    return sum(-y * (tm - base - tb) / r for y, tm, tb in zip(wheel_y(p), motors, brakes))


# --------------------------------------------------------------------------- reference model

def test_understeer_gradient_is_rajamanis(params):
    assert esc.understeer_gradient(params) == pytest.approx(k_v(params), rel=1e-12)
    assert esc.understeer_gradient(params) > 0.0   # CG ahead of mid-wheelbase: the car understeers
    neutral = VehicleParams(body=BodyParams(lf=1.33, lr=1.33))
    assert esc.understeer_gradient(neutral) == pytest.approx(0.0, abs=1e-15)
    tail_heavy = VehicleParams(body=BodyParams(lf=1.5, lr=1.16))
    assert esc.understeer_gradient(tail_heavy) < 0.0


@pytest.mark.parametrize("vx", [5.0, 15.0, 22.22, 35.0])
@pytest.mark.parametrize("delta", [0.002, -0.005])
def test_desired_yaw_rate_is_the_bicycle_model_when_unbounded(params, esc_params, vx, delta):
    L = params.body.wheelbase
    expected = vx * delta / (L + k_v(params) * vx * vx)
    assert abs(expected) < 0.85 * esc_params.mu_estimate * G / vx   # really unbounded
    assert esc.desired_yaw_rate(delta, vx, params, esc_params) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("vx", [10.0, 22.22, 30.0])
@pytest.mark.parametrize("mu", [0.3, 0.8])
def test_desired_yaw_rate_saturates_at_friction_bound(params, vx, mu):
    p_esc = EscParams(mu_estimate=mu)
    bound = 0.85 * mu * G / vx
    assert esc.desired_yaw_rate(0.3, vx, params, p_esc) == pytest.approx(bound, rel=1e-12)
    assert esc.desired_yaw_rate(-0.3, vx, params, p_esc) == pytest.approx(-bound, rel=1e-12)
    # The bound is what the road can give: r Vx = 0.85 mu g.
    assert esc.desired_yaw_rate(0.3, vx, params, p_esc) * vx == pytest.approx(0.85 * mu * G, rel=1e-12)


def test_desired_yaw_rate_grows_with_steer_and_never_exceeds_bound(params, esc_params):
    vx = 20.0
    values = [esc.desired_yaw_rate(0.01 * k, vx, params, esc_params) for k in range(0, 40)]
    assert all(b >= a for a, b in zip(values, values[1:]))
    assert max(values) <= 0.85 * esc_params.mu_estimate * G / vx * (1 + 1e-12)


@pytest.mark.parametrize("vx, delta", [(8.0, 0.01), (15.0, 0.02), (30.0, 0.01)])
def test_desired_sideslip_is_rajamanis_when_unbounded(params, esc_params, vx, delta):
    b = params.body
    L = b.wheelbase
    expected = ((b.lr - b.lf * b.mass * vx * vx / (2.0 * params.tyre.c_alpha * L)) * delta
                / (L + k_v(params) * vx * vx))
    assert esc.desired_sideslip(delta, vx, params, esc_params) == pytest.approx(expected, rel=1e-12)


def test_desired_sideslip_changes_sign_with_speed(params, esc_params):
    """At low speed the CG velocity points into the turn; above sqrt(2 C_a L l_r / (l_f m)) it points out."""
    b = params.body
    v_sign = math.sqrt(2.0 * params.tyre.c_alpha * b.wheelbase * b.lr / (b.lf * b.mass))
    assert esc.desired_sideslip(0.02, 0.8 * v_sign, params, esc_params) > 0.0
    assert esc.desired_sideslip(0.02, 1.2 * v_sign, params, esc_params) < 0.0


@pytest.mark.parametrize("mu", [0.2, 0.8, 1.1])
def test_desired_sideslip_bounded_by_atan_002_mu_g(params, mu):
    p_esc = EscParams(mu_estimate=mu)
    bound = math.atan(0.02 * mu * G)
    assert esc.sideslip_bound(params, p_esc) == pytest.approx(bound, rel=1e-12)
    for vx in (3.0, 10.0, 25.0, 40.0):
        for delta in (-0.5, -0.1, 0.1, 0.5):
            assert abs(esc.desired_sideslip(delta, vx, params, p_esc)) <= bound * (1 + 1e-12)
    assert esc.desired_sideslip(0.5, 3.0, params, p_esc) == pytest.approx(bound, rel=1e-12)
    assert esc.desired_sideslip(-0.5, 3.0, params, p_esc) == pytest.approx(-bound, rel=1e-12)


# --------------------------------------------------------------------------- control law

def test_no_moment_inside_the_dead_band(params, esc_params):
    db = esc_params.dead_band
    for error in (0.0, 0.5 * db, -0.9 * db, db, -db):
        assert esc.corrective_yaw_moment(0.3 + error, 0.3, 0.0, 20.0, params, esc_params) == 0.0


def test_no_moment_below_min_speed(params, esc_params):
    slow = 0.9 * esc_params.min_speed
    assert esc.corrective_yaw_moment(1.0, 0.0, 0.0, slow, params, esc_params) == 0.0
    assert esc.corrective_yaw_moment(-1.0, 0.0, -0.5, slow, params, esc_params) == 0.0


def test_oversteer_in_left_turn_gives_clockwise_moment(params, esc_params):
    r_ref = 0.3
    m_over = esc.corrective_yaw_moment(r_ref + 0.2, r_ref, 0.0, 20.0, params, esc_params)
    m_under = esc.corrective_yaw_moment(r_ref - 0.2, r_ref, 0.0, 20.0, params, esc_params)
    assert m_over < 0.0 < m_under
    expected = esc_params.yaw_moment_gain * (0.2 - esc_params.dead_band)
    assert m_over == pytest.approx(-expected, rel=1e-12)
    assert m_under == pytest.approx(expected, rel=1e-12)
    # Mirror: oversteer in a right turn gives the counter-clockwise moment.
    assert esc.corrective_yaw_moment(-r_ref - 0.2, -r_ref, 0.0, 20.0, params, esc_params) == pytest.approx(
        expected, rel=1e-12)


def test_rear_sliding_out_of_left_turn_gives_clockwise_moment(params, esc_params):
    """Yaw rate on target but the sideslip far past its bound (beta < 0 in a left turn): correct it."""
    bound = esc.sideslip_bound(params, esc_params)
    beta = -(bound + 0.01)
    moment = esc.corrective_yaw_moment(0.3, 0.3, beta, 20.0, params, esc_params)
    s = esc_params.sideslip_weight * 0.01
    assert moment == pytest.approx(-esc_params.yaw_moment_gain * (s - esc_params.dead_band), rel=1e-9)
    assert moment < 0.0
    # Inside the bound the sideslip asks for nothing.
    assert esc.corrective_yaw_moment(0.3, 0.3, -0.9 * bound, 20.0, params, esc_params) == 0.0


def test_moment_limited(params, esc_params):
    big = esc.corrective_yaw_moment(5.0, 0.0, 0.0, 20.0, params, esc_params)
    assert big == pytest.approx(-esc_params.yaw_moment_max, rel=1e-12)


# --------------------------------------------------------------------------- allocation

def rolling_omegas(params, vx=20.0):
    return (vx / params.wheel.wheel_radius,) * 4


@pytest.mark.parametrize("moment", [2000.0, -2000.0, 500.0])
@pytest.mark.parametrize("drive", [0.0, 800.0, -400.0])
def test_allocation_within_limits_gives_the_moment_and_keeps_the_drive_demand(params, esc_params, moment, drive):
    motors, brakes = esc.allocate(moment, 0.2, 2.0, rolling_omegas(params), drive, 0.0, params, esc_params)
    base = drive / 4.0
    assert sum(motors) == pytest.approx(drive, abs=1e-9)
    assert yaw_moment_of(params, motors, brakes, base) == pytest.approx(moment, rel=1e-9)
    assert brakes == [0.0] * 4   # the motors could do it alone
    # Positive (counter-clockwise) moment: more torque on the right wheels.
    right_minus_left = (motors[1] + motors[3]) - (motors[0] + motors[2])
    assert math.copysign(1.0, right_minus_left) == math.copysign(1.0, moment)


def test_allocation_without_moment_passes_demand(params, esc_params):
    motors, brakes = esc.allocate(0.0, 0.1, 1.0, rolling_omegas(params), 1200.0, 2000.0, params, esc_params)
    assert motors == [300.0] * 4
    share = esc_params.brake_front_share
    assert brakes == pytest.approx([0.5 * share * 2000.0] * 2 + [0.5 * (1 - share) * 2000.0] * 2)


@pytest.mark.parametrize("yaw_rate, moment, braked, case", [
    (0.4, -5000.0, 1, "oversteer in a left turn: outer front = front right"),
    (0.4, 5000.0, 2, "understeer in a left turn: inner rear = rear left"),
    (-0.4, 5000.0, 0, "oversteer in a right turn: outer front = front left"),
    (-0.4, -5000.0, 3, "understeer in a right turn: inner rear = rear right"),
])
def test_saturated_motors_hand_the_rest_to_one_brake(params, yaw_rate, moment, braked, case):
    """Motors limited to 300 N m: the left/right difference falls short and one brake adds the rest."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=300.0))
    p_esc = EscParams()
    ay = 5.0 if yaw_rate > 0 else -5.0
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    assert max(abs(t) for t in motors) == pytest.approx(300.0)   # saturated
    motor_moment = yaw_moment_of(weak, motors, [0.0] * 4, 0.0)
    assert abs(motor_moment) < abs(moment)
    assert math.copysign(1.0, motor_moment) == math.copysign(1.0, moment)
    assert [i for i, t in enumerate(brakes) if t > 0.0] == [braked], case
    # Motors and brake together produce the commanded moment.
    assert yaw_moment_of(weak, motors, brakes, 0.0) == pytest.approx(moment, rel=1e-9), case


def test_brake_assist_limited_by_wheel_grip(params):
    """Friction bounds the brake: no more than mu Fz r at the braked wheel."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=10.0))
    p_esc = EscParams(yaw_moment_max=20000.0)
    motors, brakes = esc.allocate(-20000.0, 0.4, 5.0, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    b = weak.body
    front_static = b.mass * b.gravity * b.lr / b.wheelbase / 2.0
    transfer = b.roll_stiffness_front_share * b.mass * 5.0 * b.cg_height / b.track_width
    grip = p_esc.mu_estimate * (front_static + transfer) * weak.wheel.wheel_radius
    assert brakes[1] == pytest.approx(min(grip, weak.brake.brake_torque_max), rel=1e-9)


def test_disabled_esc_passes_demand_but_computes_references(params):
    p_off = EscParams(enabled=False)
    vx = 20.0
    omegas = rolling_omegas(params, vx)
    sensors = (0.05, 0.9, 6.0, *omegas, 1000.0, 1500.0)   # a wild yaw-rate error
    outputs, _ = esc.evaluate(-0.4, sensors, params, p_off)
    out = dict(zip(esc.OUTPUT_NAMES, outputs))
    assert [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == [250.0] * 4
    share = p_off.brake_front_share
    assert [out[f"brake_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        [0.5 * share * 1500.0] * 2 + [0.5 * (1 - share) * 1500.0] * 2)
    assert out["yaw_moment_cmd"] == 0.0 and out["esc_active"] == 0.0
    assert out["vx_est"] == pytest.approx(vx, rel=1e-12)
    assert out["yaw_rate_ref"] == pytest.approx(esc.desired_yaw_rate(0.05, vx, params, p_off), rel=1e-12)
    assert out["yaw_rate_ref"] > 0.0
    assert out["beta_ref"] == pytest.approx(esc.desired_sideslip(0.05, vx, params, p_off), rel=1e-12)
    # The same sensors with ESC on: it intervenes against the oversteer.
    on, _ = esc.evaluate(-0.4, sensors, params, EscParams())
    on = dict(zip(esc.OUTPUT_NAMES, on))
    assert on["yaw_moment_cmd"] < 0.0 and on["esc_active"] == 1.0


def test_sideslip_estimator_rests_in_a_steady_turn(esc_params):
    """In a steady turn ay = Vx r, so d(beta)/dt = ay / Vx - r is only the leak."""
    vx, r = 20.0, 0.2
    rate = esc.sideslip_rate(0.01, vx * r, r, vx, esc_params)
    assert rate == pytest.approx(-0.01 / esc_params.sideslip_leak_time, rel=1e-12)
    # Sliding out of a left turn (ay below Vx r): the estimate goes negative.
    assert esc.sideslip_rate(0.0, 0.5 * vx * r, r, vx, esc_params) < 0.0


def test_ecu_sample_integrates_the_estimator_between_samples(params, esc_params):
    vx = 20.0
    sensors = (0.0, 0.2, 2.0, *rolling_omegas(params, vx), 0.0, 0.0)   # ay / Vx - r = -0.1
    state, _ = esc.sample(esc.EcuState(), 0.0, sensors, params, esc_params)
    assert state.beta_est == 0.0
    state, outputs = esc.sample(state, 0.01, sensors, params, esc_params)
    assert state.beta_est == pytest.approx(-0.1 * 0.01, rel=1e-12)
    assert dict(zip(esc.OUTPUT_NAMES, outputs))["beta_est"] == state.beta_est


# --------------------------------------------------------------------------- closed loop: FMVSS 126

def sine_with_dwell_run(params, road, enabled, road_wheel_amplitude, duration=4.8):
    """Coast at 80 km/h, sine with dwell from BOS = 1 s; the ECU samples every 10 ms."""
    p_esc = EscParams(enabled=enabled)
    ecu = {"state": esc.EcuState(), "outputs": None, "u": None}

    def controlled_inputs(t, y):
        delta = driver.sine_with_dwell(t - 1.0, road_wheel_amplitude, 0.7, 0.5)
        if round(t / 0.001) % 10 == 0:
            u_prev = ecu["u"] or [delta] + [0.0] * 8
            s = vehicle.signals(y, u_prev, params, road)
            sensors = (delta, s[SIGNAL_INDEX["yaw_rate"]], s[SIGNAL_INDEX["ay"]],
                       *s[SIGNAL_INDEX["omega_fl"]:SIGNAL_INDEX["omega_rr"] + 1], 0.0, 0.0)
            ecu["state"], ecu["outputs"] = esc.sample(ecu["state"], t, sensors, params, p_esc)
        ecu["u"] = [delta, *ecu["outputs"][:8]]
        return ecu["u"]

    return simulate_plant(params, road, controlled_inputs, duration, 80.0 / 3.6)


def fmvss126_metrics(run):
    yaw = run.signal("yaw_rate")
    k0 = round((1.0 + 0.5 / 0.7) / 0.001)          # steering reverses
    peak = max(yaw[k0:], key=abs)
    cos = 1.0 + 1.0 / 0.7 + 0.5
    ratio_1 = yaw[round((cos + 1.0) / 0.001)] / peak
    ratio_175 = yaw[round((cos + 1.75) / 0.001)] / peak
    lateral = run.signal("y")[round(2.07 / 0.001)]   # BOS + 1.07 s
    return ratio_1, ratio_175, lateral


def test_esc_passes_sine_with_dwell_that_spins_the_car_without_it(params, road):
    amplitude = 0.118   # road-wheel rad: about 6.5 A for this car (A ~ 0.29 rad at the steering wheel)
    off = fmvss126_metrics(sine_with_dwell_run(params, road, False, amplitude))
    on = fmvss126_metrics(sine_with_dwell_run(params, road, True, amplitude))
    assert off[0] > 0.35   # without ESC the car is still yawing (spinning) a second after the steer
    assert on[0] <= 0.35
    assert on[1] <= 0.20
    assert on[2] >= 1.83   # and it still gets out of the way
