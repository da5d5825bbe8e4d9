"""The README's commands run as a user types them, and every repository path it names exists, so that a stale
path, option or scenario name fails the suite instead of the reader.

The commands are the lines of the README's ```sh blocks (a trailing backslash continues a line). Each runs in
bash from the repository root with this interpreter's venv first on PATH, as in an activated venv; what it
writes under `out/` or `~/` goes to a temporary folder instead. A run of the scenario library is shortened as a
user would shorten it (`--set duration=...`). Each command has a rule below: how it runs, or which test or
check runs it instead (the suite itself is run by .ci/run through the README's own test command).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SHORT = "--set duration=0.5"   # the scenarios run 6 s and more: half a second passes through every stage

# (pattern, how, what): how is "run" (append `what`), "outside" (run from an empty folder outside the checkout,
# append `what`) or "elsewhere" (`what` names the test or check that runs it).
RULES: list[tuple[str, str, str]] = [
    (r"^python3 tasks\.py test$", "elsewhere", ".ci/run"),
    (r"^python3 tasks\.py test \S+", "run", ""),
    (r"^python3 tasks\.py demo$", "run", "--out out/demo"),
    (r"^python3 tasks\.py bench ", "run", "--only rhs,first_step --out out/bench.json"),
    (r"^python3 -m venv ~/evesc-env && ~/evesc-env/bin/pip install \.$", "elsewhere",
     "tests/test_installed_package.py"),
    (r"^~/evesc-env/bin/evesc (--version|scenarios)$", "outside", ""),
    (r"^~/evesc-env/bin/evesc run ", "outside", SHORT),
    (r"^evesc (run|compare|sweep|ssp) ", "run", SHORT),
    (r"^evesc build ", "run", ""),
    (r"^for m in \w+ \w+ \w+; do unzip ", "run", ""),
    (r"^cc ", "run", ""),
    (r"^env -i ", "run", ""),
    # the two processes over udp_multicast in a private network namespace, as that test runs them
    (r"^unshare -rn sh -c 'ip link set lo up multicast on ", "elsewhere", "tests/test_can_ecu.py"),
]
# Where a repository path may start; a token of the README beginning so must name a file or folder that exists.
REPOSITORY_FOLDERS = ("fmu_src/", "tests/", "scenarios/", "docs/", "benchmarks/", "vehicle_fmu/", "controller_fmu/",
                      "driver_fmu/", ".ci/")
PACKAGE_FOLDERS = ("physics/", "control/", "fmi/", "cosim/", "support/", "native/", "analysis/", "execution/",
                   "procedures/")


def readme_commands(text: str) -> list[str]:
    """The command lines of the ```sh blocks, continuations joined, comments and blank lines dropped."""
    commands = []
    for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = re.sub(r"\s+#\s.*$", "", line).strip()
            if line and not line.startswith("#"):
                commands.append(line)
    return commands


def rule(command: str) -> tuple[str, str]:
    for pattern, how, what in RULES:
        if re.search(pattern, command):
            return how, what
    raise AssertionError(f"a README command with no rule in tests/test_readme.py: {command!r}")


def test_every_readme_command_has_a_rule_and_the_quick_start_is_two_commands():
    text = README.read_text()
    for command in readme_commands(text):
        how, what = rule(command)
        if how == "elsewhere":
            assert (ROOT / what).is_file(), f"{command!r} is said to be run by {what}, which does not exist"
    quick_start = text.split("\n## Quick start\n", 1)[1]
    first_block = re.search(r"^```sh\n.*?^```", quick_start, flags=re.S | re.M).group()
    assert readme_commands(first_block) == ["python3 tasks.py demo", "python3 tasks.py test"]
    assert "\npython3 tasks.py test\n" in (ROOT / ".ci" / "run").read_text()   # CI runs the README's command


def test_every_repository_path_the_readme_names_exists():
    """A link's target, a path from the repository's root, or a module path inside the package (`cosim/plan.py`)."""
    text = README.read_text()
    links = [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if "://" not in t]
    code = " ".join([*re.findall(r"`([^`\n]+)`", text), *readme_commands(text)])
    named = [t.rstrip(".,:;") for t in re.findall(r"[\w./-]+", code)]
    paths = {*links, *(t for t in named if t.startswith(REPOSITORY_FOLDERS))}
    paths |= {f"fmu_src/evesc/{t}" for t in named if t.startswith(PACKAGE_FOLDERS)}
    missing = sorted(path for path in paths if not (ROOT / path).exists())
    assert len(paths) > 20 and not missing, f"the README names paths that do not exist: {missing}"


def test_the_readme_is_at_most_320_lines():
    assert len(README.read_text().splitlines()) <= 320


COMMANDS = [c for c in readme_commands(README.read_text()) if rule(c)[0] != "elsewhere"]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    root = tmp_path_factory.mktemp("readme")
    for folder in ("home", "out", "elsewhere"):
        (root / folder).mkdir()
    return root


@pytest.mark.parametrize("command", COMMANDS)
def test_the_readme_command_runs(command, scratch):
    """Each in the README's order: the C host's commands use the FMUs the build before them wrote."""
    how, what = rule(command)
    line = f"{command} {what}".strip().replace("~/evesc-env/bin/evesc", "evesc").replace("~/", f"{scratch}/home/")
    line = re.sub(r"(?<![\w/.~-])out/", f"{scratch}/out/", line)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    cwd = scratch / "elsewhere" if how == "outside" else ROOT
    done = subprocess.run(["bash", "-c", f"set -euo pipefail\n{line}"], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, (f"{command}\n  ran as: {line}\n  in {cwd}, exit {done.returncode}\n"
                                  f"{done.stderr[-3000:]}")
