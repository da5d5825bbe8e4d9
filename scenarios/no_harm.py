"""The "no harm" map: the scenario library and its perturbations, everything on against everything
off, by `evesc sweep`.

    python scenarios/no_harm.py [--workers N] [--out out/no_harm] [--subset]

For each scenario of the library, each perturbation is a sweep of its own over three values: the speed
+-10 km/h, the steer +-10 % (where the manoeuvre has an amplitude), the road's friction +-0.05, and the brake
level +-20 % (where the driver brakes). Each runs with everything on (yaw control, ABS, traction control) and with
everything off. At every point the largest sideslip with everything on must be at most
max(bound, largest sideslip with everything off) + 2 % of the bound. The bound is eq. 10 at the point's road
friction.

Writes no_harm.json (every point) and no_harm.png (the map) into --out and prints the points that fail and a
summary. --subset runs the 40-point subset CI runs: every scenario at its own values, and with the friction
0.05 lower.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from evesc import api
from evesc.analysis import criteria
from evesc.procedures import sweep as sweeping

HERE = Path(__file__).resolve().parent
LIBRARY = ("sine_with_dwell", "paper_understeer", "lane_change", "lane_change_wet", "step_steer",
           "circular_driving", "split_mu_braking", "split_mu_acceleration", "steady_turn_snow", "steady_turn_ice",
           "coast_down_grade_wind", "straight_stop_abs", "split_mu_braking_r13h", "full_throttle_snow",
           "full_throttle_ice", "braking_in_turn_wet")
OFF = {"esc.enabled": False, "esc.abs_enabled": False, "esc.tcs_enabled": False}
KMH10 = 10.0 / 3.6


def perturbations(scn) -> dict[str, list[float]]:
    """Each perturbed key with its three values (the scenario's own in the middle)."""
    drv, road = scn.driver, scn.road
    out = {"driver.speed": [drv.speed - KMH10, drv.speed, drv.speed + KMH10] if drv.speed > KMH10 + 1.0
           else [drv.speed, drv.speed + KMH10]}
    if drv.maneuver in ("sine_with_dwell", "ramp_steer", "step_steer"):
        out["driver.amplitude"] = [k * drv.amplitude for k in (0.9, 1.0, 1.1)]
    out["road.mu"] = [max(0.06, road.mu - 0.05), road.mu, road.mu + 0.05]
    if drv.brake_torque > 0.0:
        out["driver.brake_torque"] = [0.8 * drv.brake_torque, drv.brake_torque, 1.2 * drv.brake_torque]
    return out


def subset_points(name: str, scn) -> list[tuple[str, list[float]]]:
    """What CI runs: the scenario's own values, and its friction 0.05 lower."""
    return [("road.mu", [max(0.06, scn.road.mu - 0.05), scn.road.mu])]


def run_map(names=LIBRARY, out: Path = Path("out/no_harm"), workers: int | None = None, subset: bool = False,
            fmu_dir=None, progress: bool = True) -> list[dict]:
    """Every point of the map: {scenario, key, value, mu, on, off, bound, allowed, pass}."""
    points: dict[tuple, dict] = {}
    for name in names:
        base = api.load_scenario(HERE / f"{name}.toml")
        axes = subset_points(name, base) if subset else list(perturbations(base).items())
        for key, values in axes:
            for variant, scn in (("on", base), ("off", base.with_overrides(OFF))):
                folder = out / name / key / variant
                rows = sweeping.sweep(scn, {key: values}, folder, workers=workers, fmu_dir=fmu_dir,
                                      progress=progress)
                for row in rows:
                    value = float(row[key])
                    entry = points.setdefault((name, key, value), {"scenario": name, "key": key, "value": value})
                    entry[variant] = float(row["max_sideslip"]) if row.get("max_sideslip") not in (None, "") \
                        else math.nan
                    if key == "road.mu":
                        entry["mu"] = value
    results = []
    for (name, key, value), entry in points.items():
        scn = api.load_scenario(HERE / f"{name}.toml")
        mu = entry.get("mu") or scn.road.mu
        bound = criteria.road_sideslip_bound(scn, mu)
        allowed = max(bound, entry["off"]) + 0.02 * bound
        results.append({**entry, "mu": mu, "bound": bound, "allowed": allowed, "pass": entry["on"] <= allowed})
    return results


def draw(results: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(11, 4.5))
    names = list(dict.fromkeys(r["scenario"] for r in results))
    for i, name in enumerate(names):
        mine = [r for r in results if r["scenario"] == name]
        xs = [i + (k - (len(mine) - 1) / 2) * 0.8 / max(1, len(mine)) for k in range(len(mine))]
        # (No sideslip at all, a straight run, shows at the bottom of the scale.)
        ax.scatter(xs, [max(1e-3, r["off"] / r["bound"]) for r in mine], marker="x", color="tab:red", s=18,
                   label="everything off" if i == 0 else None)
        ax.scatter(xs, [max(1e-3, r["on"] / r["bound"]) for r in mine], marker="o", color="tab:blue", s=14,
                   label="everything on" if i == 0 else None)
    ax.axhline(1.02, color="k", lw=0.8, ls="--", label="bound + 2 %")
    ax.set_yscale("log")
    ax.set_xticks(range(len(names)), names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("largest sideslip / eq. 10 bound")
    failed = sum(not r["pass"] for r in results)
    ax.set_title(f"No harm: {len(results)} points, {failed} where everything on exceeds "
                 f"max(bound, off) + 2 % of the bound")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/no_harm")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--subset", action="store_true")
    args = parser.parse_args()
    out = Path(args.out)
    results = run_map(out=out, workers=args.workers, subset=args.subset)
    (out / "no_harm.json").write_text(json.dumps(results, indent=1) + "\n")
    draw(results, out / "no_harm.png")
    for r in results:
        if not r["pass"]:
            print(f"FAIL {r['scenario']} {r['key']}={r['value']:.4g}: on {r['on']:.4f} > allowed {r['allowed']:.4f} "
                  f"(off {r['off']:.4f}, bound {r['bound']:.4f})")
    print(f"{len(results)} points, {sum(r['pass'] for r in results)} pass, "
          f"{sum(not r['pass'] for r in results)} fail; {out / 'no_harm.json'}, {out / 'no_harm.png'}")


if __name__ == "__main__":
    main()
