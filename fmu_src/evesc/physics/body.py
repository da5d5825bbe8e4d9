"""Planar rigid body (paper eqs 1-3 with the track-width yaw moment) and vertical loads (eqs 4-5).

Forces are given per wheel in the body frame (already rotated by the steering angle).
"""

from __future__ import annotations

import math

from .parameters import BodyParams

# Wheel positions relative to the CG, as multiples of (lf or -lr, t/2): fl, fr, rl, rr.
WHEEL_SIDE = (1.0, -1.0, 1.0, -1.0)   # +1 left (y = +t/2), -1 right


def wheel_positions(body: BodyParams) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float],
                                               tuple[float, float]]:
    """(x, y) of the wheel centres in the body frame (m), order fl, fr, rl, rr."""
    half = 0.5 * body.track_width
    return ((body.lf, half), (body.lf, -half), (-body.lr, half), (-body.lr, -half))


def axle_loads(body: BodyParams, ax_load: float, drag: float, grade: float) -> tuple[float, float]:
    """Front and rear axle loads (N), paper eqs 4-5.

    ax_load is the longitudinal acceleration (m/s^2) that transfers load: the lagged
    state, which breaks the algebraic loop between loads and dVx/dt with a pitch lag.
    """
    m, g, h = body.mass, body.gravity, body.cg_height
    weight_normal = m * g * math.cos(grade)
    pitch_moment = drag * body.aero_height + m * h * ax_load + m * g * h * math.sin(grade)
    length = body.wheelbase
    front = (weight_normal * body.lr - pitch_moment) / length
    rear = (weight_normal * body.lf + pitch_moment) / length
    return front, rear


def wheel_loads(body: BodyParams, front: float, rear: float, ay_load: float) -> tuple[float, float, float, float]:
    """Per-wheel normal loads (N), fl, fr, rl, rr, never negative (a lifted wheel carries none).

    The lateral transfer m ay h / t is split front/rear by the roll-stiffness share; in a left
    turn (ay > 0) the right wheels gain load.
    """
    transfer = body.mass * ay_load * body.cg_height / body.track_width
    d_front = body.roll_stiffness_front_share * transfer
    d_rear = transfer - d_front
    return (max(0.0, 0.5 * front - d_front), max(0.0, 0.5 * front + d_front),
            max(0.0, 0.5 * rear - d_rear), max(0.0, 0.5 * rear + d_rear))


def body_accelerations(body: BodyParams, vx: float, vy: float, yaw_rate: float,
                       fx: tuple[float, float, float, float], fy: tuple[float, float, float, float],
                       resistance: float, grade: float) -> tuple[float, float, float]:
    """dVx/dt, dVy/dt (m/s^2) and dr/dt (rad/s^2) from wheel forces in the body frame.

    resistance: aerodynamic drag plus rolling resistance (N), acting along -x.
    The yaw moment is a (front lateral) - b (rear lateral) plus the track term
    (t/2) sum(side * -Fx): a right-side drive force turns the car left.
    """
    m = body.mass
    sum_fx = fx[0] + fx[1] + fx[2] + fx[3]
    sum_fy = fy[0] + fy[1] + fy[2] + fy[3]
    dvx = vy * yaw_rate + (sum_fx - resistance - m * body.gravity * math.sin(grade)) / m
    dvy = -vx * yaw_rate + sum_fy / m
    half = 0.5 * body.track_width
    moment = (body.lf * (fy[0] + fy[1]) - body.lr * (fy[2] + fy[3])
              + half * ((fx[1] - fx[0]) + (fx[3] - fx[2])))
    return dvx, dvy, moment / body.yaw_inertia
