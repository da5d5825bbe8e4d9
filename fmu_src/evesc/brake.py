"""Friction brake: pressure build-up as a first-order lag; a torque that opposes spin but never reverses it."""

from __future__ import annotations

from .parameters import BrakeParams


def torque_rate(torque: float, torque_cmd: float, brake: BrakeParams) -> float:
    """d(torque)/dt (N m/s) towards the command clipped to [0, brake_torque_max]."""
    target = max(0.0, min(brake.brake_torque_max, torque_cmd))
    return (target - torque) / brake.brake_time_constant


def wheel_torque(torque: float, omega: float, wheel_radius: float, brake: BrakeParams) -> float:
    """Torque (N m) the brake applies to the wheel, opposing its spin.

    Below the hold speed it fades linearly with the contact speed, so it brings the wheel to rest and
    holds it there but never drives it backwards (a regularised stick-slip).
    """
    fraction = omega * wheel_radius / brake.brake_hold_speed
    return -torque * max(-1.0, min(1.0, fraction))
