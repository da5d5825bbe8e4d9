"""The driver: a steering robot for the standard manoeuvres, and speed control.

Open-loop manoeuvres are functions of time (the FMVSS 126 waveform exactly); the
double lane change is a pure-pursuit path follower of the ISO 3888-2 centreline,
closed over the car's position on the road, and lane keeping the same follower of
the road's x axis (the split-mu tests). The speed control coasts, cruises or
gives full throttle; a brake demand from a set time on serves the braking tests. Angles are steering-wheel angles
(rad) unless a name says road-wheel; the road-wheel angle delta is the
steering-wheel angle over the steering ratio.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from typing import NamedTuple

from ..physics.parameters import DriverParams

INPUT_NAMES = ("vx", "x", "y", "psi")
OUTPUT_NAMES = ("steering_wheel_angle", "delta", "drive_torque_demand", "brake_torque_demand")


class SteeringTable(NamedTuple):
    times: tuple[float, ...]
    angles: tuple[float, ...]


class DriverState(NamedTuple):
    cruise_integral: float = 0.0      # integral of the speed error (m)
    integral_rate: float = 0.0        # its rate at the last sample: the speed error, 0 while saturated (m/s)
    last_time: float = math.nan       # time of the last sample (s)


def load_steering_table(path: str) -> SteeringTable:
    """Read a CSV of time (s, increasing) and steering-wheel angle (rad); a header row is allowed."""
    times: list[float] = []
    angles: list[float] = []
    with open(path, newline="") as handle:
        for line_number, row in enumerate(csv.reader(handle), start=1):
            if not row or row[0].strip().startswith("#"):
                continue
            try:
                t, angle = float(row[0]), float(row[1])
            except (ValueError, IndexError):
                if line_number == 1:
                    continue  # header
                raise ValueError(f"{path}:{line_number}: expected 'time, steering_wheel_angle' numbers, "
                                 f"got {row!r}") from None
            if not (math.isfinite(t) and math.isfinite(angle)):
                raise ValueError(f"{path}:{line_number}: non-finite value in {row!r}")
            if times and t <= times[-1]:
                raise ValueError(f"{path}:{line_number}: time {t} does not increase")
            times.append(t)
            angles.append(angle)
    if not times:
        raise ValueError(f"{path}: no data rows")
    return SteeringTable(tuple(times), tuple(angles))


def steering_table(p: DriverParams) -> SteeringTable | None:
    """The table the manoeuvre 'table' replays (None for every other manoeuvre); ValueError naming the
    problem when the file is not given or cannot be read."""
    if p.maneuver != "table":
        return None
    if not p.table_file:
        raise ValueError("maneuver 'table' needs a table_file")
    try:
        return load_steering_table(p.table_file)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the steering table {p.table_file!r}: {exc}") from None


def interpolate(table: SteeringTable, t: float) -> float:
    """Linear interpolation, held constant outside the table."""
    times, angles = table
    if t <= times[0]:
        return angles[0]
    if t >= times[-1]:
        return angles[-1]
    i = bisect.bisect_right(times, t)
    t0, t1 = times[i - 1], times[i]
    return angles[i - 1] + (angles[i] - angles[i - 1]) * (t - t0) / (t1 - t0)


def sine_with_dwell(tau: float, amplitude: float, frequency: float, dwell: float) -> float:
    """FMVSS 126 waveform, tau from the beginning of steer (s): A sin(2 pi f tau) up to the second peak
    at 0.75/f, held there for the dwell, then the sine resumes and ends at 1/f + dwell (COS)."""
    if tau <= 0.0:
        return 0.0
    peak = 0.75 / frequency
    if tau < peak:
        return amplitude * math.sin(2.0 * math.pi * frequency * tau)
    if tau < peak + dwell:
        return -amplitude
    if tau < 1.0 / frequency + dwell:
        return amplitude * math.sin(2.0 * math.pi * frequency * (tau - dwell))
    return 0.0


def completion_of_steer(p: DriverParams) -> float:
    """Time (s) at which the sine with dwell ends (COS)."""
    return p.start_time + 1.0 / p.frequency + p.dwell


def _ramp(tau: float, rate: float, end: float) -> float:
    return 0.0 if tau <= 0.0 else min(rate * tau, end)


def lane_widths(p: DriverParams) -> tuple[float, float, float]:
    """Widths (m) of the entry, side and exit lanes of ISO 3888-2 for a car of width vehicle_width."""
    w = p.vehicle_width
    return 1.1 * w + 0.25, w + 1.0, max(3.0, 1.3 * w + 0.25)


def lane_change_offsets(p: DriverParams) -> tuple[float, float]:
    """Centre-line offsets (m) of the side lane and the exit lane from the entry lane (ISO 3888-2)."""
    entry_width, side_width, exit_width = lane_widths(p)
    entry_half = 0.5 * entry_width
    side = entry_half + 1.0 + 0.5 * side_width
    # The exit lane's right-hand cones are in line with the entry lane's.
    exit_ = -entry_half + 0.5 * exit_width
    return side, exit_


# Section lengths (m): entry lane, lane change, side lane, lane change back, exit lane.
ISO3888_2_SECTIONS = (12.0, 13.5, 11.0, 12.5, 12.0)


def _blend(s: float) -> float:
    """Smooth step 0 -> 1 on [0, 1] with zero slope at both ends."""
    s = max(0.0, min(1.0, s))
    return 0.5 - 0.5 * math.cos(math.pi * s)


def lane_change_centerline(x: float, p: DriverParams) -> float:
    """Road y (m) of the path the driver aims for, at road x (m)."""
    side, exit_ = lane_change_offsets(p)
    s1, s2, s3, s4, _ = ISO3888_2_SECTIONS
    u = x - p.lane_change_start
    a = s1
    b = a + s2
    c = b + s3
    d = c + s4
    if u < a:
        return 0.0
    if u < b:
        return side * _blend((u - a) / s2)
    if u < c:
        return side
    if u < d:
        return side + (exit_ - side) * _blend((u - c) / s4)
    return exit_


def lane_change_gates(p: DriverParams) -> tuple[tuple[float, float, float, float], ...]:
    """The cone lines of ISO 3888-2: (x_start, x_end, y_right, y_left) in road coordinates (m) of the
    entry lane, the side lane and the exit lane; the lane-change sections between them have no cones."""
    entry_width, side_width, exit_width = lane_widths(p)
    entry_half, side_half, exit_half = 0.5 * entry_width, 0.5 * side_width, 0.5 * exit_width
    side, exit_ = lane_change_offsets(p)
    s1, s2, s3, s4, s5 = ISO3888_2_SECTIONS
    x0 = p.lane_change_start
    return ((x0, x0 + s1, -entry_half, entry_half),
            (x0 + s1 + s2, x0 + s1 + s2 + s3, side - side_half, side + side_half),
            (x0 + s1 + s2 + s3 + s4, x0 + s1 + s2 + s3 + s4 + s5, exit_ - exit_half, exit_ + exit_half))


def path_following_steer(vx: float, x: float, y: float, psi: float, p: DriverParams) -> float:
    """Pure pursuit: steering-wheel angle (rad) towards the path point one preview ahead; the path is the
    ISO 3888-2 centreline, or the road's x axis (y = 0) when the manoeuvre is lane keeping."""
    look_ahead = max(5.0, abs(vx) * p.preview_time)
    target_x = x + look_ahead
    dx = target_x - x
    dy = (lane_change_centerline(target_x, p) if p.maneuver == "double_lane_change" else 0.0) - y
    local_x = dx * math.cos(psi) + dy * math.sin(psi)
    local_y = -dx * math.sin(psi) + dy * math.cos(psi)
    alpha = math.atan2(local_y, local_x)
    delta = math.atan(2.0 * p.wheelbase * math.sin(alpha) / look_ahead)
    return delta * p.steering_ratio


def steering_wheel_angle(t: float, sensors: Sequence[float], p: DriverParams,
                         table: SteeringTable | None = None) -> float:
    """Steering-wheel angle (rad) the robot commands at time t, clipped to steering_wheel_max."""
    tau = t - p.start_time
    m = p.maneuver
    if m == "constant":
        angle = p.steer * p.steering_ratio
    elif m == "sine_with_dwell":
        angle = p.direction * sine_with_dwell(tau, p.amplitude, p.frequency, p.dwell)
    elif m == "step_steer":
        angle = p.direction * _ramp(tau, p.steer_rate, p.amplitude)
    elif m == "ramp_steer":
        angle = p.direction * _ramp(tau, p.ramp_rate, p.amplitude)
    elif m == "slowly_increasing_steer":
        angle = p.direction * _ramp(tau, p.ramp_rate, p.steering_wheel_max)
    elif m in ("double_lane_change", "lane_keeping"):
        vx, x, y, psi = sensors
        angle = path_following_steer(vx, x, y, psi, p)
    elif m == "table":
        if table is None:
            raise ValueError("maneuver 'table' needs driver.table_file")
        angle = interpolate(table, t)
    else:
        raise ValueError(f"unknown maneuver {m!r}")
    limit = p.steering_wheel_max
    return max(-limit, min(limit, angle))


def evaluate(t: float, sensors: Sequence[float], cruise_integral: float, p: DriverParams,
             table: SteeringTable | None = None) -> tuple[tuple[float, float, float, float], float]:
    """The driver's outputs (OUTPUT_NAMES order) at time t, and d(cruise_integral)/dt (m/s).

    Speed control: coast (no torque), cruise (PI on the speed error, with anti-windup) or throttle
    (drive_torque_max from start_time on). From brake_start_time on a driver with brake_torque > 0
    demands that total brake torque and no drive torque.
    """
    swa = steering_wheel_angle(t, sensors, p, table)
    drive, brake_demand, integral_rate = 0.0, 0.0, 0.0
    if p.brake_torque > 0.0 and t >= p.brake_start_time:
        brake_demand = p.brake_torque  # foot on the brake, off the throttle; the cruise integral rests
    elif p.speed_control == "throttle":
        drive = p.drive_torque_max if t >= p.start_time else 0.0
    elif p.speed_control == "cruise":
        error = p.speed - sensors[0]
        drive = p.cruise_gain * error + p.cruise_integral_gain * cruise_integral
        limit = p.drive_torque_max
        if abs(drive) > limit:
            drive = math.copysign(limit, drive)  # anti-windup: no integration while saturated
        else:
            integral_rate = error
    return (swa, swa / p.steering_ratio, drive, brake_demand), integral_rate


def sample(state: DriverState, t: float, sensors: Sequence[float], p: DriverParams,
           table: SteeringTable | None = None) -> tuple[DriverState, tuple[float, float, float, float]]:
    """One sample of the steering robot and the speed control at time t: advance the cruise integral by
    forward Euler over the time since the previous sample, then evaluate.

    Returns the new state and the outputs (OUTPUT_NAMES order) to hold until the next sample.
    """
    integral = state.cruise_integral
    if not math.isnan(state.last_time):
        integral += (t - state.last_time) * state.integral_rate
    outputs, rate = evaluate(t, sensors, integral, p, table)
    return DriverState(integral, rate, t), outputs
