"""The yaw oscillation of paper_understeer without the ESC: a damped mode of a car at its limit.

    .venv/bin/python docs/limit_turn_oscillation.py

Runs paper_understeer (1.5 rad steering wheel held, wet road mu 0.5, cruise at 80 km/h) without the ESC for
20 s, as it is and with each suspect changed, and prints the yaw rate from 6 s on (mean, swing), the period and
damping ratio of its oscillation (successive peaks of the yaw rate less its final value: log decrement), and
the front and rear axles' utilisation. Then the two-state single-track model linearised at that operating
point: with both axles near their friction Dugoff's law leaves an effective cornering stiffness of C lambda^2,
and the yaw/sideslip mode's natural frequency and damping collapse with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from evesc import api

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "as it is": [],
    "friction never falls (fall slip 0.9)": ["vehicle.friction_fall_slip=0.9"],
    "no pitch/roll lag (load transfer 0.01 s)": ["vehicle.load_transfer_time_constant=0.01"],
    "cruise gains / 4": ["driver.cruise_gain=200", "driver.cruise_integral_gain=50"],
}


def mode_of(t: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """(period s, damping ratio) from the peaks of r - r_final after 3 s."""
    x = r - r[-1]
    late = t >= 3.0
    t, x = t[late], x[late]
    peaks = [i for i in range(1, len(x) - 1) if x[i] > x[i - 1] and x[i] >= x[i + 1] and x[i] > 0.0]
    peaks = [i for k, i in enumerate(peaks) if k == 0 or t[i] - t[peaks[k - 1]] > 0.5]
    if len(peaks) < 3:
        return math.nan, math.nan
    period = float(np.mean(np.diff(t[peaks])))
    decrement = float(np.mean(np.log(x[peaks[:-1]] / x[peaks[1:]])))
    return period, decrement / math.sqrt(4.0 * math.pi ** 2 + decrement ** 2)


def main() -> None:
    for name, overrides in CASES.items():
        scn = api.load_scenario(ROOT / "scenarios" / "paper_understeer.toml",
                                ["esc.enabled=false", "duration=20", *overrides])
        res = api.run(scn, mode="cosim")
        t, r = res.time, res["yaw_rate"]
        late = t >= 6.0
        mean = float(np.mean(r[late]))
        period, zeta = mode_of(t, r)
        mu = scn.road.mu
        use_f = float(np.mean(np.abs(res["fy_fl"][late] + res["fy_fr"][late])
                              / (mu * (res["fz_fl"][late] + res["fz_fr"][late]))))
        use_r = float(np.mean(np.abs(res["fy_rl"][late] + res["fy_rr"][late])
                              / (mu * (res["fz_rl"][late] + res["fz_rr"][late]))))
        print(f"{name:42s} r from 6 s: mean {mean:.4f} rad/s, swing {100 * (r[late].max() - mean) / mean:+.1f} / "
              f"{100 * (r[late].min() - mean) / mean:+.1f} %; period {period:.2f} s ({1 / period:.2f} Hz), "
              f"zeta {zeta:.3f}; axle use front {use_f:.2f}, rear {use_r:.2f}")
    # The two-state single-track model (Vy, r) at the operating point: front saturated (no stiffness left),
    # rear at utilisation u_r, whose Dugoff effective stiffness is C lambda^2 with u = 1 - lambda / 2.
    p = scn.vehicle
    lam = 2.0 * (1.0 - use_r)
    c_rear = 2.0 * p.tyre.c_alpha * lam * lam
    hz, zeta = single_track_mode(0.0, c_rear, 22.2, p)
    print(f"linearised (front saturated, rear at {use_r:.2f} of its friction: C_eff = {c_rear:.0f} N/rad): "
          f"{hz:.2f} Hz, zeta {zeta:.3f}")
    c_linear = 2.0 * p.tyre.c_alpha
    hz, zeta = single_track_mode(c_linear, c_linear, 22.2, p)
    print(f"linearised with both axles linear ({c_linear:.0f} N/rad each): {hz:.2f} Hz, zeta {zeta:.3f}")


def single_track_mode(c_front: float, c_rear: float, v: float, p) -> tuple[float, float]:
    """(natural frequency Hz, damping ratio) of the two-state single-track model (Vy, r) with axle cornering
    stiffnesses c_front, c_rear (N/rad) at speed v (m/s)."""
    b = p.body
    a11 = -(c_front + c_rear) / (b.mass * v)
    a12 = (c_rear * b.lr - c_front * b.lf) / (b.mass * v) - v
    a21 = (c_rear * b.lr - c_front * b.lf) / (b.yaw_inertia * v)
    a22 = -(c_front * b.lf ** 2 + c_rear * b.lr ** 2) / (b.yaw_inertia * v)
    trace, det = a11 + a22, a11 * a22 - a12 * a21
    omega = math.sqrt(det)
    return omega / (2 * math.pi), -trace / (2 * omega)


if __name__ == "__main__":
    main()
