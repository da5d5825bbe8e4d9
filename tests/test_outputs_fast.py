"""What `evesc run` writes fast is what it wrote before: the CSV reads back to the very same floats in the
same text, an output interval keeps every n-th row, and a run without plots shows none."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evesc.cosim.results import Result, output_every, write_csv

ROOT = Path(__file__).resolve().parents[1]


def _slow_csv(result: Result) -> str:
    """The plain writer, one repr per value: the text the fast one must match."""
    lines = [",".join(result.columns)]
    lines += [",".join(repr(float(v)) for v in row) for row in result.data]
    return "\n".join(lines) + "\n"


def test_the_csv_is_the_same_text_as_one_repr_per_value(tmp_path):
    rng = np.random.default_rng(3)
    data = rng.normal(size=(50, 6)) * 10.0 ** rng.integers(-300, 300, size=(50, 6))
    data[0] = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324]
    data[1] = [1.0, 0.1, 1e16, 123456789012345678.0, -2.5e-8, 1 / 3]
    result = Result(columns=("time", "a", "b", "c", "d", "e"), data=data, mode="cosim", wall_time_s=0.0)
    write_csv(result, tmp_path / "t.csv")
    text = (tmp_path / "t.csv").read_text()
    assert text == _slow_csv(result)
    back = Result.read_csv(tmp_path / "t.csv")
    assert np.array_equal(back.data, data, equal_nan=True)
    assert [math.copysign(1, v) for v in back.data[0, :2]] == [1, -1]   # -0.0 stays -0.0


def test_an_output_interval_keeps_every_nth_row_from_the_first(tmp_path):
    data = np.arange(0.0, 1.001, 0.001)[:, None] * [1.0, 2.0]
    result = Result(columns=("time", "x"), data=data, mode="mono", wall_time_s=0.0)
    write_csv(result, tmp_path / "t.csv", output_every(0.01, 0.001))
    back = Result.read_csv(tmp_path / "t.csv")
    assert len(back.data) == 101 and back.data[0, 0] == 0.0 and back.data[-1, 0] == data[-1, 0]
    assert np.array_equal(back.data, data[::10])


@pytest.mark.parametrize("interval", [0.0015, 0.0, -0.01, 0.0005])
def test_an_interval_that_is_not_a_whole_number_of_steps_is_refused(interval):
    with pytest.raises(ValueError, match="whole number of communication steps"):
        output_every(interval, 0.001)


def _run(tmp_path, *args):
    return subprocess.run([sys.executable, "-m", "evesc.cli", "run", str(ROOT / "scenarios" / "sine_with_dwell.toml"),
                           "--mode", "mono", "--set", "duration=1.5", "--out", str(tmp_path / "out"), *args],
                          capture_output=True, text=True, cwd=tmp_path)


def test_a_run_without_plots_writes_none_and_removes_an_earlier_runs(tmp_path):
    assert _run(tmp_path).returncode == 0
    assert (tmp_path / "out" / "yaw_rate.png").exists()
    proc = _run(tmp_path, "--no-plots", "--output-interval", "0.01")
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    assert not list(out.glob("*.png")) and "png" not in (out / "report.md").read_text()
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 151
    assert json.loads((out / "summary.json").read_text())["passed"] in (True, False)


def test_a_bad_output_interval_exits_2_naming_the_option(tmp_path):
    proc = _run(tmp_path, "--output-interval", "0.0015")
    assert proc.returncode == 2 and "--output-interval" in proc.stderr and "whole number" in proc.stderr
    proc = _run(tmp_path, "--mode", "cosim", "--step", "auto", "--output-interval", "0.01")
    assert proc.returncode == 2 and "--output-interval" in proc.stderr and "fixed communication step" in proc.stderr


@pytest.mark.parametrize("interval, overrides", [(None, []), (0.005, []), (None, ["cosim.adaptive=true"])],
                         ids=["every-step", "interval", "adaptive"])
def test_the_csv_written_during_a_cosimulation_is_the_one_written_after_it(built_fmus, tmp_path, interval,
                                                                           overrides):
    from evesc import api
    scn = api.load_scenario(ROOT / "scenarios" / "sine_with_dwell.toml", ["duration=1.5", *overrides])
    result, _ = api.run_and_write(scn, tmp_path / "streamed", fmu_dir=built_fmus, make_plots=False,
                                  output_interval=interval)
    write_csv(result, tmp_path / "after.csv", output_every(interval, scn.cosim.step))
    assert (tmp_path / "streamed" / "timeseries.csv").read_bytes() == (tmp_path / "after.csv").read_bytes()
    assert not list((tmp_path / "streamed").glob(".*.part"))


def test_a_cosimulation_that_fails_half_way_leaves_no_partial_csv(built_fmus, tmp_path, monkeypatch):
    from evesc import api
    from evesc.cosim import observers
    original = observers.CsvStream.observe

    def failing(self, k, t):
        # The Python executor shows the stream every step, the C one (c_executor.py) every 256: both reach 700.
        if k >= 700:
            raise RuntimeError("a fault half-way")
        return original(self, k, t)
    monkeypatch.setattr(observers.CsvStream, "observe", failing)
    scn = api.load_scenario(ROOT / "scenarios" / "sine_with_dwell.toml", ["duration=1.5"])
    with pytest.raises(RuntimeError, match="half-way"):
        api.run_and_write(scn, tmp_path / "out", fmu_dir=built_fmus, make_plots=False)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []


def test_the_plots_drawn_by_the_helper_process_are_the_ones_drawn_in_process(built_fmus, tmp_path):
    from evesc import api
    scn = api.load_scenario(ROOT / "scenarios" / "sine_with_dwell.toml", ["duration=1.5"])
    result, _ = api.run_and_write(scn, tmp_path / "helper", fmu_dir=built_fmus)
    api.write_run(result, scn, tmp_path / "inline")
    for name in ("path.png", "speed_radius.png", "yaw_rate.png"):
        assert (tmp_path / "helper" / name).read_bytes() == (tmp_path / "inline" / name).read_bytes(), name
    assert "yaw_rate.png" in (tmp_path / "helper" / "report.md").read_text()


def test_a_helper_that_cannot_draw_says_why_and_names_the_plots(tmp_path):
    from evesc.analysis.plotter import PlotProcess
    from evesc.cosim.results import Result
    helper = PlotProcess(tmp_path / "missing" / "folder")
    helper.draw({"x": Result(columns=("time",), data=np.zeros((3, 1)), mode="mono", wall_time_s=0.0)}, "t")
    helper.wait()
    assert helper.failure.startswith("the plot process failed (")
    assert helper.missing == ["path.png", "speed_radius.png", "yaw_rate.png"]
    helper.abort()


def test_a_csv_helper_that_dies_leaves_nothing_and_says_why(tmp_path, monkeypatch):
    """The run must neither wait for a writer that has stopped (the helper gone, its pipe broken) nor keep a
    half-written file; `failure` says what happened. With room for one block the run is waiting for room
    when the writer stops (a stop it once missed, and waited for ever)."""
    import ctypes
    import signal
    import struct

    from evesc.cosim.observers import CsvStream, Recorder
    monkeypatch.setattr(CsvStream, "QUEUED", 1)

    def waited_for_ever(signum, frame):
        raise TimeoutError("the run waits for a writer that has stopped")
    previous = signal.signal(signal.SIGALRM, waited_for_ever)
    signal.alarm(30)   # a run that waits for ever fails here instead
    try:
        for attempt in range(5):
            folder = tmp_path / str(attempt)
            folder.mkdir()
            recorder = Recorder([(ctypes.c_double * 2)()])   # rows of 3: the time and two outputs
            stream = CsvStream(folder / "timeseries.csv", recorder)
            stream.proc.kill()
            stream.proc.wait()
            for k in range(CsvStream.BLOCK * 8):   # more blocks than may wait
                recorder.add_rows([struct.pack("3d", k, 1.0, 2.0)])
                stream.observe(k, float(k))
            assert stream.finish() == {"timeseries.csv": "the CSV writer process died (SIGKILL, signal 9)"}
            assert stream.failure == "the CSV writer process died (SIGKILL, signal 9)"
            assert list(folder.iterdir()) == []
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def test_stopping_a_plot_helper_that_missed_its_sigterm_does_not_wait_for_ever(tmp_path):
    """A SIGTERM whose handler runs inside a finaliser is lost (seen once in CI: `evesc run` waited for ever
    for a helper blocked on its input). abort() also ends the helper's input, so one waiting for its results
    stops; here a stand-in that ignores SIGTERM and waits for its input as the helper does."""
    import signal
    import time

    from evesc.analysis.plotter import PlotProcess
    helper = PlotProcess(tmp_path / "out")
    helper.proc.kill()
    helper.proc.wait()
    helper.proc = subprocess.Popen(
        [sys.executable, "-c", "import signal, sys; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                               "print('ready', flush=True); sys.stdin.buffer.readline()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert helper.proc.stdout.readline() == b"ready\n"

    def waited_for_ever(signum, frame):
        raise TimeoutError("abort() waits for a helper that missed its SIGTERM")
    previous = signal.signal(signal.SIGALRM, waited_for_ever)
    signal.alarm(30)
    try:
        started = time.perf_counter()
        helper.abort()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    helper.proc.stdout.close()
    assert helper.proc.returncode is not None and time.perf_counter() - started < 5


def test_stopping_a_stopped_plot_helper_ends_it_by_its_sigterm_not_by_a_kill(tmp_path):
    """A helper stopped by SIGSTOP (a Ctrl-C during its wait, say) is continued to take its SIGTERM, and so
    removes what it was writing, instead of being killed ABORT_WAIT_S later."""
    import os
    import signal

    from evesc.analysis.plotter import PlotProcess
    helper = PlotProcess(tmp_path / "out")
    os.kill(helper.proc.pid, signal.SIGSTOP)
    while Path(f"/proc/{helper.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "T":
        pass
    helper.abort()
    assert helper.proc.returncode in (-signal.SIGTERM, 128 + signal.SIGTERM)
