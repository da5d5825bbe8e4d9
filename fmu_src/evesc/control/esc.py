"""Electronic stability control: reference model, control law and torque allocation.

The controller sees sensor signals only (``INPUT_NAMES``): the road-wheel steering
angle from the steering-angle sensor, the yaw-rate sensor and the lateral and
longitudinal accelerometers of the ESC sensor cluster, the four wheel speeds and the driver's torque demands.
Its model of the car (``vehicle``) is a VehicleParams record: by default the plant's own values, a
perfectly calibrated ECU.

Upper controller: the desired yaw rate and sideslip of paper eqs 9-10 (Rajamani),
bounded by what the road gives (yaw_rate_bound_factor mu g / Vx, 1.0 by default); a
sliding variable s = dz(r - r_des) - xi (beta - bound(beta)) gives the corrective yaw
moment M = -K s, the dead zone dz of the yaw-rate error narrower on the understeer side
than on the oversteer side. beta is not measured: a blended observer integrates
d(beta)/dt = ay / Vx - r and pulls it towards the single-track model's sideslip where
the tyres are linear (Piyabongkarn et al., IEEE TCST 17(1), 2009; van Zanten, SAE
2000-01-1633).

Lower controller: M goes first to a left/right torque difference of the in-wheel
motors on top of the driver's demand (within motor and friction limits), and
what the motors cannot give goes to one friction brake: the outer front wheel
against oversteer, the inner rear wheel against understeer. Against understeer the
ECU also takes the driver's drive torque away while it acts, so that the car slows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final, NamedTuple

from ..physics import motor
from ..physics.body import WHEEL_SIDE, axle_loads, wheel_loads
from ..physics.parameters import EscParams, VehicleParams
from ..physics.tyre import cornering_stiffness
from . import estimation, slip_control

INPUT_NAMES = (
    "delta", "yaw_rate", "ay", "ax",
    "omega_fl", "omega_fr", "omega_rl", "omega_rr",
    "drive_torque_demand", "brake_torque_demand",
)

OUTPUT_NAMES = (
    "motor_torque_cmd_fl", "motor_torque_cmd_fr", "motor_torque_cmd_rl", "motor_torque_cmd_rr",
    "brake_torque_cmd_fl", "brake_torque_cmd_fr", "brake_torque_cmd_rl", "brake_torque_cmd_rr",
    "yaw_rate_ref", "beta_ref", "yaw_moment_cmd", "esc_active", "beta_est", "vx_est", "mu_est",
    "abs_active", "tcs_active",
)

# Below this estimated speed the sideslip integrator and the references rest.
_REFERENCE_MIN_SPEED: Final = 1.0  # m/s
# The sideslip observer trusts the linear model fully up to this share of the friction, and least from the next.
_MODEL_TRUSTED_USAGE: Final = 0.5
_MODEL_IGNORED_USAGE: Final = 0.8
# Remaining yaw moments smaller than this are not worth a brake application.
_BRAKE_MIN_MOMENT: Final = 1.0  # N m


def static_cornering_stiffnesses(vehicle: VehicleParams) -> tuple[float, float]:
    """Cornering stiffness of one front and one rear tyre at their static loads (N/rad): the ECU's linear model."""
    front, rear = axle_loads(vehicle.body, 0.0, 0.0, 0.0)
    fz0 = vehicle.nominal_load
    return (cornering_stiffness(0.5 * front, fz0, vehicle.tyre), cornering_stiffness(0.5 * rear, fz0, vehicle.tyre))


def understeer_gradient(vehicle: VehicleParams) -> float:
    """K_v = m (l_r C_a,r - l_f C_a,f) / (2 C_a,f C_a,r L) (s^2/m, rad per m/s^2), per-tyre stiffnesses at the
    static axle loads (the load-sensitive tyre makes the more loaded front tyres stiffer)."""
    b = vehicle.body
    c_front, c_rear = static_cornering_stiffnesses(vehicle)
    return b.mass * (b.lr * c_rear - b.lf * c_front) / (2.0 * c_front * c_rear * b.wheelbase)


def steady_yaw_rate(delta: float, vx: float, vehicle: VehicleParams) -> float:
    """The linear single-track car's steady yaw rate Vx delta / (L + K_v Vx^2) (rad/s): the driver's wish."""
    return vx * delta / (vehicle.body.wheelbase + understeer_gradient(vehicle) * vx * vx)


def desired_yaw_rate(delta: float, vx: float, vehicle: VehicleParams, esc: EscParams, mu: float = -1.0) -> float:
    """Paper eq. 9: r_des = Vx delta / (L + K_v Vx^2), bounded by factor mu g / Vx (rad/s): what the driver asks
    for, as far as the road can give it. mu: the ECU's friction estimate (by default its initial value)."""
    if vx < _REFERENCE_MIN_SPEED:
        return 0.0
    r = steady_yaw_rate(delta, vx, vehicle)
    bound = esc.yaw_rate_bound_factor * _mu(mu, esc) * vehicle.body.gravity / vx
    return max(-bound, min(bound, r))


def _mu(mu: float, esc: EscParams) -> float:
    """The friction estimate given, or the initial one where none is (mu < 0)."""
    return mu if mu >= 0.0 else esc.mu_estimate


def sideslip_bound(vehicle: VehicleParams, esc: EscParams, mu: float = -1.0) -> float:
    """|beta| <= atan(factor mu g) (rad)."""
    return math.atan(esc.sideslip_bound_factor * _mu(mu, esc) * vehicle.body.gravity)


def desired_sideslip(delta: float, vx: float, vehicle: VehicleParams, esc: EscParams, mu: float = -1.0) -> float:
    """Paper eq. 10: beta_des = (l_r - l_f m Vx^2 / (2 C_a,r L)) delta / (L + K_v Vx^2), bounded (rad)."""
    if vx < _REFERENCE_MIN_SPEED:
        return 0.0
    b = vehicle.body
    length = b.wheelbase
    c_rear = static_cornering_stiffnesses(vehicle)[1]
    beta = ((b.lr - b.lf * b.mass * vx * vx / (2.0 * c_rear * length)) * delta
            / (length + understeer_gradient(vehicle) * vx * vx))
    bound = sideslip_bound(vehicle, esc, mu)
    return max(-bound, min(bound, beta))


def speed_estimate(omegas: Sequence[float], delta: float, yaw_rate: float, beta_est: float,
                   vehicle: VehicleParams) -> float:
    """Vx estimate (m/s) of freely rolling wheels: each wheel turned into the Vx it implies (its position, the
    steering angle, the measured yaw rate and the sideslip estimate), then the mean of the middle two. Where the
    estimate starts; while the car brakes or drives hard, estimation.reference_speed carries it."""
    return estimation.middle_speed(estimation.implied_speeds(omegas, delta, yaw_rate, beta_est, vehicle))


def model_sideslip(yaw_rate: float, ay: float, vx_est: float, vehicle: VehicleParams) -> float:
    """Sideslip (rad) of the linear single-track model from the measured yaw rate and lateral acceleration:
    the rear axle carries m ay l_f / L with slip angle (v_y - l_r r) / V_x, so
    beta = l_r r / V_x - m ay l_f / (2 C_a,r L). Right while the rear tyres are linear."""
    b = vehicle.body
    c_rear = static_cornering_stiffnesses(vehicle)[1]
    return b.lr * yaw_rate / vx_est - b.mass * ay * b.lf / (2.0 * c_rear * b.wheelbase)


def sideslip_rate(beta_est: float, ay: float, ax: float, yaw_rate: float, vx_est: float, vehicle: VehicleParams,
                  esc: EscParams, mu: float = -1.0, slips: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                  held: bool = False) -> float:
    """d(beta_est)/dt (rad/s) of the blended observer: the kinematic integral, exact for a planar body,
    (ay cos beta - ax sin beta) / V - r with V = Vx / cos beta (the ax term matters while the car slows in a
    drift), pulled towards the
    single-track model's sideslip with the time constant sideslip_model_time, the pull weighted by how linear
    the tyres are (1 up to a utilisation hypot(ax, ay) = 0.5 mu g, falling to sideslip_model_weight_min at
    0.8 mu g, and at that minimum while a wheel slips past friction_slip_threshold: a spinning or locked wheel
    has no lateral grip to spare, or while the slip layer holds wheels at their slip target, `held`: they are at
    the road's limit), so that steady drift at the limit is integrated, not forgotten. Rests towards zero at low
    speed."""
    if vx_est < _REFERENCE_MIN_SPEED:
        return -beta_est / esc.sideslip_model_time
    # Dugoff's tyre is linear up to half its friction; beyond 0.8 mu g the model is all but ignored.
    usage = math.hypot(ax, ay) / (_mu(mu, esc) * vehicle.body.gravity)
    ramp = max(0.0, min(1.0, (_MODEL_IGNORED_USAGE - usage) / (_MODEL_IGNORED_USAGE - _MODEL_TRUSTED_USAGE)))
    for slip in slips:
        if abs(slip) > esc.friction_slip_threshold:
            ramp = 0.0
    if held:
        ramp = 0.0
    weight = esc.sideslip_model_weight_min + (1.0 - esc.sideslip_model_weight_min) * ramp
    pull = weight * (model_sideslip(yaw_rate, ay, vx_est, vehicle) - beta_est) / esc.sideslip_model_time
    cos_b, sin_b = math.cos(beta_est), math.sin(beta_est)
    return (ay * cos_b - ax * sin_b) * cos_b / vx_est - yaw_rate + pull


def _dead_zone(value: float, band: float) -> float:
    """value less the band, zero inside it."""
    if abs(value) <= band:
        return 0.0
    return value - math.copysign(band, value)


def corrective_yaw_moment(yaw_rate: float, yaw_rate_ref: float, beta_est: float, vx_est: float,
                          vehicle: VehicleParams, esc: EscParams, mu: float = -1.0) -> float:
    """Yaw moment (N m) from the sliding variable s = dz(r - r_ref) - xi (beta - bound(beta)), zero below
    min_speed. The yaw-rate error has its dead band (dead_band where the car yaws more than the reference,
    understeer_dead_band where it yaws less in the reference's direction); the sideslip term acts as soon as the
    estimate passes its bound. The understeer correction fades out as the sideslip nears its bound."""
    if vx_est < esc.min_speed:
        return 0.0
    bound = sideslip_bound(vehicle, esc, mu)
    acting = (1.0 - esc.sideslip_margin) * bound
    beta_excess = beta_est - max(-acting, min(acting, beta_est))
    error = yaw_rate - yaw_rate_ref
    # Understeer: the car yaws the reference's way, but less.
    understeer = error * yaw_rate_ref < 0.0 and yaw_rate * yaw_rate_ref >= 0.0
    # beta < 0 is the rear sliding out of a left turn: it asks for the same clockwise moment as too much yaw.
    yaw_term = _dead_zone(error, esc.understeer_dead_band if understeer else esc.dead_band)
    if understeer:
        # Turning the car in must not make it drift: the understeer correction fades out as the sideslip
        # approaches its bound (the inner rear brake costs the rear axle grip).
        yaw_term *= max(0.0, 1.0 - abs(beta_est) / bound)
    s = yaw_term - esc.sideslip_weight * beta_excess
    moment = -esc.yaw_moment_gain * s
    return max(-esc.yaw_moment_max, min(esc.yaw_moment_max, moment))


def is_understeer(moment: float, yaw_rate: float) -> bool:
    """The corrective moment adds to the car's own yaw: it turns too little (against oversteer the moment
    opposes the yaw)."""
    return moment * yaw_rate > 0.0


def understeer_error(yaw_rate: float, yaw_rate_ref: float) -> float:
    """How much less the car yaws than the reference, in the reference's direction (rad/s, >= 0)."""
    if yaw_rate * yaw_rate_ref < 0.0:
        return 0.0
    return max(0.0, abs(yaw_rate_ref) - abs(yaw_rate))


def _near_the_limit(ay: float, vehicle: VehicleParams, esc: EscParams, mu: float) -> bool:
    """|ay| at least understeer_min_lateral_acceleration mu g: only there is yawing too little understeer."""
    return abs(ay) >= esc.understeer_min_lateral_acceleration * _mu(mu, esc) * vehicle.body.gravity


def drive_torque_factor(yaw_rate_wish: float, yaw_rate_ref: float, ay: float, vehicle: VehicleParams,
                        esc: EscParams, mu: float = -1.0) -> float:
    """Share of the driver's drive torque the ECU lets through. Where the driver asks for more yaw than the road
    can give (the unbounded wish beyond the friction-bounded reference) and the tyres are near their limit
    (|ay| >= understeer_min_lateral_acceleration mu g), the car cannot follow: the ECU takes the drive torque
    away, all of it once the wish exceeds the bound by understeer_torque_band (linear in between), so that the
    car slows and can turn in. Steady signals: no on/off chatter, no burst of torque while the turn lasts."""
    if not esc.enabled or esc.understeer_torque_band <= 0.0:
        return 1.0
    if not _near_the_limit(ay, vehicle, esc, mu):
        return 1.0
    excess = abs(yaw_rate_wish) - abs(yaw_rate_ref)
    return max(0.0, min(1.0, 1.0 - excess / esc.understeer_torque_band))


def brake_front_share(ax: float, brake_demand: float, vehicle: VehicleParams, mu: float) -> float:
    """Electronic brake-force distribution: the front axle's share of the driver's brake torque, its share of the
    estimated axle loads at the deceleration the car makes or the pedal asks for, whichever is larger (at most
    mu g). Each axle then uses the same share of its grip, and the rear wheels do not lock before the front ones
    (Bosch Automotive Handbook, EBD). Static share l_r / L; at deceleration a, (l_r + h a / g) / L."""
    b = vehicle.body
    asked = brake_demand / (vehicle.wheel.wheel_radius * b.mass)
    deceleration = min(max(-ax, asked), mu * b.gravity)
    front, rear = axle_loads(b, -max(0.0, deceleration), 0.0, 0.0)
    return front / (front + rear)


def _past_peak(slip: float, vehicle: VehicleParams) -> bool:
    """A braked wheel slipping beyond the friction peak of the ECU's tyre model: more braking locks it."""
    return slip < -vehicle.tyre.friction_fall_slip


def sideslip_drive_share(beta_ahead: float, vehicle: VehicleParams, esc: EscParams, mu: float) -> float:
    """How much of their drive slip target the driven wheels keep as the sideslip nears its bound: all of it up
    to where the sideslip term acts (sideslip_margin below the bound), none at the bound, linear between (the
    slip layer keeps at least slip_target_min_share). Drive slip costs the rear tyres lateral grip, and
    production ESCs cut the engine's torque on oversteer (van Zanten 2000). Off with the yaw control."""
    if not esc.enabled or esc.sideslip_margin <= 0.0:
        return 1.0
    bound = sideslip_bound(vehicle, esc, mu)
    acting = (1.0 - esc.sideslip_margin) * bound
    return max(0.0, min(1.0, (bound - abs(beta_ahead)) / (bound - acting)))


def _braking_room(index: int, motors: list[float], brakes: list[float], fz: Sequence[float], radius: float,
                  mu: float, slips: Sequence[float], vehicle: VehicleParams) -> float:
    """How much more braking torque (N m) the wheel can take before its total torque, motor less brake, asks
    for more than its grip mu Fz r; none for a wheel already past its friction peak."""
    if _past_peak(slips[index], vehicle):
        return 0.0
    return max(0.0, mu * fz[index] * radius + motors[index] - brakes[index])


def allocate(moment: float, yaw_rate: float, ay: float, omegas: Sequence[float], drive_demand: float,
             brake_demand: float, vehicle: VehicleParams, esc: EscParams, mu: float = -1.0, ax: float = 0.0,
             slips: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> tuple[list[float], list[float]]:
    """Motor and brake torque commands (N m, order fl, fr, rl, rr) that add `moment` to the driver's demand.

    The driver's drive demand is split front/rear by drive_front_share, the brake demand by the estimated axle
    loads (brake_front_share). Against oversteer: a left/right torque difference of the motors on both axles
    (within motor and friction limits), the rest by the outer front brake. Against understeer: the inner rear
    wheel is braked, by its motor (regenerating) and then by its friction brake, so that the car slows as it
    turns in (the front tyres have no grip to spare). No correction adds braking or regeneration to a wheel
    already past its friction peak (slips: the ECU's estimate of each wheel's slip ratio).
    """
    mu = _mu(mu, esc)
    b = vehicle.body
    radius = vehicle.wheel.wheel_radius
    front_drive = 0.5 * esc.drive_front_share * drive_demand
    rear_drive = 0.5 * (1.0 - esc.drive_front_share) * drive_demand
    front_share = brake_front_share(ax, brake_demand, vehicle, mu) if brake_demand > 0.0 else 0.5
    brakes = [0.5 * front_share * brake_demand] * 2 + [0.5 * (1.0 - front_share) * brake_demand] * 2
    motors = [front_drive, front_drive, rear_drive, rear_drive]
    if moment == 0.0:
        return motors, brakes
    half = 0.5 * b.track_width
    # The ECU's estimate of the wheel loads: static loads plus the measured lateral transfer.
    front, rear = axle_loads(b, 0.0, 0.0, 0.0)
    fz = wheel_loads(b, front, rear, ay)
    # Braking a right wheel, or driving a left one, turns the car clockwise (moment < 0).
    right = moment < 0.0
    if is_understeer(moment, yaw_rate):
        index = 3 if right else 2
        wanted = abs(moment) / half * radius      # braking torque at the inner rear wheel
        room = _braking_room(index, motors, brakes, fz, radius, mu, slips, vehicle)
        regen = max(0.0, min(wanted, motor.torque_limit(omegas[index], vehicle.motor) + motors[index], room))
        motors[index] -= regen
        brakes[index] += max(0.0, min(vehicle.brake.brake_torque_max - brakes[index], room - regen, wanted - regen))
        return motors, brakes
    # +-dF on the right/left wheels of both axles gives the yaw moment 2 t dF.
    delta_torque = moment / (2.0 * b.track_width) * radius
    achieved = 0.0
    for i in range(4):
        base = motors[i]
        limit = min(motor.torque_limit(omegas[i], vehicle.motor), mu * fz[i] * radius)
        command = max(-limit, min(limit, base - WHEEL_SIDE[i] * delta_torque))
        if command < base and _past_peak(slips[i], vehicle):
            command = base
        motors[i] = command
        achieved += -WHEEL_SIDE[i] * half * (command - base) / radius
    remaining = moment - achieved
    if abs(remaining) > _BRAKE_MIN_MOMENT:
        index = 1 if remaining < 0.0 else 0    # the outer front wheel
        wanted = abs(remaining) / half * radius
        room = _braking_room(index, motors, brakes, fz, radius, mu, slips, vehicle)
        brakes[index] += max(0.0, min(vehicle.brake.brake_torque_max - brakes[index], room, wanted))
    return motors, brakes


def control_reference(yaw_rate_ref: float, yaw_rate: float, ay: float, vehicle: VehicleParams,
                      esc: EscParams, mu: float = -1.0) -> float:
    """The yaw-rate reference the control law acts on: the desired one, except that below
    understeer_min_lateral_acceleration times mu g a car yawing less than it is not understeering (its tyres
    have grip to spare: it lags the steer, as in a step steer), so there the reference is the yaw rate itself."""
    if not _near_the_limit(ay, vehicle, esc, mu) and understeer_error(yaw_rate, yaw_rate_ref) > 0.0:
        return yaw_rate
    return yaw_rate_ref


def evaluate(beta_est: float, sensors: Sequence[float], vehicle: VehicleParams, esc: EscParams, vx_est: float = -1.0,
             mu_est: float = -1.0, slips: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
             held: bool = False) -> tuple[tuple[Any, ...], float]:
    """Controller outputs (OUTPUT_NAMES order) and d(beta_est)/dt for the current sensor readings and
    estimates: the speed (by default that of freely rolling wheels, speed_estimate), the friction (by default
    the initial estimate), each wheel's slip ratio and whether the slip layer holds wheels (held). The slip
    layer itself is applied by sample."""
    (delta, yaw_rate, ay, ax, w_fl, w_fr, w_rl, w_rr, drive_demand, brake_demand) = sensors
    omegas = (w_fl, w_fr, w_rl, w_rr)
    if vx_est < 0.0:
        vx_est = speed_estimate(omegas, delta, yaw_rate, beta_est, vehicle)
    mu = _mu(mu_est, esc)
    r_ref = desired_yaw_rate(delta, vx_est, vehicle, esc, mu)
    beta_ref = desired_sideslip(delta, vx_est, vehicle, esc, mu)
    beta_rate = sideslip_rate(beta_est, ay, ax, yaw_rate, vx_est, vehicle, esc, mu, slips, held)
    r_control = control_reference(r_ref, yaw_rate, ay, vehicle, esc, mu)
    # Phase-plane control of the sideslip: the estimate a preview time ahead, so a drift is met before the bound.
    beta_ahead = beta_est + esc.sideslip_preview_time * beta_rate
    moment = (corrective_yaw_moment(yaw_rate, r_control, beta_ahead, vx_est, vehicle, esc, mu)
              if esc.enabled else 0.0)
    if drive_demand > 0.0 and vx_est >= _REFERENCE_MIN_SPEED:
        drive_demand *= drive_torque_factor(steady_yaw_rate(delta, vx_est, vehicle), r_ref, ay, vehicle, esc, mu)
    motors, brakes = allocate(moment, yaw_rate, ay, omegas, drive_demand, brake_demand, vehicle, esc, mu, ax,
                              slips)
    outputs = (*motors, *brakes, r_ref, beta_ref, moment, 1.0 if moment != 0.0 else 0.0, beta_est, vx_est, mu,
               0.0, 0.0)
    return outputs, beta_rate


class EcuState(NamedTuple):
    """What the ECU keeps between samples: the estimates, the sideslip's last rate, the time and yaw rate of the
    last sample, its model of the torques the motors and brakes deliver (N m), and the commands it holds."""

    beta_est: float = 0.0
    beta_rate: float = 0.0
    last_time: float = math.nan   # no sample yet
    vx_est: float = math.nan      # m/s; none yet
    mu_est: float = math.nan      # none yet: the initial estimate
    yaw_rate: float = 0.0
    motor_fl: float = 0.0
    motor_fr: float = 0.0
    motor_rl: float = 0.0
    motor_rr: float = 0.0
    brake_fl: float = 0.0
    brake_fr: float = 0.0
    brake_rl: float = 0.0
    brake_rr: float = 0.0
    motor_cmd_fl: float = 0.0
    motor_cmd_fr: float = 0.0
    motor_cmd_rl: float = 0.0
    motor_cmd_rr: float = 0.0
    brake_cmd_fl: float = 0.0
    brake_cmd_fr: float = 0.0
    brake_cmd_rl: float = 0.0
    brake_cmd_rr: float = 0.0
    # The slip layer's integrals (N m): positive where ABS holds a wheel's braking back, negative where
    # traction control holds its drive back.
    relief_fl: float = 0.0
    relief_fr: float = 0.0
    relief_rl: float = 0.0
    relief_rr: float = 0.0


def _reliefs(state: EcuState) -> tuple[float, float, float, float]:
    return (state.relief_fl, state.relief_fr, state.relief_rl, state.relief_rr)


def _under_slip_control(net: float, relief: float) -> float:
    """A wheel the slip layer holds is known to slip: braked (ABS) or driven (traction control), whatever its
    torque at the moment, and bounds the speed from its side only."""
    if relief > 0.0:
        return -math.inf
    if relief < 0.0:
        return math.inf
    return net


def _slip_layer(outputs: tuple[Any, ...], reliefs: tuple[float, float, float, float],
                slips: tuple[float, float, float, float], brakes_model: tuple[float, float, float, float],
                omegas: Sequence[float], ax: float, ay: float, vx: float, mu: float, beta_ahead: float, dt: float,
                vehicle: VehicleParams, esc: EscParams) -> tuple[tuple[Any, ...], tuple[float, float, float, float]]:
    """The outputs with ABS and traction control applied (slip_control), and the new reliefs."""
    b = vehicle.body
    front, rear = axle_loads(b, ax, 0.0, 0.0)
    fz = wheel_loads(b, front, rear, ay)
    drive_share = sideslip_drive_share(beta_ahead, vehicle, esc, mu)
    motors, brakes, new = slip_control.control(list(outputs[0:4]), list(outputs[4:8]), reliefs, slips,
                                               brakes_model, fz, omegas, vx, mu, outputs[10], drive_share, dt,
                                               vehicle, esc)
    n_abs, n_tcs = slip_control.count(new, 1.0), slip_control.count(new, -1.0)
    return (*motors, *brakes, *outputs[8:-2], float(n_abs), float(n_tcs)), new


def sample(state: EcuState, time: float, sensors: Sequence[float], vehicle: VehicleParams,
           esc: EscParams) -> tuple[EcuState, tuple[Any, ...]]:
    """One ECU sample at `time`: advance the estimators over the time since the previous sample (the sideslip
    by forward Euler, the actuator model exactly, the speed and the friction by their own rules), then
    evaluate. Returns the new state and the outputs to hold until the next sample."""
    (delta, yaw_rate, ay, ax, w_fl, w_fr, w_rl, w_rr, _, _) = sensors
    beta = state.beta_est
    first = math.isnan(state.last_time)
    dt = 0.0 if first else time - state.last_time
    if not first:
        beta += dt * state.beta_rate
    m_tc, b_tc = vehicle.motor.motor_time_constant, vehicle.brake.brake_time_constant
    b_max = vehicle.brake.brake_torque_max
    motors = (estimation.lag(state.motor_fl, state.motor_cmd_fl, dt, m_tc),
              estimation.lag(state.motor_fr, state.motor_cmd_fr, dt, m_tc),
              estimation.lag(state.motor_rl, state.motor_cmd_rl, dt, m_tc),
              estimation.lag(state.motor_rr, state.motor_cmd_rr, dt, m_tc))
    brakes = (estimation.lag(state.brake_fl, max(0.0, min(b_max, state.brake_cmd_fl)), dt, b_tc),
              estimation.lag(state.brake_fr, max(0.0, min(b_max, state.brake_cmd_fr)), dt, b_tc),
              estimation.lag(state.brake_rl, max(0.0, min(b_max, state.brake_cmd_rl)), dt, b_tc),
              estimation.lag(state.brake_rr, max(0.0, min(b_max, state.brake_cmd_rr)), dt, b_tc))
    speeds = estimation.implied_speeds((w_fl, w_fr, w_rl, w_rr), delta, yaw_rate, beta, vehicle)
    if math.isnan(state.vx_est):
        vx = estimation.middle_speed(speeds)
    else:
        free = estimation.free_torque(esc.mu_estimate if math.isnan(state.mu_est) else state.mu_est, vehicle, esc)
        net = (_under_slip_control(motors[0] - brakes[0], state.relief_fl),
               _under_slip_control(motors[1] - brakes[1], state.relief_fr),
               _under_slip_control(motors[2] - brakes[2], state.relief_rl),
               _under_slip_control(motors[3] - brakes[3], state.relief_rr))
        vx = estimation.reference_speed(state.vx_est, dt, ax, yaw_rate, beta, speeds, net, esc, free)
    slips = estimation.slip_ratios(speeds, vx)
    if math.isnan(state.mu_est):
        mu = esc.mu_estimate
    else:
        yaw_acceleration = (yaw_rate - state.yaw_rate) / dt if dt > 0.0 else 0.0
        mu = estimation.friction_estimate(state.mu_est, dt, ax, ay, yaw_rate, yaw_acceleration, delta, vx, beta,
                                          slips, vehicle, esc, slip_control.held(_reliefs(state)))
    outputs, rate = evaluate(beta, sensors, vehicle, esc, vx, mu, slips, slip_control.held(_reliefs(state)) > 0)
    beta_ahead = beta + esc.sideslip_preview_time * rate
    outputs, r = _slip_layer(outputs, _reliefs(state), slips, brakes, (w_fl, w_fr, w_rl, w_rr), ax, ay, vx, mu,
                             beta_ahead, dt, vehicle, esc)
    new = EcuState(beta, rate, time, vx, mu, yaw_rate, motors[0], motors[1], motors[2], motors[3],
                   brakes[0], brakes[1], brakes[2], brakes[3],
                   outputs[0], outputs[1], outputs[2], outputs[3], outputs[4], outputs[5], outputs[6], outputs[7],
                   r[0], r[1], r[2], r[3])
    return new, outputs


def evaluate_held(state: EcuState, beta_est: float, sensors: Sequence[float], vehicle: VehicleParams,
                  esc: EscParams) -> tuple[tuple[Any, ...], float]:
    """evaluate with the speed and friction estimates of the last sample held: an ECU evaluated continuously
    (sample_time = 0), its sideslip integrated with the plant, its estimators advanced at the communication
    points (sample)."""
    (delta, yaw_rate, ay, ax, w_fl, w_fr, w_rl, w_rr, _, _) = sensors
    speeds = estimation.implied_speeds((w_fl, w_fr, w_rl, w_rr), delta, yaw_rate, beta_est, vehicle)
    slips = estimation.slip_ratios(speeds, state.vx_est)
    outputs, rate = evaluate(beta_est, sensors, vehicle, esc, state.vx_est, state.mu_est, slips,
                             slip_control.held(_reliefs(state)) > 0)
    brakes = (state.brake_fl, state.brake_fr, state.brake_rl, state.brake_rr)
    beta_ahead = beta_est + esc.sideslip_preview_time * rate
    outputs = _slip_layer(outputs, _reliefs(state), slips, brakes, (w_fl, w_fr, w_rl, w_rr), ax, ay, state.vx_est,
                          state.mu_est, beta_ahead, 0.0, vehicle, esc)[0]
    return outputs, rate
