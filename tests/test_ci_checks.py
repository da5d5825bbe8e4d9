"""The checks .ci/run makes, as a contributor expects them: which tests its pure-Python pass runs and which
linters and type checks it calls. These read the files that say so; .ci/run itself is what runs them."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CI_RUN = ROOT / ".ci" / "run"
MARKER = "pure_python"
# The physics, control, parameter and co-simulation tests: what an FMU host of another Python version runs.
PURE_PYTHON_MODULES = ("test_tyre", "test_vehicle", "test_integrator", "test_esc", "test_driver",
                       "test_parameters", "test_monolithic", "test_cosim", "test_fmus", "test_abuse")


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def module_markers(path: Path) -> set[str]:
    """The marker names a test module's top-level `pytestmark` assigns (one marker or a list of them)."""
    found: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark"
                                                for t in node.targets):
            values = node.value.elts if isinstance(node.value, (ast.List, ast.Tuple)) else [node.value]
            found |= {v.attr for v in values if isinstance(v, ast.Attribute)}
    return found


def test_the_pure_python_marker_is_registered_and_strict():
    options = pyproject()["tool"]["pytest"]["ini_options"]
    assert any(line.split(":")[0].strip() == MARKER for line in options.get("markers", []))
    assert "--strict-markers" in options["addopts"].split()


@pytest.mark.parametrize("module", PURE_PYTHON_MODULES)
def test_the_physics_modules_carry_the_marker(module):
    assert MARKER in module_markers(ROOT / "tests" / f"{module}.py")


def test_the_pure_python_pass_selects_by_marker_not_by_a_list_of_files():
    text = CI_RUN.read_text()
    assert re.search(rf"-m {MARKER}\b", text)
    assert not re.search(r"tests/test_\w+\.py", text), "a hand-kept list of test files"
