"""Plots of runs (PNG, matplotlib without a display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .results import Result  # noqa: E402

# Radii beyond this are shown as straight running.
RADIUS_PLOT_LIMIT = 500.0  # m


def turn_radius(result: Result) -> np.ndarray:
    """Instantaneous path radius speed / yaw rate (m), clipped for straight running."""
    r = result["yaw_rate"]
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(np.abs(r) > 1e-6, result["speed"] / np.abs(r), np.inf)
    return np.minimum(radius, RADIUS_PLOT_LIMIT)


def run_plots(runs: dict[str, Result], out_dir: Path, title: str = "") -> list[Path]:
    """Path, speed and radius (the paper's Fig. 11), yaw rate against its reference; one line per run."""
    out_dir = Path(out_dir)
    written = []

    fig, ax = plt.subplots(figsize=(8, 4))
    for label, res in runs.items():
        ax.plot(res["x"], res["y"], label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: path on the road plane".strip(": "))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    written.append(_save(fig, out_dir / "path.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, res in runs.items():
        a1.plot(res.time, res["speed"] * 3.6, label=label)
        a2.plot(res.time, turn_radius(res), label=label)
    a1.set_ylabel("speed [km/h]")
    a2.set_ylabel(f"turn radius [m] (<= {RADIUS_PLOT_LIMIT:.0f})")
    a2.set_xlabel("time [s]")
    a1.set_title(f"{title}: speed and turn radius (paper Fig. 11)".strip(": "))
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        a.legend()
    written.append(_save(fig, out_dir / "speed_radius.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    first = next(iter(runs.values()))
    a1.plot(first.time, np.degrees(first["steering_wheel_angle"]), color="k")
    a1.set_ylabel("steering-wheel angle [deg]")
    for label, res in runs.items():
        line, = a2.plot(res.time, np.degrees(res["yaw_rate"]), label=f"{label}: yaw rate")
        a2.plot(res.time, np.degrees(res["yaw_rate_ref"]), "--", color=line.get_color(), alpha=0.7,
                label=f"{label}: reference")
    a2.set_ylabel("yaw rate [deg/s]")
    a2.set_xlabel("time [s]")
    a1.set_title(f"{title}: yaw rate against its reference".strip(": "))
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    a2.legend(fontsize=8)
    written.append(_save(fig, out_dir / "yaw_rate.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.part.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
