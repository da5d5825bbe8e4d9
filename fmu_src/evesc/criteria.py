"""Metrics and pass/fail criteria computed from a run's time series (analysis: numpy and scipy).

FMVSS 126 (sine with dwell), with the standard's definitions: BOS is the
beginning of steer, COS its completion; the yaw rate is filtered with a 6 Hz
12-pole phaseless Butterworth (a 6th-order filter run forwards and backwards);
the yaw-rate ratios are taken against the first peak produced by the reversal of
the steering; the lateral displacement of the CG is measured at BOS + 1.07 s in
the frame of the car's heading at BOS.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, filtfilt

from .driver import completion_of_steer
from .results import Result
from .scenario import Scenario

YAW_RATIO_1S_LIMIT = 0.35        # yaw rate at COS + 1.00 s over its peak
YAW_RATIO_1_75S_LIMIT = 0.20     # yaw rate at COS + 1.75 s over its peak
LATERAL_DISPLACEMENT_LIMIT = 1.83  # m at BOS + 1.07 s, vehicles up to 3500 kg
LATERAL_DISPLACEMENT_TIME = 1.07   # s after BOS
FILTER_CUTOFF_HZ = 6.0


def phaseless_lowpass(signal: np.ndarray, time: np.ndarray, cutoff_hz: float, order: int = 6) -> np.ndarray:
    """Butterworth low-pass run forwards and backwards (twice the poles, no phase lag)."""
    dt = float(np.median(np.diff(time)))
    nyquist = 0.5 / dt
    if cutoff_hz >= nyquist or len(signal) < 3 * (2 * order + 1):
        return signal.copy()
    b, a = butter(order, cutoff_hz / nyquist)
    return filtfilt(b, a, signal)


def _at(result: Result, name: str, t: float, values: np.ndarray | None = None) -> float:
    series = result[name] if values is None else values
    return float(np.interp(t, result.time, series))


def fmvss126(result: Result, scn: Scenario) -> dict[str, dict]:
    """The three FMVSS 126 criteria of one sine-with-dwell run, each {value, limit, pass}."""
    drv = scn.driver
    bos = drv.start_time
    cos = completion_of_steer(drv)
    time = result.time
    sign = -drv.direction  # the yaw after the reversal has the opposite sign of the first steer
    yaw = phaseless_lowpass(result["yaw_rate"], time, FILTER_CUTOFF_HZ) * sign
    reversal = bos + 0.5 / drv.frequency
    window = (time >= reversal) & (time <= cos + 1.75)
    peak = float(np.max(yaw[window])) if np.any(window) else float("nan")
    out = {}
    for key, delay, limit in (("yaw_ratio_1s", 1.0, YAW_RATIO_1S_LIMIT),
                              ("yaw_ratio_1_75s", 1.75, YAW_RATIO_1_75S_LIMIT)):
        t = cos + delay
        if t > time[-1] + 1e-9 or not peak > 0.0:
            out[key] = {"value": None, "limit": limit, "pass": False,
                        "note": "run too short or no yaw-rate peak after the reversal"}
            continue
        ratio = _at(result, "yaw_rate", t, yaw) / peak
        out[key] = {"value": ratio, "limit": limit, "pass": bool(ratio <= limit)}
    t_lat = bos + LATERAL_DISPLACEMENT_TIME
    x0, y0, psi0 = (_at(result, n, bos) for n in ("x", "y", "psi"))
    x1, y1 = _at(result, "x", t_lat), _at(result, "y", t_lat)
    lateral = (-(x1 - x0) * math.sin(psi0) + (y1 - y0) * math.cos(psi0)) * drv.direction
    out["lateral_displacement"] = {"value": lateral, "limit": LATERAL_DISPLACEMENT_LIMIT,
                                   "pass": bool(lateral >= LATERAL_DISPLACEMENT_LIMIT)}
    out["yaw_rate_peak_after_reversal"] = peak
    return out


def metrics(result: Result, scn: Scenario) -> dict[str, float]:
    """Headline figures of any run."""
    r, r_ref = result["yaw_rate"], result["yaw_rate_ref"]
    speed = result["speed"]
    return {
        "peak_yaw_rate": float(np.max(np.abs(r))),
        "max_sideslip": float(np.max(np.abs(result["beta"]))),
        "max_lateral_acceleration": float(np.max(np.abs(result["ay"]))),
        "yaw_rate_tracking_rms": float(np.sqrt(np.mean((r - r_ref) ** 2))),
        "final_speed": float(speed[-1]),
        "final_x": float(result["x"][-1]),
        "final_y": float(result["y"][-1]),
        "max_lateral_position": float(np.max(np.abs(result["y"]))),
        "esc_active_time": float(np.sum(result["esc_active"][:-1] * np.diff(result.time))),
        "max_yaw_moment_cmd": float(np.max(np.abs(result["yaw_moment_cmd"]))),
    }


BICYCLE_TOLERANCE = 0.02      # relative yaw-rate error against the linear bicycle model
COAST_DOWN_TOLERANCE = 0.02   # relative deceleration error against drag and rolling resistance


def linear_bicycle_yaw_rate(vx: float, delta: float, scn: Scenario) -> float:
    """Rajamani's steady-state yaw rate Vx delta / (L + K_v Vx^2) of the plant's own parameters (rad/s)."""
    from .esc import understeer_gradient
    length = scn.vehicle.body.wheelbase
    return vx * delta / (length + understeer_gradient(scn.vehicle) * vx * vx)


def steady_state_bicycle(result: Result, scn: Scenario) -> dict[str, dict]:
    """Constant steer: the final yaw rate against the linear bicycle model at the final speed."""
    vx, delta, r = result["vx"][-1], result["delta"][-1], result["yaw_rate"][-1]
    expected = linear_bicycle_yaw_rate(vx, delta, scn)
    error = abs(r - expected) / abs(expected)
    return {"bicycle_yaw_rate_error": {"value": float(error), "limit": BICYCLE_TOLERANCE,
                                       "pass": bool(error <= BICYCLE_TOLERANCE),
                                       "yaw_rate": float(r), "bicycle_yaw_rate": float(expected),
                                       "lateral_acceleration_g": float(result["ay"][-1] / scn.vehicle.body.gravity)}}


def coast_down(result: Result, scn: Scenario) -> dict[str, dict]:
    """Straight coasting: deceleration against (drag + rolling resistance) / (m + 4 J_w / r^2)."""
    b, w, road = scn.vehicle.body, scn.vehicle.wheel, scn.road
    i = len(result.time) // 2
    vx = result["vx"][i]
    drag = 0.5 * b.air_density * b.drag_coefficient * b.frontal_area * (vx + road.wind_speed) ** 2
    rolling = b.rolling_resistance * b.mass * b.gravity * math.cos(road.grade)
    grade = b.mass * b.gravity * math.sin(road.grade)
    expected = (drag + rolling + grade) / (b.mass + 4.0 * w.wheel_inertia / w.wheel_radius ** 2)
    measured = -float(np.gradient(result["vx"], result.time)[i])
    error = abs(measured - expected) / expected
    return {"coast_down_deceleration_error": {"value": float(error), "limit": COAST_DOWN_TOLERANCE,
                                              "pass": bool(error <= COAST_DOWN_TOLERANCE),
                                              "deceleration": measured, "expected": float(expected),
                                              "speed": float(vx)}}


def criteria(result: Result, scn: Scenario) -> dict[str, dict]:
    """The pass/fail criteria that apply to this scenario's manoeuvre."""
    drv = scn.driver
    if drv.maneuver == "sine_with_dwell":
        found = fmvss126(result, scn)
        found.pop("yaw_rate_peak_after_reversal")
        return found
    if drv.maneuver == "constant" and drv.steer != 0.0:
        return steady_state_bicycle(result, scn)
    if drv.maneuver == "constant" and drv.speed_control == "coast":
        return coast_down(result, scn)
    return {}
