"""Scenario files and the command line: every bad input is one clear message and exit code 2."""

import math

import pytest

from evesc import cli
from evesc.cosim.scenario import Scenario, ScenarioError, load
from evesc.physics.parameters import EscParams

GOOD = """\
name = "t"
duration = 2.0

[road]
mu = 0.5

[driver]
maneuver = "constant"
steer = 0.01
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_fill_in_and_derive(tmp_path):
    scn = load(write(tmp_path, GOOD))
    assert scn.road.mu == 0.5
    # sliding friction keeps the paper surface's ratio; the ECU is not told the road's friction (its prior)
    assert scn.road.mu_sliding == pytest.approx(0.5 * 0.75 / 0.8)
    assert scn.esc.mu_estimate == EscParams().mu_estimate
    assert scn.vehicle.body.mass == 1480.0 and scn.vehicle.tyre.c_alpha == 80000.0


def test_toml_integers_for_floats_resolve_to_floats_and_derive(tmp_path):
    scn = load(write(tmp_path, "duration = 2\n[vehicle]\nmass = 1500\n[road]\nmu = 1\n[driver]\nspeed = 20\n"))
    assert scn.vehicle.body.mass == 1500.0 and isinstance(scn.vehicle.body.mass, float)
    assert scn.road.mu == 1.0 and isinstance(scn.road.mu, float)
    assert scn.road.mu_sliding == pytest.approx(0.75 / 0.8) and isinstance(scn.road.mu_sliding, float)
    assert scn.esc.mu_estimate == EscParams().mu_estimate
    assert isinstance(scn.driver.speed, float) and isinstance(scn.duration, float)
    assert scn.with_overrides(["road.mu=1"]) == scn   # an integer override gives the same scenario
    with pytest.raises(ScenarioError, match="given twice"):
        load(write(tmp_path, "[driver]\nspeed = 20\nspeed_kmh = 72\n", "twice.toml"))
    with pytest.raises(ScenarioError, match="vehicle.mass"):
        load(write(tmp_path, "[vehicle]\nmass = true\n", "bool.toml"))   # a boolean is no number


def test_differences_from_defaults_feed_the_report_and_code_built_overrides():
    from evesc.analysis.report import parameter_differences
    scn = Scenario(name="sine_with_dwell").with_overrides({"road.mu": 0.5, "vehicle.mass": 1600})
    diff = scn.differences_from_defaults()
    defaults = Scenario()
    assert diff["road"]["mu"] == (0.5, defaults.road.mu)
    assert diff["vehicle"]["mass"] == (1600.0, defaults.vehicle.body.mass)
    assert "cosim" not in diff and all(changed for changed in diff.values())
    rows = parameter_differences(scn)
    assert ("road.mu", 0.5, defaults.road.mu) in rows and ("vehicle.mass", 1600.0, 1480.0) in rows
    assert len(rows) == sum(len(changed) for changed in diff.values())
    assert parameter_differences(Scenario()) == [] and Scenario().differences_from_defaults() == {}
    # A scenario built in code carries its differences into overrides.
    built = Scenario(name="x", road=scn.road)
    assert built.with_overrides({"esc.enabled": False}).road == scn.road


def test_unit_suffix_and_surface(tmp_path):
    scn = load(write(tmp_path, '[driver]\namplitude_deg = 180\nspeed_kmh = 72\n[road]\nsurface = "snow"\n'))
    assert scn.driver.amplitude == pytest.approx(math.pi)
    assert scn.driver.speed == pytest.approx(20.0)
    assert (scn.road.mu, scn.road.mu_sliding) == (0.2, 0.15)


def test_overrides_rederive_dependent_defaults(tmp_path):
    scn = load(write(tmp_path, GOOD), ["road.mu=0.3", "esc.enabled=false", "duration=3"])
    assert scn.road.mu == 0.3 and not scn.esc.enabled and scn.duration == 3.0
    assert scn.esc.mu_estimate == EscParams().mu_estimate      # the road's friction does not reach the ECU
    again = scn.with_overrides(["road.mu=0.9"])
    assert again.road.mu_sliding == pytest.approx(0.9 * 0.75 / 0.8)


@pytest.mark.parametrize("text, expected", [
    ("[road]\nmux = 0.3\n", ["road.mux", "did you mean 'mu'", ":2:"]),
    ("[vehicle]\nmass = -1.0\n", ["vehicle.mass", "out of range", "100.0 <= value", ":2:"]),
    ("[road]\nmu = 2.5\n", ["road.mu", "value <= 2.0"]),
    ("[driver]\nspeed = \"fast\"\n", ["driver.speed", "expected a number"]),
    ("[driver]\nmaneuver = \"slalom\"\n", ["driver.maneuver", "'sine_with_dwell'"]),
    ("[road]\nmu = 0.5\nmu_sliding = 0.7\n", ["road.mu_sliding", "exceeds"]),
    ("[road\nmu = 0.5\n", ["malformed TOML", "line 1"]),
    ("[bogus]\nx = 1\n", ["bogus", "unknown key"]),
    ("duration = -1\n", ["duration", "0 < value"]),
])
def test_bad_scenarios_name_file_key_and_line(tmp_path, text, expected, capsys):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load(path)
    for part in expected:
        assert part in str(info.value)
    assert str(path) in str(info.value)
    # the command line: exit code 2, one line, no traceback
    assert cli.main(["run", str(path), "--mode", "mono", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_missing_file_and_bad_override(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "none.toml"), "--mode", "mono"]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    assert cli.main(["run", "--set", "road.mu", "--mode", "mono"]) == 2
    assert "SECTION.KEY=VALUE" in capsys.readouterr().err
    assert cli.main(["run", "--set", "rod.mu=0.3", "--mode", "mono"]) == 2
    assert "did you mean 'road'" in capsys.readouterr().err


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli.main(["run", "--mode", "mono", "--out", str(blocker / "sub")]) == 2
    assert "not writable" in capsys.readouterr().err


def test_builtin_default_is_the_sine_with_dwell_file():
    from pathlib import Path
    shipped = load(Path(__file__).parents[1] / "scenarios" / "sine_with_dwell.toml")
    builtin = Scenario(name="sine_with_dwell")
    assert shipped.parameters()["vehicle"] == builtin.parameters()["vehicle"]
    for section in ("road", "driver", "esc", "cosim", "solver"):
        assert shipped.parameters()[section] == builtin.parameters()[section], section


def test_overrides_apply_to_the_given_keys_and_derived_values_follow(tmp_path):
    path = write(tmp_path, '[road]\nsurface = "asphalt_wet"\nmu = 0.5\nmu_sliding = 0.45\n[esc]\nmu_estimate = 0.7\n')
    scn = load(path)
    lower = scn.with_overrides(["road.mu=0.3"])
    # the file's sliding value gives way to the new peak (with the surface's sliding/peak ratio),
    # its explicit ECU estimate stays
    assert lower.road.mu_sliding == pytest.approx(0.3 * 0.525 / 0.6) and lower.esc.mu_estimate == 0.7
    snow = scn.with_overrides(['road.surface="snow"'])
    assert (snow.road.mu, snow.road.mu_sliding) == (0.2, 0.15)
    # overrides stack: the second keeps the first
    both = lower.with_overrides(["esc.enabled=false"])
    assert both.road.mu == 0.3 and not both.esc.enabled and both.name == scn.name


def test_an_override_replaces_the_files_value_in_either_unit_form(tmp_path):
    """`--set driver.speed=12` over a file's speed_kmh (and the other way round) replaces it; both forms in the
    overrides are still one value given twice."""
    path = write(tmp_path, '[driver]\nspeed_kmh = 40.0\namplitude = 0.5\n')
    assert load(path, ["driver.speed=12"]).driver.speed == 12.0
    assert load(path, ["driver.amplitude_deg=90"]).driver.amplitude == pytest.approx(math.pi / 2)
    assert load(path).with_overrides(["driver.speed=15"]).driver.speed == 15.0
    with pytest.raises(ScenarioError, match="given twice"):
        load(path, ["driver.speed=12", "driver.speed_kmh=50"])
