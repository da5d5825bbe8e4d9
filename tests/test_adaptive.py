"""The adaptive communication step: rollback through FMU state get/set, fewer steps at equal accuracy."""

from pathlib import Path

import numpy as np
import pytest

from evesc import api
from evesc.fmi.build import build_fmus

SCENARIOS = Path(__file__).parents[1] / "scenarios"


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    fmus = tmp_path_factory.mktemp("fmus")
    build_fmus(fmus)
    base = api.load_scenario(SCENARIOS / "smooth_sine.toml",
                             {"esc.sample_time": 0.0, "driver.sample_time": 0.0, "duration": 3.0})
    mono = api.run(base.with_overrides({"cosim.step": 0.0005}), mode="mono")
    return fmus, base, mono


def yaw_error(res, mono):
    return float(np.max(np.abs(res["yaw_rate"] - np.interp(res.time, mono.time, mono["yaw_rate"]))))


def test_adaptive_step_beats_the_fixed_step_of_the_same_accuracy(setup):
    fmus, base, mono = setup
    fixed_h = 0.002
    fixed = api.run(base.with_overrides({"cosim.step": fixed_h}), mode="cosim", fmu_dir=fmus)
    e_fixed = yaw_error(fixed, mono)
    adaptive = api.run(base.with_overrides({"cosim.adaptive": True, "cosim.tolerance": 1e-3}), mode="cosim",
                       fmu_dir=fmus)
    e_adaptive = yaw_error(adaptive, mono)
    assert e_adaptive < e_fixed
    # Zero-order hold is first order (test_compare): the fixed step of the same accuracy is H e_a / e_f.
    fixed_steps_needed = base.duration / (fixed_h * e_adaptive / e_fixed)
    assert adaptive.extra["steps"] < fixed_steps_needed
    assert adaptive.extra["step_size_max"] > 5 * adaptive.extra["step_size_min"]  # it really adapts
    assert np.all(np.diff(adaptive.time) > 0) and adaptive.time[-1] == pytest.approx(base.duration)
    # doSteps made: every attempt steps the three FMUs over H, then twice over H / 2; the last point samples.
    attempts = adaptive.extra["steps"] + adaptive.extra["rejected_steps"]
    assert adaptive.extra["fmu_steps"] == 3 * 3 * attempts + 2


def test_a_tighter_tolerance_gives_a_smaller_error(setup):
    fmus, base, mono = setup
    errs = [yaw_error(api.run(base.with_overrides({"cosim.adaptive": True, "cosim.tolerance": tol}),
                              mode="cosim", fmu_dir=fmus), mono) for tol in (1e-2, 1e-3)]
    assert errs[1] < 0.5 * errs[0]
