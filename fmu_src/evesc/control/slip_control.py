"""The wheel-slip layer under the yaw control: ABS on braked wheels, traction control on driven ones.

Each wheel's torque command, the driver's demand with the yaw control's corrections (esc.allocate), passes
through here. Where the wheel slips beyond its target, a PI controller on its slip ratio takes torque away
(wheel-slip PI control with anti-windup, after Savaresi and Tanelli, Active Braking Control Systems Design for
Vehicles, Springer 2010, ch. 4), so that no correction, of the driver or of the yaw control, drives a wheel past
its friction peak. The in-wheel motor acts first, fast and both ways (Hori, "Future vehicle driven by
electricity and control", IEEE TIE 51(5), 2004): while ABS acts on a wheel, the friction brake carries a base
torque below the wheel's estimated grip and the motor makes up the difference between the torque the slip
controller asks for and the ECU's model of the lagged friction brake, within about 10 ms; traction control cuts
the motor's drive alone.

The gain is set as the loop's bandwidth on the wheel's spin: a torque dT changes the slip at r dT / (J v), so
K_p = bandwidth J v / r per unit slip, and the integral has the time constant slip_integral_time.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..physics import motor
from ..physics.body import WHEEL_SIDE
from ..physics.parameters import EscParams, VehicleParams


def _step(relief: float, excess: float, dump: float, demand: float, grip: float, reverse: float, dt: float,
          gain: float, esc: EscParams) -> tuple[float, float]:
    """One PI step of a wheel's torque relief (N m): (new integral within [0, demand], relief to apply within
    [0, demand + reverse]: beyond the demand, by the proportional part, the motor turns a wheel far past its
    target back: drives a locking wheel, brakes a spinning one). An excess beyond `dump` takes the demand down to
    half the wheel's estimated grip torque `grip` at once (a production ABS's pressure dump): a wheel on ice
    locks or spins up within milliseconds."""
    integral = relief + dt * gain * excess / esc.slip_integral_time
    if excess > dump:
        integral = max(integral, demand - 0.5 * grip)
    integral = max(0.0, min(demand, integral))
    return integral, max(0.0, min(demand + reverse, integral + gain * excess))


def target_share(side: float, moment: float, braking: bool, esc: EscParams) -> float:
    """The share of its slip target a wheel is held at while the yaw control asks for `moment` (N m): less, down
    to slip_target_min_share at |moment| >= slip_target_moment, for a wheel whose braking (or drive) turns the
    car against it. A braked left wheel (side +1) turns the car counter-clockwise, a driven one clockwise. At
    the slip limit a wheel gives no more force, so the yaw control acts by taking force away, through the
    target (van Zanten 2000: the ESC sets the slip targets of the wheel-slip layer)."""
    against = side * moment < 0.0 if braking else side * moment > 0.0
    if not against or esc.slip_target_moment <= 0.0:
        return 1.0
    return 1.0 - (1.0 - esc.slip_target_min_share) * min(1.0, abs(moment) / esc.slip_target_moment)


def control(motors: list[float], brakes: list[float], reliefs: tuple[float, float, float, float],
            slips: tuple[float, float, float, float], brake_model: tuple[float, float, float, float],
            fz: tuple[float, float, float, float], omegas: Sequence[float], vx_est: float, mu: float, moment: float,
            drive_share: float, dt: float,
            vehicle: VehicleParams,
            esc: EscParams) -> tuple[list[float], list[float], tuple[float, float, float, float]]:
    """The commands with the slip layer applied, and the new reliefs (N m, one per wheel: positive where ABS
    holds the wheel's braking back, negative where traction control holds its drive back, 0 where neither).

    motors, brakes: each wheel's demanded motor and friction-brake torque (N m); slips: the ECU's slip ratios;
    brake_model: its model of each friction brake's delivered torque; fz: its estimate of the wheel loads;
    moment: the yaw control's corrective moment, which lowers the targets of the wheels that work against it;
    drive_share: the share of their drive slip target the driven wheels keep (esc.sideslip_drive_share).
    """
    radius = vehicle.wheel.wheel_radius
    new_reliefs = [0.0, 0.0, 0.0, 0.0]
    if vx_est < esc.slip_control_min_speed:
        return motors, brakes, (0.0, 0.0, 0.0, 0.0)
    gain = esc.slip_control_bandwidth * vehicle.wheel.wheel_inertia * vx_est / radius
    # The braking torque each braked wheel may have (its demand where ABS does not act), first per wheel.
    wanted = [-1.0, -1.0, -1.0, -1.0]
    holding = [False, False, False, False]
    limits = [motor.torque_limit(omegas[i], vehicle.motor) for i in range(4)]
    for i in range(4):
        net = motors[i] - brakes[i]
        slip = slips[i]
        limit = limits[i]
        if net < 0.0 and esc.abs_enabled:
            target = esc.abs_slip_target * target_share(WHEEL_SIDE[i], moment, True, esc)
            grip = mu * fz[i] * radius
            integral, relief = _step(max(0.0, reliefs[i]), -slip - target, esc.abs_slip_target, -net, grip, limit,
                                     dt, gain, esc)
            new_reliefs[i] = integral
            wanted[i] = -net - relief
            holding[i] = relief > 0.0
        elif net >= 0.0 and esc.tcs_enabled:
            # (At zero demand too: a wheel the driver or the yaw control has just stopped driving may still spin.)
            share = min(target_share(WHEEL_SIDE[i], moment, False, esc),
                        max(esc.slip_target_min_share, drive_share))
            target = esc.tcs_slip_target * share
            grip = mu * fz[i] * radius
            integral, relief = _step(max(0.0, -reliefs[i]), slip - target, esc.tcs_slip_target, net, grip, limit,
                                     dt, gain, esc)
            new_reliefs[i] = -integral
            if relief > 0.0:
                motors[i] = brakes[i] + net - relief
    # Select-low on the rear axle (Bosch): while ABS holds either rear wheel, both brake as the weaker one may,
    # so that a split-mu stop gives no rear yaw moment and the rear keeps its lateral grip.
    if (holding[2] or holding[3]) and wanted[2] >= 0.0 and wanted[3] >= 0.0:
        low = min(wanted[2], wanted[3])
        wanted[2] = wanted[3] = low
        holding[2] = holding[3] = True
    for i in range(4):
        if holding[i]:
            limit = limits[i]
            base = max(0.0, min(brakes[i], esc.abs_brake_base_share * mu * fz[i] * radius, wanted[i]))
            # The motor makes up what the lagging friction brake gives too much or too little.
            motors[i] = max(-limit, min(limit, brake_model[i] - wanted[i]))
            brakes[i] = base
    return motors, brakes, (new_reliefs[0], new_reliefs[1], new_reliefs[2], new_reliefs[3])


def held(reliefs: tuple[float, float, float, float]) -> int:
    """How many wheels the slip layer holds back, ABS or traction control."""
    return count(reliefs, 1.0) + count(reliefs, -1.0)


def count(reliefs: tuple[float, float, float, float], sign: float) -> int:
    """How many wheels ABS (sign 1) or traction control (sign -1) holds back."""
    found = 0
    for relief in reliefs:
        if relief * sign > 0.0:
            found += 1
    return found
