"""Plots of runs (PNG, matplotlib without a display)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Figures without pyplot: drawing PNGs must not switch the backend of a user's session.
from matplotlib.figure import Figure

from ..cosim.results import Result
from ..support.outputs import save_png

# Radii beyond this are shown as straight running.
RADIUS_PLOT_LIMIT = 500.0  # m


def turn_radius(result: Result) -> np.ndarray:
    """Instantaneous path radius speed / yaw rate (m), clipped for straight running."""
    r = result["yaw_rate"]
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(np.abs(r) > 1e-6, result["speed"] / np.abs(r), np.inf)
    return np.minimum(radius, RADIUS_PLOT_LIMIT)


def run_plots(runs: dict[str, Result], out_dir: Path, title: str = "", reference_path: bool = False) -> list[Path]:
    """Path, speed and radius (the paper's Fig. 11), yaw rate against its reference; one line per run.
    With `reference_path`, the path plot also shows where each run's reference yaw rate would have taken
    the car (the driver's intended path, as in the paper's Fig. 12)."""
    return [draw() for draw in run_plot_jobs(runs, out_dir, title, reference_path)]


def run_plot_jobs(runs: dict[str, Result], out_dir: Path, title: str = "", reference_path: bool = False):
    """run_plots' three plots, each as a call that draws it and returns its file (the helper process draws
    them on two cores: analysis/plotter.py)."""
    out_dir = Path(out_dir)
    return [lambda: path_plot(runs, out_dir / "path.png", title, reference_path),
            lambda: speed_radius_plot(runs, out_dir / "speed_radius.png", title),
            lambda: yaw_rate_plot(runs, out_dir / "yaw_rate.png", title)]


def reference_path(res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Road (x, y) of a point moving at the run's speed whose direction of travel turns at the reference
    yaw rate (steady-state kinematics, trapezoidal integration of recorded signals; for the plot only)."""
    t, r_ref, speed = res.time, res["yaw_rate_ref"], res["speed"]
    dt = np.diff(t)
    psi = res["psi"][0] + np.concatenate(([0.0], np.cumsum(0.5 * (r_ref[1:] + r_ref[:-1]) * dt)))
    course = psi + res["beta"][0]  # the direction of travel turns at the reference yaw rate
    vx, vy = speed * np.cos(course), speed * np.sin(course)
    x = res["x"][0] + np.concatenate(([0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)))
    y = res["y"][0] + np.concatenate(([0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * dt)))
    return x, y


def path_plot(runs: dict[str, Result], path: Path, title: str = "", with_reference: bool = False) -> Path:
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for label, res in runs.items():
        line, = ax.plot(res["x"], res["y"], label=label)
        if with_reference:
            ax.plot(*reference_path(res), ":", color=line.get_color(), label=f"{label}: path of the reference yaw rate")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: path on the road plane".strip(": "))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def speed_radius_plot(runs: dict[str, Result], path: Path, title: str = "") -> Path:
    fig = Figure(figsize=(8, 6))
    (a1, a2) = fig.subplots(2, 1, sharex=True)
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
    return _save(fig, path)


def yaw_rate_plot(runs: dict[str, Result], path: Path, title: str = "") -> Path:
    fig = Figure(figsize=(8, 6))
    (a1, a2) = fig.subplots(2, 1, sharex=True)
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
    return _save(fig, path)


# Margins in inches, for the run plots' one or two stacked axes: fixed rather than tight_layout, which
# measures every label by drawing the figure once more.
_MARGIN_IN = {"left": 0.8, "right": 0.2, "bottom": 0.55, "top": 0.35}


def _save(fig, path: Path, tight: bool = False) -> Path:
    """The figure as PNG; tight: margins by tight_layout (the FMVSS 126 plots, whose labels vary)."""
    if tight:
        fig.tight_layout()
        return save_png(fig, path)
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=_MARGIN_IN["left"] / width, right=1.0 - _MARGIN_IN["right"] / width,
                        bottom=_MARGIN_IN["bottom"] / height, top=1.0 - _MARGIN_IN["top"] / height, hspace=0.3)
    return save_png(fig, path)   # an unpredictable temp name: concurrent plots never clash


# --------------------------------------------------------------------------- FMVSS 126 procedure

_SERIES_STYLE = {("on", "left"): ("C0", "o", "-"), ("on", "right"): ("C0", "s", "--"),
                 ("off", "left"): ("C3", "o", "-"), ("off", "right"): ("C3", "s", "--")}


def _series(runs: list[dict], key: str):
    for (esc, direction), (color, marker, style) in _SERIES_STYLE.items():
        chosen = [r for r in runs if r["esc"] == esc and r["direction"] == direction]
        if not chosen:
            continue
        amplitude = [r["amplitude_deg"] for r in chosen]
        value = [np.nan if r["criteria"][key]["value"] is None else r["criteria"][key]["value"] for r in chosen]
        yield f"ESC {esc}, {direction}", amplitude, value, dict(color=color, marker=marker, linestyle=style)


def fmvss126_plot_jobs(result: dict, out_dir: Path):
    """The yaw-rate ratios and the lateral displacement against the steering-wheel amplitude, ESC on and
    off: each plot as a call that draws it and returns its file (fmvss126.write draws them at once)."""
    out_dir = Path(out_dir)
    return [lambda: yaw_rate_ratios_plot(result, out_dir / "yaw_rate_ratios.png"),
            lambda: lateral_displacement_plot(result, out_dir / "lateral_displacement.png")]


def yaw_rate_ratios_plot(result: dict, path: Path) -> Path:
    """FMVSS 126's yaw-rate ratios at COS + 1.00 s and + 1.75 s against the amplitude, with their limits."""
    runs, limits = result["runs"], result["limits"]
    a_deg = result["reference_angle"]["deg"]
    fig = Figure(figsize=(8, 6.5))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, key, label in ((axes[0], "yaw_ratio_1s", "COS + 1.00 s"), (axes[1], "yaw_ratio_1_75s", "COS + 1.75 s")):
        for name, amp, value, style in _series(runs, key):
            ax.plot(amp, value, label=name, markersize=4, **style)
        ax.axhline(limits[key], color="k", linewidth=1)
        ax.text(ax.get_xlim()[0], limits[key], f" limit {limits[key]:.2f}", va="bottom", fontsize=8)
        ax.set_ylabel(f"yaw-rate ratio at {label}")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"FMVSS 126 yaw-rate ratios (A = {a_deg:.1f} deg)")
    axes[1].set_xlabel("steering-wheel amplitude [deg]")
    return _save(fig, path, tight=True)


def lateral_displacement_plot(result: dict, path: Path) -> Path:
    """FMVSS 126's lateral displacement at BOS + 1.07 s against the amplitude, and where it is required."""
    runs, limits = result["runs"], result["limits"]
    a_deg = result["reference_angle"]["deg"]
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for name, amp, value, style in _series(runs, "lateral_displacement"):
        ax.plot(amp, value, label=name, markersize=4, **style)
    ax.axhline(limits["lateral_displacement"], color="k", linewidth=1)
    ax.axvline(limits["lateral_displacement_from_a"] * a_deg, color="grey", linestyle=":", linewidth=1)
    ax.text(limits["lateral_displacement_from_a"] * a_deg, limits["lateral_displacement"],
            f" required from {limits['lateral_displacement_from_a']:g}A, >= {limits['lateral_displacement']} m",
            va="bottom", fontsize=8)
    ax.set_xlabel("steering-wheel amplitude [deg]")
    ax.set_ylabel("lateral displacement at BOS + 1.07 s [m]")
    ax.set_title("FMVSS 126 responsiveness")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, tight=True)


def reference_angle_plot(res: Result, reference: dict, gravity: float, out_dir: Path) -> Path:
    """Filtered lateral acceleration against filtered steering-wheel angle of the leftward slowly increasing
    steer, the regression line over its range and A at 0.3 g."""
    from .criteria import FILTER_CUTOFF_HZ, STEERING_FILTER_CUTOFF_HZ, phaseless_lowpass
    fit = reference["per_direction"]["left"]
    swa = np.degrees(phaseless_lowpass(res["steering_wheel_angle"], res.time, STEERING_FILTER_CUTOFF_HZ))
    ay = phaseless_lowpass(res["ay"], res.time, FILTER_CUTOFF_HZ) / gravity
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    ax.plot(swa, ay, color="C0", label="slowly increasing steer, left (filtered)")
    lo, hi = fit["swa_range_deg"]
    line = np.linspace(0.0, max(hi, fit["deg"]) * 1.1, 2)
    ax.plot(line, fit["slope_g_per_deg"] * line + fit["intercept_g"], "--", color="C1",
            label=f"regression over {reference['regression_range_g'][0]}-{reference['regression_range_g'][1]} g")
    ax.axvspan(lo, hi, color="C1", alpha=0.1)
    ax.plot([fit["deg"]], [reference["lateral_acceleration_g"]], "ko")
    ax.annotate(f"A = {reference['deg']:.1f} deg", (fit["deg"], reference["lateral_acceleration_g"]),
                textcoords="offset points", xytext=(8, -12))
    ax.set_xlabel("steering-wheel angle [deg]")
    ax.set_ylabel("lateral acceleration [g]")
    ax.set_xlim(0.0, float(np.max(swa)))
    ax.set_ylim(0.0, float(np.max(ay)) * 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, Path(out_dir) / "reference_angle.png", tight=True)
