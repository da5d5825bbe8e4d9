"""evesc sweep on two local worker processes (and on a Dask cluster): rows equal single runs, failures are rows,
resumable, a killed worker loses no row."""

import csv
import functools
import os
from pathlib import Path

import pytest

from evesc import api
from evesc.cosim.scenario import Scenario, ScenarioError
from evesc.fmi.build import build_fmus
from evesc.procedures.sweep import parse_grid, robustness_map, sweep


def read_rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


def test_sweep_rows_equal_single_runs_and_resume(fmus, tmp_path):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 4.0})
    grid = parse_grid(["road.mu=0.5,0.9", "esc.enabled=true,false"])
    rows = sweep(scn, grid, tmp_path, workers=2, fmu_dir=fmus, progress=False)
    on_disk = read_rows(tmp_path / "runs.csv")
    assert len(rows) == len(on_disk) == 4
    for row in on_disk:
        single = scn.with_overrides({"road.mu": float(row["road.mu"]), "esc.enabled": row["esc.enabled"] == "true"})
        summary = api.summarize(api.run(single, mode="cosim", fmu_dir=fmus), single)
        assert row["passed"] == ("true" if summary["passed"] else "false")
        # bitwise: the same runs in another process give the same numbers
        assert float(row["peak_yaw_rate"]) == summary["metrics"]["peak_yaw_rate"]
        assert float(row["yaw_ratio_1s"]) == summary["criteria"]["yaw_ratio_1s"]["value"]
    figure = robustness_map(rows, {**grid, "driver.amplitude": [3.5]}, tmp_path)
    assert figure is not None and figure.stat().st_size > 0
    # the same sweep again: nothing left to run, nothing lost
    again = sweep(scn, grid, tmp_path, workers=1, fmu_dir=fmus, progress=False)
    assert len(again) == 4 and len(read_rows(tmp_path / "runs.csv")) == 4


def fail_at_run_time(maneuver, scn, point, mode, fmu_dir):
    """run_point, with the run of one manoeuvre failing inside it (as a solver that gives up would)."""
    from evesc import api
    from evesc.procedures.sweep import run_point
    if point["driver.maneuver"] != maneuver:
        return run_point(scn, point, mode, fmu_dir)
    real = api.run

    def gives_up(*args, **kwargs):
        raise RuntimeError("the solver gave up at t = 0.5 s\nsecond line")
    api.run = gives_up
    try:
        return run_point(scn, point, mode, fmu_dir)
    finally:
        api.run = real


def test_a_failing_point_is_a_row_not_the_end(fmus, tmp_path):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.0})
    grid = parse_grid(['driver.maneuver="constant","step_steer"'])
    rows = sweep(scn, grid, tmp_path, workers=2, mode="mono", fmu_dir=fmus, progress=False,
                 runner=functools.partial(fail_at_run_time, "step_steer"))
    by_maneuver = {r["driver.maneuver"]: r for r in read_rows(tmp_path / "runs.csv")}
    assert by_maneuver["constant"]["error"] == ""
    assert by_maneuver["step_steer"]["error"] == "RuntimeError: the solver gave up at t = 0.5 s"
    assert len(rows) == 2


def test_a_malformed_table_refuses_the_sweep_before_it_starts(tmp_path):
    bad_table = tmp_path / "steer.csv"
    bad_table.write_text("time,steering_wheel_angle\n0.0,0.0\n0.5,oops\n")
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.0, "driver.table_file": str(bad_table)})
    grid = parse_grid(['driver.maneuver="constant","table"'])
    with pytest.raises(ScenarioError, match="steer.csv:3"):
        sweep(scn, grid, tmp_path / "out", mode="mono", progress=False)
    assert not (tmp_path / "out" / "runs.csv").exists()


def test_robustness_map_over_two_axes(tmp_path):
    grid = parse_grid(["road.mu=0.5,0.9", "driver.amplitude=2,3", "esc.enabled=true,false"])
    rows = [{"road.mu": m, "driver.amplitude": a, "esc.enabled": e, "passed": "true" if e == "true" else "false",
             "error": ""} for m in ("0.5", "0.9") for a in ("2", "3") for e in ("true", "false")]
    path = robustness_map(rows, grid, tmp_path)
    assert path is not None and path.stat().st_size > 0


def kill_worker_once(marker, scn, point, mode, fmu_dir):
    """The first call anywhere kills its worker process outright; later calls run normally."""
    import os

    from evesc.procedures.sweep import run_point
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        return run_point(scn, point, mode, fmu_dir)
    os.close(fd)
    os._exit(17)


@pytest.mark.parametrize("where", ["local", "dask"])
def test_a_killed_worker_loses_no_row(fmus, tmp_path, where, request):
    import functools
    import sys

    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.0})
    grid = parse_grid(["road.mu=0.5,0.7,0.9"])
    runner = functools.partial(kill_worker_once, str(tmp_path / "killed"))
    pool = {"workers": 2} if where == "local" else {"scheduler": request.getfixturevalue("dask_scheduler")}
    rows = sweep(scn, grid, tmp_path / "out", mode="mono", fmu_dir=fmus, progress=False, runner=runner, **pool)
    assert (tmp_path / "killed").exists()                 # a worker really died
    on_disk = read_rows(tmp_path / "out" / "runs.csv")
    assert len(rows) == len(on_disk) == 3
    assert all(r["error"] == "" for r in on_disk)          # its point was retried elsewhere


def run_then_die_once(marker, scn, point, mode, fmu_dir):
    """run_point; the first worker to get here then dies without cleaning up (its FMU folder stays)."""
    import os

    from evesc.procedures.sweep import run_point
    row = run_point(scn, point, mode, fmu_dir)
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        return row
    os.close(fd)
    os._exit(17)


def test_a_sweep_removes_its_workers_temp_folders_even_of_a_killed_one(fmus, tmp_path):
    import subprocess
    import sys
    import textwrap
    temp = tmp_path / "tmp"
    temp.mkdir()
    script = textwrap.dedent(f"""
        import functools, sys
        import cloudpickle
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import test_sweep
        cloudpickle.register_pickle_by_value(test_sweep)
        from evesc.cosim.scenario import Scenario
        from evesc.procedures.sweep import parse_grid, sweep
        scn = Scenario(name="sine_with_dwell").with_overrides({{"duration": 0.2}})
        rows = sweep(scn, parse_grid(["road.mu=0.5,0.7,0.9"]), sys.argv[1], workers=2, fmu_dir=sys.argv[2],
                     progress=False, runner=functools.partial(test_sweep.run_then_die_once, sys.argv[3]))
        print(len(rows), sum(1 for r in rows if r["error"]))
    """)
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path / "out"), str(fmus), str(tmp_path / "died")],
                          capture_output=True, text=True, env={**os.environ, "TMPDIR": str(temp)}, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "died").exists()                   # a worker really died after unzipping its FMUs
    assert proc.stdout.split() == ["3", "0"]
    assert [p.name for p in temp.iterdir() if p.name.startswith("evesc-")] == []


def test_no_more_local_workers_than_points(fmus, tmp_path, capsys):
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 0.2})
    sweep(scn, parse_grid(["road.mu=0.5"]), tmp_path / "one", workers=4, mode="mono", fmu_dir=fmus)
    assert "sweep: runs in this process (one worker)" in capsys.readouterr().err
    sweep(scn, parse_grid(["road.mu=0.5,0.7,0.9"]), tmp_path / "three", workers=8, mode="mono", fmu_dir=fmus)
    assert "sweep: runs on 3 local worker processes" in capsys.readouterr().err


def stop_worker_once(marker, scn, point, mode, fmu_dir):
    """A stand-in row; the first worker to get here stops itself (SIGSTOP) instead, as a worker that a user
    or a stalled filesystem stops would."""
    import os
    import signal
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        return {**{k: str(v) for k, v in point.items()}, "passed": True, "error": "", "wall_time_s": 0.0}
    os.close(fd)
    os.kill(os.getpid(), signal.SIGSTOP)
    return {**{k: str(v) for k, v in point.items()}, "passed": True, "error": "", "wall_time_s": 0.0}


def test_a_stopped_worker_is_an_error_row_after_the_point_timeout_and_the_sweep_goes_on(tmp_path):
    import sys

    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    scn = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.0})
    grid = parse_grid(["road.mu=0.3,0.4,0.5,0.6,0.7,0.8"])
    runner = functools.partial(stop_worker_once, str(tmp_path / "stopped"))
    rows = sweep(scn, grid, tmp_path / "out", mode="mono", progress=False, runner=runner, workers=2,
                 point_timeout=3.0)
    on_disk = read_rows(tmp_path / "out" / "runs.csv")
    assert len(rows) == len(on_disk) == 6
    errors = [r["error"] for r in on_disk if r["error"]]
    assert errors == ["timed out: still running after 3 s; its worker was killed and replaced"]
    assert (tmp_path / "stopped").exists()


def test_the_default_point_timeout_grows_with_the_points_steps():
    from evesc.procedures.sweep import POINT_TIMEOUT_FLOOR_S, POINT_TIMEOUT_PER_STEP_S, default_point_timeout
    short = Scenario(name="sine_with_dwell").with_overrides({"duration": 6.0})
    long = short.with_overrides({"duration": 3600.0, "cosim.step": 1e-4})
    assert default_point_timeout([short]) == POINT_TIMEOUT_FLOOR_S
    assert default_point_timeout([short, long]) == POINT_TIMEOUT_PER_STEP_S * 3600.0 / 1e-4


@pytest.mark.parametrize("value", ["-1", "nan", "inf"])
def test_a_bad_point_timeout_is_one_line(tmp_path, capsys, value):
    from evesc import cli
    scenario = str(Path(__file__).resolve().parents[1] / "scenarios" / "sine_with_dwell.toml")
    assert cli.main(["sweep", scenario, "--grid", "road.mu=0.5", "--point-timeout", value,
                     "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == (f"evesc: error: --point-timeout {float(value)}: expected seconds, "
                                               f"0 or more (0: no limit)")
