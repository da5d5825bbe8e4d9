"""ABS and traction control against the tests engineers run (issue 24): straight stops from 100 km/h on every
road surface of Table 1, full throttle on snow and ice, braking in a wet turn, split-mu braking after ECE R13-H.

    python scenarios/braking_and_traction.py [--only stops,traction,turn,split] [--mode cosim|mono]

Prints a row per case with the figures it is judged by (the truth, never the ECU's estimates). The stopping
distance is measured from the pedal to standstill against d_lim: the stop of a car whose tyres give
mu_peak m g through the brake's first-order lag, with the plant's drag and rolling resistance.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evesc import api
from evesc.analysis.criteria import moving_sideslip
from evesc.control.esc import sideslip_bound
from evesc.physics.parameters import SURFACES, EscParams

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


def limit_distance(scn) -> float:
    """d_lim (m): tyres giving mu_peak m g through the brake's lag, with drag and rolling resistance, from the
    pedal to standstill (forward Euler at 1 ms)."""
    b, brake = scn.vehicle.body, scn.vehicle.brake
    mu, g, dt = scn.road.mu, b.gravity, 1e-3
    v, x, t = SPEED, 0.0, 0.0
    while v > 0.0:
        drag = 0.5 * b.air_density * b.drag_coefficient * b.frontal_area * v * v
        decel = mu * g * (1.0 - math.exp(-t / brake.brake_time_constant)) + drag / b.mass + b.rolling_resistance * g
        v -= decel * dt
        x += max(v, 0.0) * dt
        t += dt
    return x


def stopping_distance(result) -> float:
    """From the pedal to the first instant below 0.05 m/s (nan if the car did not stop)."""
    t, speed, x, y = result.time, result["speed"], result["x"], result["y"]
    i0 = int(np.searchsorted(t, BRAKE_START))
    stopped = np.nonzero((speed < 0.05) & (t > BRAKE_START))[0]
    if not stopped.size:
        return math.nan
    i1 = stopped[0]
    return float(math.hypot(x[i1] - x[i0], y[i1] - y[i0]))


def locked_time(result, min_speed: float = 5.0) -> float:
    """The longest time (s) any wheel stayed locked (below 5 % of its road speed) while the car was above
    min_speed."""
    t, vx = result.time, result["vx"]
    radius = 0.28
    longest = 0.0
    for w in ("fl", "fr", "rl", "rr"):
        locked = (result[f"omega_{w}"] * radius < 0.05 * vx) & (vx > min_speed)
        run = 0.0
        for k in range(1, len(t)):
            run = run + (t[k] - t[k - 1]) if locked[k] else 0.0
            longest = max(longest, run)
    return longest


def stops(mode: str) -> None:
    for surface in STOP_SURFACES:
        row = []
        for abs_on in (True, False):
            mu = SURFACES[surface][0]
            scn = api.load_scenario(HERE / "coast_down.toml", [*STRAIGHT, f'road.surface="{surface}"',
                                                                 f"duration={stop_duration(mu)}",
                                                                 f"esc.abs_enabled={str(abs_on).lower()}"])
            res = api.run(scn, mode=mode)
            row.append(stopping_distance(res))
        d_lim = limit_distance(scn)
        ideal = SPEED ** 2 / (2 * scn.road.mu * scn.vehicle.body.gravity)
        print(f"stop {surface:13s} mu {scn.road.mu:.2f}: ABS {row[0]:7.2f} m = {row[0] / d_lim:.3f} d_lim, "
              f"off {row[1]:7.2f} m = {row[1] / d_lim:.3f} d_lim (d_lim {d_lim:.2f} m = {d_lim / ideal:.3f} "
              f"v^2/(2 mu g))", flush=True)
    scn = api.load_scenario(HERE / "coast_down.toml", [*STRAIGHT, 'road.surface="asphalt_dry"', "duration=6",
                                                       'driver.maneuver="ramp_steer"', "driver.start_time=0.0",
                                                       "driver.ramp_rate=10.0", "driver.amplitude=0.05236"])
    res = api.run(scn, mode=mode)
    psi = res["psi"]
    print(f"stop asphalt_dry, steering wheel at 3 deg: heading change {math.degrees(np.ptp(psi)):.2f} deg, "
          f"{stopping_distance(res):.2f} m", flush=True)


def traction(mode: str) -> None:
    for surface in ("snow", "ice"):
        for tcs in (True, False):
            scn = api.load_scenario(HERE / "coast_down.toml", [
                'driver.maneuver="constant"', "driver.steer=0.0", 'driver.speed_control="throttle"',
                "driver.speed=5.5556", "driver.start_time=0.5", f'road.surface="{surface}"', "duration=3.5",
                f"esc.tcs_enabled={str(tcs).lower()}"])
            res = api.run(scn, mode=mode)
            t, vx = res.time, res["vx"]
            i0, i1 = np.searchsorted(t, 0.5), np.searchsorted(t, 3.5)
            accel = (vx[i1] - vx[i0]) / (t[i1] - t[i0])
            later = t >= 1.0
            slip = max(float(np.max(res[f"slip_ratio_{w}"][later])) for w in ("fl", "fr", "rl", "rr"))
            mu_g = scn.road.mu * scn.vehicle.body.gravity
            print(f"full throttle {surface:5s} TCS {'on ' if tcs else 'off'}: mean acceleration over 3 s "
                  f"{accel / mu_g:.3f} mu g, largest slip after 0.5 s {slip:.3f}", flush=True)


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
            bound = sideslip_bound(scn.vehicle, EscParams(mu_estimate=scn.road.mu))
            print(f"{name:20s} {'all on ' if setting == 'true' else 'all off'}: sideslip "
                  f"{moving_sideslip(res):.4f} (bound {bound:.4f}), longest lock above 5 m/s "
                  f"{locked_time(res):.2f} s", flush=True)


def split_mu(mode: str) -> None:
    """ECE R13-H Annex 6 (5.3.5): 50 km/h, 0.85 / 0.2, full pedal, the driver keeping the lane."""
    for esc_on in (True, False):
        scn = api.load_scenario(HERE / "split_mu_braking.toml", [
            "road.mu=0.85", "road.split_mu=0.2", "driver.speed_kmh=50", f"driver.brake_torque={FULL_PEDAL!r}",
            f"esc.enabled={str(esc_on).lower()}", "esc.abs_enabled=true", "duration=6"])
        res = api.run(scn, mode=mode)
        s = api.summarize(res, scn)["criteria"]
        print(f"split-mu R13-H, ABS {'with' if esc_on else 'without'} the yaw control: longest lock above 5 m/s "
              f"{locked_time(res):.2f} s (above 0 m/s: {locked_time(res, 0.5):.2f}), steering correction in 2 s "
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
