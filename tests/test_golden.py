"""Golden values of the plant's right-hand side: vehicle.derivatives at a handful of states (standstill, held
on a grade, steady cornering, braking, split-mu, reversing) against a second, independent evaluation of the
same equations written out here from the paper and the documented gap-fills (eqs 1-8, Dugoff with Pacejka's
load sensitivity, the tyre's relaxation, Karnopp's sticking brake), so that a refactor or a compiled build
cannot drift unseen.

This file deliberately imports nothing of the physics but the parameter records: every number below is worked
out from the equations in the modules' docstrings, not by calling them.
"""

from __future__ import annotations

import math

import pytest

from evesc.physics import vehicle
from evesc.physics.parameters import RoadParams, VehicleParams

P = VehicleParams()


def _friction(mu_p: float, mu_s: float, slip: float, fall: float) -> float:
    if slip <= fall:
        return mu_p
    if slip >= 1.0:
        return mu_s
    u = (slip - fall) / (1.0 - fall)
    return mu_p - (mu_p - mu_s) * (3.0 * u * u - 2.0 * u ** 3)


def _forward(v: float, v_lat: float, w: float, u: float, fz: float, mu_p: float, mu_s: float):
    """Forward travel: Dugoff (paper eqs 7-8), f(lambda) = lambda (2 - lambda) below lambda = 1, at the slip
    carried by the tyre's deflection, u / L; load-dependent stiffness and friction, friction falling with the
    combined slip; the relaxation du/dt = (r w - v) - max(|v|, |r w|) u / L; the low-speed damper."""
    t = P.tyre
    sigma = min(1.0, max(-1.0, u / t.relaxation_length))
    tan_a = v_lat / max(abs(v), t.slip_min_speed)
    fz0 = P.body.mass * P.body.gravity / 4.0
    dfz = fz / fz0 - 1.0
    c_a = (t.c_alpha * math.sin(2.0 * math.atan(fz / (t.cornering_stiffness_peak_load * fz0)))
           / math.sin(2.0 * math.atan(1.0 / t.cornering_stiffness_peak_load)))
    c_s = t.c_sigma * fz / fz0 * math.exp(t.slip_stiffness_load_exponent * dfz)
    scale = max(0.0, 1.0 + t.friction_load_sensitivity * dfz)
    mu = _friction(mu_p * scale, mu_s * scale, math.hypot(sigma, tan_a), t.friction_fall_slip)
    s = math.hypot(c_s * sigma, c_a * tan_a)
    lam = mu * fz * (1.0 + sigma) / (2.0 * s) if s > 0.0 else math.inf
    if lam >= 1.0:
        fx, fy = c_s * sigma / (1.0 + sigma), -c_a * tan_a / (1.0 + sigma)
    else:
        # f(lambda) / (1 + sigma) = mu Fz (2 - lambda) / (2 S): no 0/0 at lock.
        f_over = mu * fz * (2.0 - lam) / (2.0 * s)
        fx, fy = c_s * sigma * f_over, -c_a * tan_a * f_over
    speed = max(abs(v), abs(w))
    if speed < t.low_speed_damping_speed:
        fx += (1.0 - speed / t.low_speed_damping_speed) * t.low_speed_damping * (w - v)
        if math.hypot(fx, fy) > mu * fz:
            k = mu * fz / math.hypot(fx, fy)
            fx, fy = fx * k, fy * k
    return fx, fy, (w - v) - speed * u / t.relaxation_length


def _tyre(v_long: float, v_lat: float, rw: float, u: float, fz: float, mu_p: float, mu_s: float):
    """Forces and deflection rate; reversing the mirror image, the two images blended within 0.05 m/s of rest."""
    if fz <= 0.0:   # lifted: no force, the deflection relaxes
        return 0.0, 0.0, -max(abs(v_long), abs(rw)) * u / P.tyre.relaxation_length
    k = min(1.0, max(0.0, 0.5 + 0.5 * (v_long + rw) / 0.05))
    fx_f, fy_f, du_f = _forward(v_long, v_lat, rw, u, fz, mu_p, mu_s)
    fx_b, fy_b, du_b = _forward(-v_long, v_lat, -rw, -u, fz, mu_p, mu_s)
    return k * fx_f - (1 - k) * fx_b, k * fy_f + (1 - k) * fy_b, k * du_f - (1 - k) * du_b


def reference_derivatives(state: list[float], inputs: list[float], road: RoadParams) -> list[float]:
    b, wh, mo, br = P.body, P.wheel, P.motor, P.brake
    vx, vy, r, x, y, psi = state[0:6]
    omega, t_motor, t_brake = state[6:10], state[10:14], state[14:18]
    ax_load, ay_load = state[18], state[19]
    deflection = state[20:24]
    delta = inputs[0]
    length = b.lf + b.lr
    v_air = vx + road.wind_speed
    drag = 0.5 * b.air_density * b.drag_coefficient * b.frontal_area * v_air * abs(v_air)
    # Paper eqs 4-5 with the lagged acceleration, then the lateral transfer split by the roll share.
    m, g, h, th = b.mass, b.gravity, b.cg_height, road.grade
    pitch = drag * b.aero_height + m * h * ax_load + m * g * h * math.sin(th)
    front = (m * g * math.cos(th) * b.lr - pitch) / length
    rear = (m * g * math.cos(th) * b.lf + pitch) / length
    transfer = m * ay_load * h / b.track_width
    df = b.roll_stiffness_front_share * transfer
    dr = transfer - df
    fz = [max(0.0, front / 2 - df), max(0.0, front / 2 + df), max(0.0, rear / 2 - dr), max(0.0, rear / 2 + dr)]
    positions = [(b.lf, b.track_width / 2), (b.lf, -b.track_width / 2),
                 (-b.lr, b.track_width / 2), (-b.lr, -b.track_width / 2)]
    fx_body, fy_body, spin, rolling, deflection_rates = [], [], [], 0.0, []
    for i, (xw, yw) in enumerate(positions):
        steer = delta if i < 2 else 0.0
        u, v = vx - r * yw, vy + r * xw
        v_long = u * math.cos(steer) + v * math.sin(steer)
        v_lat = -u * math.sin(steer) + v * math.cos(steer)
        # Friction where this contact patch is: a split on the right of the road (road y < split_y).
        y_road = y + xw * math.sin(psi) + yw * math.cos(psi)
        if road.split_mu > 0.0 and y_road < road.split_y:
            mu_p = road.split_mu
            mu_s = road.split_mu_sliding or road.split_mu * road.mu_sliding / road.mu
        else:
            mu_p, mu_s = road.mu, road.mu_sliding
        rw = wh.wheel_radius * omega[i]
        fx, fy, du = _tyre(v_long, v_lat, rw, deflection[i], fz[i], mu_p, mu_s)
        deflection_rates.append(du)
        fx_body.append(fx * math.cos(steer) - fy * math.sin(steer))
        fy_body.append(fx * math.sin(steer) + fy * math.cos(steer))
        # Motor: the lagged torque cut to the torque/power limit. Brake (Karnopp): below 0.1 m/s it holds the
        # wheel against every other torque, damping the rest of its spin in 10 ms, up to its torque; else slides.
        limit = mo.motor_torque_max if abs(omega[i]) <= 1.0 else min(mo.motor_torque_max,
                                                                     mo.motor_power_max / abs(omega[i]))
        drive = max(-limit, min(limit, t_motor[i]))
        others = drive - wh.wheel_radius * fx
        if abs(rw) < br.brake_hold_speed:
            brake = max(-t_brake[i], min(t_brake[i], -others - wh.wheel_inertia * omega[i] / 0.01))
        else:
            brake = -t_brake[i] if omega[i] > 0 else t_brake[i]
        spin.append((others + brake) / wh.wheel_inertia)
        rolling += b.rolling_resistance * fz[i] * max(-1.0, min(1.0, rw / 0.1))
    sum_fx, sum_fy = sum(fx_body), sum(fy_body)
    dvx = vy * r + (sum_fx - drag - rolling - m * g * math.sin(th)) / m
    dvy = -vx * r + sum_fy / m
    moment = (b.lf * (fy_body[0] + fy_body[1]) - b.lr * (fy_body[2] + fy_body[3])
              + b.track_width / 2 * (fx_body[1] - fx_body[0] + fx_body[3] - fx_body[2]))
    out = [dvx, dvy, moment / b.yaw_inertia,
           vx * math.cos(psi) - vy * math.sin(psi), vx * math.sin(psi) + vy * math.cos(psi), r, *spin]
    for i in range(4):
        limit = mo.motor_torque_max if abs(omega[i]) <= 1.0 else min(mo.motor_torque_max,
                                                                     mo.motor_power_max / abs(omega[i]))
        out.append((max(-limit, min(limit, inputs[1 + i])) - t_motor[i]) / mo.motor_time_constant)
    for i in range(4):
        out.append((max(0.0, min(br.brake_torque_max, inputs[5 + i])) - t_brake[i]) / br.brake_time_constant)
    out.append((dvx - vy * r - ax_load) / b.load_transfer_time_constant)
    out.append((dvy + vx * r - ay_load) / b.load_transfer_time_constant)
    return out + deflection_rates


def _state(vx=0.0, vy=0.0, r=0.0, x=0.0, y=0.0, psi=0.0, omega=(0.0,) * 4, motor=(0.0,) * 4, brake=(0.0,) * 4,
           ax=0.0, ay=0.0, deflection=(0.0,) * 4):
    return [vx, vy, r, x, y, psi, *omega, *motor, *brake, ax, ay, *deflection]


W = 1.0 / P.wheel.wheel_radius
CASES = {
    # A car parked on a 4 % grade with its brakes on: gravity against a brake that holds only when it turns.
    "standstill on a grade": (_state(brake=(800.0,) * 4), [0.0] + [0.0] * 4 + [800.0] * 4,
                              RoadParams(grade=0.04)),
    # Held on a 0.15 rad grade, rocking on its deflected tyres (inside the direction blend), brakes sticking.
    "held on a grade": (_state(vx=-0.01, omega=(0.001, -0.002, 0.0, 0.003), brake=(2000.0,) * 4,
                               deflection=(0.0011, 0.0011, 0.0010, 0.0012)),
                        [0.0] + [0.0] * 4 + [2000.0] * 4, RoadParams(grade=0.15)),
    # Steady left turn at 20 m/s, 4 m/s^2, loads transferred, a little drive torque.
    "cornering": (_state(vx=20.0, vy=-0.3, r=0.2, psi=0.3, omega=(19.6 * W, 20.4 * W, 19.5 * W, 20.3 * W),
                         motor=(40.0,) * 4, ax=0.0, ay=4.0, deflection=(0.001, -0.002, 0.0005, 0.0015)),
                  [0.06, 50.0, 50.0, 50.0, 50.0, 0.0, 0.0, 0.0, 0.0], RoadParams()),
    # Hard braking at 25 m/s: wheels slipping 10-30 %, nose-dive, headwind.
    "braking": (_state(vx=25.0, omega=(0.8 * 25 * W, 0.7 * 25 * W, 0.9 * 25 * W, 0.9 * 25 * W),
                       brake=(2000.0, 2000.0, 900.0, 900.0), ax=-7.0,
                       deflection=(-0.04, -0.06, -0.02, -0.02)),
                [0.0, 0.0, 0.0, 0.0, 0.0, 2500.0, 2500.0, 1000.0, 1000.0], RoadParams(wind_speed=8.0)),
    # Braking on split-mu (ice on the right), one wheel locked, the car yawing.
    "split-mu": (_state(vx=22.0, vy=0.1, r=-0.05, y=0.5, omega=(0.85 * 22 * W, 0.0, 0.9 * 22 * W, 0.5 * 22 * W),
                        brake=(1500.0,) * 4, ax=-3.0, ay=0.5, deflection=(-0.03, -0.2, -0.02, -0.1)),
                 [-0.02, 0.0, 0.0, 0.0, 0.0, 1500.0, 1500.0, 1500.0, 1500.0],
                 RoadParams(mu=0.8, mu_sliding=0.75, split_mu=0.1, split_y=0.5)),
    # Reversing at 3 m/s with the wheel turned, regenerating on the front motors, power-limited rear.
    "reversing": (_state(vx=-3.0, vy=0.05, r=-0.1, psi=3.0, omega=(-3.1 * W, -3.0 * W, -2.9 * W, -3.05 * W),
                         motor=(-100.0, -100.0, 300.0, 300.0), deflection=(0.006, 0.0, -0.006, -0.003)),
                  [0.2, -150.0, -150.0, 250.0, 250.0, 0.0, 0.0, 0.0, 0.0], RoadParams(grade=-0.02)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_derivatives_match_the_equations_written_out(name):
    state, inputs, road = CASES[name]
    expected = reference_derivatives(state, inputs, road)
    got = vehicle.derivatives(state, inputs, P, road)
    assert len(got) == len(vehicle.STATE_NAMES) == len(expected)
    for label, g, e in zip(vehicle.STATE_NAMES, got, expected):
        assert g == pytest.approx(e, rel=1e-9, abs=1e-9), f"{name}: d({label})/dt"


def test_golden_cases_exercise_the_regimes_they_are_named_for():
    """The cases really are what their names say (so the comparison covers those branches)."""
    cornering = reference_derivatives(*CASES["cornering"])
    assert cornering[1] != 0.0 and abs(cornering[2]) < 5.0
    split = reference_derivatives(*CASES["split-mu"])
    assert split[2] != 0.0                                     # the split yaws the car
    reverse = reference_derivatives(*CASES["reversing"])
    assert reverse[5] < 0.0 and reverse[3] > 0.0               # psi = 3 rad: backwards along -x means +x
    standstill = reference_derivatives(*CASES["standstill on a grade"])
    assert standstill[0] < 0.0                   # it starts to roll back until its tyres deflect
    held = reference_derivatives(*CASES["held on a grade"])
    assert all(abs(w) < 1.0 for w in held[6:10])  # the sticking brakes hold the wheels
