"""Bad input exits 2 with one line naming what is wrong."""

import os

import pytest

from evesc import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(ROOT, "scenarios", "sine_with_dwell.toml")


def refused(capsys, *args) -> str:
    code = cli.main(list(args))
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    errors = [line for line in err.splitlines() if line.startswith("evesc: error: ")]
    assert len(errors) == 1 and err.splitlines()[-1] == errors[0], err   # one line, the last (after progress)
    return errors[0]


@pytest.mark.parametrize("mode", ["mono", "cosim"])
@pytest.mark.parametrize("duration, step", [(0.05, 0.1), (1.0, 0.0007), (1e-300, 0.001)])
def test_a_step_that_does_not_divide_the_duration_is_refused_in_both_modes(capsys, tmp_path, mode, duration, step):
    err = refused(capsys, "run", SCENARIO, "--mode", mode, "--set", f"duration={duration}", "--step", str(step),
                  "--out", str(tmp_path))
    assert err.endswith(f"cosim.step: the duration {duration!r} s is not a whole number of steps of {step!r} s")
    assert not (tmp_path / "summary.json").exists()


def scenario(tmp_path, text: str | bytes, name="s.toml"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


def run_refused(capsys, tmp_path, path, *extra):
    return refused(capsys, "run", path, "--mode", "mono", "--out", str(tmp_path / "out"), *extra)


@pytest.mark.parametrize("text, message", [
    ('[road]\nsurface = ["ice"]\n', "s.toml:2: road.surface: unknown surface ['ice']; one of paper,"),
    ("a = " + "[" * 3000 + "]" * 3000 + "\n", "s.toml: malformed TOML: arrays or tables nested too deeply"),
    ("[esc]\nsample_time = 1e-300\n", "s.toml:2: esc.sample_time: 1e-300 s is below the smallest period 1e-05 s"),
    ("[road]\nmu = 0\n", "s.toml:2: road.mu: 0.0 is out of range; allowed: 0.0 < value <= 2.0"),
    ("[esc]\nmu_estimate = 0.01\n", "s.toml:2: esc.mu_estimate: 0.01 is out of range; allowed: 0.05 <= value <= 2.0"),
    ("[vehicle]\nmu = 0.5\n", "s.toml:2: vehicle.mu: unknown key; mu belongs in [road]"),
    ('name = "x\\u001b[31mred"\n', "s.toml:1: name: control characters (terminal escapes) are not allowed"),
    ("[vehicle]\n" + "k" * 5000 + " = 1\n", "s.toml:2: vehicle." + "k" * 40 + "... (5000 characters): unknown key"),
    ("a" + ".a" * 150000 + " = 1\n", "s.toml:1: a line of 300005 characters (at most 10000)"),
])
def test_scenario_mistakes_exit_2_with_one_line(capsys, tmp_path, text, message):
    err = run_refused(capsys, tmp_path, scenario(tmp_path, text))
    assert message in err
    assert len(err) < 300   # nothing echoed whole


def test_a_mistake_in_set_is_the_command_line_s_not_the_file_s(capsys, tmp_path):
    err = run_refused(capsys, tmp_path, SCENARIO, "--set", "vehicle.mass=-1")
    assert err == "evesc: error: --set vehicle.mass: -1.0 kg is out of range; allowed: 100.0 <= value <= 100000.0"


def test_a_byte_order_mark_is_accepted(tmp_path):
    path = scenario(tmp_path, b'\xef\xbb\xbfname = "bom"\nduration = 0.05\n')
    assert cli.main(["run", path, "--mode", "mono", "--out", str(tmp_path / "out")]) == 0


def test_a_scenario_that_is_not_a_small_regular_file_is_refused_unread(capsys, tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)   # stands for /dev/zero: opening it must not block, reading it must not start
    assert run_refused(capsys, tmp_path, str(fifo)).endswith("pipe.toml: not a regular file")
    big = scenario(tmp_path, "# padding\n" * 200000, "big.toml")
    assert run_refused(capsys, tmp_path, big).endswith("big.toml: larger than 1 MiB: not a scenario file")


def table_scenario(tmp_path, table_file):
    return scenario(tmp_path, f'duration = 0.05\n[driver]\nmaneuver = "table"\ntable_file = "{table_file}"\n')


def test_the_table_must_be_a_csv_file_and_its_contents_are_not_echoed(capsys, tmp_path):
    err = run_refused(capsys, tmp_path, table_scenario(tmp_path, "/etc/passwd"))
    assert err.endswith("driver.table_file: '/etc/passwd' is not a .csv file (time, steering_wheel_angle)")
    secret = tmp_path / "secret.csv"
    secret.write_text("root:x:0:0\nsecret-second-line,TOKEN\n")
    err = run_refused(capsys, tmp_path, table_scenario(tmp_path, secret))
    assert "secret.csv:2: expected 'time, steering_wheel_angle' numbers" in err and "TOKEN" not in err


@pytest.mark.parametrize("content, message", [
    ("time,steering_wheel_angle\n0.0,0.0\n0.5,oops\n", "steer.csv:3: expected 'time, steering_wheel_angle' numbers"),
    ("0.0,0.0\n0.5," + "9" * 200000 + "\n", "field larger than field limit"),
    ("0.0,0.0\n0.0,1.0\n", "steer.csv:2: time 0.0 does not increase"),
])
def test_bad_table_contents_exit_2_at_load(capsys, tmp_path, content, message):
    table = tmp_path / "steer.csv"
    table.write_text(content)
    assert message in run_refused(capsys, tmp_path, table_scenario(tmp_path, table))


def test_build_dest_at_a_file_is_refused(capsys, tmp_path):
    target = tmp_path / "a_file"
    target.write_text("not a folder")
    assert refused(capsys, "build", "--dest", str(target)).endswith(f"--dest {target}: not a directory")
    assert target.read_text() == "not a folder"


def test_an_unreachable_scheduler_is_refused(capsys, tmp_path):
    err = refused(capsys, "sweep", SCENARIO, "--mode", "mono", "--grid", "road.mu=0.5",
                  "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "sweep"))
    assert err.endswith("--scheduler tcp://127.0.0.1:1: no Dask scheduler answered within 5 s (OSError)")


def test_a_sweep_metric_that_is_no_column_is_refused(capsys, tmp_path):
    out = tmp_path / "sweep"
    err = refused(capsys, "sweep", SCENARIO, "--mode", "mono", "--workers", "1", "--set", "duration=0.1",
                  "--grid", "road.mu=0.5,0.9", "--grid", "driver.amplitude=2,3", "--metric", "peak_yaw_rat",
                  "--out", str(out))
    assert "--metric 'peak_yaw_rat': not a column of" in err and "peak_yaw_rate" in err
    assert not (out / "robustness_map.png").exists()
    assert cli.main(["sweep", SCENARIO, "--mode", "mono", "--workers", "1", "--set", "duration=0.1",
                     "--grid", "road.mu=0.5,0.9", "--grid", "driver.amplitude=2,3", "--metric", "peak_yaw_rate",
                     "--out", str(out)]) == 0
    assert (out / "robustness_map.png").exists()


def test_compare_where_every_run_fails_is_not_a_success(capsys, tmp_path):
    code = cli.main(["compare", SCENARIO, "--set", "duration=0.1", "--steps", "0.001", "--fmu-dir",
                     str(tmp_path / "no_fmus"), "--out", str(tmp_path / "cmp")])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert err.startswith("evesc: error: compare: all 16 co-simulation runs failed; the first: ")
    assert "FMU not found" in err


DEEP = ".".join(["a"] * 1200)


@pytest.mark.parametrize("key", ["name", "duration", "road.surface", "vehicle.mass"])
def test_a_dotted_key_of_a_thousand_parts_is_named_not_a_recursion_error(capsys, tmp_path, key):
    """A dotted key nests a table as deep as it has parts; formatting that value for the message raised
    RecursionError (exit 1). The table is refused where a value belongs, before anything formats it."""
    err = run_refused(capsys, tmp_path, scenario(tmp_path, f"{key}.{DEEP} = 1\n"))
    assert err.endswith(f"{key}: expected a value, got a table (a dotted key such as {key.split('.')[-1]}.x = 1 "
                        "makes one)"), err


@pytest.mark.parametrize("where", ["file", "--set"])
@pytest.mark.parametrize("key, digits, message", [
    ("vehicle.mass", 400, "vehicle.mass: an integer of about 401 digits is beyond the range of a double"),
    ("driver.amplitude_deg", 400, "driver.amplitude_deg: an integer of about 401 digits is beyond the range of "
                                  "a double"),
    ("vehicle.mass", 5000, None),
])
def test_an_integer_beyond_a_double_is_named_not_an_overflow_error(capsys, tmp_path, where, key, digits, message):
    """A 400-digit integer raised OverflowError on its way to float (exit 1); one of 5000 digits, ValueError
    from int() itself."""
    section, name = key.split(".")
    number = "9" * digits
    if where == "file":
        err = run_refused(capsys, tmp_path, scenario(tmp_path, f"[{section}]\n{name} = {number}\n"))
    else:
        err = run_refused(capsys, tmp_path, SCENARIO, "--set", f"{key}={number}")
    assert len(err) < 200, err
    if message is not None:
        assert err.endswith(f"{message} (about 1.8e308)"), err
    elif where == "file":
        assert err.endswith("s.toml: an integer of more than 4300 digits"), err
    else:
        assert err.endswith("vehicle.mass: expected a number, got str '" + "9" * 59 + "... (5002 characters)"), err


def test_every_numeric_parameter_has_a_plausible_range():
    """Without an upper bound, gravity or wheel_radius = 1e300 ran on for minutes in --mode mono, printing
    numpy warnings; c_alpha = 5e-324 divided by zero. Each number a user can set is bounded on both sides."""
    from evesc.cosim.scenario import SECTIONS, section_fields
    unbounded = [f"{section}.{name}" for section in SECTIONS for name, f in section_fields(section).items()
                 if isinstance(f.default, (int, float)) and not isinstance(f.default, bool)
                 and f.metadata["choices"] is None and (f.metadata["lo"] is None or f.metadata["hi"] is None)]
    assert not unbounded, unbounded


@pytest.mark.parametrize("setting, message", [
    ("vehicle.gravity=1e300", "vehicle.gravity: 1e+300 m/s2 is out of range; allowed: 1.0 <= value <= 30.0"),
    ("vehicle.wheel_radius=1e300", "vehicle.wheel_radius: 1e+300 m is out of range; allowed: 0.1 <= value <= 2.0"),
    ("vehicle.c_alpha=5e-324", "vehicle.c_alpha: 5e-324 N/rad is out of range; allowed: 1000.0 <= value <= "
                               "10000000.0"),
])
def test_an_implausible_parameter_is_refused_before_the_run(capsys, tmp_path, setting, message):
    assert run_refused(capsys, tmp_path, SCENARIO, "--set", setting).endswith(message)


@pytest.mark.parametrize("mode", ["mono", "cosim"])
def test_a_run_too_large_for_memory_is_refused_up_front_with_its_estimate(capsys, tmp_path, mode):
    """An hour at a 1e-5 s step is 3.6e8 rows, about 205 GB held until the end: it was accepted, to fail
    hours later. It is refused before anything runs, with the estimate and what makes it smaller."""
    err = refused(capsys, "run", SCENARIO, "--mode", mode, "--set", "duration=3600", "--step", "1e-5",
                  "--out", str(tmp_path / "out"))
    assert "the run would keep 360,000,001 rows, about 204.8 GB in memory" in err, err
    assert err.endswith("shorten the duration or take a longer step (cosim.step 1e-05 s)"), err
    assert not (tmp_path / "out").exists()


def test_a_timeseries_too_large_for_the_disk_is_refused_naming_output_interval(capsys, tmp_path, monkeypatch):
    import collections
    import shutil
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**6, 10**6))   # 1 MB free
    err = refused(capsys, "run", SCENARIO, "--mode", "mono", "--out", str(tmp_path / "out"))
    assert err.endswith("timeseries.csv would take about 6.0 MB (6,002 rows), more than the 1.0 MB free in "
                        f"{tmp_path}: write fewer rows with --output-interval, or shorten the run"), err
    # Every tenth row fits.
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**6, 700_000))
    assert cli.main(["run", SCENARIO, "--mode", "mono", "--no-plots", "--output-interval", "0.01",
                     "--out", str(tmp_path / "out")]) == 0
