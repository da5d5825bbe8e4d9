"""Scenario files are data, the table manoeuvre reads only its file, FMUs come only from the given paths."""

import builtins
import os
import sys
from pathlib import Path

from evesc import api
from evesc.cosim import component
from evesc.cosim.scenario import load
from evesc.fmi.build import build_fmus

# Audit hooks cannot be removed: one hook for the whole session, recording only while a test sets "active".
_AUDIT = {"installed": False, "active": False, "opened": []}


def _audit_open(event, args):
    if _AUDIT["active"] and event == "open":
        _AUDIT["opened"].append(args[0])


def _install_open_audit():
    if not _AUDIT["installed"]:
        sys.addaudithook(_audit_open)
        _AUDIT["installed"] = True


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
    api.run(scn, mode="mono")   # once unwatched, so that lazy imports of the package do not show below
    opened = []
    real_open = builtins.open

    def watching_open(file, *args, **kwargs):
        opened.append(Path(file).resolve())
        return real_open(file, *args, **kwargs)
    monkeypatch.setattr(builtins, "open", watching_open)
    # builtins.open is not the only way in (io.open, os.open, Path.read_text, C extensions): the "open"
    # audit event sees them all.
    _install_open_audit()
    _AUDIT["opened"] = []
    _AUDIT["active"] = True
    try:
        api.run(scn, mode="mono")
    finally:
        _AUDIT["active"] = False
    monkeypatch.undo()
    assert opened == [table.resolve()]
    audited = [Path(os.fsdecode(f)).resolve() if isinstance(f, (str, bytes, os.PathLike)) else f
               for f in _AUDIT["opened"]]
    assert audited == [table.resolve()]


def test_fmus_are_loaded_only_from_the_given_directory(tmp_path, monkeypatch):
    built = build_fmus(tmp_path)
    seen = []
    real = component.unzipped

    def watching(path):
        seen.append(Path(path).resolve())
        return real(path)
    monkeypatch.setattr(component, "unzipped", watching)
    api.run(load(Path(__file__).parents[1] / "scenarios" / "sine_with_dwell.toml").with_overrides(
        {"duration": 0.05}), mode="cosim", fmu_dir=tmp_path)
    assert sorted(seen) == sorted(p.resolve() for p in built.values())
