"""ESC: reference model (paper eqs 9-10 with the load-sensitive tyre), control law, sideslip observer, torque
allocation, drive-torque override, and the closed loop on the plant.

Expected values are derived here from the formulas (the ECU's linear model, Pacejka's load-sensitive cornering
stiffness, the dead zones, the observer's blend, the allocation's force balance), not by calling the function
under test.
"""

from __future__ import annotations

import math

import pytest

from evesc.control import driver, esc
from evesc.physics import vehicle
from evesc.physics.parameters import BodyParams, BrakeParams, EscParams, MotorParams, TyreParams, VehicleParams
from plant import SIGNAL_INDEX, simulate_plant

pytestmark = pytest.mark.pure_python

G = 9.8
MIRROR = (1, 0, 3, 2)   # fl <-> fr, rl <-> rr


# --------------------------------------------------------------------------- the ECU's linear model, written out

def stiffness_at(fz: float, p: VehicleParams) -> float:
    """Pacejka 2012 eq. 4.E25: C_a(Fz) = C_a sin(2 atan(Fz / (p_Ky2 Fz0))) / sin(2 atan(1 / p_Ky2)), Fz0 = m g / 4."""
    t = p.tyre
    fz0 = 0.25 * p.body.mass * p.body.gravity
    peak = t.cornering_stiffness_peak_load
    return t.c_alpha * math.sin(2.0 * math.atan(fz / (peak * fz0))) / math.sin(2.0 * math.atan(1.0 / peak))


def static_stiffnesses(p: VehicleParams) -> tuple[float, float]:
    """Front and rear tyre stiffness at the static corner loads m g l_r / (2 L) and m g l_f / (2 L)."""
    b = p.body
    weight = b.mass * b.gravity
    return (stiffness_at(0.5 * weight * b.lr / b.wheelbase, p), stiffness_at(0.5 * weight * b.lf / b.wheelbase, p))


def k_v(p: VehicleParams) -> float:
    b = p.body
    c_f, c_r = static_stiffnesses(p)
    return b.mass * (b.lr * c_r - b.lf * c_f) / (2.0 * c_f * c_r * b.wheelbase)


def r_steady(delta: float, vx: float, p: VehicleParams) -> float:
    return vx * delta / (p.body.wheelbase + k_v(p) * vx * vx)


def r_reference(delta: float, vx: float, p: VehicleParams, p_esc: EscParams) -> float:
    bound = p_esc.yaw_rate_bound_factor * p_esc.mu_estimate * G / vx
    return max(-bound, min(bound, r_steady(delta, vx, p)))


def beta_model(r: float, ay: float, vx: float, p: VehicleParams) -> float:
    """Linear single-track sideslip from r and ay: l_r r / Vx - m ay l_f / (2 C_r L)."""
    b = p.body
    c_r = static_stiffnesses(p)[1]
    return b.lr * r / vx - b.mass * ay * b.lf / (2.0 * c_r * b.wheelbase)


def model_weight(ay: float, p_esc: EscParams, ax: float = 0.0) -> float:
    """1 up to a utilisation hypot(ax, ay) = 0.5 mu g, sideslip_model_weight_min from 0.8 mu g on, linear
    between (the tyres' friction circle: braking or driving uses grip the linear model counts on)."""
    usage = math.hypot(ax, ay) / (p_esc.mu_estimate * G)
    w_min = p_esc.sideslip_model_weight_min
    if usage <= 0.5:
        return 1.0
    if usage >= 0.8:
        return w_min
    return w_min + (1.0 - w_min) * (0.8 - usage) / 0.3


def kinematic_rate(beta: float, ay: float, ax: float, r: float, vx: float) -> float:
    """d(beta)/dt of a planar body: (ay cos beta - ax sin beta) / V - r, V = Vx / cos beta."""
    return (ay * math.cos(beta) - ax * math.sin(beta)) * math.cos(beta) / vx - r


def observer_rate(beta: float, ay: float, ax: float, r: float, vx: float, p: VehicleParams,
                  p_esc: EscParams) -> float:
    return (kinematic_rate(beta, ay, ax, r, vx)
            + model_weight(ay, p_esc, ax) * (beta_model(r, ay, vx, p) - beta) / p_esc.sideslip_model_time)


def drift_sensors(vx: float, r: float, beta: float) -> tuple[float, float]:
    """(ay, ax) of a car circling at constant speed and sideslip: the centripetal V r across the velocity."""
    return vx * r, -vx * r * math.tan(beta)


def wheel_y(p: VehicleParams) -> tuple[float, float, float, float]:
    """Lateral position of each wheel (fl, fr, rl, rr): left at +t/2."""
    half = 0.5 * p.body.track_width
    return (half, -half, half, -half)


def acting_bound(p: VehicleParams, p_esc: EscParams) -> float:
    """Where the sideslip term starts: sideslip_margin below the eq. 10 bound atan(0.02 mu g)."""
    return (1.0 - p_esc.sideslip_margin) * math.atan(p_esc.sideslip_bound_factor * p_esc.mu_estimate * G)


def ebd_brakes(p: VehicleParams, demand: float, ax: float = 0.0, mu: float = 0.8) -> list[float]:
    """The brake demand shared by the axle loads at the deceleration the car makes or the pedal asks for
    (at most mu g): front load (m g l_r + m h a) / L of m g."""
    b = p.body
    decel = min(max(-ax, demand / (p.wheel.wheel_radius * b.mass)), mu * G)
    share = (b.lr + b.cg_height * decel / G) / b.wheelbase
    return [0.5 * share * demand] * 2 + [0.5 * (1.0 - share) * demand] * 2


def drive_split(drive: float, p_esc: EscParams) -> list[float]:
    front = 0.5 * p_esc.drive_front_share * drive
    rear = 0.5 * (1.0 - p_esc.drive_front_share) * drive
    return [front, front, rear, rear]


def yaw_moment_of(p: VehicleParams, motors, brakes, base) -> float:
    """Yaw moment (N m) of the extra longitudinal forces: sum of -y_i dF_i, dF = (T_motor - base_i - T_brake) / r."""
    r = p.wheel.wheel_radius
    return sum(-y * (tm - b0 - tb) / r for y, tm, b0, tb in zip(wheel_y(p), motors, base, brakes))


def wheel_load_estimate(p: VehicleParams, ay: float) -> list[float]:
    """Static corner loads plus the lateral transfer m ay h / t split by the front roll share (left loses in ay > 0)."""
    b = p.body
    weight = b.mass * b.gravity
    front, rear = weight * b.lr / b.wheelbase, weight * b.lf / b.wheelbase
    transfer = b.mass * ay * b.cg_height / b.track_width
    d_f = b.roll_stiffness_front_share * transfer
    d_r = transfer - d_f
    return [0.5 * front - d_f, 0.5 * front + d_f, 0.5 * rear - d_r, 0.5 * rear + d_r]


def motor_limit(omega: float, p: VehicleParams) -> float:
    return min(p.motor.motor_torque_max, p.motor.motor_power_max / abs(omega))


def rolling_omegas(params, vx=20.0):
    return (vx / params.wheel.wheel_radius,) * 4


def free_rolling_omegas(p: VehicleParams, vx: float, yaw_rate: float = 0.0, beta: float = 0.0,
                        delta: float = 0.0) -> tuple[float, float, float, float]:
    """Wheel speeds of free-rolling wheels: the wheel centre's velocity (vx - r y, vx tan(beta) + r x) along the
    wheel plane (the front ones steered by delta), over the rolling radius."""
    b = p.body
    half = 0.5 * b.track_width
    out = []
    for x, y, steer in ((b.lf, half, delta), (b.lf, -half, delta), (-b.lr, half, 0.0), (-b.lr, -half, 0.0)):
        u, v = vx - yaw_rate * y, vx * math.tan(beta) + yaw_rate * x
        out.append((u * math.cos(steer) + v * math.sin(steer)) / p.wheel.wheel_radius)
    return tuple(out)


def ecu_sensors(p: VehicleParams, delta: float, yaw_rate: float, ay: float, drive: float = 0.0,
                brake: float = 0.0, vx: float = 20.0, ax: float = 0.0, beta: float = 0.0) -> tuple:
    """Sensor vector in esc.INPUT_NAMES order, wheel speeds those of free-rolling wheels at vx."""
    return (delta, yaw_rate, ay, ax, *free_rolling_omegas(p, vx, yaw_rate, beta, delta), drive, brake)


def test_sensor_order_is_the_ecus():
    assert esc.INPUT_NAMES == ("delta", "yaw_rate", "ay", "ax", "omega_fl", "omega_fr", "omega_rl", "omega_rr",
                               "drive_torque_demand", "brake_torque_demand")


# --------------------------------------------------------------------------- reference model

def test_static_cornering_stiffnesses_follow_the_static_loads(params):
    c_f, c_r = esc.static_cornering_stiffnesses(params)
    expected_f, expected_r = static_stiffnesses(params)
    assert c_f == pytest.approx(expected_f, rel=1e-12)
    assert c_r == pytest.approx(expected_r, rel=1e-12)
    assert c_f > params.tyre.c_alpha > c_r   # 54 % on the front: its tyres above Fz0, the rear ones below
    # A car with its CG at mid-wheelbase has every tyre at the nominal load: the parameter's stiffness itself.
    balanced = VehicleParams(body=BodyParams(lf=1.33, lr=1.33))
    assert esc.static_cornering_stiffnesses(balanced) == pytest.approx((80000.0, 80000.0), rel=1e-12)


def test_understeer_gradient_is_rajamanis_with_the_static_stiffnesses(params):
    assert esc.understeer_gradient(params) == pytest.approx(k_v(params), rel=1e-12)
    assert esc.understeer_gradient(params) > 0.0   # CG ahead of mid-wheelbase: the car understeers
    # ... but less than with equal stiffnesses: the more loaded front tyres are stiffer.
    b = params.body
    equal = b.mass * (b.lr - b.lf) / (2.0 * params.tyre.c_alpha * b.wheelbase)
    assert esc.understeer_gradient(params) < equal
    neutral = VehicleParams(body=BodyParams(lf=1.33, lr=1.33))
    assert esc.understeer_gradient(neutral) == pytest.approx(0.0, abs=1e-15)
    tail_heavy = VehicleParams(body=BodyParams(lf=1.5, lr=1.16))
    assert esc.understeer_gradient(tail_heavy) == pytest.approx(k_v(tail_heavy), rel=1e-12)
    assert esc.understeer_gradient(tail_heavy) < 0.0
    # Stiffness almost proportional to load (peak far above the loads): l_r C_r ~ l_f C_f, almost neutral.
    proportional = VehicleParams(tyre=TyreParams(cornering_stiffness_peak_load=10.0))
    assert abs(esc.understeer_gradient(proportional)) < 0.1 * esc.understeer_gradient(params)


@pytest.mark.parametrize("vx", [5.0, 15.0, 22.22, 35.0])
@pytest.mark.parametrize("delta", [0.002, -0.005, 0.3])
def test_steady_yaw_rate_is_the_unbounded_bicycle_model(params, vx, delta):
    expected = vx * delta / (params.body.wheelbase + k_v(params) * vx * vx)
    assert esc.steady_yaw_rate(delta, vx, params) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("vx", [5.0, 15.0, 22.22, 35.0])
@pytest.mark.parametrize("delta", [0.002, -0.005])
def test_desired_yaw_rate_is_the_bicycle_model_when_unbounded(params, esc_params, vx, delta):
    L = params.body.wheelbase
    expected = vx * delta / (L + k_v(params) * vx * vx)
    assert abs(expected) < esc_params.mu_estimate * G / vx   # really unbounded
    assert esc.desired_yaw_rate(delta, vx, params, esc_params) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("vx", [10.0, 22.22, 30.0])
@pytest.mark.parametrize("mu", [0.3, 0.8])
def test_desired_yaw_rate_saturates_at_friction_bound(params, vx, mu):
    p_esc = EscParams(mu_estimate=mu)
    assert p_esc.yaw_rate_bound_factor == 1.0
    bound = mu * G / vx
    assert esc.desired_yaw_rate(0.3, vx, params, p_esc) == pytest.approx(bound, rel=1e-12)
    assert esc.desired_yaw_rate(-0.3, vx, params, p_esc) == pytest.approx(-bound, rel=1e-12)
    # The bound is what the road can give: r Vx = mu g.
    assert esc.desired_yaw_rate(0.3, vx, params, p_esc) * vx == pytest.approx(mu * G, rel=1e-12)
    # The paper's 0.85 is a parameter away.
    paper = EscParams(mu_estimate=mu, yaw_rate_bound_factor=0.85)
    assert esc.desired_yaw_rate(0.3, vx, params, paper) == pytest.approx(0.85 * bound, rel=1e-12)


def test_desired_yaw_rate_grows_with_steer_and_never_exceeds_bound(params, esc_params):
    vx = 20.0
    values = [esc.desired_yaw_rate(0.01 * k, vx, params, esc_params) for k in range(0, 40)]
    assert all(b >= a for a, b in zip(values, values[1:]))
    assert max(values) <= esc_params.mu_estimate * G / vx * (1 + 1e-12)
    assert max(values) == pytest.approx(esc_params.mu_estimate * G / vx, rel=1e-12)   # reached at large steer


def test_desired_yaw_rate_rests_below_reference_speed(params, esc_params):
    assert esc.desired_yaw_rate(0.3, 0.5, params, esc_params) == 0.0
    assert esc.desired_sideslip(0.3, 0.5, params, esc_params) == 0.0


@pytest.mark.parametrize("vx, delta", [(8.0, 0.01), (15.0, 0.02), (30.0, 0.01)])
def test_desired_sideslip_is_rajamanis_when_unbounded(params, esc_params, vx, delta):
    b = params.body
    L = b.wheelbase
    c_r = static_stiffnesses(params)[1]
    expected = ((b.lr - b.lf * b.mass * vx * vx / (2.0 * c_r * L)) * delta / (L + k_v(params) * vx * vx))
    assert abs(expected) < math.atan(0.02 * esc_params.mu_estimate * G)   # really unbounded
    assert esc.desired_sideslip(delta, vx, params, esc_params) == pytest.approx(expected, rel=1e-12)


def test_desired_sideslip_changes_sign_with_speed(params, esc_params):
    """At low speed the CG velocity points into the turn; above sqrt(2 C_a,r L l_r / (l_f m)) it points out."""
    b = params.body
    c_r = static_stiffnesses(params)[1]
    v_sign = math.sqrt(2.0 * c_r * b.wheelbase * b.lr / (b.lf * b.mass))
    assert esc.desired_sideslip(0.02, 0.8 * v_sign, params, esc_params) > 0.0
    assert esc.desired_sideslip(0.02, 1.2 * v_sign, params, esc_params) < 0.0
    assert esc.desired_sideslip(0.02, v_sign, params, esc_params) == pytest.approx(0.0, abs=1e-15)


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

@pytest.mark.parametrize("r_ref", [0.3, -0.3])
def test_no_moment_inside_the_dead_bands(params, esc_params, r_ref):
    """Oversteer side (car yaws more than the reference): dead_band; understeer side: understeer_dead_band."""
    sign = math.copysign(1.0, r_ref)
    over, under = esc_params.dead_band, esc_params.understeer_dead_band
    for error in (0.0, 0.5 * over, 0.999 * over, -0.5 * under, -0.999 * under):   # (at the edge, rounding decides)
        r = r_ref + sign * error
        assert esc.corrective_yaw_moment(r, r_ref, 0.0, 20.0, params, esc_params) == 0.0, error


def test_understeer_dead_band_is_narrower_than_the_oversteer_one(params, esc_params):
    over, under = esc_params.dead_band, esc_params.understeer_dead_band
    assert under < over
    k = esc_params.yaw_moment_gain
    error = 0.5 * (over + under)   # past the understeer band, inside the oversteer one
    for r_ref in (0.3, -0.3):
        sign = math.copysign(1.0, r_ref)
        # Yawing too much by `error`: silent.
        assert esc.corrective_yaw_moment(r_ref + sign * error, r_ref, 0.0, 20.0, params, esc_params) == 0.0
        # Yawing too little by the same amount: the ECU helps the car turn in, the reference's way.
        m = esc.corrective_yaw_moment(r_ref - sign * error, r_ref, 0.0, 20.0, params, esc_params)
        assert m == pytest.approx(sign * k * (error - under), rel=1e-9)
        assert m * r_ref > 0.0


def test_understeer_correction_fades_out_as_the_sideslip_nears_its_bound(params, esc_params):
    """Turning an understeering car in must not make it drift: at half the sideslip bound half the moment, at
    the bound none (the oversteer side keeps its full correction). Without the sideslip margin, so that the
    sideslip term stays silent up to the bound."""
    esc_params = EscParams(sideslip_margin=0.0)
    bound = math.atan(esc_params.sideslip_bound_factor * esc_params.mu_estimate * params.body.gravity)
    k, under = esc_params.yaw_moment_gain, esc_params.understeer_dead_band
    r_ref, error = 0.3, 0.05
    full = k * (error - under)
    for beta, share in ((0.0, 1.0), (-0.5 * bound, 0.5), (0.5 * bound, 0.5), (-bound, 0.0)):
        m = esc.corrective_yaw_moment(r_ref - error, r_ref, beta, 20.0, params, esc_params)
        assert m == pytest.approx(share * full, rel=1e-9, abs=1e-9), beta
    over = esc.corrective_yaw_moment(r_ref + error, r_ref, -0.5 * bound, 20.0, params, esc_params)
    assert over == pytest.approx(-k * (error - esc_params.dead_band), rel=1e-9)


def test_yaw_rate_against_the_reference_is_not_understeer(params, esc_params):
    """A car yawing the other way than the reference gets the oversteer band, even though it yaws 'less'."""
    k, over = esc_params.yaw_moment_gain, esc_params.dead_band
    r_ref, r = 0.3, -0.025
    m = esc.corrective_yaw_moment(r, r_ref, 0.0, 20.0, params, esc_params)
    assert m == pytest.approx(k * (r_ref - r - over), rel=1e-12)
    # Straight-ahead reference: a small yaw either way is within the oversteer band.
    for r in (0.025, -0.025):
        assert esc.corrective_yaw_moment(r, 0.0, 0.0, 20.0, params, esc_params) == 0.0
    assert esc.corrective_yaw_moment(0.04, 0.0, 0.0, 20.0, params, esc_params) == pytest.approx(
        -k * (0.04 - over), rel=1e-9)


def test_no_moment_below_min_speed(params, esc_params):
    slow = 0.9 * esc_params.min_speed
    assert esc.corrective_yaw_moment(1.0, 0.0, 0.0, slow, params, esc_params) == 0.0
    assert esc.corrective_yaw_moment(-1.0, 0.0, -0.5, slow, params, esc_params) == 0.0
    assert esc.corrective_yaw_moment(0.0, 0.3, 0.0, slow, params, esc_params) == 0.0


def test_oversteer_in_left_turn_gives_clockwise_moment(params, esc_params):
    r_ref = 0.3
    k = esc_params.yaw_moment_gain
    m_over = esc.corrective_yaw_moment(r_ref + 0.2, r_ref, 0.0, 20.0, params, esc_params)
    m_under = esc.corrective_yaw_moment(r_ref - 0.2, r_ref, 0.0, 20.0, params, esc_params)
    assert m_over < 0.0 < m_under
    assert m_over == pytest.approx(-k * (0.2 - esc_params.dead_band), rel=1e-12)
    assert m_under == pytest.approx(k * (0.2 - esc_params.understeer_dead_band), rel=1e-12)
    # Mirror: a right turn gives the opposite moments.
    assert esc.corrective_yaw_moment(-r_ref - 0.2, -r_ref, 0.0, 20.0, params, esc_params) == pytest.approx(
        -m_over, rel=1e-12)
    assert esc.corrective_yaw_moment(-r_ref + 0.2, -r_ref, 0.0, 20.0, params, esc_params) == pytest.approx(
        -m_under, rel=1e-12)


def test_rear_sliding_out_of_left_turn_gives_clockwise_moment(params, esc_params):
    """Yaw rate on target but the sideslip past its bound (beta < 0 in a left turn): correct it, no dead band."""
    bound = acting_bound(params, esc_params)
    k, xi = esc_params.yaw_moment_gain, esc_params.sideslip_weight
    moment = esc.corrective_yaw_moment(0.3, 0.3, -(bound + 0.01), 20.0, params, esc_params)
    assert moment == pytest.approx(-k * xi * 0.01, rel=1e-9)
    assert moment < 0.0
    # Mirror: sliding out of a right turn gives the counter-clockwise moment.
    assert esc.corrective_yaw_moment(-0.3, -0.3, bound + 0.01, 20.0, params, esc_params) == pytest.approx(
        k * xi * 0.01, rel=1e-9)
    # Inside the bound the sideslip asks for nothing.
    assert esc.corrective_yaw_moment(0.3, 0.3, -0.9 * bound, 20.0, params, esc_params) == 0.0
    assert esc.corrective_yaw_moment(0.3, 0.3, -bound, 20.0, params, esc_params) == 0.0


@pytest.mark.parametrize("r", [0.3, -0.3, 0.0])
def test_sideslip_term_acts_immediately_past_its_bound(params, esc_params, r):
    """beta 0.001 rad past its bound, zero yaw error: a moment -K xi (beta - bound), not held by a dead band."""
    bound = acting_bound(params, esc_params)
    k, xi = esc_params.yaw_moment_gain, esc_params.sideslip_weight
    assert k * xi * 0.001 < k * esc_params.understeer_dead_band   # a yaw error this small would be ignored
    out = esc.corrective_yaw_moment(r, r, -(bound + 0.001), 20.0, params, esc_params)
    assert out == pytest.approx(-k * xi * 0.001, rel=1e-6)
    assert out < 0.0   # clockwise: the rear sliding out to the right
    back = esc.corrective_yaw_moment(r, r, bound + 0.001, 20.0, params, esc_params)
    assert back == pytest.approx(k * xi * 0.001, rel=1e-6)
    assert back > 0.0


def test_yaw_error_and_sideslip_excess_add(params, esc_params):
    bound = acting_bound(params, esc_params)
    k, xi = esc_params.yaw_moment_gain, esc_params.sideslip_weight
    m = esc.corrective_yaw_moment(0.35, 0.3, -(bound + 0.02), 20.0, params, esc_params)
    assert m == pytest.approx(-k * ((0.05 - esc_params.dead_band) + xi * 0.02), rel=1e-9)


def test_moment_limited(params, esc_params):
    big = esc.corrective_yaw_moment(5.0, 0.0, 0.0, 20.0, params, esc_params)
    assert big == pytest.approx(-esc_params.yaw_moment_max, rel=1e-12)
    assert esc.corrective_yaw_moment(-5.0, 0.0, 0.0, 20.0, params, esc_params) == pytest.approx(
        esc_params.yaw_moment_max, rel=1e-12)
    assert esc.corrective_yaw_moment(0.3, 0.3, -1.0, 20.0, params, esc_params) == pytest.approx(
        -esc_params.yaw_moment_max, rel=1e-12)


# --------------------------------------------------------------------------- sideslip observer

def test_model_sideslip_is_the_single_track_rear_axle(params):
    for r, ay, vx in ((0.2, 4.0, 20.0), (-0.1, -1.5, 15.0), (0.3, 2.0, 8.0)):
        assert esc.model_sideslip(r, ay, vx, params) == pytest.approx(beta_model(r, ay, vx, params), rel=1e-12)
    # A steady linear turn at speed: the rear slip angle needs more than l_r r / Vx, the CG slips outwards.
    assert esc.model_sideslip(0.2, 4.0, 20.0, params) < 0.2 * params.body.lr / 20.0


@pytest.mark.parametrize("p_esc", [EscParams(), EscParams(sideslip_model_weight_min=0.01)], ids=["w0", "w001"])
@pytest.mark.parametrize("usage", [0.1, -0.4, 0.5, 0.8, -0.9, 1.1])
@pytest.mark.parametrize("beta", [-0.02, 0.05])
def test_sideslip_rate_is_the_kinematic_integral_pulled_towards_the_model(params, p_esc, usage, beta):
    vx = 20.0
    ay = usage * p_esc.mu_estimate * G
    r, ax = 0.15 * math.copysign(1.0, ay), -1.5
    expected = observer_rate(beta, ay, ax, r, vx, params, p_esc)
    assert esc.sideslip_rate(beta, ay, ax, r, vx, params, p_esc) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_sideslip_model_weight_falls_linearly_from_half_to_08_mu_g(params, esc_params):
    vx, r, beta, ax = 20.0, 0.1, 0.0, 0.0
    mu_g = esc_params.mu_estimate * G

    def weight(usage):
        ay = usage * mu_g
        pull = esc.sideslip_rate(beta, ay, ax, r, vx, params, esc_params) - kinematic_rate(beta, ay, ax, r, vx)
        return pull * esc_params.sideslip_model_time / beta_model(r, ay, vx, params)
    assert weight(0.3) == pytest.approx(1.0, rel=1e-9)
    assert weight(0.5) == pytest.approx(1.0, rel=1e-9)
    assert weight(0.65) == pytest.approx(0.5 + 0.5 * esc_params.sideslip_model_weight_min, rel=1e-9)
    assert weight(0.8) == pytest.approx(esc_params.sideslip_model_weight_min, abs=1e-9)
    assert weight(0.95) == pytest.approx(esc_params.sideslip_model_weight_min, abs=1e-9)


def test_sideslip_model_weight_reaches_its_minimum_only_at_08_mu_g(params):
    p_esc = EscParams(sideslip_model_weight_min=0.5)
    vx, r, ay = 20.0, 0.1, 0.65 * p_esc.mu_estimate * G
    pull = esc.sideslip_rate(0.0, ay, 0.0, r, vx, params, p_esc) - kinematic_rate(0.0, ay, 0.0, r, vx)
    assert pull * p_esc.sideslip_model_time / beta_model(r, ay, vx, params) == pytest.approx(0.75, rel=1e-9)


def test_sideslip_estimator_rests_at_low_speed(params, esc_params):
    assert esc.sideslip_rate(0.05, 3.0, -1.0, 0.5, 0.5, params, esc_params) == pytest.approx(
        -0.05 / esc_params.sideslip_model_time, rel=1e-12)


def test_sliding_out_of_a_left_turn_drives_the_estimate_negative(params, esc_params):
    """ay below Vx r: the velocity turns less than the body, the sideslip grows negative."""
    vx, r = 20.0, 0.3
    assert esc.sideslip_rate(0.0, 0.5 * vx * r, 0.0, r, vx, params, esc_params) < 0.0
    assert esc.sideslip_rate(0.0, -0.5 * vx * r, 0.0, -r, vx, params, esc_params) > 0.0


@pytest.mark.parametrize("beta", [-0.15, 0.1])
@pytest.mark.parametrize("a_path", [-6.0, 0.0, 3.0])
def test_kinematic_rate_is_zero_for_constant_sideslip_at_any_speed_change(params, beta, a_path):
    """A car circling with constant sideslip while it slows or speeds up along its path: the accelerometers read
    a_t (cos beta, sin beta) + V r (-sin beta, cos beta), and the estimate must not move (at the limit, weight 0)."""
    p_esc = EscParams()   # weight 0 from 0.8 mu g on
    speed, r = 20.0, 0.4 * math.copysign(1.0, -beta)
    vx = speed * math.cos(beta)
    ax = a_path * math.cos(beta) - speed * r * math.sin(beta)
    ay = a_path * math.sin(beta) + speed * r * math.cos(beta)
    assert abs(ay) >= 0.8 * p_esc.mu_estimate * G
    assert esc.sideslip_rate(beta, ay, ax, r, vx, params, p_esc) == pytest.approx(0.0, abs=1e-12)
    if a_path != 0.0:
        # The planar kinematic ay / Vx - r alone would see a sideslip rate a_t tan(beta) / V.
        assert abs(ay / vx - r) == pytest.approx(abs(a_path * math.tan(beta) / speed), rel=1e-9)


def integrate_observer(beta0, ay, ax, r, vx, p, p_esc, duration=5.0, dt=0.01):
    beta = beta0
    history = [beta]
    for _ in range(round(duration / dt)):
        beta += dt * esc.sideslip_rate(beta, ay, ax, r, vx, p, p_esc)
        history.append(beta)
    return history


@pytest.mark.parametrize("usage", [0.8, 0.9, 1.0])
@pytest.mark.parametrize("beta_true", [-0.05, -0.1, -0.2])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_observer_follows_a_steady_drift_at_the_limit(params, esc_params, usage, beta_true, side):
    """Steady drift: constant beta, ay = Vx r (the kinematic rate zero) at |ay| >= 0.8 mu g. Started at the true
    value, the estimate stays within 10 % of it for 5 s (forward Euler at 10 ms), where a leak to zero would not."""
    p_esc = esc_params
    vx = 20.0
    ay_turn = side * usage * p_esc.mu_estimate * G
    r = ay_turn / vx
    beta = side * beta_true    # the rear out of the turn: negative in a left turn, positive in a right one
    ay, ax = drift_sensors(vx, r, beta)
    assert ay == pytest.approx(ay_turn, rel=1e-12)
    history = integrate_observer(beta, ay, ax, r, vx, params, p_esc)
    assert max(abs(b - beta) for b in history) <= 0.1 * abs(beta)
    assert all(b * beta > 0.0 for b in history)


@pytest.mark.parametrize("ay", [1.0, 3.0, -3.5, 0.49 * 0.8 * G])
def test_observer_converges_to_the_model_sideslip_in_the_linear_range(params, esc_params, ay):
    """A steady linear turn: the true sideslip is the model's; from a wrong start the estimate converges to it."""
    vx = 20.0
    r = ay / vx
    target = beta_model(r, ay, vx, params)
    _, ax = drift_sensors(vx, r, target)
    history = integrate_observer(0.05, ay, ax, r, vx, params, esc_params)
    # 10 time constants: (1 - dt / T)^500 ~ 4e-5 of the initial error left.
    assert history[-1] == pytest.approx(target, abs=1e-4 * abs(0.05 - target))
    assert abs(history[-1] - target) < abs(history[len(history) // 2] - target) < abs(0.05 - target)


# --------------------------------------------------------------------------- speed estimate

@pytest.mark.parametrize("vx, r, beta, delta", [(20.0, 0.0, 0.0, 0.0), (20.0, 0.35, -0.05, 0.06),
                                                (12.0, -0.5, 0.08, -0.1), (3.0, 0.8, 0.1, 0.4)])
def test_speed_estimate_of_free_rolling_wheels_is_vx(params, vx, r, beta, delta):
    omegas = free_rolling_omegas(params, vx, r, beta, delta)
    assert esc.speed_estimate(omegas, delta, r, beta, params) == pytest.approx(vx, rel=1e-12)


def test_speed_estimate_drops_a_locked_and_a_spinning_wheel(params):
    vx, r, beta, delta = 20.0, 0.3, -0.03, 0.05
    omegas = list(free_rolling_omegas(params, vx, r, beta, delta))
    locked = omegas.copy()
    locked[3] = 0.0
    assert esc.speed_estimate(locked, delta, r, beta, params) == pytest.approx(vx, rel=1e-12)
    both = locked.copy()
    both[0] *= 1.5
    assert esc.speed_estimate(both, delta, r, beta, params) == pytest.approx(vx, rel=1e-12)
    # Straight ahead, two wheels slower: the mean of the middle two.
    radius = params.wheel.wheel_radius
    assert esc.speed_estimate((70.0, 71.0, 72.0, 10.0), 0.0, 0.0, 0.0, params) == pytest.approx(
        radius * 0.5 * (70.0 + 71.0), rel=1e-12)


# --------------------------------------------------------------------------- allocation

@pytest.mark.parametrize("moment, yaw_rate", [(-2000.0, 0.2), (2000.0, -0.2), (-500.0, 0.2), (500.0, -0.2)])
@pytest.mark.parametrize("drive", [0.0, 800.0, -400.0])
def test_oversteer_allocation_within_limits_gives_the_moment_and_keeps_the_drive_demand(
        params, esc_params, moment, yaw_rate, drive):
    ay = 20.0 * yaw_rate
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(params), drive, 0.0, params, esc_params)
    base = drive_split(drive, esc_params)
    assert motors[0] + motors[1] == pytest.approx(base[0] + base[1], abs=1e-9)   # each axle keeps its share
    assert motors[2] + motors[3] == pytest.approx(base[2] + base[3], abs=1e-9)
    assert yaw_moment_of(params, motors, brakes, base) == pytest.approx(moment, rel=1e-9)
    assert brakes == [0.0] * 4   # the motors could do it alone
    # Equal and opposite torque changes on every wheel: dT = M r / (2 t).
    d_t = moment * params.wheel.wheel_radius / (2.0 * params.body.track_width)
    for i, side in enumerate((1.0, -1.0, 1.0, -1.0)):
        assert motors[i] - base[i] == pytest.approx(-side * d_t, rel=1e-9)
    # Positive (counter-clockwise) moment: more torque on the right wheels.
    right_minus_left = (motors[1] + motors[3]) - (motors[0] + motors[2])
    assert math.copysign(1.0, right_minus_left) == math.copysign(1.0, moment)


def test_allocation_without_moment_passes_demand_split_front_rear(params, esc_params):
    motors, brakes = esc.allocate(0.0, 0.1, 1.0, rolling_omegas(params), 1200.0, 2000.0, params, esc_params)
    assert esc_params.drive_front_share == 0.55
    assert motors == pytest.approx([0.5 * 0.55 * 1200.0] * 2 + [0.5 * 0.45 * 1200.0] * 2, rel=1e-12)
    assert sum(motors) == pytest.approx(1200.0, rel=1e-12)
    assert brakes == pytest.approx(ebd_brakes(params, 2000.0), rel=1e-12)
    # Braking at 7 m/s^2 moves more of the load, and of the brake, to the front.
    _, harder = esc.allocate(0.0, 0.1, 1.0, rolling_omegas(params), 0.0, 2000.0, params, esc_params, 0.8, -7.0)
    assert harder == pytest.approx(ebd_brakes(params, 2000.0, -7.0), rel=1e-12)
    assert harder[0] > brakes[0] and harder[2] < brakes[2]
    all_rear = EscParams(drive_front_share=0.0)
    motors, _ = esc.allocate(0.0, 0.1, 1.0, rolling_omegas(params), 1200.0, 0.0, params, all_rear)
    assert motors == pytest.approx([0.0, 0.0, 600.0, 600.0], rel=1e-12)


@pytest.mark.parametrize("moment, yaw_rate, inner", [(1000.0, 0.2, 2), (-1000.0, -0.2, 3),
                                                     (300.0, 0.2, 2), (-300.0, -0.2, 3)])
@pytest.mark.parametrize("drive", [0.0, 800.0, -400.0])
def test_understeer_allocation_brakes_the_inner_rear_wheel_only(params, esc_params, moment, yaw_rate, inner, drive):
    """Understeer (moment with the yaw): the inner rear wheel regenerates by M r / (t/2); the rest keep the drive."""
    ay = 20.0 * yaw_rate
    omegas = rolling_omegas(params)
    motors, brakes = esc.allocate(moment, yaw_rate, ay, omegas, drive, 0.0, params, esc_params)
    base = drive_split(drive, esc_params)
    half, radius = 0.5 * params.body.track_width, params.wheel.wheel_radius
    wanted = abs(moment) / half * radius
    # Within limits: the motor regenerates it all, no friction brake.
    assert base[inner] - wanted >= -motor_limit(omegas[inner], params)
    assert wanted <= esc_params.mu_estimate * wheel_load_estimate(params, ay)[inner] * radius
    assert brakes == [0.0] * 4
    assert motors[inner] == pytest.approx(base[inner] - wanted, rel=1e-9)
    for i in range(4):
        if i != inner:
            assert motors[i] == base[i]
    # Achieved yaw moment: t/2 times the change of longitudinal force at the braked wheel, on its side.
    d_force = (motors[inner] - base[inner] - brakes[inner]) / radius
    achieved = -wheel_y(params)[inner] * d_force
    assert achieved == pytest.approx(moment, rel=1e-9)
    assert yaw_moment_of(params, motors, brakes, base) == pytest.approx(moment, rel=1e-9)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_understeer_regeneration_then_friction_brake(side):
    """Motor limited to 300 N m: the inner rear motor regenerates down to -300, the friction brake adds the rest."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=300.0))
    p_esc = EscParams()
    yaw_rate, ay, moment = side * 0.2, side * 4.0, side * 1000.0
    inner = 2 if side > 0 else 3
    radius, half = weak.wheel.wheel_radius, 0.5 * weak.body.track_width
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    wanted = abs(moment) / half * radius
    assert wanted < p_esc.mu_estimate * wheel_load_estimate(weak, ay)[inner] * radius   # grip enough
    assert motors[inner] == pytest.approx(-300.0, rel=1e-12)
    assert brakes[inner] == pytest.approx(wanted - 300.0, rel=1e-9)
    assert [i for i, t in enumerate(brakes) if t > 0.0] == [inner]
    assert [i for i, t in enumerate(motors) if t != 0.0] == [inner]
    assert yaw_moment_of(weak, motors, brakes, [0.0] * 4) == pytest.approx(moment, rel=1e-9)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_understeer_braking_limited_by_inner_wheel_grip_and_brake(side):
    """A large understeer moment: regeneration plus brake never exceed mu Fz r at the (unloaded) inner rear wheel,
    nor the brake its maximum."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=300.0))
    p_esc = EscParams()
    yaw_rate, ay, moment = side * 0.3, side * 6.0, side * 8000.0
    inner = 2 if side > 0 else 3
    radius = weak.wheel.wheel_radius
    grip = p_esc.mu_estimate * wheel_load_estimate(weak, ay)[inner] * radius
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    assert motors[inner] == pytest.approx(-300.0, rel=1e-12)
    assert brakes[inner] == pytest.approx(grip - 300.0, rel=1e-9)
    achieved = yaw_moment_of(weak, motors, brakes, [0.0] * 4)
    assert 0.0 < achieved * side < abs(moment)
    # A small brake: it saturates first.
    small = VehicleParams(motor=MotorParams(motor_torque_max=300.0), brake=BrakeParams(brake_torque_max=100.0))
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(small), 0.0, 0.0, small, p_esc)
    assert motors[inner] == pytest.approx(-300.0, rel=1e-12)
    assert brakes[inner] == pytest.approx(100.0, rel=1e-12)
    # A strong motor regenerates up to the grip alone.
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(weak), 0.0, 0.0, VehicleParams(), p_esc)
    assert motors[inner] == pytest.approx(-grip, rel=1e-9)
    assert brakes == [0.0] * 4


@pytest.mark.parametrize("yaw_rate, moment, braked, case", [
    (0.4, -5000.0, 1, "oversteer in a left turn: outer front = front right"),
    (-0.4, 5000.0, 0, "oversteer in a right turn: outer front = front left"),
])
def test_saturated_motors_hand_the_rest_of_an_oversteer_moment_to_the_outer_front_brake(
        yaw_rate, moment, braked, case):
    """Motors limited to 300 N m: the left/right difference falls short and the outer front brake adds the rest."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=300.0))
    p_esc = EscParams()
    ay = 5.0 if yaw_rate > 0 else -5.0
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    assert [abs(t) for t in motors] == pytest.approx([300.0] * 4)   # all saturated
    motor_moment = yaw_moment_of(weak, motors, [0.0] * 4, [0.0] * 4)
    assert motor_moment == pytest.approx(math.copysign(4 * 0.5 * weak.body.track_width * 300.0
                                                       / weak.wheel.wheel_radius, moment), rel=1e-9)
    assert abs(motor_moment) < abs(moment)
    assert [i for i, t in enumerate(brakes) if t > 0.0] == [braked], case
    # Motors and brake together produce the commanded moment.
    assert yaw_moment_of(weak, motors, brakes, [0.0] * 4) == pytest.approx(moment, rel=1e-9), case


def test_brake_assist_limited_by_wheel_grip(params):
    """Friction bounds the outer front brake: the wheel's braking, motor and brake, no more than mu Fz r."""
    weak = VehicleParams(motor=MotorParams(motor_torque_max=10.0))
    p_esc = EscParams(yaw_moment_max=20000.0)
    motors, brakes = esc.allocate(-20000.0, 0.4, 5.0, rolling_omegas(weak), 0.0, 0.0, weak, p_esc)
    b = weak.body
    front_static = b.mass * b.gravity * b.lr / b.wheelbase / 2.0
    transfer = b.roll_stiffness_front_share * b.mass * 5.0 * b.cg_height / b.track_width
    grip = p_esc.mu_estimate * (front_static + transfer) * weak.wheel.wheel_radius
    assert grip < weak.brake.brake_torque_max
    # Its motor already regenerates at its (weak) limit: motor and brake together brake at the grip.
    assert motors[1] == pytest.approx(-10.0, rel=1e-12)
    assert brakes[1] - motors[1] == pytest.approx(grip, rel=1e-9)
    assert [i for i, t in enumerate(brakes) if t > 0.0] == [1]


def test_oversteer_motor_commands_respect_motor_and_grip_limits(params, esc_params):
    omegas = rolling_omegas(params)
    for moment, yaw_rate, ay in ((-8000.0, 0.4, 7.0), (8000.0, -0.4, -7.0)):
        motors, brakes = esc.allocate(moment, yaw_rate, ay, omegas, 600.0, 0.0, params, esc_params)
        fz = wheel_load_estimate(params, ay)
        for i in range(4):
            limit = min(motor_limit(omegas[i], params), esc_params.mu_estimate * fz[i] * params.wheel.wheel_radius)
            assert abs(motors[i]) <= limit * (1 + 1e-12)
        assert all(0.0 <= t <= params.brake.brake_torque_max for t in brakes)


def test_oversteer_outer_front_wheel_asked_for_no_more_than_its_grip():
    p_esc = EscParams(mu_estimate=0.3)
    p = VehicleParams()
    vx, yaw_rate, moment = 10.0, 0.3, -6000.0
    ay = vx * yaw_rate * 0.294                    # 0.3 mu g
    motors, brakes = esc.allocate(moment, yaw_rate, ay, rolling_omegas(p, vx), 0.0, 0.0, p, p_esc)
    grip = p_esc.mu_estimate * wheel_load_estimate(p, ay)[1] * p.wheel.wheel_radius
    assert abs(motors[1] - brakes[1]) <= grip * (1 + 1e-9)


@pytest.mark.parametrize("moment, yaw_rate, ay, drive, brake", [
    (-2000.0, 0.2, 4.0, 800.0, 0.0),      # oversteer within limits
    (-8000.0, 0.4, 7.0, 600.0, 300.0),    # oversteer, saturated: outer front brake
    (1000.0, 0.2, 4.0, 800.0, 0.0),       # understeer, regeneration
    (8000.0, 0.3, 6.0, -400.0, 500.0),    # understeer, grip-limited
    (0.0, 0.2, 4.0, 800.0, 1000.0),       # no moment
])
def test_allocation_is_mirror_symmetric(moment, yaw_rate, ay, drive, brake):
    weak = VehicleParams(motor=MotorParams(motor_torque_max=500.0))
    p_esc = EscParams()
    omegas = rolling_omegas(weak)
    motors, brakes = esc.allocate(moment, yaw_rate, ay, omegas, drive, brake, weak, p_esc)
    m_motors, m_brakes = esc.allocate(-moment, -yaw_rate, -ay, omegas, drive, brake, weak, p_esc)
    assert m_motors == pytest.approx([motors[j] for j in MIRROR], rel=1e-12, abs=1e-12)
    assert m_brakes == pytest.approx([brakes[j] for j in MIRROR], rel=1e-12, abs=1e-12)


def test_is_understeer_when_the_moment_adds_to_the_yaw():
    assert esc.is_understeer(1000.0, 0.2) and esc.is_understeer(-1000.0, -0.2)
    assert not esc.is_understeer(-1000.0, 0.2) and not esc.is_understeer(1000.0, -0.2)


# --------------------------------------------------------------------------- drive torque override

def test_drive_torque_factor(params, esc_params):
    """Near the limit (|ay| >= 0.6 mu g): 1 while the driver's wish is within the road's bound, none from an excess
    of understeer_torque_band on, linear between; mirror-symmetric."""
    band = esc_params.understeer_torque_band
    limit_ay = esc_params.understeer_min_lateral_acceleration * esc_params.mu_estimate * G
    for sign in (1.0, -1.0):
        ref, ay = sign * 0.392, sign * 0.95 * esc_params.mu_estimate * G

        def factor(excess):
            return esc.drive_torque_factor(ref + sign * excess, ref, ay, params, esc_params)
        assert factor(0.0) == 1.0                       # the wish is what the road gives
        assert esc.drive_torque_factor(sign * 0.2, sign * 0.2, ay, params, esc_params) == 1.0
        for excess in (band, 1.5 * band, 0.1, 1.0):
            assert factor(excess) == pytest.approx(0.0, abs=1e-12)
        for share in (0.1, 0.4, 0.75):
            assert factor(share * band) == pytest.approx(1.0 - share, rel=1e-9)
        # Below 0.6 mu g the car has grip to spare: the drive stays, whatever the wish.
        low = sign * 0.99 * limit_ay
        assert esc.drive_torque_factor(ref + sign * 1.0, ref, low, params, esc_params) == 1.0
        assert esc.drive_torque_factor(ref + sign * 1.0, ref, sign * limit_ay, params, esc_params) == 0.0


def test_drive_torque_factor_is_one_when_disabled_or_without_band(params):
    ay = 0.9 * 0.8 * G
    assert esc.drive_torque_factor(1.0, 0.3, ay, params, EscParams(enabled=False)) == 1.0
    assert esc.drive_torque_factor(1.0, 0.3, ay, params, EscParams(understeer_torque_band=0.0)) == 1.0


def delta_for_wish(wish: float, vx: float, p: VehicleParams) -> float:
    """Road-wheel angle whose unbounded steady yaw rate (eq. 9) is `wish`."""
    return wish * (p.body.wheelbase + k_v(p) * vx * vx) / vx


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_evaluate_scales_the_drive_demand_by_the_wish_beyond_the_bound(params, esc_params, sign):
    """At the limit the car yaws at the bound mu g / Vx; the driver asks for 0.4 band more: 60 % of the drive."""
    vx, band = 20.0, esc_params.understeer_torque_band
    bound = esc_params.mu_estimate * G / vx
    delta = delta_for_wish(sign * (bound + 0.4 * band), vx, params)
    r = sign * bound
    sensors = ecu_sensors(params, delta, r, vx * r, 1000.0, vx=vx)
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, sensors, params, esc_params)[0]))
    assert out["vx_est"] == pytest.approx(vx, rel=1e-12)
    assert out["yaw_rate_ref"] == pytest.approx(r, rel=1e-12)
    assert out["yaw_moment_cmd"] == 0.0   # on its reference: only the drive torque goes
    motors = [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS]
    assert motors == pytest.approx(drive_split(0.6 * 1000.0, esc_params), rel=1e-9)
    # A regenerating (negative) demand is not scaled.
    sensors = ecu_sensors(params, delta, r, vx * r, -400.0, vx=vx)
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, sensors, params, esc_params)[0]))
    assert [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        drive_split(-400.0, esc_params), rel=1e-12)
    # Far from the limit (0.3 mu g) the same wish excess leaves the drive alone.
    r_low = sign * 0.3 * esc_params.mu_estimate * G / vx
    sensors = ecu_sensors(params, delta, r_low, vx * r_low, 1000.0, vx=vx)
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, sensors, params, esc_params)[0]))
    assert [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        drive_split(1000.0, esc_params), rel=1e-12)


@pytest.mark.parametrize("sign, inner", [(1.0, 2), (-1.0, 3)])
def test_evaluate_against_limit_understeer_cuts_drive_and_brakes_inner_rear(params, esc_params, sign, inner):
    vx, error = 20.0, 0.05
    bound = esc_params.mu_estimate * G / vx
    delta = delta_for_wish(sign * 2.0 * bound, vx, params)     # the driver asks for twice what the road gives
    r = sign * (bound - error)
    assert abs(vx * r) >= 0.8 * esc_params.mu_estimate * G    # at the limit
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, ecu_sensors(params, delta, r, vx * r, 1000.0, vx=vx),
                                                  params, esc_params)[0]))
    expected_moment = sign * esc_params.yaw_moment_gain * (error - esc_params.understeer_dead_band)
    assert out["yaw_moment_cmd"] == pytest.approx(expected_moment, rel=1e-9)
    assert out["esc_active"] == 1.0
    motors = [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS]
    brakes = [out[f"brake_torque_cmd_{w}"] for w in vehicle.WHEELS]
    wanted = abs(expected_moment) / (0.5 * params.body.track_width) * params.wheel.wheel_radius
    assert motors == pytest.approx([-wanted if i == inner else 0.0 for i in range(4)], rel=1e-9, abs=1e-9)
    assert brakes == [0.0] * 4


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_evaluate_ignores_a_yaw_lag_with_grip_to_spare(params, esc_params, sign):
    """Below understeer_min_lateral_acceleration mu g a car yawing less than the reference lags the steer (a step
    steer): no understeer moment, no drive cut. The same lag at the limit is understeer."""
    vx = 20.0
    delta = sign * 0.03
    r_ref = r_reference(delta, vx, params, esc_params)
    r = 0.5 * r_ref                                   # far more than the understeer dead band behind
    ay = vx * r
    assert abs(ay) < esc_params.understeer_min_lateral_acceleration * esc_params.mu_estimate * G
    assert esc.control_reference(r_ref, r, ay, params, esc_params) == r
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, ecu_sensors(params, delta, r, ay, 1000.0, vx=vx),
                                                  params, esc_params)[0]))
    assert out["yaw_moment_cmd"] == 0.0 and out["esc_active"] == 0.0
    assert out["yaw_rate_ref"] == pytest.approx(r_ref, rel=1e-12)   # the reported reference is the desired one
    assert [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        drive_split(1000.0, esc_params), rel=1e-12)
    # At the limit (ay 0.6 mu g or more) the reference is the desired one again.
    ay_limit = sign * esc_params.understeer_min_lateral_acceleration * esc_params.mu_estimate * G
    assert esc.control_reference(r_ref, r, ay_limit, params, esc_params) == r_ref
    # Oversteer is never excused.
    assert esc.control_reference(r_ref, 2.0 * r_ref, 0.1 * ay, params, esc_params) == r_ref


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_sideslip_term_previews_a_growing_drift(params, esc_params, sign):
    """beta_est inside its bound but growing fast at the limit: the ECU acts on beta + T_preview d(beta)/dt."""
    vx = 20.0
    bound = acting_bound(params, esc_params)
    beta = -sign * 0.9 * bound
    r = sign * 0.39                       # on the reference (within the bound mu g / Vx): no yaw-rate error
    delta = delta_for_wish(r, vx, params)
    ay = 0.81 * vx * r                    # the velocity turns less than the body: the rear slides out
    assert abs(ay) >= 0.8 * esc_params.mu_estimate * G       # model weight at its minimum
    sensors = ecu_sensors(params, delta, r, ay, vx=vx, beta=beta)
    outputs, rate = esc.evaluate(beta, sensors, params, esc_params)
    out = dict(zip(esc.OUTPUT_NAMES, outputs))
    assert out["vx_est"] == pytest.approx(vx, rel=1e-12)
    assert out["yaw_rate_ref"] == pytest.approx(r, rel=1e-12)
    expected_rate = observer_rate(beta, ay, 0.0, r, vx, params, esc_params)
    assert rate == pytest.approx(expected_rate, rel=1e-12)
    ahead = beta + esc_params.sideslip_preview_time * expected_rate
    assert abs(ahead) > bound
    k, xi = esc_params.yaw_moment_gain, esc_params.sideslip_weight
    assert out["yaw_moment_cmd"] == pytest.approx(k * xi * (ahead - math.copysign(bound, ahead)), rel=1e-9)
    assert out["yaw_moment_cmd"] * sign < 0.0      # against the rear sliding out
    # Without the preview the estimate alone is inside its bound: nothing.
    no_preview = EscParams(sideslip_preview_time=0.0)
    out = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(beta, sensors, params, no_preview)[0]))
    assert out["yaw_moment_cmd"] == 0.0


# --------------------------------------------------------------------------- evaluate and the ECU sample

def test_disabled_esc_passes_demand_but_computes_references(params):
    p_off = EscParams(enabled=False)
    vx, delta, beta = 20.0, 0.05, -0.4
    sensors = ecu_sensors(params, delta, 0.9, 6.0, 1000.0, 1500.0, vx=vx, beta=beta)   # a wild yaw-rate error
    outputs, _ = esc.evaluate(beta, sensors, params, p_off)
    out = dict(zip(esc.OUTPUT_NAMES, outputs))
    assert [out[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        [275.0, 275.0, 225.0, 225.0], rel=1e-12)
    assert [out[f"brake_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(ebd_brakes(params, 1500.0),
                                                                                   rel=1e-12)
    assert out["yaw_moment_cmd"] == 0.0 and out["esc_active"] == 0.0
    assert out["vx_est"] == pytest.approx(vx, rel=1e-12)
    assert out["beta_est"] == beta
    assert out["yaw_rate_ref"] == pytest.approx(r_reference(delta, vx, params, p_off), rel=1e-12)
    assert out["yaw_rate_ref"] > 0.0
    b = params.body
    c_r = static_stiffnesses(params)[1]
    beta_ref = (b.lr - b.lf * b.mass * vx * vx / (2.0 * c_r * b.wheelbase)) * delta / (
        b.wheelbase + k_v(params) * vx * vx)
    assert out["beta_ref"] == pytest.approx(max(-esc.sideslip_bound(params, p_off), beta_ref), rel=1e-12)
    # Limit understeer with a wish far beyond the bound: the disabled ECU does not take the drive away either.
    bound = p_off.mu_estimate * G / vx
    under = ecu_sensors(params, delta_for_wish(2.0 * bound, vx, params), 0.8 * bound, 0.8 * bound * vx, 1000.0,
                        vx=vx)
    out_u = dict(zip(esc.OUTPUT_NAMES, esc.evaluate(0.0, under, params, p_off)[0]))
    assert [out_u[f"motor_torque_cmd_{w}"] for w in vehicle.WHEELS] == pytest.approx(
        [275.0, 275.0, 225.0, 225.0], rel=1e-12)
    assert out_u["yaw_moment_cmd"] == 0.0
    # The same wild sensors with ESC on: it intervenes against the oversteer.
    on, _ = esc.evaluate(beta, sensors, params, EscParams())
    on = dict(zip(esc.OUTPUT_NAMES, on))
    assert on["yaw_moment_cmd"] < 0.0 and on["esc_active"] == 1.0


def test_evaluate_returns_the_observer_rate(params, esc_params):
    vx, r, ay, ax, beta = 20.0, 0.2, 3.0, -0.5, 0.01
    sensors = ecu_sensors(params, 0.02, r, ay, vx=vx, ax=ax, beta=beta)
    outputs, rate = esc.evaluate(beta, sensors, params, esc_params)
    assert dict(zip(esc.OUTPUT_NAMES, outputs))["vx_est"] == pytest.approx(vx, rel=1e-12)
    assert rate == pytest.approx(observer_rate(beta, ay, ax, r, vx, params, esc_params), rel=1e-12)


def test_ecu_sample_integrates_the_estimator_between_samples(params, esc_params):
    vx, r, ay = 20.0, 0.2, 2.0
    sensors = ecu_sensors(params, 0.0, r, ay, vx=vx)   # ay / Vx - r = -0.1, linear range

    def rate(beta, speed=vx):
        return observer_rate(beta, ay, 0.0, r, speed, params, esc_params)

    state, _ = esc.sample(esc.EcuState(), 0.0, sensors, params, esc_params)
    assert state.beta_est == 0.0
    assert state.beta_rate == pytest.approx(rate(0.0), rel=1e-12)
    state, outputs = esc.sample(state, 0.01, sensors, params, esc_params)
    beta_1 = 0.01 * rate(0.0)
    assert state.beta_est == pytest.approx(beta_1, rel=1e-12)
    assert dict(zip(esc.OUTPUT_NAMES, outputs))["beta_est"] == state.beta_est
    # An uneven interval: forward Euler over the 20 ms since the previous sample.
    # (The rate at beta_1 is the observer's at the speed the ECU then estimated: its prediction turns the
    # sideslip into a lateral velocity, Vx tan(beta) r.)
    speed_1 = dict(zip(esc.OUTPUT_NAMES, outputs))["vx_est"]
    assert speed_1 == pytest.approx(vx, rel=1e-5)
    state, outputs = esc.sample(state, 0.03, sensors, params, esc_params)
    assert state.beta_est == pytest.approx(beta_1 + 0.02 * rate(beta_1, speed_1), rel=1e-12)
    assert state.last_time == 0.03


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
            sensors = (delta, s[SIGNAL_INDEX["yaw_rate"]], s[SIGNAL_INDEX["ay"]], s[SIGNAL_INDEX["ax"]],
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
