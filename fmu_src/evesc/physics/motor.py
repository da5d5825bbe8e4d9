"""In-wheel motor: torque command through a first-order lag, torque and power limits, regeneration."""

from __future__ import annotations

from typing import Final

from .parameters import MotorParams

# Below this wheel speed the power limit cannot bind (avoids P / 0).
_POWER_LIMIT_MIN_SPEED: Final = 1.0  # rad/s


def torque_limit(omega: float, motor: MotorParams) -> float:
    """Available torque magnitude (N m): the peak torque below base speed, P_max / |w| above it."""
    speed = abs(omega)
    if speed <= _POWER_LIMIT_MIN_SPEED:
        return motor.motor_torque_max
    return min(motor.motor_torque_max, motor.motor_power_max / speed)


def torque_rate(torque: float, torque_cmd: float, omega: float, motor: MotorParams) -> float:
    """d(torque)/dt (N m/s): the limited command approached with the motor's time constant."""
    limit = torque_limit(omega, motor)
    target = max(-limit, min(limit, torque_cmd))
    return (target - torque) / motor.motor_time_constant


def delivered_torque(torque: float, omega: float, motor: MotorParams) -> float:
    """Torque on the wheel (N m): the lagged torque, cut at once to the limit of the present speed
    (the inverter limits current instantly, so a wheel spinning up never sees more than P_max)."""
    limit = torque_limit(omega, motor)
    return max(-limit, min(limit, torque))


def electrical_power(torque: float, omega: float, motor: MotorParams) -> float:
    """Battery-side power (W), positive when motoring, negative when regenerating."""
    mechanical = torque * omega
    if mechanical >= 0.0:
        return mechanical / motor.motor_efficiency
    return mechanical * motor.motor_efficiency
