"""Compiled physics: the same source modules, compiled by mypyc, loaded in place of the Python ones.

The modules in COMPILED_MODULES are plain, fully typed Python. ``evesc native build`` (and ``evesc build``,
which bundles the result into the FMUs) compiles them unchanged with mypyc into C extension modules; nothing
is written twice, and the compiled code gives the same numbers as the Python code (tests/test_native.py).

Which one runs is decided once, when the package is imported (``evesc/__init__.py`` calls ``activate``):
if a build made from exactly these source files for this interpreter exists, its folder goes in front of
the package's ``__path__``, so ``import evesc.physics.vehicle`` finds the extension module before ``vehicle.py``.
Otherwise, or with ``EVESC_NATIVE=0`` in the environment, the Python modules run. A build is looked for in
the package's own ``_native`` folder (how an FMU carries it) and in the user cache (``EVESC_CACHE_DIR``,
else ``$XDG_CACHE_HOME/evesc`` or ``~/.cache/evesc``). Its folder name is a hash of the sources and the
interpreter's ABI, so an edited module can never run stale compiled code: the edit changes the hash and
the Python module runs until the next build.

A build is trusted by its content, not its name: its manifest lists every file with its size and CRC-32, and
a build whose files differ (a copy cut short, a disk error, a tmp cleaner) is never loaded, since a shared
library cut short kills the process by SIGBUS when it is mapped. The Python modules run instead, with a
one-line note, and ``evesc native build`` compiles the build anew.

Standard library only: the FMUs import this module.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import zlib
from importlib.machinery import EXTENSION_SUFFIXES

# os.path rather than pathlib, sysconfig: this runs at every `import evesc`, FMU hosts included.
PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # evesc/, above native/

# Compiled together (one mypyc group): the plant and its solver, the ECU and the driver, the parameter
# records they read (native records make every parameter read a field access instead of a lookup), and an
# FMU's doStep around them (its checks and the three models' step hooks).
COMPILED_MODULES = ("physics.parameters", "physics.tyre", "physics.body", "physics.motor", "physics.brake",
                    "physics.road", "physics.vehicle", "physics.integrator", "control.schedule",
                    "control.estimation", "control.slip_control", "control.esc",
                    "control.driver", "fmi.stepping", "fmi.model_steps")
COMPILED_PACKAGES = ("physics", "control", "fmi")


def module_file(name: str, suffix: str = ".py") -> str:
    """A compiled module's file, relative to the package folder: "physics.tyre" -> physics/tyre.py."""
    return os.path.join(*name.split(".")) + suffix

DISABLE_VARIABLE = "EVESC_NATIVE"       # "0": always the Python modules
CACHE_VARIABLE = "EVESC_CACHE_DIR"
BUNDLE_FOLDER = "_native"               # inside a package copy (an FMU's resources/evesc)
MANIFEST = "manifest.json"

# What activate() found: the build folder in use, or None (the Python modules run).
active_build: str | None = None


def abi_tag() -> str:
    """The extension suffix of this interpreter (implementation, version, platform): sysconfig's EXT_SUFFIX."""
    return EXTENSION_SUFFIXES[0] if EXTENSION_SUFFIXES else ""


def build_key(package_dir: str = PACKAGE_DIR) -> str:
    """Hash of the compiled modules' sources and the interpreter ABI: the name of a matching build."""
    digest = hashlib.sha256(abi_tag().encode())
    for name in COMPILED_MODULES:
        with open(os.path.join(package_dir, module_file(name)), "rb") as handle:
            source = handle.read()
        digest.update(len(source).to_bytes(8, "little"))
        digest.update(source)
    return digest.hexdigest()[:24]


def cache_root() -> str:
    """Where `evesc native build` keeps builds for this user."""
    if os.environ.get(CACHE_VARIABLE):
        return os.environ[CACHE_VARIABLE]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "evesc")


def cache_folder(key: str) -> str:
    """The user-cache folder of the build named `key` (evesc native build writes it)."""
    return os.path.join(cache_root(), "native", key)


def find_build(key: str, package_dir: str = PACKAGE_DIR) -> str | None:
    """The first sound build named `key`: the package's own bundle (inside an FMU), else the cache. A damaged
    one is passed over, with a note on stderr (once per folder)."""
    for folder in (os.path.join(package_dir, BUNDLE_FOLDER, key), cache_folder(key)):
        if not os.path.isdir(folder):
            continue
        damage = damaged(folder)
        if damage is None:
            return folder
        if folder not in _noted:
            _noted.add(folder)
            print(f"evesc: the compiled physics in {folder} is damaged ({damage}); running the Python physics "
                  "(`evesc native build` compiles it anew)", file=sys.stderr)
    return None


_noted: set[str] = set()


def file_list(folder: str | os.PathLike) -> dict[str, list[int]]:
    """Every file of a build folder but its manifest: {path relative to it: [size, CRC-32]}, as the manifest
    records them."""
    files = {}
    for parent, _, names in os.walk(folder):
        for name in names:
            path = os.path.join(parent, name)
            relative = os.path.relpath(path, folder).replace(os.sep, "/")
            if relative != MANIFEST:
                with open(path, "rb") as handle:
                    files[relative] = [os.fstat(handle.fileno()).st_size, zlib.crc32(handle.read())]
    return files


def first_difference(folder: str | os.PathLike, files) -> str | None:
    """What differs first between `folder` and `files` ((path relative to it, size, CRC-32) each), or None.
    The sizes first: a file cut short is told without reading anything. Also the extracted-FMU cache's check
    (support.extracted_fmus), against a zip's directory."""
    files = list(files)
    name = ""
    try:
        for name, size, _ in files:
            actual = os.stat(os.path.join(folder, name)).st_size
            if actual != size:
                return f"{name} has {actual} bytes, not {size}"
        for name, _, crc in files:
            with open(os.path.join(folder, name), "rb") as handle:
                if zlib.crc32(handle.read()) != crc:
                    return f"{name} differs from its checksum"
    except FileNotFoundError:
        return f"{name} is missing"
    except OSError as exc:
        return f"{name} cannot be read ({exc.strerror or exc})"
    return None


def damaged(folder: str | os.PathLike) -> str | None:
    """Why a build folder cannot be loaded, or None when it is sound: its manifest, one extension per compiled
    module, and every file the manifest lists with its size and CRC-32 (first_difference)."""
    try:
        with open(os.path.join(folder, MANIFEST), encoding="utf-8") as handle:
            manifest = json.load(handle)
        if "files" not in manifest:
            return "made by an older evesc, without the files' checksums"
        listed = [(relative, size, crc) for relative, (size, crc) in manifest["files"].items()]
    except FileNotFoundError:
        return f"{MANIFEST} is missing"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"its manifest cannot be read ({type(exc).__name__}: {exc})"
    suffix = abi_tag()
    for name in COMPILED_MODULES:
        module = "evesc/" + module_file(name, suffix).replace(os.sep, "/")
        if module not in {relative for relative, _, _ in listed}:
            return f"{module} is not in its manifest"
    return first_difference(folder, listed)


def is_complete(folder: str | os.PathLike) -> bool:
    """A sound build folder (see damaged)."""
    return damaged(folder) is None


_found: list[str | None] = []   # the build activate() chose, once per process


def activate(package_path: list[str], subpackage: str) -> str | None:
    """Put the matching build's folder of `subpackage` in front of `package_path` (that subpackage's
    ``__path__``); the build folder or None.

    Called from the compiled subpackages' __init__, before any of their modules can have been imported; the
    build is chosen once, by the first of them, so a process never mixes compiled and Python versions.
    """
    global active_build
    if not _found:
        _found.append(_choose_build())
    found = _found[0]
    if found is None:
        return None
    package_path.insert(0, os.path.join(found, "evesc", subpackage))
    # mypyc's shared runtime of the group is a top-level extension module beside the package folder.
    if found not in sys.path:
        sys.path.append(found)
    active_build = found
    return found


def _choose_build() -> str | None:
    if os.environ.get(DISABLE_VARIABLE, "1") == "0" or not abi_tag():
        return None
    try:
        return find_build(build_key())
    except OSError:   # a source missing or unreadable: run what is there, as Python
        return None


def describe() -> str:
    """One line for reports: which physics code this process runs."""
    if active_build is None:
        return "python"
    return f"native (mypyc, {active_build})"
