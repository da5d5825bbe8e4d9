"""Compiled physics: the same source modules, compiled by mypyc, loaded in place of the Python ones.

The modules in COMPILED_MODULES are plain, fully typed Python. ``evesc native build`` (and ``evesc build``,
which bundles the result into the FMUs) compiles them unchanged with mypyc into C extension modules; nothing
is written twice, and the compiled code gives the same numbers as the Python code (tests/test_native.py).

Which one runs is decided once, when the package is imported (``evesc/__init__.py`` calls ``activate``):
if a build made from exactly these source files for this interpreter exists, its folder goes in front of
the package's ``__path__``, so ``import evesc.vehicle`` finds the extension module before ``vehicle.py``.
Otherwise, or with ``EVESC_NATIVE=0`` in the environment, the Python modules run. A build is looked for in
the package's own ``_native`` folder (how an FMU carries it) and in the user cache (``EVESC_CACHE_DIR``,
else ``$XDG_CACHE_HOME/evesc`` or ``~/.cache/evesc``). Its folder name is a hash of the sources and the
interpreter's ABI, so an edited module can never run stale compiled code: the edit changes the hash and
the Python module runs until the next build.

Standard library only: the FMUs import this module.
"""

from __future__ import annotations

import hashlib
import os
import sys
import sysconfig
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

# Compiled together (one mypyc group): the plant and its solver, the ECU and the driver, and the parameter
# records they read (native records make every parameter read a field access instead of a lookup).
COMPILED_MODULES = ("parameters", "tyre", "body", "motor", "brake", "road", "vehicle", "integrator",
                    "schedule", "esc", "driver")

DISABLE_VARIABLE = "EVESC_NATIVE"       # "0": always the Python modules
CACHE_VARIABLE = "EVESC_CACHE_DIR"
BUNDLE_FOLDER = "_native"               # inside a package copy (an FMU's resources/evesc)
MANIFEST = "manifest.json"

# What activate() found: the build folder in use, or None (the Python modules run).
active_build: Path | None = None


def abi_tag() -> str:
    """The extension suffix of this interpreter (implementation, version, platform)."""
    return str(sysconfig.get_config_var("EXT_SUFFIX") or "")


def build_key(package_dir: Path = PACKAGE_DIR) -> str:
    """Hash of the compiled modules' sources and the interpreter ABI: the name of a matching build."""
    digest = hashlib.sha256(abi_tag().encode())
    for name in COMPILED_MODULES:
        source = (package_dir / f"{name}.py").read_bytes()
        digest.update(len(source).to_bytes(8, "little"))
        digest.update(source)
    return digest.hexdigest()[:24]


def cache_root() -> Path:
    """Where `evesc native build` keeps builds for this user."""
    if os.environ.get(CACHE_VARIABLE):
        return Path(os.environ[CACHE_VARIABLE])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "evesc"


def candidates(key: str, package_dir: Path = PACKAGE_DIR) -> list[Path]:
    """Build folders that would match, in the order they are tried."""
    return [package_dir / BUNDLE_FOLDER / key, cache_root() / "native" / key]


def is_complete(folder: Path) -> bool:
    """A build folder with its manifest and one extension per compiled module."""
    suffix = abi_tag()
    return ((folder / MANIFEST).is_file()
            and all((folder / "evesc" / f"{name}{suffix}").is_file() for name in COMPILED_MODULES))


def activate(package_path: list[str]) -> Path | None:
    """Put a matching build in front of `package_path` (the package's ``__path__``); the folder or None.

    Called once, from evesc/__init__.py, before any compiled module can have been imported: a process never
    mixes compiled and Python versions of these modules.
    """
    global active_build
    if os.environ.get(DISABLE_VARIABLE, "1") == "0" or not abi_tag():
        return None
    try:
        key = build_key()
        found = next((folder for folder in candidates(key) if is_complete(folder)), None)
    except OSError:   # a source missing or unreadable: run what is there, as Python
        return None
    if found is None:
        return None
    package_path.insert(0, str(found / "evesc"))
    # mypyc's shared runtime of the group is a top-level extension module beside the package folder.
    if str(found) not in sys.path:
        sys.path.append(str(found))
    active_build = found
    return found


def describe() -> str:
    """One line for reports: which physics code this process runs."""
    if active_build is None:
        return "python"
    return f"native (mypyc, {active_build})"
