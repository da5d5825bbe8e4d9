"""Braking in a turn, after ISO 7975: a steady 100 m circle, then the brake with the steering held.

    python scenarios/iso7975.py [--surface asphalt_dry --lateral 5.0] [--mode cosim|mono]

The steering angle of the circle is found as FMVSS 126 finds its reference angle, by the procedure: the
road-wheel angle held at the circle's speed sqrt(a_y R) (cruise control) is iterated (secant) until the steady
path radius is 100 m. At t0 the throttle is released and the brake applied, the steering held, at levels of
mean deceleration over t0 to t0 + 1 s from 2 m/s^2 in steps of at most 1 m/s^2 up to full ABS braking.

At t0 + 1 s each level reports the yaw-rate ratio r / r(t0), the lateral acceleration, the sideslip change, the
heading and path deviation from the unbraked circle, and the mean deceleration. The standard sets no pass or fail
limits. Ours is the eq. 10 bound at the road's friction, which the sideslip must respect from t0 to the end of
the run at every level.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evesc import api
from evesc.analysis import criteria

HERE = Path(__file__).resolve().parent
RADIUS = 100.0          # m
T0 = 6.0                # s: the circle has settled
FULL_PEDAL = 8000.0     # N m


def circle(surface: str, speed: float, steer: float, brake: float = 0.0, extra=()):
    """The scenario: cruise at `speed` on the circle's road-wheel angle `steer`, the brake from T0."""
    overrides = ['driver.maneuver="constant"', f"driver.steer={steer!r}", 'driver.speed_control="cruise"',
                 f"driver.speed={speed!r}", f'road.surface="{surface}"', f"duration={T0 + 2.0}"]
    if brake > 0.0:
        overrides += [f"driver.brake_torque={brake!r}", f"driver.brake_start_time={T0}"]
    return api.load_scenario(HERE / "coast_down.toml", [*overrides, *extra])


def steady_radius(result) -> float:
    """Speed over yaw rate at T0."""
    i = int(np.searchsorted(result.time, T0))
    return float(result["speed"][i] / abs(result["yaw_rate"][i]))


def find_steer(surface: str, speed: float, mode: str, fmu_dir=None, extra=()) -> float:
    """The road-wheel angle (rad) whose steady circle at `speed` has a radius of RADIUS (secant iteration)."""
    wheelbase = circle(surface, speed, 0.0, extra=extra).vehicle.body.wheelbase
    steers = [wheelbase / RADIUS, 1.3 * wheelbase / RADIUS]
    radii = [steady_radius(api.run(circle(surface, speed, s, extra=extra), mode=mode, fmu_dir=fmu_dir))
             for s in steers]
    for _ in range(8):
        if abs(radii[-1] - RADIUS) < 0.05:
            break
        # The radius goes as about 1 / steer: iterate on the curvature.
        k0, k1 = 1.0 / radii[-2], 1.0 / radii[-1]
        steer = steers[-1] + (1.0 / RADIUS - k1) * (steers[-1] - steers[-2]) / (k1 - k0)
        steers.append(steer)
        radii.append(steady_radius(api.run(circle(surface, speed, steer, extra=extra), mode=mode, fmu_dir=fmu_dir)))
    return steers[-1]


def levels(surface: str, lateral: float, mode: str = "cosim", fmu_dir=None, extra=()) -> list[dict]:
    """Every level's figures (the dicts the module's docstring lists), the unbraked circle first."""
    speed = math.sqrt(lateral * RADIUS)
    steer = find_steer(surface, speed, mode, fmu_dir, extra)
    reference = api.run(circle(surface, speed, steer, extra=extra), mode=mode, fmu_dir=fmu_dir)
    t = reference.time
    i0, i1 = int(np.searchsorted(t, T0)), int(np.searchsorted(t, T0 + 1.0))
    car = circle(surface, speed, steer, extra=extra).vehicle
    rows = []
    for decel in [0.0, *range(2, 9), None]:
        # The torque that decelerates the car's mass by `decel` (drag and rolling resistance add a little).
        brake = FULL_PEDAL if decel is None else decel * car.body.mass * car.wheel.wheel_radius
        scn = circle(surface, speed, steer, brake, extra)
        res = reference if decel == 0.0 else api.run(scn, mode=mode, fmu_dir=fmu_dir)
        bound = criteria.road_sideslip_bound(scn)
        dx, dy = res["x"][i1] - reference["x"][i1], res["y"][i1] - reference["y"][i1]
        heading = reference["psi"][i1]
        rows.append({
            "brake_torque": brake if decel != 0.0 else 0.0,
            "mean_deceleration": float((res["vx"][i0] - res["vx"][i1]) / (t[i1] - t[i0])),
            "yaw_rate_ratio": float(res["yaw_rate"][i1] / res["yaw_rate"][i0]),
            "lateral_acceleration": float(res["ay"][i1]),
            "sideslip_change": float(res["beta"][i1] - res["beta"][i0]),
            "heading_deviation": float(res["psi"][i1] - reference["psi"][i1]),
            # Across the unbraked car's heading at t0 + 1 s: positive inside the circle (left of the path).
            "path_deviation": float(-dx * math.sin(heading) + dy * math.cos(heading)),
            "max_sideslip": float(np.max(np.abs(res["beta"][i0:]))),
            "bound": bound,
            "longest_lock": criteria.longest_lock(res, scn),
            "steer": steer, "speed": speed,
        })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--surface", default="asphalt_dry")
    parser.add_argument("--lateral", type=float, default=5.0, help="m/s^2 on the circle (wet: 3)")
    parser.add_argument("--mode", default="cosim", choices=("cosim", "mono"))
    args = parser.parse_args()
    rows = levels(args.surface, args.lateral, args.mode)
    print(f"ISO 7975 on {args.surface}, {RADIUS:g} m circle at {args.lateral:g} m/s^2 ({rows[0]['speed']:.2f} m/s, "
          f"road-wheel angle {math.degrees(rows[0]['steer']):.3f} deg)")
    print("| brake (N m) | mean decel (m/s^2) | yaw-rate ratio | a_y (m/s^2) | sideslip change (rad) | heading dev. "
          "(deg) | path dev. (m) | largest sideslip (bound) | longest lock (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['brake_torque']:.0f} | {r['mean_deceleration']:.2f} | {r['yaw_rate_ratio']:.3f} | "
              f"{r['lateral_acceleration']:.2f} | {r['sideslip_change']:+.4f} | "
              f"{math.degrees(r['heading_deviation']):+.2f} | "
              f"{r['path_deviation']:+.2f} | {r['max_sideslip']:.4f} ({r['bound']:.4f}) | {r['longest_lock']:.2f} |")


if __name__ == "__main__":
    main()
