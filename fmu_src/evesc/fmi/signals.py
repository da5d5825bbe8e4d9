"""One table of every signal the three blocks exchange or report: unit and description.

It feeds the FMU variable declarations, the CSV header and the SSP connectors.
Units are SI; "1" is dimensionless.
"""

from __future__ import annotations

from ..control import driver, esc
from ..physics import vehicle

# Wheel suffix -> its name in descriptions, from vehicle.WHEELS: "fl" -> "front left".
_AXLE, _SIDE = {"f": "front", "r": "rear"}, {"l": "left", "r": "right"}
_WHEEL = {w: f"{_AXLE[w[0]]} {_SIDE[w[1]]}" for w in vehicle.WHEELS}


def _per_wheel(stem: str, unit: str, text: str) -> dict[str, tuple[str, str]]:
    return {f"{stem}_{w}": (unit, f"{text}, {name} wheel") for w, name in _WHEEL.items()}


SIGNALS: dict[str, tuple[str, str]] = {
    "time": ("s", "Simulation time"),
    "vx": ("m/s", "Longitudinal velocity of the CG in body axes"),
    "vy": ("m/s", "Lateral velocity of the CG in body axes (positive left)"),
    "yaw_rate": ("rad/s", "Yaw rate (positive counter-clockwise)"),
    "ax": ("m/s2", "Longitudinal acceleration an accelerometer at the CG reads"),
    "ay": ("m/s2", "Lateral acceleration an accelerometer at the CG reads"),
    "x": ("m", "Road x position of the CG"),
    "y": ("m", "Road y position of the CG (positive left)"),
    "psi": ("rad", "Heading (yaw angle) on the road plane"),
    "beta": ("rad", "Sideslip angle atan2(vy, vx)"),
    "speed": ("m/s", "Speed of the CG over the road"),
    **_per_wheel("omega", "rad/s", "Wheel spin speed"),
    **_per_wheel("fz", "N", "Normal load"),
    **_per_wheel("fx", "N", "Longitudinal tyre force in the wheel frame"),
    **_per_wheel("fy", "N", "Lateral tyre force in the wheel frame"),
    **_per_wheel("slip_ratio", "1", "Longitudinal slip ratio (positive in traction)"),
    **_per_wheel("slip_angle", "rad", "Slip angle of the contact velocity to the wheel plane"),
    **_per_wheel("motor_torque", "N.m", "Torque the in-wheel motor delivers"),
    **_per_wheel("brake_torque", "N.m", "Friction brake torque (magnitude)"),
    "motor_power": ("W", "Electrical power of the four motors (negative when regenerating)"),
    "drag_force": ("N", "Aerodynamic drag force"),
    "steering_wheel_angle": ("rad", "Steering-wheel angle the driver commands"),
    "delta": ("rad", "Front road-wheel steering angle"),
    "drive_torque_demand": ("N.m", "Total wheel torque the driver demands (negative = regenerative braking)"),
    "brake_torque_demand": ("N.m", "Total friction brake torque the driver demands"),
    **_per_wheel("motor_torque_cmd", "N.m", "Motor torque command from the ESC"),
    **_per_wheel("brake_torque_cmd", "N.m", "Brake torque command from the ESC"),
    "yaw_rate_ref": ("rad/s", "Desired yaw rate (paper eq. 9, friction-bounded)"),
    "beta_ref": ("rad", "Desired sideslip (paper eq. 10, bounded)"),
    "yaw_moment_cmd": ("N.m", "Corrective yaw moment the ESC commands"),
    "esc_active": ("1", "1 while the ESC intervenes, else 0"),
    "beta_est": ("rad", "Sideslip the ESC estimates from its sensors"),
    "vx_est": ("m/s", "Speed the ESC estimates from the wheel speeds and the longitudinal accelerometer"),
    "mu_est": ("1", "Road friction the ESC estimates from its sensors"),
    "abs_active": ("1", "Number of wheels ABS holds at their braking slip target"),
    "tcs_active": ("1", "Number of wheels traction control holds at their drive slip target"),
}

# Columns of timeseries.csv: time, then the plant, the driver and the controller.
COLUMNS: tuple[str, ...] = ("time", *vehicle.SIGNAL_NAMES, *driver.OUTPUT_NAMES, *esc.OUTPUT_NAMES)

_missing = [n for n in COLUMNS if n not in SIGNALS]
assert not _missing, f"signals without a unit and description: {_missing}"
