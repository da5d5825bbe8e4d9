"""The vehicle plant assembled: state layout, right-hand side and output signals.

``derivatives(state, inputs, p, road)`` is the pure right-hand side shared by the
vehicle FMU's integrator and the monolithic solve_ivp run; ``signals`` evaluates
every output the plant reports. Both take the state as a flat sequence in the
order of ``STATE_NAMES`` and the inputs in the order of ``INPUT_NAMES``.
"""

from __future__ import annotations

import math

from . import brake, motor
from .body import axle_loads, body_accelerations, wheel_loads, wheel_positions
from .motor import delivered_torque, torque_rate as motor_torque_rate
from .parameters import RoadParams, VehicleParams
from .road import aero_drag, friction_at, rolling_resistance
from .tyre import tyre_forces

WHEELS = ("fl", "fr", "rl", "rr")

STATE_NAMES = (
    "vx", "vy", "yaw_rate", "x", "y", "psi",
    "omega_fl", "omega_fr", "omega_rl", "omega_rr",
    "motor_torque_fl", "motor_torque_fr", "motor_torque_rl", "motor_torque_rr",
    "brake_torque_fl", "brake_torque_fr", "brake_torque_rl", "brake_torque_rr",
    "ax_load", "ay_load",
)

INPUT_NAMES = (
    "delta",
    "motor_torque_cmd_fl", "motor_torque_cmd_fr", "motor_torque_cmd_rl", "motor_torque_cmd_rr",
    "brake_torque_cmd_fl", "brake_torque_cmd_fr", "brake_torque_cmd_rl", "brake_torque_cmd_rr",
)

SIGNAL_NAMES = (
    "vx", "vy", "yaw_rate", "ax", "ay", "x", "y", "psi", "beta", "speed",
    "omega_fl", "omega_fr", "omega_rl", "omega_rr",
    "fz_fl", "fz_fr", "fz_rl", "fz_rr",
    "fx_fl", "fx_fr", "fx_rl", "fx_rr",
    "fy_fl", "fy_fr", "fy_rl", "fy_rr",
    "slip_ratio_fl", "slip_ratio_fr", "slip_ratio_rl", "slip_ratio_rr",
    "slip_angle_fl", "slip_angle_fr", "slip_angle_rl", "slip_angle_rr",
    "motor_torque_fl", "motor_torque_fr", "motor_torque_rl", "motor_torque_rr",
    "brake_torque_fl", "brake_torque_fr", "brake_torque_rl", "brake_torque_rr",
    "motor_power", "drag_force",
)

# Rolling resistance fades to zero below this speed, so a car at rest feels none.
ROLLING_FADE_SPEED = 0.1  # m/s


def initial_state(speed: float, p: VehicleParams) -> list[float]:
    """Straight running at `speed` (m/s) with free-rolling wheels, at the road origin."""
    state = [0.0] * len(STATE_NAMES)
    state[0] = speed
    state[6:10] = [speed / p.wheel.wheel_radius] * 4
    return state


def _evaluate(state, inputs, p: VehicleParams, road: RoadParams, want_signals: bool):
    # Written for speed (it runs six times per communication step): the per-wheel quantities are plain
    # tuples and lists built in one go, the parameter records are read once, the component laws are called
    # directly. The arithmetic and its order are those of the component modules.
    (vx, vy, r, x, y, psi,
     w_fl, w_fr, w_rl, w_rr,
     tm_fl, tm_fr, tm_rl, tm_rr,
     tb_fl, tb_fr, tb_rl, tb_rr,
     ax_load, ay_load) = state
    delta = inputs[0]
    body, tyre, wheel, motor_p, brake_p = p.body, p.tyre, p.wheel, p.motor, p.brake
    radius, inertia = wheel.wheel_radius, wheel.wheel_inertia
    c_sigma, c_alpha, sliding_speed, v_min = tyre.c_sigma, tyre.c_alpha, tyre.sliding_speed, tyre.slip_min_speed

    drag = aero_drag(vx, road.wind_speed, body.drag_coefficient, body.frontal_area, body.air_density)
    front, rear = axle_loads(body, ax_load, drag, road.grade)
    fz = wheel_loads(body, front, rear, ay_load)
    rolling = rolling_resistance(vx, front + rear, body.rolling_resistance, ROLLING_FADE_SPEED)

    cos_d, sin_d = math.cos(delta), math.sin(delta)
    cos_psi, sin_psi = math.cos(psi), math.sin(psi)
    omegas = (w_fl, w_fr, w_rl, w_rr)
    motor_torques = (delivered_torque(tm_fl, w_fl, motor_p), delivered_torque(tm_fr, w_fr, motor_p),
                     delivered_torque(tm_rl, w_rl, motor_p), delivered_torque(tm_rr, w_rr, motor_p))
    brake_torques = (tb_fl, tb_fr, tb_rl, tb_rr)
    fx_body, fy_body, wheel_acc = [], [], []
    if want_signals:
        fx_wheel, fy_wheel, slips, alphas = [], [], [], []
    for i, (xw, yw) in enumerate(wheel_positions(body)):
        # Velocity of the wheel centre in the body frame, then in the wheel frame.
        u = vx - r * yw
        v = vy + r * xw
        steered = i < 2
        if steered:
            v_long = u * cos_d + v * sin_d
            v_lat = -u * sin_d + v * cos_d
        else:
            v_long, v_lat = u, v
        # Friction where the contact patch is on the road.
        mu_peak, mu_slide = friction_at(road, x + xw * cos_psi - yw * sin_psi, y + xw * sin_psi + yw * cos_psi)
        omega = omegas[i]
        contact = radius * omega
        fx_w, fy_w = tyre_forces(v_long, v_lat, contact, fz[i], mu_peak, mu_slide,
                                 c_sigma, c_alpha, sliding_speed, v_min)
        if steered:
            fx_body.append(fx_w * cos_d - fy_w * sin_d)
            fy_body.append(fx_w * sin_d + fy_w * cos_d)
        else:
            fx_body.append(fx_w)
            fy_body.append(fy_w)
        brake_on_wheel = brake.wheel_torque(brake_torques[i], omega, radius, brake_p)
        wheel_acc.append((motor_torques[i] + brake_on_wheel - radius * fx_w) / inertia)
        if want_signals:
            fx_wheel.append(fx_w)
            fy_wheel.append(fy_w)
            slips.append((contact - v_long) / max(abs(v_long), abs(contact), v_min))
            alphas.append(math.atan2(v_lat, max(abs(v_long), v_min)))

    dvx, dvy, dr = body_accelerations(body, vx, vy, r, fx_body, fy_body, drag + rolling, road.grade)
    # Kinematic accelerations of the CG in body axes: what transfers load.
    ax_kin = dvx - vy * r
    ay_kin = dvy + vx * r
    tau = body.load_transfer_time_constant
    derivs = [
        dvx, dvy, dr,
        vx * cos_psi - vy * sin_psi,
        vx * sin_psi + vy * cos_psi,
        r,
        wheel_acc[0], wheel_acc[1], wheel_acc[2], wheel_acc[3],
        motor_torque_rate(tm_fl, inputs[1], w_fl, motor_p), motor_torque_rate(tm_fr, inputs[2], w_fr, motor_p),
        motor_torque_rate(tm_rl, inputs[3], w_rl, motor_p), motor_torque_rate(tm_rr, inputs[4], w_rr, motor_p),
        brake.torque_rate(tb_fl, inputs[5], brake_p), brake.torque_rate(tb_fr, inputs[6], brake_p),
        brake.torque_rate(tb_rl, inputs[7], brake_p), brake.torque_rate(tb_rr, inputs[8], brake_p),
        (ax_kin - ax_load) / tau,
        (ay_kin - ay_load) / tau,
    ]
    if not want_signals:
        return derivs, None

    # An accelerometer at the CG reads the specific force: kinematic acceleration minus gravity.
    g_sin = body.gravity * math.sin(road.grade)
    power = sum(motor.electrical_power(motor_torques[i], omegas[i], motor_p) for i in range(4))
    signals = (
        vx, vy, r, ax_kin + g_sin, ay_kin, x, y, psi, math.atan2(vy, vx) if (vx or vy) else 0.0,
        math.hypot(vx, vy),
        w_fl, w_fr, w_rl, w_rr,
        fz[0], fz[1], fz[2], fz[3],
        *fx_wheel, *fy_wheel, *slips, *alphas,
        *motor_torques,
        tb_fl, tb_fr, tb_rl, tb_rr,
        power, drag,
    )
    return derivs, signals


def derivatives(state, inputs, p: VehicleParams, road: RoadParams) -> list[float]:
    """d(state)/dt in the order of STATE_NAMES."""
    return _evaluate(state, inputs, p, road, False)[0]


def signals(state, inputs, p: VehicleParams, road: RoadParams) -> tuple[float, ...]:
    """Every plant output in the order of SIGNAL_NAMES."""
    return _evaluate(state, inputs, p, road, True)[1]


def derivatives_and_signals(state, inputs, p: VehicleParams, road: RoadParams) -> tuple[list[float], tuple[float, ...]]:
    """Both of the above from one evaluation."""
    return _evaluate(state, inputs, p, road, True)
