"""Scenario files are data, the table manoeuvre reads only its file, FMUs come only from the given paths."""

import builtins
from pathlib import Path

from evesc import api, master
from evesc.fmu_build import build_fmus
from evesc.scenario import load


def test_scenario_text_is_never_executed(tmp_path):
    marker = tmp_path / "pwned"
    payload = f"__import__('os').system('touch {marker}')"
    path = tmp_path / "s.toml"
    path.write_text(f'name = "{payload}"\ndescription = "{payload}"\n[driver]\nmaneuver = "constant"\n')
    scn = load(path)
    api.run(scn.with_overrides({"duration": 0.05}), mode="mono")
    assert scn.name == payload and not marker.exists()


def test_the_table_maneuver_opens_only_its_file(tmp_path, monkeypatch):
    table = tmp_path / "steer.csv"
    table.write_text("time,steering_wheel_angle\n0,0\n0.1,0.5\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text('[driver]\nmaneuver = "table"\ntable_file = "steer.csv"\n')
    scn = load(scenario).with_overrides({"duration": 0.2})
    opened = []
    real_open = builtins.open

    def watching_open(file, *args, **kwargs):
        opened.append(Path(file).resolve())
        return real_open(file, *args, **kwargs)
    monkeypatch.setattr(builtins, "open", watching_open)
    api.run(scn, mode="mono")
    monkeypatch.undo()
    assert opened == [table.resolve()]


def test_fmus_are_loaded_only_from_the_given_directory(tmp_path, monkeypatch):
    built = build_fmus(tmp_path)
    seen = []
    real = master.unzipped

    def watching(path):
        seen.append(Path(path).resolve())
        return real(path)
    monkeypatch.setattr(master, "unzipped", watching)
    api.run(load(Path(__file__).parents[1] / "scenarios" / "sine_with_dwell.toml").with_overrides(
        {"duration": 0.05}), mode="cosim", fmu_dir=tmp_path)
    assert sorted(seen) == sorted(p.resolve() for p in built.values())
