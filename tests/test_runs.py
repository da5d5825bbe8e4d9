"""Runs are deterministic, and a run that dies half-way never leaves a complete-looking result."""

import numpy as np
import pytest

from evesc import api
from evesc.analysis import plots
from evesc.cosim.scenario import Scenario
from evesc.fmi.build import build_fmus


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


@pytest.mark.parametrize("mode", ["cosim", "mono"])
def test_the_same_inputs_give_bitwise_equal_outputs(fmus, mode):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 2.5})
    a = api.run(scn, mode=mode, fmu_dir=fmus)
    b = api.run(scn, mode=mode, fmu_dir=fmus)
    assert a.data.shape == b.data.shape
    assert np.array_equal(a.data, b.data)


def test_demo_report_takes_the_limits_from_the_criteria_and_lists_the_plots_it_finds(tmp_path):
    from evesc.analysis import criteria
    from evesc.procedures import demo
    criterion = {"yaw_ratio_1s": {"value": 0.1, "pass": True}, "yaw_ratio_1_75s": {"value": None, "pass": False},
                 "lateral_displacement": {"value": 2.5, "pass": True}}
    summaries = {"mono, ESC on": {"criteria": criterion, "passed": False, "wall_time_s": 1.0}}
    agreement = {"on": {"yaw_rate_max_error": 1e-3, "peak_yaw_rate_mono": 0.5, "lateral_position_max_error": 0.01}}
    (tmp_path / "path.png").write_bytes(b"png")
    text = demo._report_markdown(Scenario(name="sine_with_dwell"), summaries, agreement, tmp_path)
    assert f"(<= {criteria.YAW_RATIO_1S_LIMIT:.2f})" in text and f"(<= {criteria.YAW_RATIO_1_75S_LIMIT:.2f})" in text
    assert f"BOS+{criteria.LATERAL_DISPLACEMENT_TIME:.2f} s (>= {criteria.LATERAL_DISPLACEMENT_LIMIT:.2f} m)" in text
    assert "| mono, ESC on | 0.100 | n/a | 2.50 m | FAIL |" in text
    assert "](path.png)" in text and "yaw_rate.png" not in text   # only the plots that were written
    assert "## Plots" in text and "0.200%" in text


def test_a_run_killed_while_writing_leaves_no_summary(tmp_path, monkeypatch):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 0.5})
    result = api.run(scn, mode="mono")
    api.write_run(result, scn, tmp_path)
    assert (tmp_path / "summary.json").exists()

    def die(*args, **kwargs):
        raise KeyboardInterrupt  # as if the run were killed while plotting
    monkeypatch.setattr(plots, "run_plots", die)
    with pytest.raises(KeyboardInterrupt):
        api.write_run(result, scn, tmp_path)
    # the old summary is gone (the directory is being rewritten) and no half-written file remains
    assert not (tmp_path / "summary.json").exists()
    assert not list(tmp_path.glob("*.part")) and not list(tmp_path.glob(".*.part*"))
    assert (tmp_path / "timeseries.csv").read_text().count("\n") == len(result.time) + 1
