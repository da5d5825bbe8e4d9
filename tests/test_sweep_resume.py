"""runs.csv and resuming a sweep: the header has every column whatever row comes
first, done rows are reused only for the same runs, a cut-off row is not done, a value given twice runs once."""

import csv
import os

import pytest

from evesc import cli
from evesc.cosim.scenario import Scenario, ScenarioError
from evesc.procedures.sweep import RunsFile, parse_grid, sweep, sweep_identity

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(ROOT, "scenarios", "sine_with_dwell.toml")
BASE = Scenario(name="sine_with_dwell").with_overrides({"duration": 1.0})
GRID = ["cosim.step"]


def read_rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def good(step):
    return {"cosim.step": step, "passed": True, "error": "", "wall_time_s": 0.5, "yaw_ratio_1s": 0.1,
            "yaw_ratio_1s_pass": True, "peak_yaw_rate": 0.7}


def test_an_error_first_keeps_every_later_column(tmp_path):
    runs = RunsFile(tmp_path / "runs.csv", GRID, sweep_identity(BASE, "cosim"))
    runs.append({"cosim.step": "0.0007", "passed": "", "error": "CosimError: not a whole number of steps",
                 "wall_time_s": 0.01})
    runs.append(good("0.001"))
    runs.append(good("0.002"))
    rows = read_rows(tmp_path / "runs.csv")
    assert [r["cosim.step"] for r in rows] == ["0.0007", "0.001", "0.002"]
    assert rows[1]["peak_yaw_rate"] == rows[2]["peak_yaw_rate"] == "0.7"
    assert rows[2]["yaw_ratio_1s_pass"] == "true" and rows[0]["peak_yaw_rate"] == ""
    again = RunsFile(tmp_path / "runs.csv", GRID, sweep_identity(BASE, "cosim"))   # resumed: the same
    assert sorted(again.done) == ["cosim.step=0.001", "cosim.step=0.002"]
    assert again.done["cosim.step=0.002"]["peak_yaw_rate"] == "0.7"


@pytest.mark.parametrize("changed, mode, message", [
    ({"vehicle.mass": 3000.0}, "cosim", "vehicle.mass = 1480.0 there, 3000.0 now"),
    ({"esc.enabled": False}, "cosim", "esc.enabled = true there, false now"),
    ({}, "mono", "mode cosim there, mono now"),
    ({"name": "another"}, "cosim", 'name = "sine_with_dwell" there, "another" now'),
])
def test_a_resume_over_other_runs_is_refused_naming_what_differs(tmp_path, changed, mode, message):
    runs = RunsFile(tmp_path / "runs.csv", GRID, sweep_identity(BASE, "cosim"))
    runs.append(good("0.001"))
    with pytest.raises(ScenarioError) as error:   # before any worker starts
        sweep(BASE.with_overrides(changed), parse_grid(["cosim.step=0.001"]), tmp_path, mode=mode, progress=False)
    text = str(error.value)
    assert text.startswith(f"{tmp_path / 'runs.csv'}: holds runs of another sweep (")
    assert message in text and text.endswith("choose another --out, or give --fresh to start over")
    assert len(read_rows(tmp_path / "runs.csv")) == 1   # untouched


def test_a_grid_key_the_base_sets_differently_is_no_difference(tmp_path):
    RunsFile(tmp_path / "runs.csv", GRID, sweep_identity(BASE, "cosim")).append(good("0.001"))
    rows = sweep(BASE.with_overrides({"cosim.step": 0.002}), parse_grid(["cosim.step=0.001"]), tmp_path,
                 progress=False)
    assert len(rows) == 1   # done already: the grid sets cosim.step, whatever the base says


def test_a_row_cut_short_is_not_done_and_is_dropped(tmp_path):
    path = tmp_path / "runs.csv"
    RunsFile(path, GRID, sweep_identity(BASE, "cosim")).append(good("0.001"))
    RunsFile(path, GRID, sweep_identity(BASE, "cosim")).append(good("0.002"))
    text = path.read_text()
    path.write_text(text[:-12])   # killed while writing the last row
    runs = RunsFile(path, GRID, sweep_identity(BASE, "cosim"))
    assert sorted(runs.done) == ["cosim.step=0.001"]
    assert path.read_text() == text[:text.index("\n0.002")] + "\n"   # the damaged tail is gone
    runs.append(good("0.002"))
    assert [r["cosim.step"] for r in read_rows(path)] == ["0.001", "0.002"]


def test_an_error_row_runs_again_and_keeps_one_row(tmp_path):
    path = tmp_path / "runs.csv"
    runs = RunsFile(path, GRID, sweep_identity(BASE, "cosim"))
    runs.append({"cosim.step": "0.001", "passed": "", "error": "worker lost", "wall_time_s": ""})
    again = RunsFile(path, GRID, sweep_identity(BASE, "cosim"))
    assert again.done == {} and read_rows(path) == []
    again.append(good("0.001"))
    assert len(read_rows(path)) == 1


def test_a_value_given_twice_runs_once():
    assert parse_grid(["cosim.step=0.001,0.002,0.001,1e-3"]) == {"cosim.step": [0.001, 0.002]}
    assert parse_grid(["esc.enabled=true,false,true"]) == {"esc.enabled": [True, False]}


def test_the_command_refuses_then_starts_over_with_fresh(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", SCENARIO, "--mode", "mono", "--workers", "1", "--set", "duration=0.2",
            "--grid", "cosim.step=0.001,0.002,0.001", "--out", str(out)]
    assert cli.main(args) == 0
    assert len(read_rows(out / "runs.csv")) == 2
    assert cli.main([*args, "--set", "vehicle.mass=3000"]) == 2
    err = capsys.readouterr().err
    assert "vehicle.mass = 1480.0 there, 3000.0 now" in err and "--fresh" in err
    assert cli.main([*args, "--set", "vehicle.mass=3000", "--fresh"]) == 0
    assert len(read_rows(out / "runs.csv")) == 2
    assert '"mass": 3000.0' in (out / "sweep.json").read_text()


def test_runs_csv_or_sweep_json_that_is_not_a_regular_file_is_refused(tmp_path):
    from evesc.support.outputs import OutputError
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "runs.csv").symlink_to(victim)
    with pytest.raises(OutputError, match="runs.csv: is a symbolic link, not a regular file"):
        RunsFile(out / "runs.csv", GRID, sweep_identity(BASE, "cosim"))
    os.mkfifo(tmp_path / "sweep.json")
    with pytest.raises(OutputError, match="sweep.json: is a FIFO"):
        RunsFile(tmp_path / "runs.csv", GRID, sweep_identity(BASE, "cosim"))
    assert victim.read_text() == "precious"
