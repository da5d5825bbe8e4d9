"""Dugoff combined-slip tyre (paper eqs 7-8) with load-sensitive stiffness and friction, and a friction
coefficient that falls with the combined slip from its peak to its sliding value.

Forces in the wheel frame (x along the wheel heading, y to its left). The slip
ratio is sigma = (r w - v) / max(|v|, |r w|, v_min): Rajamani's braking and
traction definitions in one robust form, bounded in [-1, 1] for forward travel.
The cancelled form of Dugoff's law has no 0/0 at wheel lock (sigma = -1) and at
zero slip; |F| <= mu Fz holds by construction.

Load sensitivity (Pacejka, Tire and Vehicle Dynamics, 3rd ed. 2012, eqs 4.E13, 4.E15, 4.E25), with
dfz = (Fz - Fz0) / Fz0 and Fz0 = m g / 4 the static corner load of the car:
  cornering stiffness  C_a(Fz) = C_a sin(2 atan(Fz / (p_Ky2 Fz0))) / sin(2 atan(1 / p_Ky2))
  slip stiffness       C_s(Fz) = C_s (Fz / Fz0) exp(p_Kx3 dfz)
  friction             mu(Fz)  = mu (1 + p_D2 dfz)
so that at Fz0 the stiffnesses and friction are exactly the parameters' (the paper's C_alpha, Table 1's mu).
"""

from __future__ import annotations

import math
from typing import Final

from .parameters import TyreParams

# Around standstill the plant's tyre blends its forward and reversing images over this mean speed (m/s).
DIRECTION_BLEND_SPEED: Final = 0.05
# Near rest a deflection beyond the sliding one relaxes to it with this time constant (s).
SLIDE_RELAXATION_TIME: Final = 0.01
# mypyc compiles math.hypot and math.atan2 (unlike sqrt, sin, cos) as a look-up in the math module and a
# Python call: bound once here, the look-up goes (on every tyre of every right-hand side); the functions are
# the same.
_hypot: Final = math.hypot
_atan2: Final = math.atan2


def slip_ratio(v_long: float, contact_speed: float, v_min: float) -> float:
    """sigma = (r w - v) / max(|v|, |r w|, v_min); positive in traction."""
    return (contact_speed - v_long) / max(max(abs(v_long), abs(contact_speed)), v_min)


def slip_angle_tan(v_long: float, v_lat: float, v_min: float) -> float:
    """tan(alpha) with alpha the angle of the contact velocity to the wheel plane (positive = sliding left)."""
    return v_lat / max(abs(v_long), v_min)


def slip_angle(v_long: float, v_lat: float, v_min: float) -> float:
    """alpha (rad), the angle of slip_angle_tan, as the plant reports it."""
    return _atan2(v_lat, max(abs(v_long), v_min))


def friction(mu_peak: float, mu_sliding: float, combined_slip: float, fall_slip: float) -> float:
    """Friction coefficient at the combined slip s = sqrt(sigma^2 + tan^2 alpha): the peak up to s = fall_slip,
    then a smooth (cubic, C1) fall to the sliding value, reached at s = 1 (a locked or fully spinning wheel)
    and kept beyond. Dugoff's own reduction mu_peak (1 - A_s V_s), written in slip instead of slip speed so that
    the peak and sliding values of Table 1 hold at every speed."""
    if combined_slip <= fall_slip:
        return mu_peak
    if combined_slip >= 1.0:
        return mu_sliding
    u = (combined_slip - fall_slip) / (1.0 - fall_slip)
    return mu_peak - (mu_peak - mu_sliding) * u * u * (3.0 - 2.0 * u)


def cornering_stiffness(fz: float, fz0: float, tyre: TyreParams) -> float:
    """C_alpha at the load fz (N/rad): degressive, the parameter's value at fz0, largest at p_Ky2 fz0."""
    # sin(2 atan(x)) = 2 x / (1 + x^2), here over its value at fz0 (x0 = 1 / p_Ky2): no trigonometry.
    peak = tyre.cornering_stiffness_peak_load
    x = fz / (peak * fz0)
    x0 = 1.0 / peak
    return tyre.c_alpha * (x * (1.0 + x0 * x0)) / (x0 * (1.0 + x * x))


def slip_stiffness(fz: float, fz0: float, tyre: TyreParams) -> float:
    """C_sigma at the load fz (N): about proportional to the load, degressive, the parameter's value at fz0."""
    return tyre.c_sigma * (fz / fz0) * math.exp(tyre.slip_stiffness_load_exponent * (fz - fz0) / fz0)


def friction_load_factor(fz: float, fz0: float, tyre: TyreParams) -> float:
    """mu(Fz) / mu(Fz0) = 1 + p_D2 dfz: a tyre grips less per newton the more it carries (never below 0)."""
    return max(0.0, 1.0 + tyre.friction_load_sensitivity * (fz - fz0) / fz0)


def dugoff_forces(sigma: float, tan_alpha: float, fz: float, mu: float,
                  c_sigma: float, c_alpha: float) -> tuple[float, float]:
    """Longitudinal and lateral force (N) for forward travel, sigma in [-1, 1].

    Fx = C_s sigma / (1 + sigma) f(lambda), Fy = -C_a tan(alpha) / (1 + sigma) f(lambda),
    lambda = mu Fz (1 + sigma) / (2 S), S = sqrt((C_s sigma)^2 + (C_a tan alpha)^2),
    f = lambda (2 - lambda) below 1, else 1. Fy opposes the lateral sliding.
    """
    if fz <= 0.0:
        return 0.0, 0.0
    kx = c_sigma * sigma
    ky = c_alpha * tan_alpha
    s = _hypot(kx, ky)   # no underflow to 0 where a nearly unloaded tyre's stiffnesses are tiny
    if s == 0.0:
        return 0.0, 0.0
    one_plus = 1.0 + sigma
    limit = mu * fz
    # lambda >= 1 (elastic, below saturation) is the branch that also covers S -> 0.
    if limit * one_plus >= 2.0 * s:
        return kx / one_plus, -ky / one_plus
    lam = limit * one_plus / (2.0 * s)
    scale = limit * (2.0 - lam) / (2.0 * s)
    return kx * scale, -ky * scale


def _forward_forces(sigma: float, tan_alpha: float, fz: float, fz0: float, mu_peak: float, mu_sliding: float,
                    tyre: TyreParams) -> tuple[float, float, float]:
    """Dugoff forces for forward travel at the slip ratio sigma in [-1, 1], and the friction coefficient (N, N, 1)."""
    load = friction_load_factor(fz, fz0, tyre)
    mu = friction(mu_peak * load, mu_sliding * load, math.sqrt(sigma * sigma + tan_alpha * tan_alpha),
                  tyre.friction_fall_slip)
    fx, fy = dugoff_forces(sigma, tan_alpha, fz, mu, slip_stiffness(fz, fz0, tyre), cornering_stiffness(fz, fz0, tyre))
    return fx, fy, mu


def _is_forward(v_long: float, contact_speed: float) -> bool:
    """The direction of travel is that of the mean of v_long and r w (at a tie, a wheel spinning against its
    travel, that of the ground), so that reversing is the mirror image of driving forward."""
    mean = v_long + contact_speed
    return mean > 0.0 or (mean == 0.0 and v_long >= 0.0)


def tyre_forces(v_long: float, v_lat: float, contact_speed: float, fz: float, fz0: float,
                mu_peak: float, mu_sliding: float, tyre: TyreParams) -> tuple[float, float]:
    """Steady-state tyre forces (N) in the wheel frame from the contact-patch kinematics: the forces the plant's
    transient tyre (transient_tyre_forces) settles to at speed, and the tyre's characteristic curves.

    v_long, v_lat: velocity of the wheel centre along and across the wheel plane (m/s);
    contact_speed: r_eff * omega (m/s); fz: the wheel load, fz0 the nominal load (N); mu_peak, mu_sliding: the
    road's friction at the nominal load. Reversing is the mirror image of driving forward.
    """
    if fz <= 0.0:
        return 0.0, 0.0
    forward = _is_forward(v_long, contact_speed)
    if not forward:
        v_long, contact_speed = -v_long, -contact_speed
    v_min = tyre.slip_min_speed
    # Wheel and ground moving in opposite directions slide fully: Dugoff's law is defined for
    # |sigma| <= 1 (lock and pure spin), so a larger slip is taken as its limit, in either sense.
    sigma = max(-1.0, min(1.0, slip_ratio(v_long, contact_speed, v_min)))
    fx, fy, _ = _forward_forces(sigma, slip_angle_tan(v_long, v_lat, v_min), fz, fz0, mu_peak, mu_sliding, tyre)
    return (fx, fy) if forward else (-fx, fy)


def _transient_forward(v_long: float, v_lat: float, contact_speed: float, deflection: float, fz: float,
                       fz0: float, mu_peak: float, mu_sliding: float, tyre: TyreParams) -> tuple[float, float, float]:
    """transient_tyre_forces for forward travel."""
    length = tyre.relaxation_length
    slip_speed = contact_speed - v_long
    speed = max(abs(v_long), abs(contact_speed))
    rate = slip_speed - speed / length * deflection
    sigma = max(-1.0, min(1.0, deflection / length))
    fx, fy, mu = _forward_forces(sigma, slip_angle_tan(v_long, v_lat, tyre.slip_min_speed), fz, fz0,
                                 mu_peak, mu_sliding, tyre)
    fade = 1.0 - speed / tyre.low_speed_damping_speed
    if fade > 0.0:
        # Near rest the deflection is a real one: it cannot exceed the one at which the patch slides (a locked
        # wheel's full slip, carried into standstill, would otherwise spring the car back at sliding force).
        sliding = mu * fz * length / slip_stiffness(fz, fz0, tyre)
        excess = deflection - max(-sliding, min(sliding, deflection))
        rate -= fade * excess / SLIDE_RELAXATION_TIME
        fx += fade * tyre.low_speed_damping * slip_speed
        # The damper cannot push the tyre beyond its friction circle.
        limit = mu * fz
        total = _hypot(fx, fy)
        if total > limit:
            fx, fy = fx * limit / total, fy * limit / total
    return fx, fy, rate


def transient_tyre_forces(v_long: float, v_lat: float, contact_speed: float, deflection: float, fz: float,
                          fz0: float, mu_peak: float, mu_sliding: float,
                          tyre: TyreParams) -> tuple[float, float, float]:
    """Tyre forces (N) in the wheel frame and d(deflection)/dt (m/s) of the tyre's longitudinal deflection.

    The longitudinal slip is carried by the deflection u of the contact patch (Pacejka 2012, ch. 7, the
    relaxation-length model): du/dt = V_sx - (D / L) u with the slip speed V_sx = r w - v, D = max(|v|, |r w|)
    and L the relaxation length; the slip the force law sees is u / L. At speed u settles to L sigma, the
    steady slip ratio, within L / D (7 ms at 30 m/s). At rest D = 0: u integrates the slip and the tyre is a
    spring of stiffness C_sigma / L, so a braked car on a grade holds without creeping; below
    low_speed_damping_speed a damper c V_sx fades in to damp that spring.

    Reversing mirrors driving forward. Dugoff's law is not odd in the slip (traction and braking differ), so
    around standstill, where the direction of travel (that of the mean of v and r w) flips, the two mirror
    images are blended over +-DIRECTION_BLEND_SPEED: a car rocking on its tyres at rest sees no jump.
    """
    if fz <= 0.0:
        # A lifted tyre carries no force, and its deflection relaxes as on the road (no slip to feed it).
        return 0.0, 0.0, -max(abs(v_long), abs(contact_speed)) / tyre.relaxation_length * deflection
    mean = v_long + contact_speed
    weight = 0.5 + 0.5 * mean / DIRECTION_BLEND_SPEED       # of the forward image
    if weight >= 1.0:
        return _transient_forward(v_long, v_lat, contact_speed, deflection, fz, fz0, mu_peak, mu_sliding, tyre)
    fx_b, fy_b, rate_b = _transient_forward(-v_long, v_lat, -contact_speed, -deflection, fz, fz0, mu_peak,
                                            mu_sliding, tyre)
    if weight <= 0.0:
        return -fx_b, fy_b, -rate_b
    fx_f, fy_f, rate_f = _transient_forward(v_long, v_lat, contact_speed, deflection, fz, fz0, mu_peak,
                                            mu_sliding, tyre)
    back = 1.0 - weight
    return weight * fx_f - back * fx_b, weight * fy_f + back * fy_b, weight * rate_f - back * rate_b
