"""The closed loop of the three FMUs (EvVehicle, Driver, EscController) through evesc's master.

The same as `evesc run SCENARIO`, from Python: load a scenario file, run it in
co-simulation, evaluate its criteria (FMVSS 126 for the sine with dwell).

    python scenarios/closed_loop.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evesc import api
from evesc.analysis.report import fmt
from evesc.fmi.build import ensure_fmus

HERE = Path(__file__).resolve().parent


def run_closed_loop(show_plot=True, scenario="sine_with_dwell.toml", esc=True, fmu_dir=None, settings=()):
    """Co-simulate `scenario` (a file name in scenarios/ or a path) with ESC on or off; returns the Result.

    ``settings``: extra ``SECTION.KEY=VALUE`` overrides, as ``evesc run --set``. The criteria are printed.
    """
    path = Path(scenario)
    if not path.is_absolute() and not path.exists():
        path = HERE / scenario
    scn = api.load_scenario(path, [f"esc.enabled={'true' if esc else 'false'}", *settings])
    ensure_fmus(fmu_dir)
    result = api.run(scn, mode="cosim", fmu_dir=fmu_dir)

    summary = api.summarize(result, scn)
    for name, c in summary["criteria"].items():
        # A criterion the run cannot evaluate has the value None (n/a).
        print(f"{name:24s} {fmt(c['value'], 4):>10s}  (limit {fmt(c['limit'], 4)})  "
              f"{'pass' if c['pass'] else 'FAIL'}")
    print(f"{scn.name}, ESC {'on' if esc else 'off'}: {'passed' if summary['passed'] else 'failed'}; "
          f"{result.wall_time_s:.2f} s for {scn.duration:g} s simulated")

    if show_plot:
        import matplotlib.pyplot as plt
        plot_closed_loop(result, title=f"{scn.name}, ESC {'on' if esc else 'off'}")
        plt.show()
    return result


def plot_closed_loop(result, title=""):
    """Steering, yaw rate against its reference, the ESC's yaw moment, and the path."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 10))
    t = result.time
    axes[0].plot(t, np.degrees(result["steering_wheel_angle"]), "k")
    axes[0].set_ylabel("steering wheel [deg]")
    axes[0].set_title(title)
    axes[1].plot(t, np.degrees(result["yaw_rate"]), label="yaw rate")
    axes[1].plot(t, np.degrees(result["yaw_rate_ref"]), "--", label="reference")
    axes[1].set_ylabel("[deg/s]")
    axes[1].legend()
    axes[2].plot(t, result["yaw_moment_cmd"])
    axes[2].set_ylabel("yaw moment cmd [N m]")
    axes[2].set_xlabel("time [s]")
    axes[3].plot(result["x"], result["y"])
    axes[3].set_xlabel("x [m]")
    axes[3].set_ylabel("y [m]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    run_closed_loop()
