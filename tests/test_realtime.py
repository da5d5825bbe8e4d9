"""--realtime: the co-simulation takes the simulated time in wall time, and reports its timing."""

import time

import pytest

from evesc import api
from evesc.fmu_build import build_fmus
from evesc.scenario import Scenario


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
    assert report["simulated_s"] == pytest.approx(scn.duration)
