"""--realtime: the co-simulation takes the simulated time in wall time, and reports its timing."""

import time

import pytest

from evesc import api
from evesc.cosim.scenario import Scenario
from evesc.fmi.build import build_fmus


@pytest.mark.parametrize("factor", [1.0, 2.0])
def test_realtime_pacing(tmp_path, factor):
    build_fmus(tmp_path)
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.5})
    start = time.perf_counter()
    result = api.run(scn, mode="cosim", fmu_dir=tmp_path, realtime=True, realtime_factor=factor)
    wall = time.perf_counter() - start
    expected = scn.duration / factor
    report = api.summarize(result, scn)["realtime"]
    assert abs(report["wall_time_s"] - expected) <= 0.05 * expected
    assert wall >= expected  # never ahead of the wall clock
    for key in ("overruns", "max_lateness_s", "step_time_s"):
        assert key in report
    assert report["step_time_s"]["p50"] <= report["step_time_s"]["max"]
    steps = round(scn.duration / scn.cosim.step)
    wall_step = scn.cosim.step / factor
    times = report["step_time_s"]
    assert report["factor"] == factor
    assert 0.0 < times["p50"] <= times["p95"] <= times["p99"] <= times["max"]
    assert 0.0 < times["mean"] <= times["max"]
    # The step times are the computation between waits: together no longer than the whole run,
    # so on average within the 5 % the wall time may exceed its schedule.
    assert times["mean"] * steps <= report["wall_time_s"] * (1 + 1e-9)
    assert times["mean"] <= 1.05 * wall_step
    # Overruns are counted per step; lateness only comes with an overrun, and a paced run that kept its
    # schedule to 5 % has no step half a run late (a loose bound: a loaded machine may stall a few steps).
    assert isinstance(report["overruns"], int) and 0 <= report["overruns"] <= steps
    assert 0.0 <= report["max_lateness_s"] <= min(report["wall_time_s"], 0.5 * expected)
    assert (report["overruns"] == 0) == (report["max_lateness_s"] == 0.0)
    assert report["simulated_s"] == pytest.approx(scn.duration)
