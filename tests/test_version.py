"""Which evesc a result or an FMU came from: `evesc --version`, and the version and physics hash in every
summary.json and in every FMU's model description."""

from __future__ import annotations

import json
import tomllib
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import pytest

import evesc
from evesc import cli
from evesc.fmi import provenance
from evesc.fmi.build import MODELS, build_fmus

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "sine_with_dwell.toml"


def expected_version_text() -> str:
    return f"evesc {evesc.__version__} (physics {provenance.physics_hash()[:12]})"


def test_the_package_version_is_the_one_pyproject_declares():
    assert evesc.__version__ == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def test_version_option_prints_the_version_and_the_physics_hash(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == expected_version_text() + "\n"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.mark.parametrize("mode", ["mono", "cosim"])
def test_every_summary_names_the_version_and_the_physics_hash(tmp_path, fmus, mode):
    out = tmp_path / mode
    assert cli.main(["run", str(SCENARIO), "--mode", mode, "--set", "duration=0.2", "--no-plots",
                     "--fmu-dir", str(fmus["EvVehicle"].parent), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evesc_version"] == evesc.__version__
    assert summary["physics_hash"] == provenance.physics_hash()


@pytest.mark.parametrize("model", MODELS)
def test_every_model_description_names_the_version_and_the_physics_hash(fmus, model):
    with zipfile.ZipFile(fmus[model]) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    assert root.get("version") == evesc.__version__
    assert root.get("generationTool").startswith(expected_version_text() + ", PythonFMU ")
    hash_start = root.find(f"ModelVariables/ScalarVariable[@name='{provenance.HASH_VARIABLE}']/String").get("start")
    assert hash_start == provenance.physics_hash()
