"""The step plan with a system of four FMUs: the couplings, the recorder and both executors take it as it is.

The FMUs here are small stand-ins whose three step calls (fmi2SetReal, fmi2DoStep, fmi2GetReal) are C
function pointers made with ctypes, so that the C executor calls them as it calls an FMU's, and the Python
executor calls the same functions: both log the same calls, in the same order, with the same values.
"""

import ctypes
from types import SimpleNamespace

import pytest

from evesc.cosim import c_executor, coupling, master
from evesc.cosim.observers import Recorder
from evesc.cosim.system import Fmu, connect

_REAL = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                         ctypes.POINTER(ctypes.c_double))
_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)

# A plant and three sampled blocks; the fourth FMU ("Observer") reads the plant and the second block.
SYSTEM = (
    Fmu("Plant", ("u1", "u2", "u3"), ("x", "v"), None),
    Fmu("First", ("x",), ("u1",), "first"),
    Fmu("Second", ("x", "u1"), ("u2",), "second"),
    Fmu("Observer", ("v", "u2"), ("u3",), "observer"),
)
EVERY = {"Plant": 1, "First": 1, "Second": 2, "Observer": 3}


class StandIn:
    """An FMU-like instance: out = a linear map of (the inputs set, t, h) at each doStep."""

    def __init__(self, fmu: Fmu, weight: float, log: list):
        self.name, self.log, self.weight = fmu.name, log, weight
        self.in_vr = (ctypes.c_uint * len(fmu.inputs))(*range(len(fmu.inputs)))
        self.out_vr = (ctypes.c_uint * len(fmu.outputs))(*range(len(fmu.outputs)))
        self.in_buf = (ctypes.c_double * len(fmu.inputs))()
        self.out_buf = (ctypes.c_double * len(fmu.outputs))()
        self.state = [0.0] * len(fmu.outputs)
        self.held = [0.0] * len(fmu.inputs)
        self.steps = 0
        self._set, self._get, self._step = _REAL(self.c_set), _REAL(self.c_get), _STEP(self.c_step)

    # The C functions (the executor in C calls them through their addresses).
    def c_set(self, component, vr, n, values):
        self.held = [values[i] for i in range(n)]
        self.log.append((self.name, "set", *self.held))
        return 0

    def c_step(self, component, t, h, no_prior):
        self.log.append((self.name, "step", t, h))
        total = sum(self.held)
        self.state = [self.weight * total + 0.25 * s + t * h + i for i, s in enumerate(self.state)]
        return 0

    def c_get(self, component, vr, n, values):
        for i in range(n):
            values[i] = self.state[i]
        self.log.append((self.name, "get"))
        return 0

    def raw_calls(self):
        def address(function):
            return ctypes.cast(function, ctypes.c_void_p).value
        return 0, address(self._set), address(self._get), address(self._step)

    # The Python executor's calls, as Component makes them: the same functions.
    def set_inputs(self):
        self._set(None, self.in_vr, len(self.in_vr), self.in_buf)

    def step(self, t, h):
        self.steps += 1
        self._step(None, t, h, 1)

    def get_outputs(self):
        self._get(None, self.out_vr, len(self.out_vr), self.out_buf)


def run(kind, in_c: bool, n_steps: int = 12, h: float = 0.1):
    log: list = []
    comps = {fmu.name: StandIn(fmu, 0.5 + 0.1 * n, log) for n, fmu in enumerate(SYSTEM)}
    the_coupling = kind(comps, 0, EVERY, h, fmus=SYSTEM, connections=connect(SYSTEM))
    recorder = Recorder(comp.out_buf for comp in comps.values())
    pending = SimpleNamespace(check=lambda: None)
    master.run_fixed(the_coupling, recorder, [], n_steps, h, pending, c_executor.available() if in_c else None)
    return bytes(b"".join(recorder.rows)), log, {name: comp.steps for name, comp in comps.items()}


@pytest.mark.parametrize("kind", [coupling.GaussSeidel, coupling.Jacobi])
def test_a_fourth_fmu_runs_through_the_couplings_and_the_recorder_unchanged(kind):
    """Every FMU of the table takes its place in the plan by its index: the fourth one is routed, set,
    stepped over its own period (3 steps) and recorded, in the coupling's order."""
    rows, log, steps = run(kind, in_c=False)
    width = 1 + sum(len(fmu.outputs) for fmu in SYSTEM)
    assert len(rows) == 13 * width * 8   # the rows of 0 and of the 12 steps: time and five outputs
    # Stepped at its instants 0, 3 H, ..., over its period; Gauss-Seidel also at the last point (12 H).
    observer_steps = [entry[2:] for entry in log if entry[:2] == ("Observer", "step")]
    instants = range(0, 13, 3) if kind is coupling.GaussSeidel else range(0, 12, 3)
    assert observer_steps == [pytest.approx((k * 0.1, 0.3)) for k in instants]
    assert steps == {"Plant": 12, "First": 13 if kind is coupling.GaussSeidel else 12,
                     "Second": 7 if kind is coupling.GaussSeidel else 6, "Observer": len(instants)}
    # The fourth FMU reads the plant's second output and the second block's output (its wiring).
    first_set = next(entry for entry in log if entry[:2] == ("Observer", "set"))
    assert len(first_set) == 4


@pytest.mark.skipif(c_executor.available() is None, reason="no C executor here: the Python one runs")
@pytest.mark.parametrize("kind", [coupling.GaussSeidel, coupling.Jacobi])
def test_the_c_executor_runs_the_four_fmu_plan_as_the_python_one(kind):
    in_python, in_c = run(kind, in_c=False), run(kind, in_c=True)
    assert in_c[1] == in_python[1]   # the same calls, in the same order, with the same values
    assert in_c[0] == in_python[0]   # the same rows, to the bit
    assert in_c[2] == in_python[2]


# --------------------------------------------------------------------------- a fourth FMU, built

@pytest.fixture(scope="module")
def yaw_peak_fmu(tmp_path_factory):
    """tests/fmus/yaw_peak_slave.py built into an FMU as evesc builds its own (build_fmus: the bundled
    package, the build record, the loader)."""
    from pathlib import Path

    from evesc.fmi.build import build_fmus
    script = Path(__file__).with_name("fmus") / "yaw_peak_slave.py"
    return build_fmus(tmp_path_factory.mktemp("yaw_peak"), native=False, slaves={"YawPeak": script})["YawPeak"]


def test_the_fourth_fmu_is_built_as_evescs_own(built_fmus, yaw_peak_fmu):
    """The same FMU layout as evesc's own: the build record, the bundled package and, where evesc's FMUs
    have it, the loader in front of pythonfmu's wrapper."""
    import zipfile
    from pathlib import Path

    from evesc.fmi import build, provenance

    def members(path, model):
        names = set(zipfile.ZipFile(path).namelist())
        binaries = f"binaries/{provenance.LOADER_PLATFORM}/{model}"
        return (f"resources/{provenance.BUILD_INFO_FILE}" in names, "resources/evesc/__init__.py" in names,
                f"{binaries}.so" in names, f"{binaries}{build.WRAPPER_SUFFIX}.so" in names)
    assert members(yaw_peak_fmu, "YawPeak") == members(Path(built_fmus) / "EvVehicle.fmu", "EvVehicle")
    assert members(yaw_peak_fmu, "YawPeak")[:3] == (True, True, True)


def test_build_fmus_with_other_slaves_needs_a_destination():
    from pathlib import Path

    from evesc.fmi.build import BuildError, build_fmus
    with pytest.raises(BuildError, match=r"needs dest"):
        build_fmus(slaves={"YawPeak": Path(__file__).with_name("fmus") / "yaw_peak_slave.py"})


@pytest.mark.parametrize("coupling_name", ["gauss-seidel", "jacobi"])
def test_a_fourth_fmu_in_the_system_table_cosimulates_with_the_three(built_fmus, yaw_peak_fmu, coupling_name):
    """The master takes a system of four: the three FMUs' results stay as they were to the bit, and the
    fourth block's column is what it computes from the plant's yaw rate, in C and in Python alike."""
    import numpy as np

    from evesc.cosim.scenario import Scenario
    from evesc.cosim.system import CONNECTIONS, FMUS, System
    fmus = (*FMUS, Fmu("YawPeak", ("yaw_rate",), ("peak_yaw_rate",), "driver"))
    system = System(fmus, connect(fmus), {"YawPeak": yaw_peak_fmu})
    assert len(system.connections) == len(CONNECTIONS) + 1
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.5, "cosim.coupling": coupling_name})
    three = master.simulate(scn, fmu_dir=built_fmus)
    four = master.simulate(scn, fmu_dir=built_fmus, system=system)
    in_python = master.simulate(scn, fmu_dir=built_fmus, system=system, executor="python")
    assert four.columns == (*three.columns, "peak_yaw_rate")
    assert four.data[:, :-1].tobytes() == three.data.tobytes()
    assert four.data.tobytes() == in_python.data.tobytes()
    assert four.extra["fmu_steps"] == three.extra["fmu_steps"] + three.extra["steps"] + (
        coupling_name == "gauss-seidel")   # the driver's period is H here: a doStep at every point
    magnitude = np.abs(four["yaw_rate"])
    if coupling_name == "gauss-seidel":   # it samples the plant's outputs of the same point
        assert np.array_equal(four["peak_yaw_rate"], np.maximum.accumulate(magnitude))
    else:   # it steps from the plant's outputs of the point before
        assert np.array_equal(four["peak_yaw_rate"][1:], np.maximum.accumulate(magnitude)[:-1])


def test_a_system_fmu_without_a_file_is_named(built_fmus):
    from evesc.cosim.scenario import Scenario
    from evesc.cosim.system import FMUS, System
    fmus = (*FMUS, Fmu("YawPeak", ("yaw_rate",), ("peak_yaw_rate",), "driver"))
    with pytest.raises(master.CosimError, match=r"^YawPeak: no FMU file for it \(System.paths names none\)$"):
        master.simulate(Scenario(name="sine_with_dwell").with_overrides({"duration": 0.01}), fmu_dir=built_fmus,
                        system=System(fmus, connect(fmus)))
