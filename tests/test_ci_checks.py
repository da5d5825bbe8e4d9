"""The checks .ci/run makes, as a contributor expects them: which tests its pure-Python pass runs and which
linters and type checks it calls. These read the files that say so; .ci/run itself is what runs them."""

from __future__ import annotations

import ast
import json
import re
import shutil
import subprocess
import sys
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


# ------------------------------------------------------------------------- the pass on another Python
OTHER_PYTHON = ROOT / ".ci" / "other-python"


def which_other_python(pyenv_root: Path) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "HOME": str(pyenv_root), "PYENV_ROOT": str(pyenv_root)}
    return subprocess.run(["bash", str(OTHER_PYTHON), "--which"], env=env, capture_output=True, text=True)


def test_ci_run_runs_the_pure_python_tests_on_another_python():
    assert ".ci/other-python" in CI_RUN.read_text()


def test_without_another_python_in_pyenv_the_pass_says_why(tmp_path):
    done = which_other_python(tmp_path)
    assert done.returncode == 1
    assert done.stdout.strip() == f"no Python 3.12 or 3.13 under {tmp_path}/versions (pyenv): other-Python pass skipped"


@pytest.mark.parametrize("versions, chosen", [(["3.11.7", "3.13.0"], "3.13.0"),
                                               (["3.11.7", "3.12.1", "3.13.0"], "3.12.1")])
def test_the_other_python_comes_from_pyenv_and_is_not_3_11(tmp_path, versions, chosen):
    for version in versions:
        python = tmp_path / "versions" / version / "bin" / "python3"
        python.parent.mkdir(parents=True)
        python.write_text("#!/bin/sh\n")
        python.chmod(0o755)
    done = which_other_python(tmp_path)
    assert (done.returncode, done.stdout.strip()) == (0, str(tmp_path / "versions" / chosen / "bin" / "python3"))


# ------------------------------------------------------------------------- type check and linter
TYPED_PACKAGES = ("fmu_src/evesc/physics", "fmu_src/evesc/control")


def test_ci_run_type_checks_physics_and_control_strictly():
    assert re.search(r"mypy --strict " + " ".join(TYPED_PACKAGES) + r"\b", CI_RUN.read_text())


def test_the_checkers_are_dev_dependencies_tasks_py_installs():
    extras = pyproject()["project"]["optional-dependencies"]
    assert any(req.startswith("mypy") for req in extras["dev"])
    assert re.search(r"\[[^]]*\bdev\b[^]]*\]", (ROOT / "tasks.py").read_text())


def test_physics_and_control_pass_mypy_strict():
    pytest.importorskip("mypy")
    done = subprocess.run([sys.executable, "-m", "mypy", "--strict", *TYPED_PACKAGES], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout


def test_ci_run_lints_with_ruff_as_configured_in_pyproject():
    ruff = pyproject()["tool"]["ruff"]
    assert ruff["line-length"] == 120
    assert sorted(ruff["lint"]["select"]) == ["E", "F", "I", "W"]
    assert any(req.startswith("ruff") for req in pyproject()["project"]["optional-dependencies"]["dev"])
    text = CI_RUN.read_text()
    assert re.search(r"ruff check\b", text)
    assert "ruff format" not in text   # waits for the single reformat commit


def test_every_ruff_finding_is_one_its_autofix_makes():
    """The hand-fixes are done: what `ruff check` still reports, `ruff check --fix` fixes (safely), so the
    autofix commit can be regenerated by the command alone. Imports kept on purpose say so (noqa)."""
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent))
    if ruff is None:
        pytest.skip("ruff is not installed (the dev extra)")
    done = subprocess.run([ruff, "check", "--output-format", "json", "--exit-zero", "."], cwd=ROOT,
                          capture_output=True, text=True, check=True)
    by_hand = [f"{f['filename']}:{f['location']['row']}: {f['code']} {f['message']}" for f in json.loads(done.stdout)
               if not f.get("fix") or f["fix"].get("applicability") != "safe" or f["code"] in KEPT_ON_PURPOSE]
    assert by_hand == []


# Deleting an import ruff sees no use of can drop one made for its effect (fmi/slave.py imports every physics
# module with the first FMU a host loads): each is decided by hand, removed or marked noqa with the reason.
KEPT_ON_PURPOSE = ("F401",)
