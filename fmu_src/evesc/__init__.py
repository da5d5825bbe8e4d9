"""evesc: electronic stability control of a four in-wheel-motor electric car.

The package in layers, lowest first (each imports only from its own layer and the ones below; see the
README's architecture section and tests/test_architecture.py):

- ``native``, ``support``: which physics code runs (compiled or Python), deferred interrupts, safe output files;
- ``physics``: the plant (body, tyre, motor, brake, road, the vehicle and its integrator) and its parameters;
- ``control``: the ESC and the driver, and the sample instants of these sampled blocks;
- ``fmi``: the FMI 2.0 slaves over physics and control, the signal table, building the FMUs;
- ``cosim``: scenarios, the system table, evesc's master, the monolithic reference, SSP, the remote ECU;
- ``analysis``: criteria, plots and reports of runs;
- ``api``, ``procedures`` (compare, FMVSS 126, sweeps, the demo) and ``cli`` on top.

``physics`` and ``control`` import only the standard library, so the FMUs can carry them; numpy and scipy
belong to the monolithic runner and the analysis.
"""

__version__ = "0.1.0"
