"""Runs are deterministic, and a run that dies half-way never leaves a complete-looking result."""

import numpy as np
import pytest

from evesc import api, plots
from evesc.fmu_build import build_fmus
from evesc.scenario import Scenario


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
