"""Metrics and pass/fail criteria computed from a run's time series (analysis: numpy and scipy).

FMVSS 126 (sine with dwell), with the standard's definitions (49 CFR 571.126
S7.9, S7.11): the steering-wheel angle is filtered with a 10 Hz and the yaw rate
with a 6 Hz 12-pole phaseless Butterworth (a 6th-order filter run forwards and
backwards); the beginning of steer (BOS) is the first instant the filtered
steering-wheel angle reaches 5 deg in the direction of the first steer, the
completion of steer (COS) the instant it returns to zero at the end of the
manoeuvre (both interpolated); the yaw-rate ratios at COS + 1.00 s and
COS + 1.75 s are taken against the first peak of the yaw rate after the
steering-wheel angle changes sign; the lateral displacement of the CG is
measured at BOS + 1.07 s in the frame of the car's heading at BOS (from the
positions, where a test track double-integrates the lateral acceleration).

The criteria of a run follow its scenario's ``procedure`` (``PROCEDURES``),
or, when it names none, its manoeuvre (``criteria``).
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
FILTER_CUTOFF_HZ = 6.0             # yaw rate and lateral acceleration
STEERING_FILTER_CUTOFF_HZ = 10.0   # steering-wheel angle
BOS_STEERING_ANGLE = math.radians(5.0)  # the filtered steering-wheel angle that marks the beginning of steer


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


def _crossing(time: np.ndarray, values: np.ndarray, level: float, start: int, rising: bool) -> float | None:
    """First interpolated instant at or after index `start` where `values` crosses `level`."""
    v = values[start:] - level
    hits = np.flatnonzero(v >= 0.0) if rising else np.flatnonzero(v <= 0.0)
    if len(hits) == 0:
        return None
    i = start + int(hits[0])
    if i == 0 or i == start:
        return float(time[i])
    v0, v1 = values[i - 1] - level, values[i] - level
    return float(time[i - 1] + (time[i] - time[i - 1]) * v0 / (v0 - v1)) if v0 != v1 else float(time[i])


def sine_with_dwell_instants(result: Result, scn: Scenario) -> dict[str, float]:
    """BOS, the steering reversal and COS (s) from the 10 Hz filtered steering-wheel angle, as the
    standard defines them; the waveform's nominal instants where the signal does not show them."""
    drv = scn.driver
    time = result.time
    swa = phaseless_lowpass(result["steering_wheel_angle"], time, STEERING_FILTER_CUTOFF_HZ) * drv.direction
    nominal_bos, nominal_cos = drv.start_time, completion_of_steer(drv)
    bos = _crossing(time, swa, BOS_STEERING_ANGLE, 0, rising=True)
    if bos is None:
        return {"bos": nominal_bos, "reversal": nominal_bos + 0.5 / drv.frequency, "cos": nominal_cos,
                "measured": False}
    i_bos = int(np.searchsorted(time, bos))
    reversal = _crossing(time, swa, 0.0, i_bos, rising=False)
    cos = None
    if reversal is not None:
        # The second (opposite) lobe, dwell included, ends where the angle climbs back to zero.
        i_rev = int(np.searchsorted(time, reversal))
        i_min = i_rev + int(np.argmin(swa[i_rev:np.searchsorted(time, nominal_cos + 0.5)]))
        cos = _crossing(time, swa, 0.0, i_min, rising=True)
    return {"bos": bos,
            "reversal": reversal if reversal is not None else nominal_bos + 0.5 / drv.frequency,
            "cos": cos if cos is not None else nominal_cos,
            "measured": reversal is not None and cos is not None}


def first_peak(time: np.ndarray, values: np.ndarray, start: float, end: float) -> tuple[float, float]:
    """(time, value) of the first local maximum of `values` with a positive value in [start, end];
    the largest value there if it rises throughout."""
    window = np.flatnonzero((time >= start) & (time <= end))
    if len(window) < 3:
        return math.nan, math.nan
    v = values[window]
    inner = np.flatnonzero((v[1:-1] > 0.0) & (v[1:-1] >= v[:-2]) & (v[1:-1] > v[2:])) + 1
    k = int(inner[0]) if len(inner) else int(np.argmax(v))
    return float(time[window[k]]), float(v[k])


def fmvss126(result: Result, scn: Scenario) -> dict[str, dict]:
    """The three FMVSS 126 criteria of one sine-with-dwell run, each {value, limit, pass, ...}."""
    drv = scn.driver
    time = result.time
    instants = sine_with_dwell_instants(result, scn)
    bos, cos = instants["bos"], instants["cos"]
    sign = -drv.direction  # the yaw after the reversal has the opposite sign of the first steer
    yaw = phaseless_lowpass(result["yaw_rate"], time, FILTER_CUTOFF_HZ) * sign
    t_peak, peak = first_peak(time, yaw, instants["reversal"], cos + 1.75)
    out = {}
    for key, delay, limit in (("yaw_ratio_1s", 1.0, YAW_RATIO_1S_LIMIT),
                              ("yaw_ratio_1_75s", 1.75, YAW_RATIO_1_75S_LIMIT)):
        t = cos + delay
        if t > time[-1] + 1e-9 or not peak > 0.0:
            out[key] = {"value": None, "limit": limit, "pass": False, "time": t,
                        "note": "run too short or no yaw-rate peak after the reversal"}
            continue
        yaw_t = _at(result, "yaw_rate", t, yaw)
        out[key] = {"value": yaw_t / peak, "limit": limit, "pass": bool(yaw_t / peak <= limit), "time": t,
                    "yaw_rate": yaw_t, "yaw_rate_peak": peak, "yaw_rate_peak_time": t_peak}
    t_lat = bos + LATERAL_DISPLACEMENT_TIME
    x0, y0, psi0 = (_at(result, n, bos) for n in ("x", "y", "psi"))
    x1, y1 = _at(result, "x", t_lat), _at(result, "y", t_lat)
    lateral = (-(x1 - x0) * math.sin(psi0) + (y1 - y0) * math.cos(psi0)) * drv.direction
    out["lateral_displacement"] = {"value": lateral, "limit": LATERAL_DISPLACEMENT_LIMIT,
                                   "pass": bool(lateral >= LATERAL_DISPLACEMENT_LIMIT), "time": t_lat,
                                   "bos": bos, "cos": cos}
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
        return fmvss126(result, scn)
    if drv.maneuver == "constant" and drv.steer != 0.0:
        return steady_state_bicycle(result, scn)
    if drv.maneuver == "constant" and drv.speed_control == "coast":
        return coast_down(result, scn)
    return {}
