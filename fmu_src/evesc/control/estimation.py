"""What the ECU knows of the car beyond its sensors: its speed over the road, the road's friction, the wheels'
slip and the torques its actuators deliver. From the ESC sensor cluster and its own commands only.

Speed: the reference speed of production ABS (Bosch Automotive Handbook, "Antilock braking system": the
reference speed follows the wheel speeds within slopes the car can make; van Zanten, SAE 2000-01-1633), with the
slope taken from the longitudinal accelerometer. The estimate is predicted by integrating
dVx/dt = ax + Vy r (the accelerometer reads the specific force) and pulled into the interval the wheels allow:
a braked wheel turns slower than the ground under it, so its speed is a lower bound of the car's; a driven wheel
turns faster, an upper bound; a free-rolling wheel both. Which a wheel is comes from the torque the ECU
commanded it, through the ECU's model of the motor and brake lags. A wheel far below (or above) the prediction
that its torque cannot explain is recovering from lock (or spin) and bounds nothing. With every wheel braked or
spinning the estimate is the accelerometer's integral alone: it holds through full lock and full spin.

Friction: the Dugoff tyre inverted per axle (a slip-based estimate at the limit, in the spirit of the
utilisation methods: Rajamani, Vehicle Dynamics and Control, ch. 14, and van Zanten 2000). The axle's lateral
force comes from the measured lateral and yaw accelerations, its slip angle from the steering angle, the yaw
rate and the sideslip and speed estimates. Dugoff's law at lambda < 1 gives F = X (1 - X / (4 k)) with
X = mu Fz and k = C_alpha |tan alpha| the linear force, so X = 2 k (1 - sqrt(1 - F / k)): where the force falls
short of the linear one the friction is observed; where it does not, X >= 2 k is all that is known. The estimate
moves to the observed friction of the more saturated axle, or, with wheels braked or driven past the peak of
their slip, to the utilisation |a| / g; elsewhere it only rises, to what the car is seen to use or the linear
tyres prove, never above its initial value (the prior). Far from the limit it keeps what it last knew.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from ..physics.body import axle_loads, wheel_loads
from ..physics.parameters import EscParams, VehicleParams
from ..physics.road import aero_drag, rolling_resistance
from ..physics.tyre import cornering_stiffness
from ..physics.vehicle import ROLLING_FADE_SPEED

# An axle whose force is below this share of the linear one is well past its linear range (utilising at least
# 77 % of its friction, by Dugoff's law): there the friction is observed ...
_OBSERVED_RATIO: Final = 0.7
# ... provided the shortfall is larger than this share of the axle's load: smaller ones are within what errors
# of the sideslip estimate and the tyre's lag make of the slip angle.
_OBSERVED_SHORTFALL_LOAD: Final = 0.2
# The slip-angle balance (rad) beyond the linear tyres' that tells which axle saturates.
_BALANCE_MIN: Final = 0.003
# Below this speed (m/s) neither the slip angles nor the slip ratios say anything.
_MIN_SPEED: Final = 3.0
# The friction estimate never falls below this.
_MU_MIN: Final = 0.05


def wheel_implied_vx(omega: float, x_wheel: float, y_wheel: float, delta: float, yaw_rate: float,
                     tan_beta: float, radius: float) -> float:
    """The car's Vx a free-rolling wheel at (x_wheel, y_wheel), steered by delta, implies: its rolling speed is
    the velocity of its centre along the wheel plane, (Vx - r y) cos delta + (Vx tan beta + r x) sin delta."""
    cos_d, sin_d = math.cos(delta), math.sin(delta)
    return (omega * radius + yaw_rate * (y_wheel * cos_d - x_wheel * sin_d)) / (cos_d + tan_beta * sin_d)


def implied_speeds(omegas: Sequence[float], delta: float, yaw_rate: float, beta_est: float,
                   vehicle: VehicleParams) -> tuple[float, float, float, float]:
    """The Vx each of the four wheels implies (m/s, fl, fr, rl, rr)."""
    b = vehicle.body
    radius, half, tan_beta = vehicle.wheel.wheel_radius, 0.5 * b.track_width, math.tan(beta_est)
    return (wheel_implied_vx(omegas[0], b.lf, half, delta, yaw_rate, tan_beta, radius),
            wheel_implied_vx(omegas[1], b.lf, -half, delta, yaw_rate, tan_beta, radius),
            wheel_implied_vx(omegas[2], -b.lr, half, 0.0, yaw_rate, tan_beta, radius),
            wheel_implied_vx(omegas[3], -b.lr, -half, 0.0, yaw_rate, tan_beta, radius))


def middle_speed(speeds: tuple[float, float, float, float]) -> float:
    """The mean of the middle two: a braked or a spinning wheel is the slowest or the fastest and drops out.
    How the estimate starts, with the wheels rolling freely."""
    w0, w1, w2, w3 = speeds
    lowest = min(min(w0, w1), min(w2, w3))
    highest = max(max(w0, w1), max(w2, w3))
    return 0.5 * (w0 + w1 + w2 + w3 - lowest - highest)


def lag(value: float, target: float, dt: float, time_constant: float) -> float:
    """A first-order lag advanced exactly over dt with its input held."""
    return target + (value - target) * math.exp(-dt / time_constant)


def slip_ratios(speeds: tuple[float, float, float, float],
                vx_est: float) -> tuple[float, float, float, float]:
    """Each wheel's slip ratio against the estimated speed, (w - v) / max(|v|, |w|, 1 m/s): negative braking."""
    def slip(w: float) -> float:
        return (w - vx_est) / max(max(abs(vx_est), abs(w)), 1.0)
    return (slip(speeds[0]), slip(speeds[1]), slip(speeds[2]), slip(speeds[3]))


def free_torque(mu: float, vehicle: VehicleParams, esc: EscParams) -> float:
    """Within +- this torque (N m) a wheel rolls freely: speed_free_torque, or speed_free_grip_share of a static
    corner's grip torque mu m g r / 4 where that is less (on ice a cruising wheel's 40 N m already slips it 6 %)."""
    b = vehicle.body
    grip = mu * 0.25 * b.mass * b.gravity * vehicle.wheel.wheel_radius
    return min(esc.speed_free_torque, esc.speed_free_grip_share * grip)


def reference_speed(vx_prev: float, dt: float, ax: float, yaw_rate: float, beta_est: float,
                    speeds: tuple[float, float, float, float], net_torques: tuple[float, float, float, float],
                    esc: EscParams, free: float = -1.0) -> float:
    """The next speed estimate (m/s) from the previous one, dt (s) of accelerometer, and the wheels' bounds.

    net_torques: the ECU's model of each wheel's delivered motor torque less its brake torque (N m). Within
    +-free (free_torque; by default speed_free_torque) a wheel rolls freely and bounds the speed both ways.
    """
    predicted = vx_prev + dt * (ax + vx_prev * math.tan(beta_est) * yaw_rate)
    lower, upper = -math.inf, math.inf
    tolerance = esc.speed_plausible_share * abs(predicted) + esc.speed_plausible_margin
    if free < 0.0:
        free = esc.speed_free_torque
    for w, torque in zip(speeds, net_torques):
        # Not braked: it turns at least as fast as the ground, unless it is still far below (recovering).
        if torque >= -free and w >= predicted - tolerance:
            upper = min(upper, w)
        # Not driven: at most as fast, unless still far above (a spin dying out).
        if torque <= free and w <= predicted + tolerance:
            lower = max(lower, w)
    if lower == -math.inf and upper == math.inf:
        # No wheel near the prediction: if the free-rolling ones agree with each other, the prediction has lost
        # the car (the integral of a wrong sideslip in a spin): they are the speed again.
        target = _agreeing_free_wheels(speeds, net_torques, free, tolerance, predicted)
    elif lower > upper:
        # Free wheels that disagree: none rolls quite freely (in a slide their spin lags the car's); the speed
        # is between them.
        target = max(upper, min(lower, predicted))
    else:
        target = max(lower, min(upper, predicted))
    gain = min(1.0, dt / esc.speed_correction_time)
    return max(0.0, predicted + gain * (target - predicted))


def _agreeing_free_wheels(speeds: tuple[float, float, float, float], net_torques: tuple[float, float, float, float],
                          free: float, tolerance: float, predicted: float) -> float:
    """The mean speed of the free-rolling wheels if there are at least two and they agree within tolerance,
    else the prediction."""
    count = 0
    total, lowest, highest = 0.0, math.inf, -math.inf
    for w, torque in zip(speeds, net_torques):
        if abs(torque) <= free:
            count += 1
            total += w
            lowest = min(lowest, w)
            highest = max(highest, w)
    if count >= 2 and highest - lowest <= tolerance:
        return total / count
    return predicted


def _axle_friction(force: float, tan_alpha: float, c_axle: float, fz_axle: float) -> tuple[float, bool]:
    """(friction, observed) of one axle from Dugoff's law inverted: the friction if the force falls short of
    the linear one, else the lower bound it proves (observed False)."""
    linear = c_axle * abs(tan_alpha)
    if fz_axle <= 0.0 or linear <= 0.0:
        return 0.0, False
    ratio = abs(force) / linear
    observed = ratio < _OBSERVED_RATIO and linear - abs(force) > _OBSERVED_SHORTFALL_LOAD * fz_axle
    return 2.0 * linear * (1.0 - math.sqrt(max(0.0, 1.0 - ratio))) / fz_axle, observed


def friction_estimate(mu_prev: float, dt: float, ax: float, ay: float, yaw_rate: float, yaw_acceleration: float,
                      delta: float, vx_est: float, beta_est: float, slips: tuple[float, float, float, float],
                      vehicle: VehicleParams, esc: EscParams, held: int = 0) -> float:
    """The next friction estimate from the previous one over dt (s): see the module's docstring. held: how many
    wheels the slip layer (ABS, traction control) holds at their slip target, at the road's limit."""
    b = vehicle.body
    g = b.gravity
    mu_max = esc.mu_estimate
    # What the tyres give: the accelerometer's specific force plus what drag (still air: the ECU knows no wind)
    # and rolling take, by the plant's own functions over the ECU's model of the car.
    resistance = (aero_drag(vx_est, 0.0, b.drag_coefficient, b.frontal_area, b.air_density)
                  + rolling_resistance(vx_est, b.mass * g, b.rolling_resistance, ROLLING_FADE_SPEED))
    ax_tyres = ax + resistance / b.mass
    used = math.hypot(ax_tyres, ay) / g
    if vx_est < _MIN_SPEED:
        return max(mu_prev, min(mu_max, used))
    front, rear = axle_loads(b, ax, 0.0, 0.0)
    fz = wheel_loads(b, front, rear, ay)
    fz0 = vehicle.nominal_load
    tyre = vehicle.tyre
    c_front = cornering_stiffness(fz[0], fz0, tyre) + cornering_stiffness(fz[1], fz0, tyre)
    c_rear = cornering_stiffness(fz[2], fz0, tyre) + cornering_stiffness(fz[3], fz0, tyre)
    length = b.wheelbase
    # Axle lateral forces from the lateral and yaw accelerations; slip angles of the axles' centres.
    fy_front = (b.mass * b.lr * ay + b.yaw_inertia * yaw_acceleration) / length
    fy_rear = (b.mass * b.lf * ay - b.yaw_inertia * yaw_acceleration) / length
    vy = vx_est * math.tan(beta_est)
    tan_front = math.tan(delta - math.atan2(vy + b.lf * yaw_rate, vx_est))
    tan_rear = (vy - b.lr * yaw_rate) / vx_est
    mu_f, seen_f = _axle_friction(fy_front, tan_front, c_front, fz[0] + fz[1])
    mu_r, seen_r = _axle_friction(fy_rear, tan_rear, c_rear, fz[2] + fz[3])
    # Which axle is past its linear range the sideslip estimate cannot say for certain (its error is as large
    # as a saturating slip angle on dry roads), but the difference of the slip angles, delta - L r / Vx, holds
    # no sideslip: beyond what linear tyres would take for these forces, the front is saturating
    # (understeer); short of it, the rear (oversteer). An axle counts as observed only on its side.
    balance = tan_front + tan_rear - (fy_front / c_front - fy_rear / c_rear)
    # A balance within what the tyres' lag and the sampled yaw acceleration make of it says nothing, and an
    # axle near a reversal of its force (a transient) cannot be judged saturated at all.
    telling = abs(balance) >= _BALANCE_MIN
    seen_f = seen_f and telling and balance * fy_front > 0.0 and abs(fy_front) >= _MU_MIN * (fz[0] + fz[1])
    seen_r = seen_r and telling and balance * fy_rear < 0.0 and abs(fy_rear) >= _MU_MIN * (fz[2] + fz[3])
    target = math.inf
    if seen_f:
        target = mu_f
    if seen_r:
        target = min(target, mu_r)
    # Two or more wheels past the peak of their slip, or held at it: the car uses what the road gives.
    past_peak = 0
    for s in slips:
        if abs(s) > esc.friction_slip_threshold:
            past_peak += 1
    if max(past_peak, held) >= 2:
        target = min(target, max(used, _MU_MIN))
    if target < math.inf:
        target = max(target, used)
        mu = lag(mu_prev, max(_MU_MIN, min(mu_max, target)), dt, esc.friction_time_constant)
        return mu
    # Nothing observed: the estimate only rises, to what is used or what linear tyres prove.
    proven = max(used, max(mu_f, mu_r))
    if proven > mu_prev:
        return lag(mu_prev, min(mu_max, proven), dt, esc.friction_time_constant)
    return mu_prev
