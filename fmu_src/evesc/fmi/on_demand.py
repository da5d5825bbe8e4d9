"""The FMUs a command runs when it is given none: in a checkout its *_fmu/ folders, outside one a build made
on demand into the user cache.

An installed package has no repository folders to keep FMUs in, so a command that needs them and is given no
folder builds them once into ``<cache>/fmu-builds/<key>`` (the cache of evesc.native: ``EVESC_CACHE_DIR``,
else ``$XDG_CACHE_HOME/evesc`` or ``~/.cache/evesc``), where ``key`` is build.sources_key(): a hash of
everything the FMUs are built from, so another evesc version or interpreter gets a build of its own and a
build is never stale. Not in the cache's fmus/, whose extracted FMUs support.extracted_fmus prunes.

A build appears whole or not at all: it is made in a temporary folder beside its place and renamed into it,
and a lock file lets one process build while the others wait for it and then use its build. Where there is
no file locking the rename alone keeps it whole; two processes may then both build, and the first rename wins.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..native import cache_root
from . import build, provenance

FOLDER = "fmu-builds"   # in the user cache


def folder() -> Path:
    """The on-demand build's folder for the current sources and interpreter."""
    return Path(cache_root()) / FOLDER / build.sources_key()


def fmus(fmu_dir: str | Path | None = None) -> dict[str, Path]:
    """The FMUs in `fmu_dir`, else the checkout's, else the on-demand build (made first if there is none)."""
    if fmu_dir is not None or build.checkout_root() is not None:
        return build.fmu_paths(fmu_dir)
    return ensure()


def ensure_fmus(fmu_dir: str | Path | None = None) -> dict[str, Path]:
    """As fmus, but missing or stale FMUs in `fmu_dir` or the checkout are built (build.ensure_fmus)."""
    if fmu_dir is not None or build.checkout_root() is not None:
        return build.ensure_fmus(fmu_dir)
    return ensure()


def build_fmus(dest: str | Path | None = None, native: bool | None = None) -> dict[str, Path]:
    """`evesc build`: into `dest`, else the checkout's folders, else the on-demand folder, which is built
    anew only when a choice of physics (native) is given, and otherwise used as it is if complete."""
    if dest is not None or build.checkout_root() is not None:
        return build.build_fmus(dest, native=native)
    return ensure(native=native, rebuild=native is not None)


def ensure(native: bool | None = None, rebuild: bool = False) -> dict[str, Path]:
    """The on-demand build's FMUs, built first if the folder is missing or incomplete (or `rebuild`)."""
    target = folder()
    paths = {model: target / f"{model}.fmu" for model in build.MODELS}
    if not rebuild and complete(paths):
        return paths
    target.parent.mkdir(parents=True, exist_ok=True)
    with _locked(target.parent / f"{target.name}.lock") as exclusive:
        if not rebuild and complete(paths):   # another process built it while this one waited
            return paths
        if exclusive:   # no other build is under way: a temporary folder left is a killed build's
            for left in target.parent.glob(f".{target.name}-*"):
                shutil.rmtree(left, ignore_errors=True)
        print(f"evesc: no FMU folder given and no checkout here: building the FMUs into {target}",
              file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory(prefix=f".{target.name}-", dir=target.parent) as tmp:
            made = Path(tmp) / "fmus"
            build.build_fmus(made, native=native)
            if target.exists():   # incomplete, or rebuilt: moved aside, removed with the temporary folder
                target.rename(Path(tmp) / "replaced")
            try:
                made.rename(target)
            except OSError:
                if not complete(paths):   # without a lock another process may have renamed first
                    raise
    return paths


def complete(paths: dict[str, Path]) -> bool:
    """Every FMU there, readable and built from the installed sources."""
    installed = provenance.physics_hash()
    try:
        for path in paths.values():
            provenance.check_fmu_hash(path, installed)
    except provenance.StaleFmuError:
        return False
    return True


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[bool]:
    """An exclusive lock on `path` (created) for the block, which is told whether it holds one: not where the
    platform has no flock."""
    try:
        import fcntl
    except ImportError:   # Windows: the atomic rename alone
        yield False
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield True
    finally:
        os.close(fd)
