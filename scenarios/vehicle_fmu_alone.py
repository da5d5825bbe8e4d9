"""The EvVehicle FMU on its own under fmpy.simulate_fmu, as in FMPy's examples.

No driver and no controller: the road-wheel angle comes from an input table (one
period of a sine, left first), the motor and brake torque commands are zero (the
car coasts), and parameters get start values. Positive delta
steers left; the yaw rate is positive counter-clockwise, y positive to the left.

    python scenarios/vehicle_fmu_alone.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import simulate_fmu

from evesc.fmi.build import ensure_fmus

OUTPUTS = ["delta", "yaw_rate", "ay", "vx", "vy", "x", "y", "psi", "beta"]


# The other inputs of the FMU; given as zero columns so fmpy does not warn about inputs missing from the table.
TORQUE_COMMANDS = [f"{kind}_torque_cmd_{w}" for kind in ("motor", "brake") for w in ("fl", "fr", "rl", "rr")]


def steering_table(stop_time: float = 4.0, amplitude: float = 0.03, frequency: float = 0.5,
                   start_time: float = 0.5, dt: float = 0.01) -> np.ndarray:
    """A structured array (time, delta, torque commands): delta zero, one period of a sine of `amplitude` rad
    (left first), zero again; no motor or brake torque. fmpy interpolates the table linearly."""
    t = np.arange(0.0, stop_time + 0.5 * dt, dt)
    phase = 2.0 * np.pi * frequency * (t - start_time)
    inside = (t >= start_time) & (t <= start_time + 1.0 / frequency)
    table = np.zeros(len(t), dtype=[("time", np.float64), ("delta", np.float64)]
                     + [(name, np.float64) for name in TORQUE_COMMANDS])
    table["time"] = t
    table["delta"] = np.where(inside, amplitude * np.sin(phase), 0.0)
    return table


def simulate_vehicle(show_plot=True, fmu_path=None, stop_time=4.0, step_size=0.001, speed=22.22, mu=0.8,
                     amplitude=0.03, frequency=0.5):
    """Simulate the vehicle FMU alone; returns fmpy's result (a structured array with time and OUTPUTS)."""
    if fmu_path is None:
        fmu_path = ensure_fmus()["EvVehicle"]
    elif not Path(fmu_path).exists():
        raise FileNotFoundError(f"{fmu_path}: no such FMU (build it with `evesc build`)")

    steering = steering_table(stop_time, amplitude, frequency)
    result = simulate_fmu(
        str(fmu_path),
        start_values={"initial_speed": speed, "mu": mu},   # parameters, set before initialisation
        input=steering,                                    # columns named after the FMU's inputs
        output=OUTPUTS,
        stop_time=stop_time,
        step_size=step_size,          # the communication step
        output_interval=step_size,    # fmpy records at this interval (it defaults to something else)
    )

    if show_plot:
        import matplotlib.pyplot as plt
        plot_vehicle(result)
        plt.show()
    return result


def plot_vehicle(result):
    """Yaw rate against steering, and the path on the road plane."""
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7))
    a1.plot(result["time"], np.degrees(result["delta"]), "k", label="road-wheel angle [deg]")
    a1.plot(result["time"], np.degrees(result["yaw_rate"]), label="yaw rate [deg/s]")
    a1.set_xlabel("time [s]")
    a1.legend()
    a1.grid(True, alpha=0.3)
    a1.set_title("EvVehicle.fmu alone under fmpy.simulate_fmu")
    a2.plot(result["x"], result["y"])
    a2.set_xlabel("x [m]")
    a2.set_ylabel("y [m]")
    a2.set_aspect("equal", adjustable="datalim")
    a2.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    res = simulate_vehicle()
    print(f"peak yaw rate {np.max(np.abs(res['yaw_rate'])):.3f} rad/s, end at x = {res['x'][-1]:.1f} m, "
          f"y = {res['y'][-1]:.2f} m")
