"""Friction brake: pressure build-up as a first-order lag; Coulomb friction with sticking at rest."""

from __future__ import annotations

from typing import Final

from .parameters import BrakeParams

# A sticking brake brings what remains of the wheel's spin to rest with this time constant.
_STICK_TIME: Final = 0.01  # s


def torque_rate(torque: float, torque_cmd: float, brake: BrakeParams) -> float:
    """d(torque)/dt (N m/s) towards the command clipped to [0, brake_torque_max]."""
    target = max(0.0, min(brake.brake_torque_max, torque_cmd))
    return (target - torque) / brake.brake_time_constant


def wheel_torque(torque: float, omega: float, wheel_radius: float, other_torque: float, wheel_inertia: float,
                 brake: BrakeParams) -> float:
    """Torque (N m) the brake applies to the wheel: Coulomb friction with static friction (Karnopp 1985).

    Sliding (contact speed above brake_hold_speed): the full torque against the spin. Sticking (below it): the
    torque that holds the wheel, balancing every other torque on it (other_torque: motor and tyre) and bringing
    the remaining spin to rest within the stick time, as long as the brake can give it; beyond that it slips
    at its full torque. A brake therefore holds a wheel at rest without creep and never turns it backwards.
    """
    if abs(omega * wheel_radius) < brake.brake_hold_speed:
        hold = -other_torque - wheel_inertia * omega / _STICK_TIME
        return max(-torque, min(torque, hold))
    return -torque if omega > 0.0 else torque
