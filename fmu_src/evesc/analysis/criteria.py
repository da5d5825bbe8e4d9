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

The criteria of a run (``PROCEDURES``) follow from its scenario: the manoeuvre
names the procedure (``MANEUVER_PROCEDURES``), and for a constant steer what the
car does (steering, braking, split mu, coasting) decides it (``procedure_of``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..control.driver import completion_of_steer, lane_change_gates
from ..control.esc import sideslip_bound, steady_yaw_rate, understeer_gradient
from ..cosim.results import Result
from ..cosim.scenario import Scenario
from ..physics.body import axle_loads, wheel_loads
from ..physics.road import aero_drag, rolling_resistance
from ..physics.tyre import cornering_stiffness
from ..physics.vehicle import ROLLING_FADE_SPEED
from . import filters

YAW_RATIO_1S_LIMIT = 0.35        # yaw rate at COS + 1.00 s over its peak
YAW_RATIO_1_75S_LIMIT = 0.20     # yaw rate at COS + 1.75 s over its peak
LATERAL_DISPLACEMENT_LIMIT = 1.83  # m at BOS + 1.07 s, vehicles up to 3500 kg
LATERAL_DISPLACEMENT_TIME = 1.07   # s after BOS
FILTER_CUTOFF_HZ = 6.0             # yaw rate and lateral acceleration
STEERING_FILTER_CUTOFF_HZ = 10.0   # steering-wheel angle
BOS_STEERING_ANGLE = math.radians(5.0)  # the filtered steering-wheel angle that marks the beginning of steer


def phaseless_lowpass(signal: np.ndarray, time: np.ndarray, cutoff_hz: float, order: int = 6) -> np.ndarray:
    """Butterworth low-pass run forwards and backwards (twice the poles, no phase lag; filters.py)."""
    dt = float(np.median(np.diff(time)))
    nyquist = 0.5 / dt
    if cutoff_hz >= nyquist or len(signal) < 3 * (2 * order + 1):
        return signal.copy()
    return filters.filtfilt(signal, order, cutoff_hz / nyquist)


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
    if t_lat > time[-1] + 1e-9:   # np.interp would hold the last sample and report it as the value
        out["lateral_displacement"] = {"value": None, "limit": LATERAL_DISPLACEMENT_LIMIT, "pass": False,
                                       "time": t_lat, "bos": bos, "cos": cos, "note": "run too short"}
        return out
    x0, y0, psi0 = (_at(result, n, bos) for n in ("x", "y", "psi"))
    x1, y1 = _at(result, "x", t_lat), _at(result, "y", t_lat)
    lateral = (-(x1 - x0) * math.sin(psi0) + (y1 - y0) * math.cos(psi0)) * drv.direction
    out["lateral_displacement"] = {"value": lateral, "limit": LATERAL_DISPLACEMENT_LIMIT,
                                   "pass": bool(lateral >= LATERAL_DISPLACEMENT_LIMIT), "time": t_lat,
                                   "bos": bos, "cos": cos}
    return out


SIDESLIP_MIN_SPEED = 1.0   # m/s: below it the sideslip of a car coming to rest is the direction of its last creep


def moving_sideslip(result: Result) -> float:
    """The largest |sideslip| (rad) while the car moves faster than SIDESLIP_MIN_SPEED."""
    moving = result["speed"] > SIDESLIP_MIN_SPEED
    return float(np.max(np.abs(result["beta"][moving]))) if moving.any() else 0.0


def metrics(result: Result, scn: Scenario) -> dict[str, float]:
    """Headline figures of any run."""
    r, r_ref = result["yaw_rate"], result["yaw_rate_ref"]
    speed = result["speed"]
    return {
        "peak_yaw_rate": float(np.max(np.abs(r))),
        "max_sideslip": moving_sideslip(result),
        "max_lateral_acceleration": float(np.max(np.abs(result["ay"]))),
        "yaw_rate_tracking_rms": float(np.sqrt(np.mean((r - r_ref) ** 2))),
        "final_speed": float(speed[-1]),
        "final_x": float(result["x"][-1]),
        "final_y": float(result["y"][-1]),
        "max_lateral_position": float(np.max(np.abs(result["y"]))),
        "esc_active_time": float(np.sum(result["esc_active"][:-1] * np.diff(result.time))),
        "max_yaw_moment_cmd": float(np.max(np.abs(result["yaw_moment_cmd"]))),
        # The ECU's sideslip observer against the plant's true sideslip (the ECU never sees the latter).
        "sideslip_estimate_error_max": float(np.max(np.abs(result["beta_est"] - result["beta"]))),
        "sideslip_estimate_error_final": float(abs(result["beta_est"][-1] - result["beta"][-1])),
        # Its speed estimate while the car moves (above 2 m/s), and its friction estimate (the road's friction
        # is never told it; road.mu is the truth the criteria use).
        "speed_estimate_error_max": _moving_max(np.abs(result["vx_est"] - result["vx"]), result["vx"]),
        "friction_estimate_min": float(np.min(result["mu_est"])),
        "friction_estimate_final": float(result["mu_est"][-1]),
    }


def _moving_max(values: np.ndarray, vx: np.ndarray) -> float:
    """The largest of values while vx > 2 m/s (0 if never)."""
    moving = vx > 2.0
    return float(np.max(values[moving])) if moving.any() else 0.0


BICYCLE_TOLERANCE = 0.02      # relative yaw-rate error against the linear bicycle model
COAST_DOWN_TOLERANCE = 0.02   # relative deceleration error against drag and rolling resistance


def steady_state_bicycle(result: Result, scn: Scenario) -> dict[str, dict]:
    """Constant steer: the final yaw rate against the linear bicycle model at the final speed."""
    vx, delta, r = result["vx"][-1], result["delta"][-1], result["yaw_rate"][-1]
    expected = steady_yaw_rate(delta, vx, scn.vehicle)   # Rajamani's, of the plant's own parameters
    error = abs(r - expected) / abs(expected)
    return {"bicycle_yaw_rate_error": {"value": float(error), "limit": BICYCLE_TOLERANCE,
                                       "pass": bool(error <= BICYCLE_TOLERANCE),
                                       "yaw_rate": float(r), "bicycle_yaw_rate": float(expected),
                                       "lateral_acceleration_g": float(result["ay"][-1] / scn.vehicle.body.gravity)}}


def coast_down(result: Result, scn: Scenario) -> dict[str, dict]:
    """Straight coasting: deceleration against (drag + rolling resistance + grade) / (m + 4 J_w / r^2),
    the forces from the plant's own road functions, the mass the effective one of the integration
    (the car and the rotational inertia of its four wheels)."""
    b, w, rd = scn.vehicle.body, scn.vehicle.wheel, scn.road
    i = len(result.time) // 2
    vx = float(result["vx"][i])
    weight_normal = b.mass * b.gravity * math.cos(rd.grade)   # the sum of the axle loads (body.axle_loads)
    drag = aero_drag(vx, rd.wind_speed, b.drag_coefficient, b.frontal_area, b.air_density)
    rolling = rolling_resistance(vx, weight_normal, b.rolling_resistance, ROLLING_FADE_SPEED)
    grade = b.mass * b.gravity * math.sin(rd.grade)
    expected = (drag + rolling + grade) / (b.mass + 4.0 * w.wheel_inertia / w.wheel_radius ** 2)
    measured = -float(np.gradient(result["vx"], result.time)[i])
    error = abs(measured - expected) / abs(expected)   # downhill the expected deceleration is negative
    return {"coast_down_deceleration_error": {"value": float(error), "limit": COAST_DOWN_TOLERANCE,
                                              "pass": bool(error <= COAST_DOWN_TOLERANCE),
                                              "deceleration": measured, "expected": float(expected),
                                              "speed": float(vx)}}


# --------------------------------------------------------------------------- ISO 3888-2 double lane change

def footprint_corners(result: Result, scn: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Road x and y (m) of the four corners of the car's footprint at every sample, shape (samples, 4):
    the wheelbase long (wheel centres, no overhangs) and the lane-sizing vehicle width W wide."""
    b, half_w = scn.vehicle.body, 0.5 * scn.driver.vehicle_width
    local = np.array([(b.lf, half_w), (b.lf, -half_w), (-b.lr, half_w), (-b.lr, -half_w)])
    cos, sin = np.cos(result["psi"])[:, None], np.sin(result["psi"])[:, None]
    x = result["x"][:, None] + local[:, 0] * cos - local[:, 1] * sin
    y = result["y"][:, None] + local[:, 0] * sin + local[:, 1] * cos
    return x, y


GATE_NAMES = ("entry lane", "side lane", "exit lane")


def lane_change(result: Result, scn: Scenario) -> dict[str, dict]:
    """ISO 3888-2: a cone is hit where a corner of the footprint crosses a cone line of a gated section;
    the run must also get through the whole course."""
    x, y = footprint_corners(result, scn)
    course = lane_change_gates(scn.driver)
    # The footprint's edges (corner pairs: front, right, rear, left) where they cross a gate's first or last
    # cones: a corner can sit outside the gated section while an edge still meets its end cone.
    edges = ((0, 1), (1, 3), (3, 2), (2, 0))
    gates = []
    for name, (x0, x1, y_right, y_left) in zip(GATE_NAMES, course):
        inside = (x >= x0) & (x <= x1)
        intrusion = np.where(inside, np.maximum(np.maximum(y_right - y, y - y_left), 0.0), 0.0)
        worst = float(np.max(intrusion)) if intrusion.size else 0.0
        for a, b in edges:
            xa, xb, ya, yb = x[:, a], x[:, b], y[:, a], y[:, b]
            for cone_x in (x0, x1):
                crosses = (xa - cone_x) * (xb - cone_x) < 0.0
                if np.any(crosses):
                    w = (cone_x - xa[crosses]) / (xb[crosses] - xa[crosses])
                    y_edge = ya[crosses] + w * (yb[crosses] - ya[crosses])
                    worst = max(worst, float(np.max(np.maximum(np.maximum(y_right - y_edge, y_edge - y_left),
                                                               0.0))))
        gates.append({"gate": name, "x": [x0, x1], "y": [y_right, y_left], "hit": worst > 0.0,
                      "max_intrusion": worst})
    hits = sum(g["hit"] for g in gates)
    exit_end = course[-1][1]
    beyond = float(np.max(result["x"]) - exit_end)
    at_entry = np.flatnonzero(result["x"] >= course[0][0])
    entry_speed = float(result["speed"][at_entry[0]]) if len(at_entry) else None
    return {"cone_gates_hit": {"value": hits, "limit": 0, "pass": hits == 0, "gates": gates,
                               "entry_speed": entry_speed},
            "course_completed": {"value": beyond, "limit": 0.0, "pass": bool(beyond >= 0.0),
                                 "note": "m the CG got past the end of the exit lane"}}


# --------------------------------------------------------------------------- ISO 7401 step steer

STEP_RESPONSE_LEVEL = 0.9            # response time: to 90 % of the steady-state value ...
STEP_INPUT_LEVEL = 0.5               # ... from 50 % of the steering-wheel step
STEADY_WINDOW = 1.0                  # s at the end of the run that define the steady state
YAW_RESPONSE_TIME_LIMIT = 0.35       # s: typical of passenger cars at 80 km/h (ISO 7401 itself sets no limit)
YAW_OVERSHOOT_LIMIT = 0.25           # the same: a well-damped car
ISO7401_LATERAL_ACCELERATION = 4.0   # m/s^2 steady state the standard's step aims for
ISO7401_LATERAL_ACCELERATION_TOLERANCE = 0.1


def step_response(time: np.ndarray, values: np.ndarray, t_input: float, steady: float) -> dict[str, float]:
    """Response time (to 90 % of `steady`), peak response time, peak and overshoot of a step response."""
    sign = 1.0 if steady >= 0 else -1.0
    v = values * sign
    i0 = int(np.searchsorted(time, t_input))
    t90 = _crossing(time, v, STEP_RESPONSE_LEVEL * abs(steady), i0, rising=True)
    k = i0 + int(np.argmax(v[i0:]))
    peak = float(v[k])
    return {"response_time": None if t90 is None else t90 - t_input, "peak_time": float(time[k]) - t_input,
            "peak": peak * sign, "overshoot": (peak - abs(steady)) / abs(steady) if steady else float("nan")}


def step_steer(result: Result, scn: Scenario) -> dict[str, dict]:
    """ISO 7401 step steer: yaw-rate response time and overshoot, and the steady lateral acceleration."""
    time = result.time
    swa = np.abs(result["steering_wheel_angle"])
    t_input = _crossing(time, swa, STEP_INPUT_LEVEL * float(np.max(swa)), 0, rising=True) or scn.driver.start_time
    steady = time >= time[-1] - STEADY_WINDOW
    yaw = phaseless_lowpass(result["yaw_rate"], time, FILTER_CUTOFF_HZ)
    ay = phaseless_lowpass(result["ay"], time, FILTER_CUTOFF_HZ)
    r_ss, ay_ss = float(np.mean(yaw[steady])), float(np.mean(ay[steady]))
    yaw_step = step_response(time, yaw, t_input, r_ss)
    ay_step = step_response(time, ay, t_input, ay_ss)
    beta_ss = float(np.mean(result["beta"][steady]))
    target = ISO7401_LATERAL_ACCELERATION
    return {
        "yaw_rate_response_time": {"value": yaw_step["response_time"], "limit": YAW_RESPONSE_TIME_LIMIT,
                                   "pass": bool(yaw_step["response_time"] is not None
                                                and yaw_step["response_time"] <= YAW_RESPONSE_TIME_LIMIT),
                                   "peak_response_time": yaw_step["peak_time"],
                                   "lateral_acceleration_response_time": ay_step["response_time"],
                                   "steady_yaw_rate": r_ss,
                                   "tb_value": yaw_step["peak_time"] * abs(beta_ss),
                                   "note": "s from 50 % of the steering step to 90 % of the steady yaw rate; "
                                           "the limit is typical of passenger cars, ISO 7401 sets none"},
        "yaw_rate_overshoot": {"value": yaw_step["overshoot"], "limit": YAW_OVERSHOOT_LIMIT,
                               "pass": bool(yaw_step["overshoot"] <= YAW_OVERSHOOT_LIMIT),
                               "peak_yaw_rate": yaw_step["peak"],
                               "lateral_acceleration_overshoot": ay_step["overshoot"]},
        "steady_lateral_acceleration": {"value": abs(ay_ss), "limit": target,
                                        "pass": bool(abs(abs(ay_ss) - target)
                                                     <= ISO7401_LATERAL_ACCELERATION_TOLERANCE * target),
                                        "note": f"m/s^2; ISO 7401 steps to {target:g} m/s^2 "
                                                f"(within {ISO7401_LATERAL_ACCELERATION_TOLERANCE:.0%} here)"},
    }


# --------------------------------------------------------------------------- ISO 4138 steady-state circular

UNDERSTEER_RANGE = (0.05, 0.35)      # lateral acceleration range of the fit, in units of mu g (linear range)
UNDERSTEER_TOLERANCE = 0.10          # relative, against the analytic K_v


def linear_tyre_steer_excess(ay: np.ndarray, vehicle) -> np.ndarray:
    """delta - L/R = alpha_f - alpha_r (rad) of a car with linear, load-sensitive tyres in a steady turn at ay:
    each axle carries m ay l_other / L with the sum of its two tyres' cornering stiffnesses at the plant's
    wheel loads for that lateral transfer (body.wheel_loads). Its slope at ay -> 0 is
    K_v = m (l_r C_r - l_f C_f) / (2 C_f C_r L); the transfer makes it grow with ay, as on a real car."""
    b, fz0, tyre = vehicle.body, vehicle.nominal_load, vehicle.tyre
    front, rear = axle_loads(b, 0.0, 0.0, 0.0)

    def excess(lateral: float) -> float:
        fl, fr, rl, rr = wheel_loads(b, front, rear, lateral)
        c_front = cornering_stiffness(fl, fz0, tyre) + cornering_stiffness(fr, fz0, tyre)
        c_rear = cornering_stiffness(rl, fz0, tyre) + cornering_stiffness(rr, fz0, tyre)
        return b.mass * lateral / b.wheelbase * (b.lr / c_front - b.lf / c_rear)

    return np.array([excess(float(a)) for a in np.abs(ay)])


def circular_driving(result: Result, scn: Scenario) -> dict[str, dict]:
    """ISO 4138, constant speed with a slowly increasing steer: K = d(delta)/d(ay) - d(L/R)/d(ay)
    (rad per m/s^2) fitted over the linear range, against the same fit of the linear single-track car with the
    load-dependent stiffnesses (linear_tyre_steer_excess: K_v at the static loads, plus the lateral transfer)."""
    b = scn.vehicle.body
    time, ay = result.time, np.abs(result["ay"])
    lo, hi = (f * scn.road.mu * b.gravity for f in UNDERSTEER_RANGE)
    use = (time > scn.driver.start_time) & (ay >= lo) & (ay <= hi)
    past = np.flatnonzero((time > scn.driver.start_time) & (ay > hi))
    if len(past):
        use[past[0]:] = False   # the first pass through the range only
    if np.count_nonzero(use) < 10:
        return {"understeer_gradient_error": {"value": None, "limit": UNDERSTEER_TOLERANCE, "pass": False,
                                              "note": "the run does not cover the linear range"}}
    speed = np.maximum(result["speed"], 0.1)
    curvature_term = b.wheelbase * np.abs(result["yaw_rate"]) / speed   # L / R with R = V / r
    d_delta = float(np.polyfit(ay[use], np.abs(result["delta"])[use], 1)[0])
    d_ackermann = float(np.polyfit(ay[use], curvature_term[use], 1)[0])
    simulated = d_delta - d_ackermann
    expected = float(np.polyfit(ay[use], linear_tyre_steer_excess(ay[use], scn.vehicle), 1)[0])
    error = abs(simulated - expected) / abs(expected)
    return {"understeer_gradient_error": {
        "value": error, "limit": UNDERSTEER_TOLERANCE, "pass": bool(error <= UNDERSTEER_TOLERANCE),
        "understeer_gradient": simulated, "analytic": expected,
        "analytic_static_loads": understeer_gradient(scn.vehicle),
        "understeer_gradient_deg_per_g": math.degrees(simulated) * b.gravity,
        "lateral_acceleration_range": [lo, hi], "speed": float(np.mean(speed[use]))}}


# --------------------------------------------------------------------------- a ramp into a steady turn

TRACKING_ERROR_LIMIT = 0.20          # rms yaw-rate error over the largest reference yaw rate


def road_sideslip_bound(scn: Scenario, mu: float | None = None) -> float:
    """Paper eq. 10's bound atan(0.02 mu g) at the road's true friction (or `mu`): what criteria judge by; the
    ECU's own bound uses its estimate."""
    return sideslip_bound(scn.vehicle, dataclasses.replace(scn.esc, mu_estimate=scn.road.mu if mu is None else mu))


def steady_turn(result: Result, scn: Scenario) -> dict[str, dict]:
    """A ramp into a steady turn (the paper's Figs. 11-12): the yaw rate follows its friction-bounded
    reference and the sideslip stays inside the bound of paper eq. 10 for the road's friction."""
    steering = result.time >= scn.driver.start_time
    r, r_ref = result["yaw_rate"][steering], result["yaw_rate_ref"][steering]
    scale = float(np.max(np.abs(r_ref))) or 1.0
    rms = float(np.sqrt(np.mean((r - r_ref) ** 2)))
    bound = road_sideslip_bound(scn)
    beta = moving_sideslip(result)
    return {"yaw_rate_tracking_error": {"value": rms / scale, "limit": TRACKING_ERROR_LIMIT,
                                        "pass": bool(rms / scale <= TRACKING_ERROR_LIMIT),
                                        "rms": rms, "max_reference": scale,
                                        "note": "rms of yaw rate - reference over the largest reference"},
            "max_sideslip": {"value": beta, "limit": bound, "pass": bool(beta <= bound),
                             "note": "rad; the limit is atan(0.02 mu g) of paper eq. 10 at the road's mu"}}


# --------------------------------------------------------------------------- straight-line braking, split mu

LANE_WIDTH = 3.5                     # m: the car must stay in its lane
HEADING_CHANGE_LIMIT = math.radians(10.0)   # evesc's: the car does not turn away (a spin is ~180 deg)
# ECE R13-H Annex 6 (braking on split mu): the steering correction the driver may need.
STEERING_CORRECTION_2S_LIMIT = math.radians(120.0)   # within the first 2 s
STEERING_CORRECTION_LIMIT = math.radians(240.0)      # in total
STEERING_CORRECTION_WINDOW = 2.0     # s after the brake (or the throttle) is applied


def straight_line(result: Result, scn: Scenario) -> dict[str, dict]:
    """Straight-line braking or acceleration (split mu): the footprint stays in a LANE_WIDTH lane, the
    heading changes by no more than HEADING_CHANGE_LIMIT, and, when the driver keeps the lane (maneuver
    lane_keeping), the steering correction stays within the limits of ECE R13-H Annex 6."""
    drv = scn.driver
    _, y = footprint_corners(result, scn)
    half_w = 0.5 * drv.vehicle_width
    deviation = float(np.max(np.abs(y - result["y"][0]))) - half_w
    margin = 0.5 * LANE_WIDTH - half_w
    heading = float(np.max(np.abs(result["psi"] - result["psi"][0])))
    moving = result["speed"] > 1.0
    out = {"lateral_deviation": {"value": deviation, "limit": margin, "pass": bool(deviation <= margin),
                                 "note": f"m the footprint moved sideways; the limit keeps it in a "
                                         f"{LANE_WIDTH} m lane"},
           "heading_change": {"value": heading, "limit": HEADING_CHANGE_LIMIT,
                              "pass": bool(heading <= HEADING_CHANGE_LIMIT),
                              "max_yaw_rate": float(np.max(np.abs(result["yaw_rate"]))),
                              "mean_longitudinal_acceleration": float(np.mean(result["ax"][moving]))
                              if np.any(moving) else 0.0,
                              "distance": float(result["x"][-1] - result["x"][0]),
                              "final_speed": float(result["speed"][-1])}}
    if drv.maneuver == "lane_keeping":
        onset = drv.brake_start_time if drv.brake_torque > 0.0 else drv.start_time
        swa = np.abs(result["steering_wheel_angle"])
        early = (result.time >= onset) & (result.time <= onset + STEERING_CORRECTION_WINDOW)
        first = float(np.max(swa[early])) if np.any(early) else 0.0
        total = float(np.max(swa[result.time >= onset])) if np.any(result.time >= onset) else 0.0
        out["steering_correction_2s"] = {"value": first, "limit": STEERING_CORRECTION_2S_LIMIT,
                                         "pass": bool(first <= STEERING_CORRECTION_2S_LIMIT),
                                         "note": "rad steering-wheel angle in the first 2 s (ECE R13-H Annex 6)"}
        out["steering_correction"] = {"value": total, "limit": STEERING_CORRECTION_LIMIT,
                                      "pass": bool(total <= STEERING_CORRECTION_LIMIT),
                                      "note": "rad steering-wheel angle in total (ECE R13-H Annex 6)"}
    out.update(braking_and_traction(result, scn))
    return out


# --------------------------------------------------------------------------- braking and traction (the slip layer)

LOCK_SPEED = 5.0             # m/s: a wheel locked above this car speed is a lock that counts
LOCK_LIMIT = 0.2             # s a wheel may stay locked (below 5 % of its road speed) above LOCK_SPEED
STOP_LIMIT = 1.10            # stopping distance over d_lim with a full pedal
FULL_PEDAL = 1.5             # a pedal at least this many times the torque the road can take is a full one
TRACTION_LIMIT = 0.76        # mean acceleration over the first 3 s of full throttle, as a share of mu g
TRACTION_WINDOW = 3.0        # s
SLIP_LIMIT = 0.3             # drive slip after the first 0.5 s of full throttle


def longest_lock(result: Result, scn: Scenario, min_speed: float = LOCK_SPEED) -> float:
    """The longest time (s) any wheel stayed below 5 % of the car's speed while the car was above min_speed."""
    t, vx = result.time, result["vx"]
    radius = scn.vehicle.wheel.wheel_radius
    longest = 0.0
    for wheel in ("fl", "fr", "rl", "rr"):
        locked = (result[f"omega_{wheel}"] * radius < 0.05 * vx) & (vx > min_speed)
        start = None
        for k in range(len(t)):
            if locked[k] and start is None:
                start = t[k]
            elif not locked[k] and start is not None:
                longest, start = max(longest, t[k] - start), None
        if start is not None:
            longest = max(longest, t[-1] - start)
    return float(longest)


def limit_stopping_distance(scn: Scenario, speed: float) -> float:
    """d_lim (m): the stop from `speed` of a car whose tyres give mu_peak m g through the brake's first-order
    lag, with the plant's drag (no wind) and rolling resistance (forward Euler at 1 ms)."""
    b, brake = scn.vehicle.body, scn.vehicle.brake
    mu, g, dt = scn.road.mu, b.gravity, 1e-3
    v, x, t = speed, 0.0, 0.0
    while v > 0.0:
        drag = aero_drag(v, 0.0, b.drag_coefficient, b.frontal_area, b.air_density)
        v -= (mu * g * (1.0 - math.exp(-t / brake.brake_time_constant)) + drag / b.mass
              + b.rolling_resistance * g) * dt
        x += max(v, 0.0) * dt
        t += dt
    return x


def stopping_distance(result: Result, brake_start: float) -> tuple[float, float]:
    """(distance (m) from the pedal at `brake_start` to the first instant below 0.05 m/s, speed (m/s) at the
    pedal); the distance is nan if the car did not stop."""
    t = result.time
    i0 = int(np.searchsorted(t, brake_start))
    stopped = np.nonzero((result["speed"] < 0.05) & (t > brake_start))[0]
    if not stopped.size:
        return math.nan, float(result["speed"][i0])
    i1 = int(stopped[0])
    return float(math.hypot(result["x"][i1] - result["x"][i0], result["y"][i1] - result["y"][i0])), \
        float(result["speed"][i0])


def braking_and_traction(result: Result, scn: Scenario) -> dict[str, dict]:
    """What the slip layer answers for on a straight road: no wheel locked for longer than LOCK_LIMIT above
    LOCK_SPEED while the driver brakes; with a full pedal on a uniform road, the stopping distance from the
    pedal within STOP_LIMIT d_lim; at full throttle on a uniform road, the mean acceleration over the first 3 s
    at least TRACTION_LIMIT mu g and no drive slip above SLIP_LIMIT after the first 0.5 s."""
    drv, b = scn.driver, scn.vehicle.body
    t = result.time
    out: dict[str, dict] = {}
    uniform = scn.road.split_mu == 0.0 and scn.road.patch_mu == 0.0
    if drv.brake_torque > 0.0:
        lock = longest_lock(result, scn)
        out["wheel_lock"] = {"value": lock, "limit": LOCK_LIMIT, "pass": bool(lock <= LOCK_LIMIT),
                             "note": f"s the longest a wheel stayed locked above {LOCK_SPEED:g} m/s"}
        road_torque = scn.road.mu * b.mass * b.gravity * scn.vehicle.wheel.wheel_radius
        distance, speed = stopping_distance(result, drv.brake_start_time)
        if uniform and drv.brake_torque >= FULL_PEDAL * road_torque and not math.isnan(distance):
            d_lim = limit_stopping_distance(scn, speed)
            out["stopping_distance"] = {"value": distance / d_lim, "limit": STOP_LIMIT,
                                        "pass": bool(distance / d_lim <= STOP_LIMIT), "distance": distance,
                                        "d_lim": d_lim, "note": "stopping distance from the pedal over d_lim"}
    if drv.speed_control == "throttle" and drv.brake_torque == 0.0 and uniform:
        t0 = drv.start_time
        if t[-1] >= t0 + TRACTION_WINDOW - 1e-9:
            v0, v1 = _at(result, "vx", t0), _at(result, "vx", t0 + TRACTION_WINDOW)
            share = (v1 - v0) / TRACTION_WINDOW / (scn.road.mu * b.gravity)
            out["traction"] = {"value": share, "limit": TRACTION_LIMIT, "pass": bool(share >= TRACTION_LIMIT),
                               "note": "mean acceleration over the first 3 s of full throttle, share of mu g"}
        later = t >= t0 + 0.5
        slip = max(float(np.max(result[f"slip_ratio_{w}"][later])) for w in ("fl", "fr", "rl", "rr"))
        out["drive_slip"] = {"value": slip, "limit": SLIP_LIMIT, "pass": bool(slip <= SLIP_LIMIT),
                             "note": "largest drive slip after the first 0.5 s of full throttle"}
    return out


def braking_in_turn(result: Result, scn: Scenario) -> dict[str, dict]:
    """Braking with the steering held in a turn (after ISO 7975, which sets no limits): the sideslip stays
    within the eq. 10 bound at the road's friction, and no wheel locks for longer than LOCK_LIMIT above
    LOCK_SPEED. The yaw rate is not held to its reference: the braking car tightens its line as it slows."""
    out = {"max_sideslip": steady_turn(result, scn)["max_sideslip"]}
    lock = longest_lock(result, scn)
    out["wheel_lock"] = {"value": lock, "limit": LOCK_LIMIT, "pass": bool(lock <= LOCK_LIMIT),
                         "note": f"s the longest a wheel stayed locked above {LOCK_SPEED:g} m/s"}
    return out


# --------------------------------------------------------------------------- dispatch

PROCEDURES = {
    "fmvss126": fmvss126,
    "iso3888_2": lane_change,
    "iso7401": step_steer,
    "iso4138": circular_driving,
    "steady_turn": steady_turn,
    "straight_line": straight_line,
    "steady_state_bicycle": steady_state_bicycle,
    "coast_down": coast_down,
    "braking_in_turn": braking_in_turn,
}

# The procedure each manoeuvre is judged by; "constant" depends on what the car does (procedure_of).
MANEUVER_PROCEDURES = {"sine_with_dwell": "fmvss126", "double_lane_change": "iso3888_2",
                       "step_steer": "iso7401", "slowly_increasing_steer": "iso4138",
                       "ramp_steer": "steady_turn", "lane_keeping": "straight_line"}


def procedure_of(scn: Scenario) -> str | None:
    """The name (PROCEDURES) of the criteria that apply to the scenario, or None."""
    drv = scn.driver
    if drv.maneuver == "ramp_steer" and drv.brake_torque > 0.0:
        return "braking_in_turn"
    if drv.maneuver in MANEUVER_PROCEDURES:
        return MANEUVER_PROCEDURES[drv.maneuver]
    if drv.maneuver != "constant":
        return None
    if drv.steer != 0.0:
        return "steady_state_bicycle"
    if scn.road.split_mu > 0.0 or drv.brake_torque > 0.0 or drv.speed_control == "throttle":
        return "straight_line"
    if drv.speed_control == "coast":
        return "coast_down"
    return None


def criteria(result: Result, scn: Scenario) -> dict[str, dict]:
    """The pass/fail criteria that apply to this scenario's manoeuvre."""
    name = procedure_of(scn)
    return PROCEDURES[name](result, scn) if name else {}
