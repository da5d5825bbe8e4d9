"""Build and check the three co-simulation FMUs: EvVehicle, EscController, Driver.

Each FMU is its repository slave script (vehicle_fmu/, controller_fmu/,
driver_fmu/) built with pythonfmu, bundling this package as resources/evesc, the
build-time physics hash as resources/evesc_build.json and a generated
documentation/index.html. Units, descriptions and the default experiment are
written into modelDescription.xml by the slave base class (evesc.fmi.slave).

On Linux x86-64 with a C compiler, binaries/linux64/<model>.so is then evesc's own loader (loader/*.c):
it loads a Python runtime globally if the host has none, then pythonfmu's wrapper, which goes beside it as
<model>_pythonfmu.so, so that C and C++ hosts need no LD_PRELOAD. Without a compiler the wrapper stays the
FMU's binary, as pythonfmu builds it, and a non-Python host must preload libpython.
"""

from __future__ import annotations

import hashlib
import html
import importlib.util
import os
import platform
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

from . import provenance

PACKAGE_DIR = Path(__file__).resolve().parents[1]   # evesc/, above fmi/
REPOSITORY = PACKAGE_DIR.parents[1]   # fmu_src/evesc -> the repository, in a source checkout
# In an installed package: the repository's files its wheel carries (slave scripts, scenario library), in
# the repository's layout; setup.py puts them there.
BUNDLE_DIR = PACKAGE_DIR / "_repository"

# Model name -> (repository folder, slave script).
MODELS: dict[str, tuple[str, str]] = {
    "EvVehicle": ("vehicle_fmu", "evesc_vehicle_slave.py"),
    "EscController": ("controller_fmu", "evesc_controller_slave.py"),
    "Driver": ("driver_fmu", "evesc_driver_slave.py"),
}

BUILD_OPTIONS = {
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}


LOADER_DIR = PACKAGE_DIR / "fmi" / "loader"          # the loader's sources and the FMI 2.0 headers they include
# The loader's C files, one job each, compiled into the one library binaries/linux64/<model>.so.
LOADER_SOURCES = ("runtime.c", "forward.c", "shared_buffers.c")
WRAPPER_SUFFIX = "_pythonfmu"                 # binaries/linux64/<model>_pythonfmu.so: pythonfmu's wrapper


class BuildError(RuntimeError):
    """The FMUs cannot be built (slave scripts missing, pythonfmu failure)."""


def checkout_root() -> Path | None:
    """The source checkout whose files a command uses (slave scripts, scenarios, the FMUs in *_fmu/): the
    package's own repository, else the working directory (an installed package run from a checkout's root);
    None outside a checkout."""
    for root in (REPOSITORY, Path.cwd()):
        if all((root / folder / script).is_file() for folder, script in MODELS.values()):
            return root
    return None


def source_root() -> Path | None:
    """Where the slave scripts and the scenario library are, laid out as in the repository: the checkout,
    else the copy an installed package carries (BUNDLE_DIR); None if neither has them."""
    root = checkout_root()
    if root is None and all((BUNDLE_DIR / folder / script).is_file() for folder, script in MODELS.values()):
        root = BUNDLE_DIR
    return root


def slave_script(model: str) -> Path:
    """The slave script of `model`: the checkout's, else the installed package's copy."""
    folder, script = MODELS[model]
    root = source_root()
    if root is None:
        raise BuildError(f"{model}: slave script {folder}/{script} not found in a checkout ({REPOSITORY} or the "
                         f"working directory {Path.cwd()}) nor in the installed package ({BUNDLE_DIR}): "
                         f"reinstall evesc from its wheel, or run `evesc build` in its source repository")
    return root / folder / script


def fmu_paths(dest: str | Path | None = None) -> dict[str, Path]:
    """Where build_fmus puts (and a master finds) each FMU: all in `dest`, or the checkout's folders.
    Outside a checkout a command given no folder uses the on-demand build (fmi.on_demand)."""
    if dest is not None:
        return {model: Path(dest) / f"{model}.fmu" for model in MODELS}
    root = checkout_root()
    if root is None:
        raise BuildError(f"no evesc checkout here ({Path.cwd()}) to hold the FMUs: give a folder for them")
    return {model: root / folder / f"{model}.fmu" for model, (folder, _) in MODELS.items()}


def sources_key() -> str:
    """A hash of everything the three FMUs are built from: the physics hash (the modules they run), the
    whole bundled package, the slave scripts, the loader's sources, and the interpreter (its ABI, whose
    compiled physics they carry, and its libpython, which the loader names)."""
    from .. import native
    digest = hashlib.sha256()
    files = {path.relative_to(PACKAGE_DIR).as_posix(): path for path in PACKAGE_DIR.rglob("*")
             if path.is_file() and path.suffix not in (".so", ".pyd")
             and not {"__pycache__", native.BUNDLE_FOLDER} & set(path.relative_to(PACKAGE_DIR).parts)}
    files.update({f"{folder}/{script}": slave_script(model) for model, (folder, script) in MODELS.items()})
    named = (item for name in sorted(files) for item in (name, files[name].read_bytes()))
    for chunk in (provenance.physics_hash(), native.abi_tag(), build_libpython(), sys.version, *named):
        data = chunk if isinstance(chunk, bytes) else chunk.encode("utf-8")
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()[:24]


def ensure_fmus(dest: str | Path | None = None) -> dict[str, Path]:
    """The three FMUs in `dest` (default: the repository's folders), built if missing or stale."""
    paths = fmu_paths(dest)
    try:
        for path in paths.values():
            provenance.check_fmu_hash(path)   # also fails on a missing file
    except provenance.StaleFmuError:
        paths = build_fmus(dest)
    return paths


def build_fmus(dest: str | Path | None = None, native: bool | None = None,
               slaves: dict[str, Path] | None = None) -> dict[str, Path]:
    """Build EvVehicle.fmu, EscController.fmu and Driver.fmu; returns model name -> FMU path.

    native: bundle the compiled physics (evesc.native) for hosts of this interpreter's ABI, compiling it
    first if needed. None: if it can be compiled here (else a note on stderr and Python only); True: or
    fail; False: Python only. The bundled Python modules are always there, for every other host.
    slaves: model name -> slave script (its class of that name), built instead of the three, each into
    dest/<model>.fmu: another FMU (a test's, a user's block) made as evesc makes its own, with the bundled
    package, the build record, the documentation and the loader.
    """
    if _pythonfmu_cannot_build():
        return _built_in_a_fresh_process(dest, native, slaves)
    from pythonfmu import FmuBuilder

    if slaves is None:
        scripts, targets = {model: slave_script(model) for model in MODELS}, fmu_paths(dest)
    elif dest is None:
        raise BuildError("build_fmus(slaves=...) needs dest, the folder for the FMUs")
    else:
        scripts = {model: Path(script) for model, script in slaves.items()}
        targets = {model: Path(dest) / f"{model}.fmu" for model in scripts}
    digest = provenance.physics_hash()
    built = {}
    saved_path = list(sys.path)
    try:
        with tempfile.TemporaryDirectory(prefix="evesc-build-") as tmp:
            tmp = Path(tmp)
            package = _package_copy(tmp / "package" / PACKAGE_DIR.name, native)
            info = provenance.write_build_info(tmp / provenance.BUILD_INFO_FILE, digest)
            loader = compile_loader(tmp / "loader.so")
            for model, script in scripts.items():
                slave_class = _load_slave_class(script, model)
                docs = tmp / model / "documentation"
                docs.mkdir(parents=True)
                (docs / "index.html").write_text(documentation_html(slave_class, digest), encoding="utf-8")
                targets[model].parent.mkdir(parents=True, exist_ok=True)
                try:
                    path = FmuBuilder.build_FMU(script, dest=targets[model].parent,
                                                project_files=[package, info],
                                                documentation_folder=docs, **BUILD_OPTIONS)
                except Exception as exc:
                    raise BuildError(f"{model}: pythonfmu failed to build {script}: {exc}") from exc
                finally:
                    # pythonfmu imports the script under its stem; a host that later loads the FMU must
                    # import the bundled copy, not find this one in sys.modules.
                    sys.modules.pop(script.stem, None)
                if loader is not None:
                    install_loader(Path(path), model, loader)
                built[model] = Path(path)
    finally:
        sys.path[:] = saved_path   # pythonfmu leaves the script folders on sys.path
    return built


def _built_in_a_fresh_process(dest, native: bool | None, slaves: dict[str, Path] | None) -> dict[str, Path]:
    """build_fmus in a new interpreter, which imports the installed pythonfmu: this one hosts an FMU whose copy
    of pythonfmu it keeps (_pythonfmu_cannot_build). Its notes go to stderr as they come."""
    import json
    request = json.dumps({"dest": None if dest is None else str(dest), "native": native,
                          "slaves": None if slaves is None else {m: str(p) for m, p in slaves.items()}})
    script = ("import json, sys\n"
              "from evesc.fmi.build import build_fmus\n"
              "r = json.loads(sys.argv[1])\n"
              "built = build_fmus(r['dest'], r['native'], r['slaves'])\n"
              "print(json.dumps({m: str(p) for m, p in built.items()}))\n")
    done = subprocess.run([sys.executable, "-c", script, request], stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise BuildError(f"building the FMUs in a fresh process (this one hosts an FMU) failed with exit status "
                         f"{done.returncode}; its error is above")
    return {model: Path(path) for model, path in json.loads(done.stdout.strip().splitlines()[-1]).items()}


def _pythonfmu_cannot_build() -> str | None:
    """Why the pythonfmu this process imports cannot build FMUs, or None. An FMU hosted in this process
    (evesc's master, fmpy) brings its own copy of pythonfmu's Python side, which the first import of the
    interpreter keeps; that copy has no wrapper binaries, and pythonfmu's builder would make FMUs without them
    (build_fmus then builds in a fresh process)."""
    module = sys.modules.get("pythonfmu")
    if module is None or module.__file__ is None:
        return None
    folder = Path(module.__file__).parent
    if (folder / "resources" / "binaries").is_dir():
        return None
    return (f"this process imported pythonfmu from {folder}, the copy inside an FMU it hosts, which carries no "
            f"wrapper binaries to build with")


def _package_copy(target: Path, native: bool | None) -> Path:
    """The package as the FMUs bundle it: its sources, and the compiled physics under _native/."""
    import shutil

    from ..native import build as native_build
    shutil.copytree(PACKAGE_DIR, target, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyd",
                                                                        native_build.native.BUNDLE_FOLDER,
                                                                        LOADER_DIR.name, BUNDLE_DIR.name))
    if native is False:
        return target
    try:
        native_build.build(log=lambda line: print(line, file=sys.stderr, flush=True))
    except native_build.NativeBuildError as exc:
        if native:
            raise BuildError(str(exc)) from None
        print(f"note: the FMUs carry the Python physics only ({exc})", file=sys.stderr)
        return target
    native_build.bundle(target)
    return target


def c_compiler() -> list[str] | None:
    """The C compiler the compiled physics is built with, as a command: $CC if set (and then only it),
    else the interpreter's own (sysconfig CC), else cc; None if there is none."""
    chosen = os.environ.get("CC")
    for candidate in ([chosen] if chosen else [sysconfig.get_config_var("CC"), "cc"]):
        command = shlex.split(candidate or "")
        if command and shutil.which(command[0]):
            return command
    return None


def build_libpython() -> str:
    """The shared libpython of the interpreter running the build, absolute, or "" if it has none (a static
    build without its shared library installed)."""
    names = [sysconfig.get_config_var(k) or "" for k in ("INSTSONAME", "LDLIBRARY")]
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    folders = [libdir, os.path.join(libdir, sysconfig.get_config_var("MULTIARCH") or ""),
               sysconfig.get_config_var("LIBPL") or ""]
    for name in names:
        if ".so" not in name:
            continue
        for folder in folders:
            path = os.path.join(folder, name)
            if folder and os.path.isfile(path):
                return os.path.abspath(path)
    return ""


def compile_shared_library(source: Path | Sequence[Path], target: Path, flags: tuple[str, ...] = (),
                           libraries: tuple[str, ...] = ()) -> str | None:
    """`source` (one C file or several) compiled with c_compiler() into the shared library `target` (C99,
    warnings on, only what it marks visible exported); None, or why it could not be."""
    sources = [str(source)] if isinstance(source, (str, Path)) else [str(s) for s in source]
    compiler = c_compiler()
    if compiler is None:
        return f"no C compiler ({os.environ.get('CC') or sysconfig.get_config_var('CC') or 'cc'}) found"
    command = [*compiler, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden", "-Wall", "-Wextra", *flags,
               "-o", str(target), *sources, *libraries]
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode == 0:
        return None
    lines = proc.stderr.strip().splitlines() or ["no output"]
    names = ", ".join(Path(s).name for s in sources)
    return f"{compiler[0]} failed on {names}: {next((line for line in lines if 'error' in line), lines[-1])}"


def compile_loader(target: Path, libpython: str | None = None, minor: int | None = None) -> Path | None:
    """The FMUs' loader compiled for this platform, or None (with a note on stderr) where it cannot be.

    libpython, minor: the runtime it tries first and the minor version it tries first by name (default:
    this interpreter's)."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "amd64")):
        why = f"the loader is built for Linux x86-64 only, this is {sys.platform} {platform.machine()}"
    else:
        why = compile_shared_library(
            [LOADER_DIR / name for name in LOADER_SOURCES], target,
            (f"-I{LOADER_DIR}", f'-DEVESC_BUILD_LIBPYTHON="{build_libpython() if libpython is None else libpython}"',
             f"-DEVESC_BUILD_PYTHON_MINOR={sys.version_info.minor if minor is None else minor}"),
            ("-ldl", "-pthread"))
        if why is None:
            return target
    print(f"note: {why}: the FMUs' binaries are pythonfmu's wrapper alone, so a host that is not a Python "
          f"process must preload libpython (LD_PRELOAD=/path/to/libpython3.X.so.1.0)", file=sys.stderr)
    return None


def install_loader(fmu: Path, model: str, loader: Path) -> None:
    """Rewrite the FMU: pythonfmu's binaries/linux64/<model>.so becomes <model>_pythonfmu.so and the loader
    takes its name."""
    binary = f"binaries/{provenance.LOADER_PLATFORM}/{model}.so"
    wrapper = f"binaries/{provenance.LOADER_PLATFORM}/{model}{WRAPPER_SUFFIX}.so"
    rewritten = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(fmu) as old, zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as new:
        names = old.namelist()
        if binary not in names:
            rewritten.unlink()
            raise BuildError(f"{model}: pythonfmu's FMU has no {binary}")
        stamp = old.getinfo(binary).date_time
        for item in old.infolist():
            data = old.read(item)
            if item.filename == binary:
                item = zipfile.ZipInfo(wrapper, stamp)
                item.compress_type = zipfile.ZIP_DEFLATED
                item.external_attr = 0o755 << 16
            new.writestr(item, data)
        info = zipfile.ZipInfo(binary, stamp)
        info.compress_type = zipfile.ZIP_DEFLATED
        info.external_attr = 0o755 << 16
        new.writestr(info, loader.read_bytes())
    os.replace(rewritten, fmu)


def validate_fmus(fmu_dir: str | Path | None = None) -> dict[str, list[str]]:
    """fmpy's validation of each FMU plus the physics-hash check: model name -> findings (empty = clean)."""
    from fmpy.validation import validate_fmu

    findings = {}
    for model, path in fmu_paths(fmu_dir).items():
        if not path.is_file():
            findings[model] = [f"{path} not found: run `evesc build`"]
            continue
        problems = [str(p) for p in validate_fmu(str(path))]
        try:
            provenance.check_fmu_hash(path)
        except provenance.StaleFmuError as exc:
            problems.append(str(exc))
        findings[model] = problems
    return findings


def _load_slave_class(script: Path, model: str):
    """The slave class, loaded under a private module name (for its variable table and documentation)."""
    spec = importlib.util.spec_from_file_location(f"_evesc_doc_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, model)


def _start_text(value) -> str:
    if value is None:
        return "computed"   # outputs: set at exitInitializationMode
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, str) else f"{value:g}"


def documentation_html(slave_class, digest: str) -> str:
    """documentation/index.html: what the model is, its assumptions, every variable."""
    from .slave import CAUSALITIES, MAX_STEP_SIZE, TYPE_NAME
    model = slave_class.__name__
    e = html.escape
    ports = sorted(slave_class.all_ports(), key=lambda p: CAUSALITIES.index(p.causality))
    rows = []
    for p in ports:
        kind = TYPE_NAME[p.type]
        start = digest if p.name == provenance.HASH_VARIABLE else _start_text(p.start)
        rows.append(f"<tr><td><code>{e(p.name)}</code></td><td>{p.causality}</td><td>{p.variability or 'continuous'}"
                    f"</td><td>{kind}</td><td>{e(p.unit)}</td><td>{e(start)}</td><td>{e(p.description)}</td></tr>")
    notes = [f"<li><code>{e(p.name)}</code>: {e(p.note)}</li>" for p in ports if p.note]
    assumptions = "".join(f"<li>{e(a)}</li>" for a in slave_class.assumptions)
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{model}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left;vertical-align:top}}</style></head>
<body>
<h1>{model}</h1>
<p>{e(slave_class.description)}.</p>
<p>FMI 2.0 co-simulation FMU built with pythonfmu from the evesc package (bundled as
<code>resources/evesc</code>, with pythonfmu's Python side). The host needs a Python 3.10+ runtime on the
machine: a Python host's own, else on Linux x86-64 the FMU's loader (<code>binaries/linux64/{model}.so</code>)
loads one, from <code>EVESC_LIBPYTHON</code>, the interpreter that built the FMU or the usual
<code>libpython3.X.so.1.0</code> names; its log names the runtime it uses. Units are SI; <code>1</code> is
dimensionless.
Physics sources hash (variable <code>{provenance.HASH_VARIABLE}</code>): <code>{digest}</code>.</p>
<h2>Assumptions</h2>
<ul>{assumptions}</ul>
<h2>Initialisation</h2>
<p>setupExperiment, enterInitializationMode, set parameters and inputs, exitInitializationMode. In
initialisation mode the outputs follow the parameters and inputs set so far (getReal recomputes them);
exitInitializationMode builds the parameter records (an invalid value fails there, naming the parameter)
and computes the outputs at the start time.</p>
<h2>Errors</h2>
<p>A failed doStep returns fmi2Discard with an error-level log message and leaves the instance unchanged;
an invalid parameter makes exitInitializationMode fail (pythonfmu reports fmi2Fatal) with a log message
naming it. Every message goes through the FMI logger.</p>
<p>Calls are checked against the FMI 2.0 co-simulation state machine (the Reference FMUs' table, plus
fmi2Get* in the instantiated state for start values): for instance doStep or setReal after terminate,
enterInitializationMode or setupExperiment while stepping and exitInitializationMode without
enterInitializationMode are refused with a log message naming the call and the state. A doStep over more
than {MAX_STEP_SIZE:g} s is refused (fmi2Discard). fmi2DeSerializeFMUstate refuses bytes that are not an evesc
FMU state (JSON of its fields), and fmi2SetFMUstate a state of another model.</p>
<h2>Variables</h2>
<table>
<tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{chr(10).join(rows)}
</table>
{"<h2>Documented modelling choices</h2><ul>" + "".join(notes) + "</ul>" if notes else ""}
</body>
</html>
"""
