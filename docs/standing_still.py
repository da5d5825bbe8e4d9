"""The figures of "Standing still" in docs/modelling.md: the plant alone, at rest on a grade with its brakes applied.

    .venv/bin/python docs/standing_still.py

For each case: how far the car has rolled 2 s after the brake command (its tyres settling onto their
deflection) and how far it moves in the 20 s after that. The brakes follow their 70 ms lag from zero.
"""

from __future__ import annotations

import math

from evesc.physics import integrator, vehicle
from evesc.physics.parameters import RoadParams, VehicleParams


def position(p: VehicleParams, road: RoadParams, brake_per_wheel: float, times: list[float]) -> list[float]:
    """Road x (m) of the CG at each of `times`, from rest at x = 0."""
    held = [0.0] * 5 + [brake_per_wheel] * 4            # no steer, no motor torque, the brake command
    y, t, h, out = vehicle.initial_state(0.0, p), 0.0, 0.0, []
    for t_end in times:
        run = integrator.run_to(lambda _t, s: vehicle.derivatives(s, held, p, road),
                                integrator.SolverState(y, h, None, t), t_end, integrator.StepControl(1e-8, 1e-8, 0.01))
        y, h = run.state.y, run.state.h
        t = t_end
        out.append(y[vehicle.STATE_NAMES.index("x")])
    return out


def main() -> None:
    p = VehicleParams()
    b = p.body
    print("| grade (rad) | brake per wheel (N m) | holding torque m g sin(theta) r / 4 | x at 2 s "
          "| moved in the next 20 s |")
    print("|---|---|---|---|---|")
    for grade, brake in ((0.15, 2000.0), (0.04, 1000.0), (0.15, 165.0), (0.15, 140.0), (0.04, 0.0)):
        hold = b.mass * b.gravity * math.sin(grade) * p.wheel.wheel_radius / 4.0
        x2, x22 = position(p, RoadParams(grade=grade), brake, [2.0, 22.0])
        print(f"| {grade} | {brake:g} | {hold:.0f} | {x2 * 1000:.3f} mm | {abs(x22 - x2) * 1000:.4f} mm |")


if __name__ == "__main__":
    main()
