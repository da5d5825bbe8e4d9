"""Dugoff combined-slip tyre (paper eqs 7-8) with friction falling to its sliding value.

Forces in the wheel frame (x along the wheel heading, y to its left). The slip
ratio is sigma = (r w - v) / max(|v|, |r w|, v_min): Rajamani's braking and
traction definitions in one robust form, bounded in [-1, 1] for forward travel.
The cancelled form of Dugoff's law has no 0/0 at wheel lock (sigma = -1) and at
zero slip; |F| <= mu Fz holds by construction.
"""

from __future__ import annotations

import math


def slip_ratio(v_long: float, contact_speed: float, v_min: float) -> float:
    """sigma = (r w - v) / max(|v|, |r w|, v_min); positive in traction."""
    return (contact_speed - v_long) / max(max(abs(v_long), abs(contact_speed)), v_min)


def slip_angle_tan(v_long: float, v_lat: float, v_min: float) -> float:
    """tan(alpha) with alpha the angle of the contact velocity to the wheel plane (positive = sliding left)."""
    return v_lat / max(abs(v_long), v_min)


def slip_angle(v_long: float, v_lat: float, v_min: float) -> float:
    """alpha (rad), the angle of slip_angle_tan, as the plant reports it."""
    return math.atan2(v_lat, max(abs(v_long), v_min))


def friction(mu_peak: float, mu_sliding: float, slip_speed: float, sliding_speed: float) -> float:
    """Dugoff's mu = mu_peak (1 - A_s V_s), with A_s such that V_s = sliding_speed gives mu_sliding."""
    fraction = slip_speed / sliding_speed
    if fraction >= 1.0:
        return mu_sliding
    return mu_peak - (mu_peak - mu_sliding) * fraction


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
    s = math.sqrt(kx * kx + ky * ky)
    one_plus = 1.0 + sigma
    limit = mu * fz
    # lambda >= 1 (elastic, below saturation) is the branch that also covers S -> 0.
    if limit * one_plus >= 2.0 * s:
        return kx / one_plus, -ky / one_plus
    lam = limit * one_plus / (2.0 * s)
    scale = limit * (2.0 - lam) / (2.0 * s)
    return kx * scale, -ky * scale


def tyre_forces(v_long: float, v_lat: float, contact_speed: float, fz: float,
                mu_peak: float, mu_sliding: float, c_sigma: float, c_alpha: float,
                sliding_speed: float, v_min: float) -> tuple[float, float]:
    """Tyre forces (N) in the wheel frame from the contact-patch kinematics.

    v_long, v_lat: velocity of the wheel centre along and across the wheel plane (m/s);
    contact_speed: r_eff * omega (m/s). Reversing is the mirror image of driving forward:
    the direction of travel is that of the mean of v_long and r w (at a tie, a wheel spinning against its
    travel, that of the ground, so that the mirror image holds there too).
    """
    mean = v_long + contact_speed
    forward = mean > 0.0 or (mean == 0.0 and v_long >= 0.0)
    if not forward:
        v_long, contact_speed = -v_long, -contact_speed
    # Wheel and ground moving in opposite directions slide fully: Dugoff's law is defined for
    # |sigma| <= 1 (lock and pure spin), so a larger slip is taken as its limit, in either sense.
    sigma = max(-1.0, min(1.0, slip_ratio(v_long, contact_speed, v_min)))
    tan_alpha = slip_angle_tan(v_long, v_lat, v_min)
    slip_speed = math.sqrt((contact_speed - v_long) ** 2 + v_lat * v_lat)
    mu = friction(mu_peak, mu_sliding, slip_speed, sliding_speed)
    fx, fy = dugoff_forces(sigma, tan_alpha, fz, mu, c_sigma, c_alpha)
    return (fx, fy) if forward else (-fx, fy)
