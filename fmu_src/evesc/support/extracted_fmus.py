"""The user cache of extracted FMUs: each FMU's files, extracted once for every later command, trusted by
their content, and never pruned while a running command uses them.

The folder is the user cache's fmus/ (evesc.native.cache_root()), or $EVESC_FMU_CACHE_DIR. A command that
cannot write there extracts into a temporary folder, removed at exit.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:   # Windows: extracted FMUs are pruned by age alone
    fcntl = None  # type: ignore[assignment]


_UNZIPPED: dict[tuple, tuple[str, object]] = {}
# Where extracted FMUs are kept: $EVESC_FMU_CACHE_DIR, else the user cache's fmus/ (evesc.native.cache_root()).
EXTRACTED_VARIABLE = "EVESC_FMU_CACHE_DIR"
EXTRACTED_KEPT = 16          # extracted FMUs always kept (the most recently used) ...
EXTRACTED_MIN_AGE_S = 3600   # ... and beyond them those used within the hour (a running sweep may use them) ...
EXTRACTED_MAX = 64           # ... up to this many in all: every build is another FMU (pythonfmu's new GUID)


def unzipped(path: Path) -> tuple[str, object]:
    """The FMU extracted (once per process: a sweep worker runs many scenarios), with its model description.

    Keyed by path, size and modification time, so a rebuilt FMU is extracted anew. The folder is the user
    cache's copy of this FMU's content (``extracted``), so that the next command finds it extracted; a
    temporary folder, removed at exit, where the cache cannot be written.
    """
    from fmpy import extract, read_model_description
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _UNZIPPED:
        try:
            folder = extracted(path)
        except OSError:
            folder = tempfile.mkdtemp(prefix=f"evesc-{path.stem}-")
            atexit.register(shutil.rmtree, folder, True)
            extract(str(path), unzipdir=folder)
        _UNZIPPED[key] = (folder, read_model_description(str(path)))
    return _UNZIPPED[key]


def extracted(path: Path) -> str:
    """The folder in the user cache (evesc.native.cache_root()/fmus, or $EVESC_FMU_CACHE_DIR) that holds this
    FMU's files, extracted there first if no earlier command did.

    Named by the FMU's content (every member's name, size and CRC-32, from the zip's directory), so an FMU
    built anew from other sources gets its own. Made whole or not at all (extracted beside it, then renamed),
    so commands starting at once agree on it. Trusted by its content, not its name: every file is checked
    against the zip's size and CRC-32 before use, since a library cut short kills the process that maps it
    (SIGBUS) and a slave script missing crashes pythonfmu; a damaged folder is extracted anew, with a note.
    Held (a shared lock) for as long as this process lives, so that no other command prunes it meanwhile.
    """
    import hashlib
    import zipfile

    from fmpy import extract

    from .. import native
    with zipfile.ZipFile(path) as archive:
        infos = archive.infolist()
    identity = hashlib.sha256("\n".join(sorted(f"{i.filename}\0{i.file_size}\0{i.CRC}" for i in infos)).encode())
    members = [(i.filename, i.file_size, i.CRC) for i in infos if not i.is_dir()]
    root = Path(os.environ.get(EXTRACTED_VARIABLE) or Path(native.cache_root()) / "fmus")
    folder = root / f"{path.stem}-{identity.hexdigest()[:24]}"
    root.mkdir(parents=True, exist_ok=True)
    _hold(root, folder.name)
    damage = _damage(folder, members) if folder.is_dir() else "not extracted"
    if damage is not None:
        if folder.exists():
            print(f"evesc: the extracted {path.stem} in {folder} is damaged ({damage}); extracting it anew",
                  file=sys.stderr)
        staging = tempfile.mkdtemp(prefix=f".{folder.name}.", dir=root)
        aside = staging + ".damaged"
        try:
            extract(str(path), unzipdir=staging)
            if folder.exists():
                os.rename(folder, aside)   # a process that maps its files keeps them
            os.rename(staging, folder)
        except OSError:
            if _damage(folder, members) is not None:
                raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)   # still there if another command renamed its copy first
            shutil.rmtree(aside, ignore_errors=True)
        _prune(root, keep=folder)
    os.utime(folder)   # recently used: pruning by age leaves it
    return str(folder)


def _damage(folder: Path, members) -> str | None:
    """What differs between an extracted folder and the zip's members (name, size, CRC-32), or None."""
    from .. import native
    return native.first_difference(folder, members)


# Which extracted FMUs this process uses: one open lock file each, locked shared until the process ends
# (the OS lets go of it even after a SIGKILL). _prune takes the lock exclusively, without waiting, before
# it removes a folder, so what a running command uses is never pruned.
_HELD: dict[str, object] = {}
_LOCKS = ".locks"


def _hold(root: Path, name: str) -> None:
    lock = root / _LOCKS / f"{name}.lock"
    if str(lock) in _HELD or fcntl is None:
        return
    lock.parent.mkdir(exist_ok=True)
    while True:
        handle = open(lock, "a+b")
        fcntl.flock(handle, fcntl.LOCK_SH)
        try:
            same = os.fstat(handle.fileno()).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:   # not a lock file that a pruning command removed while this one waited for it
            _HELD[str(lock)] = handle
            return
        handle.close()


def _prune(root: Path, keep: Path) -> None:
    """Remove extracted FMUs beyond the EXTRACTED_KEPT most recently used, unless used within the hour and
    among the EXTRACTED_MAX most recent; never one that a running process holds (_hold)."""
    import time
    folders = sorted((f for f in root.iterdir() if f.is_dir() and not f.name.startswith(".") and f != keep),
                     key=lambda f: f.stat().st_mtime, reverse=True)
    for rank, folder in enumerate(folders, start=2):   # `keep` is the first
        recent = time.time() - folder.stat().st_mtime <= EXTRACTED_MIN_AGE_S
        if rank > EXTRACTED_MAX or (rank > EXTRACTED_KEPT and not recent):
            _remove_unless_held(root, folder)


def _remove_unless_held(root: Path, folder: Path) -> None:
    if fcntl is None:
        shutil.rmtree(folder, ignore_errors=True)
        return
    lock = root / _LOCKS / f"{folder.name}.lock"
    try:
        handle = open(lock, "a+b")
    except OSError:
        return
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return   # in use by a running command
        shutil.rmtree(folder, ignore_errors=True)
        lock.unlink(missing_ok=True)
