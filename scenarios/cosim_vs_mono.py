"""Co-simulation against the monolithic reference: one scenario, both modes, the differences.

The monolithic run integrates the same physics in one tool, sampling the ECU and
the steering robot at the same instants. Gauss-Seidel coupling at H = ECU period
reproduces it up to solver error; Jacobi coupling holds the plant's inputs one
step longer, an O(H) error. `evesc compare` sweeps H; this runs one H.

    python scenarios/cosim_vs_mono.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evesc import api
from evesc.fmi.build import ensure_fmus
from evesc.procedures.compare import errors

HERE = Path(__file__).resolve().parent


def compare_modes(show_plot=True, step=0.001, coupling="jacobi", scenario="sine_with_dwell.toml",
                  extrapolation=0, fmu_dir=None):
    """Run `scenario` in both modes at communication step `step`; returns the differences.

    The returned dict: what ``evesc compare`` records per run (``evesc.procedures.compare.errors``), among them
    ``yaw_rate_max_error`` (rad/s) and ``lateral_position_max_error`` (m), the largest differences at the
    communication points; ``peak_yaw_rate`` (rad/s, monolithic); ``cosim`` and ``mono``, the two Results;
    ``wall_time_s`` of each.
    """
    path = Path(scenario)
    if not path.is_absolute() and not path.exists():
        path = HERE / scenario
    scn = api.load_scenario(path, [f"cosim.step={step!r}", f"cosim.coupling={coupling}",
                                   f"cosim.extrapolation={extrapolation}"])
    ensure_fmus(fmu_dir)
    cosim = api.run(scn, mode="cosim", fmu_dir=fmu_dir)
    mono = api.run(scn, mode="mono")

    differences = {
        **errors(cosim, mono),
        "peak_yaw_rate": float(np.max(np.abs(mono["yaw_rate"]))),
        "wall_time_s": {"cosim": cosim.wall_time_s, "mono": mono.wall_time_s},
        "cosim": cosim,
        "mono": mono,
    }
    print(f"{scn.name}, {coupling}, H = {step:g} s: yaw rate differs by at most "
          f"{differences['yaw_rate_max_error']:.3g} rad/s "
          f"({100 * differences['yaw_rate_max_error'] / differences['peak_yaw_rate']:.2f} % of the peak), "
          f"lateral position by {differences['lateral_position_max_error']:.3g} m")

    if show_plot:
        import matplotlib.pyplot as plt
        plot_comparison(cosim, mono, title=f"{scn.name}: {coupling} at H = {step:g} s against monolithic")
        plt.show()
    return differences


def plot_comparison(cosim, mono, title=""):
    """Yaw rate and lateral position of both runs, and their difference."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for res, label, style in ((mono, "monolithic", "k-"), (cosim, "co-simulation", "--")):
        axes[0].plot(res.time, np.degrees(res["yaw_rate"]), style, label=label)
        axes[1].plot(res.time, res["y"], style, label=label)
    axes[0].set_ylabel("yaw rate [deg/s]")
    axes[0].set_title(title)
    axes[0].legend()
    axes[1].set_ylabel("y [m]")
    t = cosim.time
    axes[2].plot(t, np.degrees(cosim["yaw_rate"] - np.interp(t, mono.time, mono["yaw_rate"])))
    axes[2].set_ylabel("yaw rate difference [deg/s]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    compare_modes()
