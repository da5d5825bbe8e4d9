"""The scenario library by name: `evesc run NAME`, `evesc scenarios`, and a name that is neither a file nor a
library scenario refused with the library's names."""

from __future__ import annotations

from pathlib import Path

import pytest

from evesc import cli
from evesc.cosim import scenario_library
from evesc.cosim.scenario import ScenarioError, load

REPOSITORY = Path(__file__).resolve().parents[1]
LIBRARY = sorted(path.stem for path in (REPOSITORY / "scenarios").glob("*.toml"))


def test_the_library_is_the_checkouts_scenarios_folder():
    assert scenario_library.folder() == REPOSITORY / "scenarios"
    assert scenario_library.names() == LIBRARY


def test_a_library_name_loads_that_file(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)   # no scenarios/ here: the name alone finds it
    by_name = load("sine_with_dwell", ["esc.enabled=false"])
    by_path = load(REPOSITORY / "scenarios" / "sine_with_dwell.toml", ["esc.enabled=false"])
    assert by_name == by_path
    assert load("sine_with_dwell.toml") == load(REPOSITORY / "scenarios" / "sine_with_dwell.toml")


def test_a_file_of_that_name_in_the_working_directory_comes_first(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sine_with_dwell").write_text('name = "mine"\nduration = 0.5\n')
    assert load("sine_with_dwell").name == "mine"


@pytest.mark.parametrize("name", ["sine_with_dwel", "nowhere/sine_with_dwell", "scenarios/none.toml",
                                  "sine_with_dwell.tom"])
def test_neither_a_file_nor_a_library_name_exits_2_listing_the_library(capsys, monkeypatch, tmp_path, name):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", name, "--mode", "mono", "--no-plots", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"evesc: error: {name}: no such scenario file, nor a name in the scenario library (")
    assert all(library_name in err for library_name in LIBRARY)
    with pytest.raises(ScenarioError):
        load(name)


def test_evesc_scenarios_lists_every_name_with_its_first_sentence(capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == LIBRARY
    sine = next(line for line in lines if line.startswith("sine_with_dwell "))
    assert "FMVSS 126 sine with dwell at 80 km/h" in sine
    paper = next(line for line in lines if line.startswith("paper_understeer "))
    assert "Figs. 11-12" in paper   # an abbreviation's full stop does not end the sentence
    assert all(len(line) <= max(map(len, LIBRARY)) + 2 + scenario_library.SUMMARY_CHARS for line in lines)


def test_a_scenario_without_a_description_is_listed_by_its_name(tmp_path):
    path = tmp_path / "bare.toml"
    path.write_text("duration = 1.0\n")
    assert scenario_library.summary(path) == ""
