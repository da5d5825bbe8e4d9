"""Which physics sources an FMU was built from.

Inside a Python host a pythonfmu FMU runs the host's already-imported ``evesc``
rather than the copy it bundles (docs/fmi_notes.md), so a stale FMU can silently run other
code. Each FMU therefore carries, as the constant String variable
``physics_hash``, the hash of the package sources at build time; a master checks
it against the installed package before a run.

Standard library only: the slaves import this module too.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from xml.etree import ElementTree

from .. import native

PACKAGE_DIR = Path(__file__).resolve().parents[1]   # evesc/, above fmi/
BUILD_INFO_FILE = "evesc_build.json"   # in the FMU's resources/, written by the build
HASH_VARIABLE = "physics_hash"
UNKNOWN_HASH = "unknown"                # what a slave reports without build information
LOADER_PLATFORM = "linux64"             # binaries/<this>/<model>.so is evesc's loader (fmi/loader/)


# The modules an FMU runs (its slave script imports exactly these; tests/test_provenance.py checks it):
# editing any other module (command line, master, analysis) does not make an FMU stale.
FMU_MODULES = ("__init__", "native/__init__", "fmi/__init__", "fmi/slave", "fmi/pythonfmu_compat",
               "fmi/model_description", "fmi/fmu_state", "fmi/provenance", "fmi/signals",
               *(f"{package}/__init__" for package in native.COMPILED_PACKAGES),
               *(name.replace(".", "/") for name in native.COMPILED_MODULES))


class StaleFmuError(RuntimeError):
    """The FMU was built from other sources than the installed evesc package."""


def physics_hash(package_dir: str | Path | None = None) -> str:
    """sha256 (hex) over the sources an FMU runs (FMU_MODULES, sorted): file names and contents."""
    root = Path(package_dir) if package_dir is not None else PACKAGE_DIR
    digest = hashlib.sha256()
    for path in sorted(root / f"{name}.py" for name in FMU_MODULES):
        # Length prefixes keep (path, content) pairs unambiguous.
        for chunk in (path.relative_to(root).as_posix().encode("utf-8"), path.read_bytes()):
            digest.update(len(chunk).to_bytes(8, "little"))
            digest.update(chunk)
    return digest.hexdigest()


def version_text(digest: str | None = None) -> str:
    """What `evesc --version` prints and an FMU's generationTool begins with: the package version and the
    first 12 hex digits of the physics hash (the installed sources' unless `digest` is given)."""
    from .. import __version__
    return f"evesc {__version__} (physics {(physics_hash() if digest is None else digest)[:12]})"


def write_build_info(path: str | Path, digest: str) -> Path:
    """The file bundled as resources/evesc_build.json."""
    from .. import __version__
    path = Path(path)
    path.write_text(json.dumps({HASH_VARIABLE: digest, "evesc_version": __version__}, indent=2) + "\n")
    return path


def build_hash(resources_dir: str | Path | None) -> str:
    """The build-time hash an FMU's resources folder carries, or UNKNOWN_HASH."""
    if not resources_dir:
        return UNKNOWN_HASH
    try:
        info = json.loads((Path(resources_dir) / BUILD_INFO_FILE).read_text())
    except (OSError, ValueError):
        return UNKNOWN_HASH
    value = info.get(HASH_VARIABLE)
    return value if isinstance(value, str) and value else UNKNOWN_HASH


def fmu_physics_hash(fmu_path: str | Path) -> str:
    """The start value of the FMU's ``physics_hash`` variable, read from its modelDescription.xml."""
    fmu_path = Path(fmu_path)
    try:
        with zipfile.ZipFile(fmu_path) as archive:
            root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as exc:
        raise StaleFmuError(f"{fmu_path}: not a readable FMU ({exc}): run `evesc build`") from None
    for variable in root.iter("ScalarVariable"):
        if variable.get("name") == HASH_VARIABLE:
            string = variable.find("String")
            if string is not None and string.get("start"):
                return string.get("start")
    raise StaleFmuError(f"{fmu_path.name} has no {HASH_VARIABLE} variable (built by another tool or an older "
                        f"evesc): run `evesc build`")


def check_fmu_hash(fmu_path: str | Path, installed: str | None = None) -> str:
    """Raise StaleFmuError unless the FMU was built from the installed physics sources; returns the hash."""
    built = fmu_physics_hash(fmu_path)
    installed = physics_hash() if installed is None else installed
    if built != installed:
        raise StaleFmuError(f"{Path(fmu_path).name} was built from other physics sources "
                            f"(hash {built[:12]}, installed {installed[:12]}): run `evesc build`")
    return built
