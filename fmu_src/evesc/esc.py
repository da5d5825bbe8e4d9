"""Electronic stability control: reference model, control law and torque allocation.

The controller sees sensor signals only (``INPUT_NAMES``): the road-wheel steering
angle from the steering-angle sensor, the yaw-rate and lateral-acceleration
sensors, the four wheel speeds and the driver's torque demands. Its model of the
car (``vehicle``) is a VehicleParams record: by default the plant's own values, a
perfectly calibrated ECU.

Upper controller: the desired yaw rate and sideslip of paper eqs 9-10 (Rajamani),
bounded by friction; a sliding variable s = (r - r_des) - xi (beta - bound(beta))
with a dead band gives the corrective yaw moment M = -K (|s| - dead band) sign(s).
beta is not measured: it is integrated from d(beta)/dt = ay / Vx - r with a leak.

Lower controller: M goes first to a left/right torque difference of the in-wheel
motors on top of the driver's demand (within motor and friction limits), and
what the motors cannot give goes to one friction brake: the outer front wheel
against oversteer, the inner rear wheel against understeer.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

from . import motor
from .body import WHEEL_SIDE, axle_loads, wheel_loads
from .parameters import EscParams, VehicleParams

INPUT_NAMES = (
    "delta", "yaw_rate", "ay",
    "omega_fl", "omega_fr", "omega_rl", "omega_rr",
    "drive_torque_demand", "brake_torque_demand",
)

OUTPUT_NAMES = (
    "motor_torque_cmd_fl", "motor_torque_cmd_fr", "motor_torque_cmd_rl", "motor_torque_cmd_rr",
    "brake_torque_cmd_fl", "brake_torque_cmd_fr", "brake_torque_cmd_rl", "brake_torque_cmd_rr",
    "yaw_rate_ref", "beta_ref", "yaw_moment_cmd", "esc_active", "beta_est", "vx_est",
)

# Below this estimated speed the sideslip integrator and the references rest.
_REFERENCE_MIN_SPEED: Final = 1.0  # m/s
# Remaining yaw moments smaller than this are not worth a brake application.
_BRAKE_MIN_MOMENT: Final = 1.0  # N m


def understeer_gradient(vehicle: VehicleParams) -> float:
    """K_v = m (l_r C_a,r - l_f C_a,f) / (2 C_a,f C_a,r L) (s^2/m, rad per m/s^2), per-tyre stiffness."""
    b, t = vehicle.body, vehicle.tyre
    ca = t.c_alpha
    return b.mass * (b.lr * ca - b.lf * ca) / (2.0 * ca * ca * b.wheelbase)


def desired_yaw_rate(delta: float, vx: float, vehicle: VehicleParams, esc: EscParams) -> float:
    """Paper eq. 9: r_des = Vx delta / (L + K_v Vx^2), bounded by factor mu g / Vx (rad/s)."""
    if vx < _REFERENCE_MIN_SPEED:
        return 0.0
    b = vehicle.body
    r = vx * delta / (b.wheelbase + understeer_gradient(vehicle) * vx * vx)
    bound = esc.yaw_rate_bound_factor * esc.mu_estimate * b.gravity / vx
    return max(-bound, min(bound, r))


def sideslip_bound(vehicle: VehicleParams, esc: EscParams) -> float:
    """|beta| <= atan(factor mu g) (rad)."""
    return math.atan(esc.sideslip_bound_factor * esc.mu_estimate * vehicle.body.gravity)


def desired_sideslip(delta: float, vx: float, vehicle: VehicleParams, esc: EscParams) -> float:
    """Paper eq. 10: beta_des = (l_r - l_f m Vx^2 / (2 C_a,r L)) delta / (L + K_v Vx^2), bounded (rad)."""
    if vx < _REFERENCE_MIN_SPEED:
        return 0.0
    b = vehicle.body
    length = b.wheelbase
    beta = ((b.lr - b.lf * b.mass * vx * vx / (2.0 * vehicle.tyre.c_alpha * length)) * delta
            / (length + understeer_gradient(vehicle) * vx * vx))
    bound = sideslip_bound(vehicle, esc)
    return max(-bound, min(bound, beta))


def speed_estimate(omegas, vehicle: VehicleParams) -> float:
    """Vx estimate (m/s) from the four wheel speeds: their mean times the rolling radius."""
    return vehicle.wheel.wheel_radius * 0.25 * (omegas[0] + omegas[1] + omegas[2] + omegas[3])


def sideslip_rate(beta_est: float, ay: float, yaw_rate: float, vx_est: float, esc: EscParams) -> float:
    """d(beta_est)/dt = ay / Vx - r - beta_est / T_leak (rad/s); rests at low speed."""
    leak = beta_est / esc.sideslip_leak_time
    if vx_est < _REFERENCE_MIN_SPEED:
        return -leak
    return ay / vx_est - yaw_rate - leak


def corrective_yaw_moment(yaw_rate: float, yaw_rate_ref: float, beta_est: float, vx_est: float,
                          vehicle: VehicleParams, esc: EscParams) -> float:
    """Yaw moment (N m) from the sliding variable with a dead band; zero below min_speed."""
    if vx_est < esc.min_speed:
        return 0.0
    bound = sideslip_bound(vehicle, esc)
    beta_excess = beta_est - max(-bound, min(bound, beta_est))
    # beta < 0 is the rear sliding out of a left turn: it asks for the same clockwise moment as too much yaw.
    s = (yaw_rate - yaw_rate_ref) - esc.sideslip_weight * beta_excess
    if abs(s) <= esc.dead_band:
        return 0.0
    moment = -esc.yaw_moment_gain * (s - math.copysign(esc.dead_band, s))
    return max(-esc.yaw_moment_max, min(esc.yaw_moment_max, moment))


def allocate(moment: float, yaw_rate: float, ay: float, omegas, drive_demand: float, brake_demand: float,
             vehicle: VehicleParams, esc: EscParams) -> tuple[list[float], list[float]]:
    """Motor and brake torque commands (N m, order fl, fr, rl, rr) that add `moment` to the driver's demand."""
    b = vehicle.body
    radius = vehicle.wheel.wheel_radius
    base = 0.25 * drive_demand
    front_share = esc.brake_front_share
    brakes = [0.5 * front_share * brake_demand] * 2 + [0.5 * (1.0 - front_share) * brake_demand] * 2
    if moment == 0.0:
        return [base] * 4, brakes
    half = 0.5 * b.track_width
    # The ECU's estimate of the wheel loads: static loads plus the measured lateral transfer.
    front, rear = axle_loads(b, 0.0, 0.0, 0.0)
    fz = wheel_loads(b, front, rear, ay)
    # +-dF on the right/left wheels of both axles gives the yaw moment 2 t dF.
    delta_torque = moment / (2.0 * b.track_width) * radius
    motors = [0.0] * 4
    achieved = 0.0
    for i in range(4):
        limit = min(motor.torque_limit(omegas[i], vehicle.motor), esc.mu_estimate * fz[i] * radius)
        wanted = base - WHEEL_SIDE[i] * delta_torque
        command = max(-limit, min(limit, wanted))
        motors[i] = command
        achieved += -WHEEL_SIDE[i] * half * (command - base) / radius
    remaining = moment - achieved
    if abs(remaining) > _BRAKE_MIN_MOMENT:
        # Braking a right wheel turns the car clockwise (moment < 0).
        right = remaining < 0.0
        oversteer = remaining * yaw_rate < 0.0
        index = (1 if right else 0) if oversteer else (3 if right else 2)
        wanted = abs(remaining) / half * radius
        limit = min(vehicle.brake.brake_torque_max, esc.mu_estimate * fz[index] * radius)
        brakes[index] += min(limit, wanted)
    return motors, brakes


def evaluate(beta_est: float, sensors, vehicle: VehicleParams, esc: EscParams) -> tuple[tuple, float]:
    """Controller outputs (OUTPUT_NAMES order) and d(beta_est)/dt for the current sensor readings."""
    (delta, yaw_rate, ay, w_fl, w_fr, w_rl, w_rr, drive_demand, brake_demand) = sensors
    omegas = (w_fl, w_fr, w_rl, w_rr)
    vx_est = speed_estimate(omegas, vehicle)
    r_ref = desired_yaw_rate(delta, vx_est, vehicle, esc)
    beta_ref = desired_sideslip(delta, vx_est, vehicle, esc)
    moment = corrective_yaw_moment(yaw_rate, r_ref, beta_est, vx_est, vehicle, esc) if esc.enabled else 0.0
    motors, brakes = allocate(moment, yaw_rate, ay, omegas, drive_demand, brake_demand, vehicle, esc)
    outputs = (*motors, *brakes, r_ref, beta_ref, moment, 1.0 if moment != 0.0 else 0.0, beta_est, vx_est)
    return outputs, sideslip_rate(beta_est, ay, yaw_rate, vx_est, esc)


class EcuState(NamedTuple):
    """What the ECU keeps between samples: the estimator, its last rate and the time of the last sample."""

    beta_est: float = 0.0
    beta_rate: float = 0.0
    last_time: float = math.nan   # no sample yet


def sample(state: EcuState, time: float, sensors, vehicle: VehicleParams, esc: EscParams) -> tuple[EcuState, tuple]:
    """One ECU sample at `time`: advance the estimator by forward Euler over the time since the previous
    sample, then evaluate. Returns the new state and the outputs to hold until the next sample."""
    beta = state.beta_est
    if not math.isnan(state.last_time):
        beta += (time - state.last_time) * state.beta_rate
    outputs, rate = evaluate(beta, sensors, vehicle, esc)
    return EcuState(beta, rate, time), outputs
