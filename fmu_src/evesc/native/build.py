"""Compile the physics modules with mypyc into the user cache (see evesc.native for how they are chosen).

    evesc native build      # compile (slow the first time; a no-op while the sources are unchanged)
    evesc native status     # which physics code a new process would run, and why

Needs the ``native`` extra (mypy, whose mypyc does the compiling, and setuptools) and a C compiler. Without
them nothing breaks: the Python modules run, only slower.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

from .. import native


class NativeBuildError(RuntimeError):
    """The physics could not be compiled (no mypyc, no C compiler, a type error mypyc refuses)."""


def missing_tools() -> str | None:
    """Why compiling cannot even start here, or None."""
    for module, package in (("mypyc", "mypy"), ("setuptools", "setuptools")):
        if importlib.util.find_spec(module) is None:
            return f"{package} is not installed (pip install 'evesc[native]')"
    compiler = os.environ.get("CC") or "cc"
    if shutil.which(compiler.split()[0]) is None and shutil.which("gcc") is None:
        return f"no C compiler ({compiler}) on PATH"
    headers = Path(sysconfig.get_paths()["include"]) / "Python.h"
    if not headers.is_file():
        return f"no Python headers ({headers}; e.g. the python3-dev package)"
    return None


def build(log=None, force: bool = False) -> Path:
    """The cached build for the current sources, compiled first if there is none; raises NativeBuildError."""
    key = native.build_key()
    target = Path(native.cache_folder(key))
    damage = native.damaged(target) if target.exists() else None
    if target.exists() and damage is None and not force:
        return target
    if damage is not None and log:
        log(f"the build in {target} is damaged ({damage}); compiling it anew")
    reason = missing_tools()
    if reason:
        raise NativeBuildError(f"cannot compile the physics: {reason}")
    if log:
        log(f"compiling the physics with mypyc ({', '.join(native.COMPILED_MODULES)}) ...")
    started = time.perf_counter()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"build-{key}-", dir=target.parent) as tmp:
        tmp = Path(tmp)
        src = tmp / "src" / "evesc"
        src.mkdir(parents=True)
        # The packages' __init__ files and native are there for mypy's analysis only; they are not compiled.
        for name in ("__init__", "native/__init__", *(f"{p}/__init__" for p in native.COMPILED_PACKAGES),
                     *native.COMPILED_MODULES):
            relative = native.module_file(name) if "." in name else f"{name}.py"
            (src / relative).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(Path(native.PACKAGE_DIR) / relative, src / relative)
        if native.build_key(str(src)) != key:   # the build must be of the sources its name says
            raise NativeBuildError("the physics sources changed while the build started; run it again")
        command = [sys.executable, "-m", "mypyc",
                   *(f"evesc/{native.module_file(name)}" for name in native.COMPILED_MODULES)]
        env = {**os.environ, "MYPY_CACHE_DIR": str(tmp / "mypy_cache"), native.DISABLE_VARIABLE: "0"}
        proc = subprocess.run(command, cwd=src.parent, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            # mypy's "file:line: error: ..." and setuptools' "error: ...", not the compiler command lines
            # (whose -Werror would match a plain search).
            lines = [line for line in (proc.stdout + proc.stderr).splitlines()
                     if re.search(r"(^|: )error:", line)]
            lines = [line if len(line) <= 300 else line[:240] + " ... " + line[-50:] for line in lines]
            detail = "; ".join(lines[-5:]) or (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise NativeBuildError(f"mypyc failed ({' '.join(command[1:4])} ...): {detail}")
        out = tmp / "out"
        suffix = native.abi_tag()
        for name in native.COMPILED_MODULES:
            built = native.module_file(name, suffix)
            (out / "evesc" / built).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / built, out / "evesc" / built)
        runtime = list(src.parent.glob(f"*__mypyc{suffix}"))
        if len(runtime) != 1:
            raise NativeBuildError(f"mypyc left {len(runtime)} shared runtime libraries, expected one")
        shutil.copy2(runtime[0], out / runtime[0].name)
        (out / native.MANIFEST).write_text(json.dumps({
            "files": native.file_list(out), "key": key, "modules": list(native.COMPILED_MODULES), "abi": suffix,
            "python": sys.version.split()[0], "mypy": _mypy_version(),
            "built": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "seconds": round(time.perf_counter() - started, 1),
        }, indent=2) + "\n")
        if (force or damage is not None) and target.exists():
            # Moved aside first, then removed: a process that has it mapped keeps its (unlinked) files.
            aside = tmp / "replaced"
            target.rename(aside)
        try:
            out.rename(target)   # atomic: a concurrent build of the same key may have won, which is as good
        except OSError:
            if not native.is_complete(target):
                raise
    if log:
        log(f"compiled in {time.perf_counter() - started:.1f} s: {target}")
    return target


def status() -> str:
    """Which physics code a newly started process runs, and why."""
    if os.environ.get(native.DISABLE_VARIABLE, "1") == "0":
        return f"python ({native.DISABLE_VARIABLE}=0)"
    key = native.build_key()
    found = native.find_build(key)
    if found is not None:
        return f"native: {found}"
    reason = missing_tools()
    return (f"python: no build for these sources (key {key}); "
            + (f"and none can be made here: {reason}" if reason else "`evesc native build` makes one"))


def bundle(package_copy: Path) -> Path | None:
    """Copy the current build into a package copy (an FMU's resources/evesc) as _native/<key>; None when
    there is no build for these sources."""
    key = native.build_key()
    source = Path(native.cache_folder(key))
    if not native.is_complete(source):
        return None
    target = package_copy / native.BUNDLE_FOLDER / key
    shutil.copytree(source, target)
    return target


def _mypy_version() -> str:
    try:
        from mypy.version import __version__
    except ImportError:
        return "unknown"
    return __version__
