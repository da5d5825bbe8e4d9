"""The exported SSP in other tools: fmpy reads it, libcosim (Open Simulation Platform) runs it.

libcosim's fixed-step algorithm is Jacobi with an initial exchange iterated in initialization mode, the
semantics of `evesc run --coupling jacobi`: the two must agree. The one difference is how the communication
points are computed: libcosim counts integer nanoseconds (t = k * 1000000 ns, converted to k / 1000 s),
evesc multiplies (t = k * 0.001), and the two doubles differ in the last bit for about one point in eight.
With a step that is exact in both (1/512 s = 1953125 ns) the runs are bit-for-bit identical.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd

from evesc import api
from evesc.cosim.ssp import export_ssp, read_experiment, read_parameter_bindings, run_with_libcosim
from evesc.cosim.system import FMU_NAMES, parameter_values
from evesc.fmi.build import build_fmus
from evesc.fmi.provenance import StaleFmuError

SCENARIO = "scenarios/sine_with_dwell.toml"
SETTINGS = ["cosim.coupling=jacobi"]   # the whole manoeuvre (6 s): ESC intervenes from t = 1.01 s


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmus")
    build_fmus(path)
    return path


@pytest.fixture(scope="module")
def scn():
    return api.load_scenario(SCENARIO, SETTINGS)


@pytest.fixture(scope="module")
def ssp_file(scn, fmu_dir, tmp_path_factory):
    return export_ssp(scn, tmp_path_factory.mktemp("ssp") / "sine_with_dwell.ssp", fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def libcosim():
    return pytest.importorskip("libcosimpy")


@pytest.fixture(scope="module")
def libcosim_run(libcosim, ssp_file):
    return run_with_libcosim(ssp_file)


@pytest.fixture(scope="module")
def jacobi_run(scn, fmu_dir):
    return api.run(scn, mode="cosim", fmu_dir=fmu_dir)


def path_length(x, y) -> float:
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


# --------------------------------------------------------------------------- the .ssd as other readers see it

def test_fmpy_reads_the_ssd(ssp_file, scn):
    ssd = read_ssd(str(ssp_file))   # validates against the SSP 1.0 schema
    elements = {e.name: e for e in ssd.system.elements}
    assert set(elements) == set(FMU_NAMES)
    assert all(e.source == f"resources/{name}.fmu" for name, e in elements.items())
    assert len(ssd.system.connections) == 23   # 9 plant inputs, 10 ECU inputs, 4 driver inputs
    connectors = {(name, c.name): c.kind for name, e in elements.items() for c in e.connectors}
    for c in ssd.system.connections:
        assert connectors[(c.startElement, c.startConnector)] == "output"
        assert connectors[(c.endElement, c.endConnector)] == "input"
        assert c.startConnector == c.endConnector   # every input has the name of the output that feeds it
    expected = parameter_values(scn)
    kinds = {float: "Real", bool: "Boolean", str: "String"}
    parse = {"Real": float, "Boolean": lambda v: v == "true", "String": str}
    for name, element in elements.items():
        (binding,) = element.parameterBindings
        (pset,) = binding.parameterValues
        values = {p.name: (p.type, p.value) for p in pset.parameters}   # fmpy keeps the value text
        assert set(values) == set(expected[name])
        for key, want in expected[name].items():
            kind, text = values[key]
            assert kind == kinds[type(want)], (name, key, kind)
            assert parse[kind](text) == want, (name, key, text, want)
    assert float(dict((p.name, p.value) for p in elements["EvVehicle"].parameterBindings[0]
                      .parameterValues[0].parameters)["mu"]) == scn.road.mu

def test_ssd_uses_the_literal_prefixes_libcosim_matches(ssp_file):
    # libcosim parses the .ssd with boost::property_tree, which matches element names with their prefixes
    # ("ssd:Component", "ssv:Real", "osp:FixedStepAlgorithm") rather than by namespace.
    with zipfile.ZipFile(ssp_file) as archive:
        text = archive.read("SystemStructure.ssd").decode()
    for tag in ("<ssd:SystemStructureDescription", "<ssd:Elements>", "<ssd:Connector ", "<ssc:Real",
                "<ssd:ParameterValues>", "<ssv:ParameterSet", "<ssv:Parameters>", "<ssd:Connections>",
                "<ssd:DefaultExperiment", '<ssc:Annotation type="com.opensimulationplatform"',
                "<osp:Algorithm>", "<osp:FixedStepAlgorithm"):
        assert tag in text, tag


def test_experiment_and_bindings_read_back(ssp_file, scn):
    assert read_experiment(ssp_file) == {"start_time": 0.0, "stop_time": scn.duration, "step_size": scn.cosim.step}
    assert read_parameter_bindings(ssp_file) == parameter_values(scn)


# --------------------------------------------------------------------------- libcosim runs it

def test_libcosim_applies_every_binding(libcosim_run, scn):
    # run_with_libcosim already raises on any difference; check the read-back values explicitly too.
    params = libcosim_run.parameters
    expected = parameter_values(scn)
    for name in FMU_NAMES:
        for key, want in expected[name].items():
            assert params[name][key] == want, (name, key)
    assert params["EvVehicle"]["mu"] == 0.8 and params["Driver"]["maneuver"] == "sine_with_dwell"
    assert params["EscController"]["enabled"] is True


def test_libcosim_steps_on_the_communication_grid(libcosim_run, jacobi_run, scn):
    n = int(round(scn.duration / scn.cosim.step))
    assert libcosim_run.step_size == scn.cosim.step
    assert len(libcosim_run["time"]) == n + 1 == len(jacobi_run.time)
    # Stamps are integer nanoseconds: k / 1000 s, evesc's k * 0.001 s: the same up to one ulp.
    np.testing.assert_allclose(libcosim_run["time"], jacobi_run.time, rtol=0, atol=1e-15)
    assert libcosim_run["x"][0] == jacobi_run["x"][0] == 0.0   # row 0: the initial values, as in evesc


def test_libcosim_reproduces_evesc_jacobi(libcosim_run, jacobi_run):
    lc, ev = libcosim_run, jacobi_run
    length = path_length(ev["x"], ev["y"])
    end_error = float(np.hypot(lc["x"][-1] - ev["x"][-1], lc["y"][-1] - ev["y"][-1]))
    assert end_error < 1e-3 * length, f"end position differs by {end_error:.3g} m over {length:.1f} m"
    peak = float(np.max(np.abs(ev["yaw_rate"])))
    assert peak > 0.3   # the manoeuvre really turns the car
    yaw_error = float(np.max(np.abs(lc["yaw_rate"] - ev["yaw_rate"])))
    # Measured: ~1e-14 rad/s (time stamp round-off only). A looser bound than that, still far below anything a
    # different coupling (initial exchange, Gauss-Seidel order, a one-step shift) would give (~1e-3 rad/s).
    assert yaw_error < 1e-8 * peak, f"yaw rate differs by {yaw_error:.3g} rad/s"
    for name in ("yaw_moment_cmd", "delta", "brake_torque_fl", "vx"):
        scale = max(1.0, float(np.max(np.abs(ev[name]))))
        assert np.max(np.abs(lc[name] - ev[name])) < 1e-8 * scale, name


def test_exact_time_stamps_give_identical_runs(libcosim, fmu_dir, tmp_path):
    # 1/512 s = 1953125 ns exactly, and k * (1/512) is exact in binary: both tools see the same times.
    step = 1.0 / 512.0
    scn = api.load_scenario(SCENARIO, SETTINGS + [f"cosim.step={step!r}"])
    lc = run_with_libcosim(export_ssp(scn, tmp_path / "exact.ssp", fmu_dir=fmu_dir),
                           variables=["x", "y", "yaw_rate", "yaw_moment_cmd"])
    ev = api.run(scn, mode="cosim", fmu_dir=fmu_dir)
    assert np.array_equal(lc["time"], ev.time)
    for name in ("x", "y", "yaw_rate", "yaw_moment_cmd"):
        assert np.array_equal(lc[name], ev[name]), name


def test_libcosim_uses_the_bound_friction(libcosim, libcosim_run, fmu_dir, tmp_path):
    scn = api.load_scenario(SCENARIO, SETTINGS + ["road.mu=0.3"])
    low = run_with_libcosim(export_ssp(scn, tmp_path / "low_mu.ssp", fmu_dir=fmu_dir),
                            variables=["x", "y", "yaw_rate", "ay"])
    assert low.parameters["EvVehicle"]["mu"] == 0.3
    # On mu = 0.3 the car cannot turn as hard: less lateral acceleration, a different path.
    assert np.max(np.abs(low["ay"])) < 0.35 * 9.81 < np.max(np.abs(libcosim_run["ay"]))
    assert abs(low["y"][-1] - libcosim_run["y"][-1]) > 0.5


def _rewritten(archive: bytes, edits: dict) -> bytes:
    """A copy of a zip archive (as bytes) with the members named in `edits` passed through their function."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(archive)) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, edits[item.filename](data) if item.filename in edits else data)
    return out.getvalue()


def test_a_binding_libcosim_cannot_apply_is_an_error(libcosim, ssp_file, tmp_path):
    # libcosim only logs a warning for a binding it cannot apply; run_with_libcosim turns that into an error.
    broken = tmp_path / "broken.ssp"
    broken.write_bytes(_rewritten(ssp_file.read_bytes(), {"SystemStructure.ssd": lambda data: data.replace(
        b'<ssv:Parameter name="mu">', b'<ssv:Parameter name="mu_typo">', 1)}))
    with pytest.raises(RuntimeError, match="mu_typo"):
        run_with_libcosim(broken, duration=0.01, variables=["x"], log_level="error")


def _zeroed_hash(model_description: bytes) -> bytes:
    text = model_description.decode()
    start = text.index('name="physics_hash"')
    at = text.index('start="', start) + len('start="')
    return (text[:at] + "0" * 12 + text[at + 12:]).encode()


def test_a_stale_fmu_in_the_ssp_is_refused(libcosim, ssp_file, tmp_path):
    # The FMUs run on the host's evesc (docs/fmi_notes.md): one built from other sources would silently run other code.
    stale = tmp_path / "stale.ssp"
    stale.write_bytes(_rewritten(ssp_file.read_bytes(), {"resources/Driver.fmu": lambda fmu: _rewritten(
        fmu, {"modelDescription.xml": _zeroed_hash})}))
    with pytest.raises(StaleFmuError, match="Driver.fmu"):
        run_with_libcosim(stale, duration=0.01, variables=["x"])
