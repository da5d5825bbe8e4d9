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

from .parameters import TyreParams


def slip_ratio(v_long: float, contact_speed: float, v_min: float) -> float:
    """sigma = (r w - v) / max(|v|, |r w|, v_min); positive in traction."""
    return (contact_speed - v_long) / max(max(abs(v_long), abs(contact_speed)), v_min)


def slip_angle_tan(v_long: float, v_lat: float, v_min: float) -> float:
    """tan(alpha) with alpha the angle of the contact velocity to the wheel plane (positive = sliding left)."""
    return v_lat / max(abs(v_long), v_min)


def slip_angle(v_long: float, v_lat: float, v_min: float) -> float:
    """alpha (rad), the angle of slip_angle_tan, as the plant reports it."""
    return math.atan2(v_lat, max(abs(v_long), v_min))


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
    peak = tyre.cornering_stiffness_peak_load
    return tyre.c_alpha * math.sin(2.0 * math.atan(fz / (peak * fz0))) / math.sin(2.0 * math.atan(1.0 / peak))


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
    s = math.hypot(kx, ky)   # no underflow to 0 where a nearly unloaded tyre's stiffnesses are tiny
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


def tyre_forces(v_long: float, v_lat: float, contact_speed: float, fz: float, fz0: float,
                mu_peak: float, mu_sliding: float, tyre: TyreParams) -> tuple[float, float]:
    """Tyre forces (N) in the wheel frame from the contact-patch kinematics.

    v_long, v_lat: velocity of the wheel centre along and across the wheel plane (m/s);
    contact_speed: r_eff * omega (m/s); fz: the wheel load, fz0 the nominal load (N); mu_peak, mu_sliding: the
    road's friction at the nominal load. Reversing is the mirror image of driving forward:
    the direction of travel is that of the mean of v_long and r w (at a tie, a wheel spinning against its
    travel, that of the ground, so that the mirror image holds there too).
    """
    if fz <= 0.0:
        return 0.0, 0.0
    mean = v_long + contact_speed
    forward = mean > 0.0 or (mean == 0.0 and v_long >= 0.0)
    if not forward:
        v_long, contact_speed = -v_long, -contact_speed
    v_min = tyre.slip_min_speed
    # Wheel and ground moving in opposite directions slide fully: Dugoff's law is defined for
    # |sigma| <= 1 (lock and pure spin), so a larger slip is taken as its limit, in either sense.
    sigma = max(-1.0, min(1.0, slip_ratio(v_long, contact_speed, v_min)))
    tan_alpha = slip_angle_tan(v_long, v_lat, v_min)
    load = friction_load_factor(fz, fz0, tyre)
    mu = friction(mu_peak * load, mu_sliding * load, math.sqrt(sigma * sigma + tan_alpha * tan_alpha),
                  tyre.friction_fall_slip)
    fx, fy = dugoff_forces(sigma, tan_alpha, fz, mu, slip_stiffness(fz, fz0, tyre),
                           cornering_stiffness(fz, fz0, tyre))
    return (fx, fy) if forward else (-fx, fy)
