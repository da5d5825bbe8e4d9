"""evesc compare: the observed orders of the coupling error agree with theory on a smooth closed loop."""

import json
from pathlib import Path

import pytest

from evesc import api
from evesc.fmi.build import build_fmus
from evesc.procedures.compare import NOISE_FLOOR, NOISE_FLOORS, compare, observed_order

SCENARIOS = Path(__file__).parents[1] / "scenarios"


def test_observed_order_of_a_power_law():
    steps = [0.001, 0.002, 0.004]
    assert observed_order(steps, [3.0 * h ** 2 for h in steps]) == pytest.approx(2.0)
    assert observed_order(steps, [1e-12, 1e-12, 1e-12]) is None   # solver noise only


def test_each_metric_has_its_own_noise_floor():
    assert set(NOISE_FLOORS) == {"yaw_rate_max_error", "lateral_position_max_error"}
    assert NOISE_FLOORS["yaw_rate_max_error"] == NOISE_FLOOR
    steps = [0.001, 0.002, 0.004]
    errs = [5e-8 * (h / 0.001) ** 2 for h in steps]   # 5e-8, 2e-7, 8e-7
    assert observed_order(steps, errs, noise_floor=1e-9) == pytest.approx(2.0)   # all three points
    assert observed_order(steps, errs, noise_floor=1e-6) is None                 # all below the floor
    assert observed_order(steps, errs) == observed_order(steps, errs, noise_floor=NOISE_FLOOR)


def test_zero_order_hold_is_first_order_and_linear_extrapolation_second(tmp_path):
    fmus = tmp_path / "fmus"
    build_fmus(fmus)
    scn = api.load_scenario(SCENARIOS / "smooth_sine.toml", ["duration=2.4"])
    report = compare(scn, tmp_path / "cmp", steps=[0.002, 0.004, 0.008], fmu_dir=fmus,
                     couplings=("jacobi",), orders=(0, 1), variants=("continuous",))
    orders = report["observed_order_continuous_esc"]
    assert 0.85 < orders["jacobi/0"] < 1.15, orders
    assert 1.75 < orders["jacobi/1"] < 2.25, orders
    on_disk = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    for run in on_disk["runs"]:
        for key in ("step_size", "coupling", "extrapolation", "yaw_rate_max_error", "lateral_position_max_error",
                    "wall_time_s"):
            assert key in run
    assert (tmp_path / "cmp" / "error_vs_step_continuous.png").stat().st_size > 0
    assert "order" in (tmp_path / "cmp" / "report.md").read_text()
