"""The monolithic reference from the scenario files: published checks and the FMVSS criteria."""

import json
from pathlib import Path

import numpy as np
import pytest

from evesc import api, cli
from evesc.control.schedule import sample_due

pytestmark = pytest.mark.pure_python

SCENARIOS = Path(__file__).parents[1] / "scenarios"


def test_bicycle_and_coast_down_from_the_command_line(tmp_path):
    for name, key in (("steady_state_bicycle", "bicycle_yaw_rate_error"),
                      ("coast_down", "coast_down_deceleration_error")):
        out = tmp_path / name
        assert cli.main(["run", str(SCENARIOS / f"{name}.toml"), "--mode", "mono", "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["criteria"][key]["value"] < 0.02, summary["criteria"]
        assert summary["passed"]


@pytest.fixture(scope="module")
def sine_runs():
    runs = {}
    for esc in (True, False):
        scn = api.load_scenario(SCENARIOS / "sine_with_dwell.toml", {"esc.enabled": esc})
        runs[esc] = (scn, api.run(scn, mode="mono"))
    return runs


def test_sine_with_dwell_outputs(sine_runs, tmp_path):
    scn, res = sine_runs[True]
    summary = api.write_run(res, scn, tmp_path)
    for name in ("timeseries.csv", "summary.json", "path.png", "speed_radius.png", "yaw_rate.png"):
        assert (tmp_path / name).stat().st_size > 0
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    for column in ("time", "vx", "vy", "yaw_rate", "ax", "ay", "x", "y", "psi", "beta", "steering_wheel_angle",
                   "delta", "omega_fl", "fz_rr", "motor_torque_fl", "brake_torque_rr", "yaw_rate_ref", "beta_ref",
                   "yaw_moment_cmd", "esc_active"):
        assert column in header
    for key in ("scenario", "mode", "step_size", "esc", "duration", "wall_time_s", "real_time_factor",
                "parameters", "metrics", "criteria", "passed"):
        assert key in summary
    assert summary["parameters"]["vehicle"]["mass"] == 1480.0
    # the rows sit on the communication grid
    assert np.allclose(np.diff(res.time), scn.cosim.step)


def test_esc_turns_a_failing_car_into_a_passing_one(sine_runs):
    results = {esc: api.summarize(res, scn) for esc, (scn, res) in sine_runs.items()}
    assert not results[False]["passed"]
    assert results[True]["passed"]
    assert results[True]["metrics"]["max_sideslip"] < results[False]["metrics"]["max_sideslip"]


def test_esc_off_still_computes_references_and_commands_nothing(sine_runs):
    _, res = sine_runs[False]
    assert np.max(np.abs(res["yaw_rate_ref"])) > 0.1
    assert np.all(res["yaw_moment_cmd"] == 0.0) and np.all(res["esc_active"] == 0.0)
    assert np.all(res["brake_torque_cmd_fl"] == 0.0)


def test_ecu_holds_its_commands_between_samples(sine_runs):
    scn, res = sine_runs[True]
    t = res.time
    on_grid = np.isclose((t / scn.esc.sample_time) % 1.0, 0.0, atol=1e-6) | \
        np.isclose((t / scn.esc.sample_time) % 1.0, 1.0, atol=1e-6)
    changes = np.flatnonzero(np.diff(res["yaw_moment_cmd"]) != 0.0) + 1
    assert len(changes) > 10
    assert np.all(on_grid[changes])


def test_sample_schedule():
    assert sample_due(0.0, float("nan"), 0.01)
    assert not sample_due(0.009, 0.0, 0.01)
    assert sample_due(0.01, 0.0, 0.01)
    assert sample_due(3 * 0.1, 0.29, 0.01)  # floating-point multiples still hit the grid
    assert sample_due(0.005, 0.004, 0.0)    # period 0: every call


def test_a_failed_solver_step_is_reported_with_scipy_s_reason(monkeypatch):
    """The divergence report read `solver.message`, which scipy's RK45 does not have (AttributeError)."""
    from scipy.integrate import RK45

    from evesc.cosim import monolithic
    from evesc.cosim.scenario import Scenario

    class Failing(RK45):
        def step(self):
            self.status = "failed"
            return "Required step size is less than spacing between numbers."
    monkeypatch.setattr(monolithic, "RK45", Failing)
    with pytest.raises(monolithic.DivergenceError, match=r"the run diverged at t = 0\.0000 s: .*"
                                                          r"\(Required step size is less than spacing"):
        api.run(Scenario().with_overrides({"duration": 0.1}), mode="mono")
