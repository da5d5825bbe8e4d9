"""The example scripts in scenarios/ (FMPy-style: a function with show_plot that returns its results).

Each script is imported by its path and run with show_plot=False against FMUs built into a temporary folder;
the assertions are physical facts about what it returns. The plotting code runs once under Agg.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from evesc import api
from evesc.analysis import criteria
from evesc.fmi.build import build_fmus
from evesc.fmi.provenance import check_fmu_hash

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"evesc_example_{name}", SCENARIOS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="module")
def fmu_dir(fmus):
    return fmus["EvVehicle"].parent


@pytest.fixture(scope="module")
def alone():
    return load_script("vehicle_fmu_alone")


@pytest.fixture(scope="module")
def closed():
    return load_script("closed_loop")


@pytest.fixture(scope="module")
def modes():
    return load_script("cosim_vs_mono")


@pytest.fixture(scope="module")
def vehicle_result(alone, fmus):
    return alone.simulate_vehicle(show_plot=False, fmu_path=fmus["EvVehicle"])


@pytest.fixture(scope="module")
def esc_on(closed, fmu_dir):
    return closed.run_closed_loop(show_plot=False, fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def jacobi(modes, fmu_dir):
    return modes.compare_modes(show_plot=False, step=0.001, coupling="jacobi", fmu_dir=fmu_dir)


@pytest.fixture(autouse=True)
def no_figures_left():
    plt.close("all")
    yield
    plt.close("all")


# --------------------------------------------------------------------------- the vehicle FMU alone

def test_vehicle_alone_steering_table_is_a_structured_array(alone):
    table = alone.steering_table(stop_time=4.0)
    assert table.dtype.names[:2] == ("time", "delta")
    assert table["time"][0] == 0.0 and table["time"][-1] == pytest.approx(4.0)
    assert table["delta"].max() == pytest.approx(0.03, rel=1e-3) and table["delta"].min() < 0.0
    assert np.argmax(table["delta"]) < np.argmin(table["delta"])   # left first


def test_vehicle_alone_left_steer_gives_positive_yaw_rate(vehicle_result):
    r = vehicle_result
    t, delta, yaw_rate = r["time"], r["delta"], r["yaw_rate"]
    assert np.allclose(np.diff(t), 0.001)   # output_interval = step_size
    assert yaw_rate[0] == 0.0 and r["y"][0] == 0.0
    left = (t > 0.6) & (t < 1.4)            # the first half-wave: delta > 0
    right = (t > 1.6) & (t < 2.4)
    assert np.all(delta[left] > 0) and np.all(delta[right] < 0)
    assert yaw_rate[left].max() > 0.1 and yaw_rate[right].min() < -0.1
    assert t[np.argmax(yaw_rate)] < t[np.argmin(yaw_rate)]
    assert np.all(r["ay"][left][yaw_rate[left] > 0.05] > 0)     # turning left pushes the car to the left
    assert r["y"][-1] > 1.0                                    # a lane change to the left, then straight on
    assert abs(r["yaw_rate"][-1]) < 0.01
    assert 20.0 < r["vx"][-1] < 22.22                          # coasting from the initial speed


def test_vehicle_alone_takes_parameters_as_start_values(alone, fmus, vehicle_result):
    slow = alone.simulate_vehicle(show_plot=False, fmu_path=fmus["EvVehicle"], stop_time=2.0, speed=10.0)
    assert slow["vx"][0] == pytest.approx(10.0)
    assert slow["x"][-1] < 0.5 * vehicle_result["x"][len(slow["x"]) - 1]


def test_vehicle_alone_refuses_a_missing_fmu(alone, tmp_path):
    with pytest.raises(FileNotFoundError):
        alone.simulate_vehicle(show_plot=False, fmu_path=tmp_path / "EvVehicle.fmu")


# --------------------------------------------------------------------------- the closed loop

def test_closed_loop_with_esc_passes_fmvss126(esc_on, closed):
    scn = api.load_scenario(closed.HERE / "sine_with_dwell.toml")
    found = criteria.criteria(esc_on, scn)
    assert set(found) >= {"yaw_ratio_1s", "yaw_ratio_1_75s", "lateral_displacement"}
    assert all(c["pass"] for c in found.values()), found
    assert esc_on.mode == "cosim" and esc_on.time[-1] == pytest.approx(scn.duration)
    assert np.max(np.abs(esc_on["yaw_moment_cmd"])) > 100.0   # the controller really intervened


def test_closed_loop_prints_a_criterion_it_cannot_evaluate_as_n_a(closed, fmu_dir, capsys):
    # 2.5 s ends before COS + 1 s: the yaw ratios have no value (None); BOS + 1.07 s is inside the run, so the
    # lateral displacement has one.
    short = closed.run_closed_loop(show_plot=False, fmu_dir=fmu_dir, settings=["duration=2.5"])
    scn = api.load_scenario(closed.HERE / "sine_with_dwell.toml", ["duration=2.5"])
    found = criteria.criteria(short, scn)
    assert found["yaw_ratio_1s"]["value"] is None and found["lateral_displacement"]["value"] is not None
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert "n/a" in lines["yaw_ratio_1s"] and "FAIL" in lines["yaw_ratio_1s"]
    assert "n/a" in lines["yaw_ratio_1_75s"]
    assert "n/a" not in lines["lateral_displacement"]


def test_closed_loop_without_esc_fails_the_yaw_ratios(closed, fmu_dir, esc_on):
    off = closed.run_closed_loop(show_plot=False, esc=False, fmu_dir=fmu_dir)
    scn = api.load_scenario(closed.HERE / "sine_with_dwell.toml", ["esc.enabled=false"])
    found = criteria.criteria(off, scn)
    assert not found["yaw_ratio_1_75s"]["pass"]
    assert np.all(off["yaw_moment_cmd"] == 0.0)
    # Without ESC the car keeps yawing after the steering stops.
    late = off.time > 4.7
    assert np.max(np.abs(off["yaw_rate"][late])) > np.max(np.abs(esc_on["yaw_rate"][late]))


# --------------------------------------------------------------------------- co-simulation against monolithic

def test_jacobi_at_1ms_is_close_to_mono_but_not_identical(jacobi):
    peak = jacobi["peak_yaw_rate"]
    assert peak > 0.3
    assert 1e-6 * peak < jacobi["yaw_rate_max_error"] < 0.02 * peak
    assert 1e-6 < jacobi["lateral_position_max_error"] < 0.1
    assert jacobi["cosim"].mode == "cosim" and jacobi["mono"].mode == "mono"
    np.testing.assert_allclose(jacobi["cosim"].time, jacobi["mono"].time, rtol=0, atol=1e-12)   # grid k * H


def test_gauss_seidel_at_the_ecu_period_matches_mono(modes, fmu_dir, jacobi):
    # Driver and ECU sampled at H = 1 ms in Gauss-Seidel order see what the monolithic run's samplers see:
    # what is left is solver error.
    gs = modes.compare_modes(show_plot=False, step=0.001, coupling="gauss-seidel", fmu_dir=fmu_dir)
    assert gs["yaw_rate_max_error"] < 1e-6 * gs["peak_yaw_rate"] < jacobi["yaw_rate_max_error"]


def test_compare_modes_reports_what_evesc_compare_records(jacobi):
    from evesc.procedures.compare import errors
    expected = errors(jacobi["cosim"], jacobi["mono"])
    assert {k: jacobi[k] for k in expected} == expected
    t, mono = jacobi["cosim"].time, jacobi["mono"]
    assert jacobi["yaw_rate_max_error"] == np.max(np.abs(jacobi["cosim"]["yaw_rate"]
                                                         - np.interp(t, mono.time, mono["yaw_rate"])))
    assert jacobi["lateral_position_max_error"] == np.max(np.abs(jacobi["cosim"]["y"]
                                                                 - np.interp(t, mono.time, mono["y"])))


# --------------------------------------------------------------------------- the scripts' plumbing

def test_ensure_fmus_builds_missing_fmus(alone, closed, modes, tmp_path):
    assert alone.ensure_fmus is closed.ensure_fmus is modes.ensure_fmus   # one function, evesc's
    paths = alone.ensure_fmus(tmp_path)
    assert set(paths) == {"EvVehicle", "EscController", "Driver"}
    for path in paths.values():
        check_fmu_hash(path)
    assert alone.ensure_fmus(tmp_path) == paths   # up to date: nothing rebuilt


def test_show_plot_false_opens_no_figure(alone, fmus):
    alone.simulate_vehicle(show_plot=False, fmu_path=fmus["EvVehicle"], stop_time=0.05)
    assert plt.get_fignums() == []


def test_plots_draw_under_agg(alone, closed, modes, vehicle_result, esc_on, jacobi):
    for fig in (alone.plot_vehicle(vehicle_result), closed.plot_closed_loop(esc_on, "ESC on"),
                modes.plot_comparison(jacobi["cosim"], jacobi["mono"], "jacobi")):
        assert fig.axes and all(ax.lines for ax in fig.axes)
        fig.canvas.draw()


def test_show_plot_true_calls_show(alone, fmus, monkeypatch):
    shown = []
    monkeypatch.setattr(plt, "show", lambda *a, **k: shown.append(True))
    alone.simulate_vehicle(show_plot=True, fmu_path=fmus["EvVehicle"], stop_time=0.05)
    assert shown == [True] and len(plt.get_fignums()) == 1
    assert matplotlib.get_backend().lower() == "agg"   # the backend this test session chose, untouched


def test_scripts_and_evesc_leave_the_users_matplotlib_backend_alone(tmp_path):
    # Why the scripts need not save and restore the backend: evesc draws on Figure objects, never on pyplot.
    code = f"""
import importlib.util, sys
import matplotlib
for name in ("vehicle_fmu_alone", "closed_loop", "cosim_vs_mono"):
    spec = importlib.util.spec_from_file_location(name, {str(SCENARIOS)!r} + "/" + name + ".py")
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
from evesc import api
from evesc.analysis import plots
from evesc.procedures import compare, sweep
scn = api.load_scenario({str(SCENARIOS / "sine_with_dwell.toml")!r}, ["duration=0.2"])
api.write_run(api.run(scn, mode="mono"), scn, {str(tmp_path / "run")!r})
rows = [{{"road.mu": str(mu), "driver.amplitude": str(a), "passed": "true"}} for mu in (0.5, 1.0) for a in (1, 2)]
from pathlib import Path
sweep.robustness_map(rows, {{"road.mu": [0.5, 1.0], "driver.amplitude": [1, 2]}}, Path({str(tmp_path)!r}))
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules
"""
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "MPLBACKEND": "svg"})
    assert (tmp_path / "run" / "path.png").stat().st_size > 0 and (tmp_path / "robustness_map.png").exists()
