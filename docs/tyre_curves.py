"""Draw docs/tyre_curves.png: the tyre's mu-slip and lateral-force curves on the paper's Table 1 surfaces.

Run from the repository: `.venv/bin/python docs/tyre_curves.py`. Left: Fx / Fz against the braking slip ratio
(pure longitudinal slip, wheel kinematics r w = (1 + sigma) V) for every surface in parameters.SURFACES at the
nominal load Fz0 = m g / 4 and 20 m/s; right: Fy / Fz against a pure slip angle (wheel rolling freely). The
optimum of each curve is marked; dashed: dry asphalt at 0.5 Fz0 and 1.5 Fz0 (load sensitivity). Prints the
optima as a markdown table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from evesc.physics.parameters import SURFACES, TyreParams, VehicleParams
from evesc.physics.tyre import tyre_forces

SPEED = 20.0                                           # m/s
SLIPS = np.linspace(0.0, 1.0, 2001)                    # braking slip ratio -sigma
ANGLES_DEG = np.linspace(0.0, 25.0, 2001)              # slip angle, deg
OUT = Path(__file__).with_name("tyre_curves.png")


def braking_curve(mu: float, mu_sliding: float, fz: float, fz0: float, tyre: TyreParams) -> np.ndarray:
    """|Fx| / Fz at each braking slip (contact speed (1 - slip) V)."""
    return np.array([-tyre_forces(SPEED, 0.0, (1.0 - s) * SPEED, fz, fz0, mu, mu_sliding, tyre)[0] / fz
                     for s in SLIPS])


def lateral_curve(mu: float, mu_sliding: float, fz: float, fz0: float, tyre: TyreParams) -> np.ndarray:
    """|Fy| / Fz at each slip angle, the wheel rolling freely."""
    return np.array([-tyre_forces(SPEED, SPEED * math.tan(math.radians(a)), SPEED, fz, fz0, mu, mu_sliding,
                                  tyre)[1] / fz for a in ANGLES_DEG])


def main() -> None:
    vehicle = VehicleParams()
    tyre, fz0 = vehicle.tyre, vehicle.nominal_load

    # Surfaces with the same (peak, sliding) friction draw one curve.
    groups: dict[tuple[float, float], list[str]] = {}
    for name, mus in SURFACES.items():
        groups.setdefault(mus, []).append(name)

    fig = Figure(figsize=(13.0, 6.0))
    ax_x, ax_y = fig.subplots(1, 2)
    rows = []
    colours = {}
    for i, ((mu, mu_sliding), names) in enumerate(sorted(groups.items(), key=lambda g: -g[0][0])):
        colour = f"C{i % 10}"
        label = f"{', '.join(names)} ({mu:g} / {mu_sliding:g})"
        fx = braking_curve(mu, mu_sliding, fz0, fz0, tyre)
        fy = lateral_curve(mu, mu_sliding, fz0, fz0, tyre)
        ix, iy = int(np.argmax(fx)), int(np.argmax(fy))
        ax_x.plot(SLIPS, fx, color=colour, lw=1.6, label=label)
        ax_x.plot(SLIPS[ix], fx[ix], "o", color=colour, ms=6, mec="k", mew=0.6)
        ax_y.plot(ANGLES_DEG, fy, color=colour, lw=1.6, label=label)
        ax_y.plot(ANGLES_DEG[iy], fy[iy], "o", color=colour, ms=6, mec="k", mew=0.6)
        for name in names:
            colours[name] = colour
            rows.append((name, mu, mu_sliding, SLIPS[ix], fx[ix] / mu, ANGLES_DEG[iy], fy[iy] / mu))

    mu, mu_sliding = SURFACES["asphalt_dry"]
    load_rows = []
    for factor, style in ((0.5, "--"), (1.5, (0, (6, 2, 1, 2)))):
        fz = factor * fz0
        fx = braking_curve(mu, mu_sliding, fz, fz0, tyre)
        fy = lateral_curve(mu, mu_sliding, fz, fz0, tyre)
        ix, iy = int(np.argmax(fx)), int(np.argmax(fy))
        label = f"asphalt_dry at {factor:g} Fz0"
        for ax, x, y, i in ((ax_x, SLIPS, fx, ix), (ax_y, ANGLES_DEG, fy, iy)):
            ax.plot(x, y, color=colours["asphalt_dry"], ls=style, lw=1.3, label=label)
            ax.plot(x[i], y[i], "D", color=colours["asphalt_dry"], ms=5, mec="k", mew=0.6)
        load_rows.append((label, mu, mu_sliding, SLIPS[ix], fx[ix] / mu, ANGLES_DEG[iy], fy[iy] / mu))

    ax_x.set_xlabel("braking slip ratio  -sigma = (V - r w) / V  (1)")
    ax_x.set_ylabel("longitudinal force  |Fx| / Fz  (1)")
    ax_x.set_title("Braking: mu-slip curve (pure longitudinal slip)")
    ax_x.set_xlim(0.0, 1.0)
    ax_y.set_xlabel("slip angle  alpha  (deg)")
    ax_y.set_ylabel("lateral force  |Fy| / Fz  (1)")
    ax_y.set_title("Cornering: lateral force (pure slip angle)")
    ax_y.set_xlim(0.0, ANGLES_DEG[-1])
    for ax in (ax_x, ax_y):
        ax.set_ylim(0.0, 0.9)
        ax.grid(True, alpha=0.3)
    ax_y.text(0.98, 0.03, "colours and line styles as in the left panel", transform=ax_y.transAxes,
              ha="right", va="bottom", fontsize=8, color="0.3")
    ax_x.legend(fontsize=7.5, loc="lower right", title="surface (mu peak / sliding); o = optimum",
                title_fontsize=7.5)
    fig.suptitle(f"Dugoff tyre with load-sensitive stiffness and friction: Fz0 = m g / 4 = {fz0:.0f} N, "
                 f"V = {SPEED:g} m/s, C_sigma = {tyre.c_sigma:.0f} N, C_alpha = {tyre.c_alpha:.0f} N/rad",
                 fontsize=11)
    fig.tight_layout()
    tmp = OUT.with_name(f".{OUT.stem}.part.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(OUT)

    print(f"At Fz0 = {fz0:.0f} N and V = {SPEED:g} m/s; the last two rows are dry asphalt at other loads, their peaks "
          f"over the Table 1 mu (which holds at Fz0):\n")
    print("| surface | mu peak / sliding | optimum braking slip | peak Fx/Fz / mu "
          "| optimum slip angle (deg) | peak Fy/Fz / mu |")
    print("|---|---|---|---|---|---|")
    rows.sort(key=lambda row: list(SURFACES).index(row[0]))
    for name, mu, mu_sliding, slip, px, angle, py in rows + load_rows:
        print(f"| {name} | {mu:g} / {mu_sliding:g} | {slip:.3f} | {px:.3f} | {angle:.1f} | {py:.3f} |")


if __name__ == "__main__":
    main()
