"""ABS and traction control against the tests engineers run: straight stops from 100 km/h on every
road surface of Table 1, full throttle on snow and ice, braking in a wet turn, split-mu braking after ECE R13-H.

    python scenarios/braking_and_traction.py [--only stops,traction,turn,split] [--mode cosim|mono]

Prints a row per case with the figures it is judged by (the truth, never the ECU's estimates). The stopping
distance is measured from the pedal to standstill against d_lim (criteria.limit_stopping_distance): the stop of
a car whose tyres give mu_peak m g through the brake's first-order lag, with the plant's drag and rolling
resistance.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evesc import api
from evesc.analysis import criteria
from evesc.physics.parameters import SURFACES

HERE = Path(__file__).resolve().parent
SPEED = 100.0 / 3.6
BRAKE_START = 0.5
FULL_PEDAL = 8000.0          # N m in all: at least 1.5 times what the road can take on every surface
STRAIGHT = ['driver.maneuver="constant"', "driver.steer=0.0", 'driver.speed_control="coast"',
            f"driver.speed={SPEED!r}", f"driver.brake_torque={FULL_PEDAL!r}", f"driver.brake_start_time={BRAKE_START}"]
STOP_SURFACES = [name for name in SURFACES if name != "paper"]


def stop_duration(mu: float) -> float:
    """Long enough to stop from 100 km/h at a quarter less than mu g."""
    return math.ceil(BRAKE_START + 1.0 + SPEED / (0.75 * mu * 9.8))


def stops(mode: str) -> None:
    for surface in STOP_SURFACES:
        row = []
        for abs_on in (True, False):
            mu = SURFACES[surface][0]
            scn = api.load_scenario(HERE / "coast_down.toml", [*STRAIGHT, f'road.surface="{surface}"',
                                                                 f"duration={stop_duration(mu)}",
                                                                 f"esc.abs_enabled={str(abs_on).lower()}"])
            res = api.run(scn, mode=mode)
            distance, pedal_speed = criteria.stopping_distance(res, BRAKE_START)
            row.append(distance)
        d_lim = criteria.limit_stopping_distance(scn, pedal_speed)
        ideal = pedal_speed ** 2 / (2 * scn.road.mu * scn.vehicle.body.gravity)
        print(f"stop {surface:13s} mu {scn.road.mu:.2f}: ABS {row[0]:7.2f} m = {row[0] / d_lim:.3f} d_lim, "
              f"off {row[1]:7.2f} m = {row[1] / d_lim:.3f} d_lim (d_lim {d_lim:.2f} m = {d_lim / ideal:.3f} "
              f"v^2/(2 mu g))", flush=True)
    scn = api.load_scenario(HERE / "coast_down.toml", [*STRAIGHT, 'road.surface="asphalt_dry"', "duration=6",
                                                       'driver.maneuver="ramp_steer"', "driver.start_time=0.0",
                                                       "driver.ramp_rate=10.0", "driver.amplitude=0.05236"])
    res = api.run(scn, mode=mode)
    psi = res["psi"][res.time >= BRAKE_START]
    print(f"stop asphalt_dry, steering wheel at 3 deg: heading change from the pedal "
          f"{math.degrees(np.max(np.abs(psi - psi[0]))):.2f} deg, "
          f"{criteria.stopping_distance(res, BRAKE_START)[0]:.2f} m", flush=True)


def traction(mode: str) -> None:
    for surface in ("snow", "ice"):
        for tcs in (True, False):
            scn = api.load_scenario(HERE / "coast_down.toml", [
                'driver.maneuver="constant"', "driver.steer=0.0", 'driver.speed_control="throttle"',
                "driver.speed=5.5556", "driver.start_time=0.5", f'road.surface="{surface}"', "duration=3.5",
                f"esc.tcs_enabled={str(tcs).lower()}"])
            found = criteria.braking_and_traction(api.run(scn, mode=mode), scn)
            print(f"full throttle {surface:5s} TCS {'on ' if tcs else 'off'}: mean acceleration over 3 s "
                  f"{found['traction']['value']:.3f} mu g, largest slip after 0.5 s "
                  f"{found['drive_slip']['value']:.3f}", flush=True)


WET_TURN = ["driver.amplitude=0.6", "driver.brake_start_time=4.0", 'driver.speed_control="coast"']


def turns(mode: str) -> None:
    cases = {"wet turn 2000": ("paper_understeer.toml", [*WET_TURN, "driver.brake_torque=2000"]),
             "wet turn 4000": ("paper_understeer.toml", [*WET_TURN, "driver.brake_torque=4000"]),
             "snow turn, throttle": ("paper_understeer.toml", ['road.surface="snow"', "driver.speed=11.11",
                                                              "driver.amplitude=0.344",
                                                              'driver.speed_control="throttle"'])}
    for name, (path, overrides) in cases.items():
        for setting in ("true", "false"):
            scn = api.load_scenario(HERE / path, [*overrides, f"esc.enabled={setting}",
                                                  f"esc.abs_enabled={setting}", f"esc.tcs_enabled={setting}"])
            res = api.run(scn, mode=mode)
            bound = criteria.road_sideslip_bound(scn)
            print(f"{name:20s} {'all on ' if setting == 'true' else 'all off'}: sideslip "
                  f"{criteria.moving_sideslip(res):.4f} (bound {bound:.4f}), longest lock above 5 m/s "
                  f"{criteria.longest_lock(res, scn):.2f} s", flush=True)


def split_mu(mode: str) -> None:
    """ECE R13-H Annex 6 (5.3.5): 50 km/h, 0.85 / 0.2, full pedal, the driver keeping the lane."""
    for esc_on in (True, False):
        scn = api.load_scenario(HERE / "split_mu_braking.toml", [
            "road.mu=0.85", "road.split_mu=0.2", "driver.speed_kmh=50", f"driver.brake_torque={FULL_PEDAL!r}",
            f"esc.enabled={str(esc_on).lower()}", "esc.abs_enabled=true", "duration=6"])
        res = api.run(scn, mode=mode)
        s = api.summarize(res, scn)["criteria"]
        print(f"split-mu R13-H, ABS {'with' if esc_on else 'without'} the yaw control: longest lock above 5 m/s "
              f"{criteria.longest_lock(res, scn):.2f} s (above 0 m/s: {criteria.longest_lock(res, scn, 0.5):.2f}), "
              f"steering correction in 2 s "
              f"{math.degrees(s['steering_correction_2s']['value']):.0f} deg, in all "
              f"{math.degrees(s['steering_correction']['value']):.0f} deg, heading "
              f"{math.degrees(s['heading_change']['value']):.1f} deg", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="stops,traction,turn,split")
    parser.add_argument("--mode", default="cosim", choices=("cosim", "mono"))
    args = parser.parse_args()
    parts = {"stops": stops, "traction": traction, "turn": turns, "split": split_mu}
    for name in args.only.split(","):
        parts[name](args.mode)


if __name__ == "__main__":
    main()
