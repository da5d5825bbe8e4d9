#!/usr/bin/env python3
"""Project tasks on a fresh machine with only Python 3.11+: each creates .venv, installs evesc into it and
compiles its physics with mypyc where a C compiler is at hand (evesc.native; a no-op while nothing changed).

    python3 tasks.py demo     # the main job: build the FMUs, sine with dwell ESC on/off, cosim and mono
    python3 tasks.py test     # the test suite (pytest)
    python3 tasks.py bench    # the benchmarks
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if sys.platform == "win32" else "bin")
STAMP = VENV / ".evesc-installed"


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"evesc needs Python 3.11 or newer, this is {sys.version.split()[0]}")
    wanted = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text() == wanted and (BIN / "python").exists():
        return
    if not (BIN / "python").exists():
        print(f"creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pip = [str(BIN / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*pip, "--upgrade", "pip"], check=True)
    subprocess.run([*pip, "-e", f"{ROOT}[test,dev,cosim-tools,native]"], check=True)
    STAMP.write_text(wanted)


def ensure_native() -> None:
    """Compile the physics with mypyc unless a build of the current sources exists (evesc.native): every
    process started after this runs the compiled modules. Where it cannot be done, the Python ones run."""
    if subprocess.call([str(BIN / "evesc"), "native", "build"], cwd=ROOT) != 0:
        print("note: running the Python physics (see the message above)", flush=True)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test", "bench"):
        print(__doc__)
        return 2
    ensure_venv()
    ensure_native()
    task, rest = argv[0], argv[1:]
    if task == "demo":
        return subprocess.call([str(BIN / "evesc"), "demo", "--out", "out/demo", *rest], cwd=ROOT)
    if task == "test":
        return subprocess.call([str(BIN / "python"), "-m", "pytest", *rest], cwd=ROOT)
    return subprocess.call([str(BIN / "python"), "benchmarks/run.py", *rest], cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
