"""The vehicle plant assembled: state layout, right-hand side and output signals.

``derivatives(state, inputs, p, road)`` is the pure right-hand side shared by the
vehicle FMU's integrator and the monolithic solve_ivp run; ``signals`` evaluates
every output the plant reports. Both take the state as a flat sequence in the
order of ``STATE_NAMES`` and the inputs in the order of ``INPUT_NAMES``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from . import brake
from .body import axle_loads, body_accelerations, wheel_loads, wheel_positions
from .motor import delivered_torque, electrical_power
from .motor import torque_rate as motor_torque_rate
from .parameters import RoadParams, VehicleParams
from .road import aero_drag, friction_at, rolling_resistance
from .tyre import slip_angle, slip_ratio, transient_tyre_forces

WHEELS = ("fl", "fr", "rl", "rr")

STATE_NAMES = (
    "vx", "vy", "yaw_rate", "x", "y", "psi",
    "omega_fl", "omega_fr", "omega_rl", "omega_rr",
    "motor_torque_fl", "motor_torque_fr", "motor_torque_rl", "motor_torque_rr",
    "brake_torque_fl", "brake_torque_fr", "brake_torque_rl", "brake_torque_rr",
    "ax_load", "ay_load",
    "tyre_deflection_fl", "tyre_deflection_fr", "tyre_deflection_rl", "tyre_deflection_rr",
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

# What _corner returns: Fx, Fy on the body (N), d(omega)/dt (rad/s^2), delivered motor torque (N m),
# Fx, Fy in the wheel frame (N), v_long, v_lat (m/s), d(tyre deflection)/dt (m/s).
Corner = tuple[float, float, float, float, float, float, float, float, float]

# Rolling resistance fades to zero below this rolling (contact) speed, so a wheel at rest feels none.
ROLLING_FADE_SPEED: Final = 0.1  # m/s
# math.hypot and math.atan2 bound once: mypyc would look them up in the math module at every call (tyre.py).
_hypot: Final = math.hypot
_atan2: Final = math.atan2


def initial_state(speed: float, p: VehicleParams) -> list[float]:
    """Straight running at `speed` (m/s) with free-rolling wheels, at the road origin."""
    state = [0.0] * len(STATE_NAMES)
    state[0] = speed
    state[6:10] = [speed / p.wheel.wheel_radius] * 4
    return state


def _corner(vx: float, vy: float, r: float, xw: float, yw: float, steered: bool, cos_d: float, sin_d: float,
            x: float, y: float, cos_psi: float, sin_psi: float, omega: float, deflection: float, fz: float,
            fz0: float, motor_torque: float, brake_torque: float, p: VehicleParams, road: RoadParams) -> Corner:
    """One corner of the car, its wheel at (xw, yw) in the body frame: (Fx, Fy on the body, d(omega)/dt,
    the delivered motor torque, Fx, Fy in the wheel frame, v_long, v_lat of the wheel centre,
    d(tyre deflection)/dt)."""
    # Velocity of the wheel centre in the body frame, then in the wheel frame.
    u = vx - r * yw
    v = vy + r * xw
    if steered:
        v_long = u * cos_d + v * sin_d
        v_lat = -u * sin_d + v * cos_d
    else:
        v_long, v_lat = u, v
    # Friction where the contact patch is on the road.
    mu_peak, mu_slide = friction_at(road, x + xw * cos_psi - yw * sin_psi, y + xw * sin_psi + yw * cos_psi)
    tyre, radius = p.tyre, p.wheel.wheel_radius
    fx_w, fy_w, deflection_rate = transient_tyre_forces(v_long, v_lat, radius * omega, deflection, fz, fz0,
                                                        mu_peak, mu_slide, tyre)
    if steered:
        fx_b, fy_b = fx_w * cos_d - fy_w * sin_d, fx_w * sin_d + fy_w * cos_d
    else:
        fx_b, fy_b = fx_w, fy_w
    drive = delivered_torque(motor_torque, omega, p.motor)
    inertia = p.wheel.wheel_inertia
    others = drive - radius * fx_w
    spin_acc = (others + brake.wheel_torque(brake_torque, omega, radius, others, inertia, p.brake)) / inertia
    return fx_b, fy_b, spin_acc, drive, fx_w, fy_w, v_long, v_lat, deflection_rate


def _evaluate(state: Sequence[float], inputs: Sequence[float], p: VehicleParams, road: RoadParams,
              want_signals: bool) -> tuple[list[float], tuple[float, ...]]:
    # Written for speed (it runs six times per communication step): the four corners are four calls, the
    # per-corner results fixed-size tuples (C structs in the compiled build), nothing is built in a loop.
    (vx, vy, r, x, y, psi,
     w_fl, w_fr, w_rl, w_rr,
     tm_fl, tm_fr, tm_rl, tm_rr,
     tb_fl, tb_fr, tb_rl, tb_rr,
     ax_load, ay_load,
     u_fl, u_fr, u_rl, u_rr) = state
    delta = inputs[0]
    body, motor_p, brake_p = p.body, p.motor, p.brake

    drag = aero_drag(vx, road.wind_speed, body.drag_coefficient, body.frontal_area, body.air_density)
    front, rear = axle_loads(body, ax_load, drag, road.grade)
    fz_fl, fz_fr, fz_rl, fz_rr = wheel_loads(body, front, rear, ay_load)
    # Rolling resistance comes from the rolling of each wheel (its hysteresis): a locked, sliding wheel has none.
    radius, f_roll = p.wheel.wheel_radius, body.rolling_resistance
    rolling = (rolling_resistance(radius * w_fl, fz_fl, f_roll, ROLLING_FADE_SPEED)
               + rolling_resistance(radius * w_fr, fz_fr, f_roll, ROLLING_FADE_SPEED)
               + rolling_resistance(radius * w_rl, fz_rl, f_roll, ROLLING_FADE_SPEED)
               + rolling_resistance(radius * w_rr, fz_rr, f_roll, ROLLING_FADE_SPEED))
    fz0 = p.nominal_load

    cos_d, sin_d = math.cos(delta), math.sin(delta)
    cos_psi, sin_psi = math.cos(psi), math.sin(psi)
    (x_fl, y_fl), (x_fr, y_fr), (x_rl, y_rl), (x_rr, y_rr) = wheel_positions(body)
    fl = _corner(vx, vy, r, x_fl, y_fl, True, cos_d, sin_d, x, y, cos_psi, sin_psi, w_fl, u_fl, fz_fl, fz0,
                 tm_fl, tb_fl, p, road)
    fr = _corner(vx, vy, r, x_fr, y_fr, True, cos_d, sin_d, x, y, cos_psi, sin_psi, w_fr, u_fr, fz_fr, fz0,
                 tm_fr, tb_fr, p, road)
    rl = _corner(vx, vy, r, x_rl, y_rl, False, cos_d, sin_d, x, y, cos_psi, sin_psi, w_rl, u_rl, fz_rl, fz0,
                 tm_rl, tb_rl, p, road)
    rr = _corner(vx, vy, r, x_rr, y_rr, False, cos_d, sin_d, x, y, cos_psi, sin_psi, w_rr, u_rr, fz_rr, fz0,
                 tm_rr, tb_rr, p, road)

    dvx, dvy, dr = body_accelerations(body, vx, vy, r, (fl[0], fr[0], rl[0], rr[0]), (fl[1], fr[1], rl[1], rr[1]),
                                      drag + rolling, road.grade)
    # Kinematic accelerations of the CG in body axes: what transfers load.
    ax_kin = dvx - vy * r
    ay_kin = dvy + vx * r
    tau = body.load_transfer_time_constant
    derivs = [
        dvx, dvy, dr,
        vx * cos_psi - vy * sin_psi,
        vx * sin_psi + vy * cos_psi,
        r,
        fl[2], fr[2], rl[2], rr[2],
        motor_torque_rate(tm_fl, inputs[1], w_fl, motor_p), motor_torque_rate(tm_fr, inputs[2], w_fr, motor_p),
        motor_torque_rate(tm_rl, inputs[3], w_rl, motor_p), motor_torque_rate(tm_rr, inputs[4], w_rr, motor_p),
        brake.torque_rate(tb_fl, inputs[5], brake_p), brake.torque_rate(tb_fr, inputs[6], brake_p),
        brake.torque_rate(tb_rl, inputs[7], brake_p), brake.torque_rate(tb_rr, inputs[8], brake_p),
        (ax_kin - ax_load) / tau,
        (ay_kin - ay_load) / tau,
        fl[8], fr[8], rl[8], rr[8],
    ]
    if not want_signals:
        return derivs, ()

    # An accelerometer at the CG reads the specific force: kinematic acceleration minus gravity.
    g_sin = body.gravity * math.sin(road.grade)
    v_min = p.tyre.slip_min_speed
    power = (0.0 + electrical_power(fl[3], w_fl, motor_p) + electrical_power(fr[3], w_fr, motor_p)
             + electrical_power(rl[3], w_rl, motor_p) + electrical_power(rr[3], w_rr, motor_p))
    signals = (
        vx, vy, r, ax_kin + g_sin, ay_kin, x, y, psi, _atan2(vy, vx) if (vx or vy) else 0.0,
        _hypot(vx, vy),
        w_fl, w_fr, w_rl, w_rr,
        fz_fl, fz_fr, fz_rl, fz_rr,
        fl[4], fr[4], rl[4], rr[4],
        fl[5], fr[5], rl[5], rr[5],
        slip_ratio(fl[6], radius * w_fl, v_min), slip_ratio(fr[6], radius * w_fr, v_min),
        slip_ratio(rl[6], radius * w_rl, v_min), slip_ratio(rr[6], radius * w_rr, v_min),
        slip_angle(fl[6], fl[7], v_min), slip_angle(fr[6], fr[7], v_min),
        slip_angle(rl[6], rl[7], v_min), slip_angle(rr[6], rr[7], v_min),
        fl[3], fr[3], rl[3], rr[3],
        tb_fl, tb_fr, tb_rl, tb_rr,
        power, drag,
    )
    return derivs, signals


class Plant:
    """The right-hand side with its inputs held and its parameters bound: what the integrator calls.

    A compiled class (evesc.native) whose bound methods the compiled integrator calls without a Python frame
    in between, unlike a closure in the slave.
    """

    def __init__(self, inputs: Sequence[float], p: VehicleParams, road: RoadParams) -> None:
        self.inputs = inputs
        self.p = p
        self.road = road

    def derivatives(self, t: float, state: Sequence[float]) -> list[float]:
        """d(state)/dt at time t (the plant is autonomous: t is the integrator's)."""
        return _evaluate(state, self.inputs, self.p, self.road, False)[0]

    def derivatives_and_signals(self, t: float, state: Sequence[float]) -> tuple[list[float], tuple[float, ...]]:
        """Both d(state)/dt and every output signal from one evaluation."""
        return _evaluate(state, self.inputs, self.p, self.road, True)


def derivatives(state: Sequence[float], inputs: Sequence[float], p: VehicleParams, road: RoadParams) -> list[float]:
    """d(state)/dt in the order of STATE_NAMES."""
    return _evaluate(state, inputs, p, road, False)[0]


def signals(state: Sequence[float], inputs: Sequence[float], p: VehicleParams, road: RoadParams) -> tuple[float, ...]:
    """Every plant output in the order of SIGNAL_NAMES."""
    return _evaluate(state, inputs, p, road, True)[1]


def derivatives_and_signals(state: Sequence[float], inputs: Sequence[float], p: VehicleParams,
                            road: RoadParams) -> tuple[list[float], tuple[float, ...]]:
    """Both of the above from one evaluation."""
    return _evaluate(state, inputs, p, road, True)
