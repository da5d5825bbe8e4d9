"""The ECU at the limit: its speed and friction estimates, braking and throttle in a turn, a friction jump and
an emergency stop, each against the truth.

    python scenarios/ecu_at_the_limit.py [--mode cosim|mono] [--only NAME,...]

Prints one row per case: the largest speed-estimate error (as a share of the allowed max(5 % of the true speed,
0.3 m/s), above 2 m/s), the largest sideslip against the eq. 10 bound at the road's true friction, the friction
estimate at the end, the heading change, and what the case asks for.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evesc import api
from evesc.analysis.criteria import moving_sideslip, road_sideslip_bound

HERE = Path(__file__).resolve().parent
G = 9.8

WET_TURN = ["driver.amplitude=0.6", "driver.brake_start_time=4.0", 'driver.speed_control="coast"']
SNOW_TURN = ['road.surface="snow"', "driver.speed_kmh=40", "driver.amplitude=0.344",
             'driver.speed_control="throttle"']
# Dry to ice in a turn at 80 km/h: the steering wheel held at 0.346 rad, cruise, ice from x = 45 m.
FRICTION_JUMP = ['road.surface="asphalt_dry"', "road.patch_mu=0.1", "road.patch_mu_sliding=0.07",
                 "road.patch_x_start=45.0", "road.patch_x_end=10000.0", 'driver.maneuver="ramp_steer"',
                 "driver.amplitude=0.346", "driver.start_time=0.0", "driver.ramp_rate=10.0", "duration=10.0"]
# A straight emergency stop from 80 km/h on dry, the steering wheel at 2.75 deg.
STOP = ['road.surface="asphalt_dry"', 'driver.maneuver="ramp_steer"', "driver.amplitude_deg=2.75",
        "driver.start_time=0.0", "driver.ramp_rate=10.0", 'driver.speed_control="coast"',
        "driver.brake_start_time=1.0", "duration=8.0"]

LIBRARY = ("sine_with_dwell", "paper_understeer", "lane_change", "lane_change_wet", "step_steer",
           "circular_driving", "split_mu_braking", "split_mu_acceleration", "steady_turn_snow", "steady_turn_ice",
           "coast_down_grade_wind")

CASES = {
    **{name: (f"{name}.toml", []) for name in LIBRARY},
    "wet_braking_turn_2000": ("paper_understeer.toml", [*WET_TURN, "driver.brake_torque=2000"]),
    "wet_braking_turn_4000": ("paper_understeer.toml", [*WET_TURN, "driver.brake_torque=4000"]),
    "snow_throttle_turn": ("paper_understeer.toml", SNOW_TURN),
    "friction_jump_dry_ice": ("paper_understeer.toml", FRICTION_JUMP),
    "ice_mu_0.08": ("steady_turn_ice.toml", ["road.mu=0.08"]),
    "stop_dry_3450": ("paper_understeer.toml", [*STOP, "driver.brake_torque=3450"]),
    "stop_dry_3800": ("paper_understeer.toml", [*STOP, "driver.brake_torque=3800"]),
}


def measure(result, scn) -> dict:
    """What the case is judged by, from the truth."""
    t, vx = result.time, result["vx"]
    moving = vx > 2.0
    allowed = np.maximum(0.05 * vx, 0.3)
    speed_error = float(np.max(np.abs(result["vx_est"] - vx)[moving] / allowed[moving])) if moving.any() else 0.0
    bound = road_sideslip_bound(scn)
    psi = result["psi"]
    out = {"speed_error_share": speed_error, "max_sideslip": moving_sideslip(result),
           "bound": bound, "mu_est_end": float(result["mu_est"][-1]),
           "heading_change_deg": math.degrees(float(np.max(np.abs(psi - psi[0])))), "vx_end": float(vx[-1])}
    if scn.road.patch_mu > 0.0:
        # From 1 s after the front wheels reach the ice.
        on_ice = np.nonzero(result["x"] + scn.vehicle.body.lf >= scn.road.patch_x_start)[0]
        if on_ice.size:
            later = t >= t[on_ice[0]] + 1.0
            patch_bound = road_sideslip_bound(scn, scn.road.patch_mu)
            out["mu_est_error_after"] = float(np.max(np.abs(result["mu_est"][later] - scn.road.patch_mu)))
            out["sideslip_after"] = float(np.max(np.abs(result["beta"][later])))
            out["patch_bound"] = patch_bound
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="cosim", choices=("cosim", "mono"))
    parser.add_argument("--only", default="")
    parser.add_argument("--esc", default="on", choices=("on", "off", "both"))
    args = parser.parse_args()
    names = args.only.split(",") if args.only else list(CASES)
    settings = {"on": [True], "off": [False], "both": [True, False]}[args.esc]
    for name in names:
        path, overrides = CASES[name]
        for enabled in settings:
            scn = api.load_scenario(HERE / path, [*overrides, f"esc.enabled={str(enabled).lower()}"])
            result = api.run(scn, mode=args.mode)
            m = measure(result, scn)
            extra = ""
            if "mu_est_error_after" in m:
                extra = (f" | after ice+1s: |mu_est-mu| <= {m['mu_est_error_after']:.3f}, sideslip "
                         f"{m['sideslip_after']:.4f} (bound {m['patch_bound']:.4f})")
            print(f"{name:24s} esc={'on ' if enabled else 'off'} speed err {m['speed_error_share']:5.2f} of allowed | "
                  f"sideslip {m['max_sideslip']:.4f} (bound {m['bound']:.4f}) | mu_est {m['mu_est_end']:.3f} | "
                  f"heading {m['heading_change_deg']:6.1f} deg | vx end {m['vx_end']:5.2f}{extra}", flush=True)


if __name__ == "__main__":
    main()
