"""The FMUs in a C host with no Python in it: tests/c_host/fmi2_host.c, a small generic FMI 2.0 importer
compiled here with the C compiler the FMU build uses, run in a clean environment (no LD_PRELOAD, no
LD_LIBRARY_PATH, no PYTHON* variables). The FMUs' own loader (fmu_src/evesc/fmi/loader/runtime.c) must find
and start a Python runtime; the results must be bit-identical to fmpy's, each FMU alone and the closed loop
against evesc's master."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from evesc import api
from evesc.cosim.system import parameter_values
from evesc.fmi.build import LOADER_DIR, WRAPPER_SUFFIX, build_fmus, build_libpython, c_compiler

HOST_SOURCE = Path(__file__).parent / "c_host" / "fmi2_host.c"
SCENARIO = Path(__file__).parents[1] / "scenarios" / "sine_with_dwell.toml"
CLEAN_ENV = {"PATH": "/usr/bin:/bin", "LC_ALL": "C"}

if c_compiler() is None:
    pytest.skip("no C compiler: the FMUs are built without their loader and the C host cannot be compiled",
                allow_module_level=True)
if not sys.platform.startswith("linux"):
    pytest.skip("the FMU loader is built for Linux x86-64 only", allow_module_level=True)


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("c_host") / "fmi2_host"
    command = [*c_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{LOADER_DIR}",
               "-o", str(exe), str(HOST_SOURCE), "-ldl"]
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    dest = tmp_path_factory.mktemp("fmus")
    return build_fmus(dest)


@pytest.fixture(scope="module")
def unzipped(fmus, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("unzipped")
    dirs = {}
    for model, path in fmus.items():
        with zipfile.ZipFile(path) as z:
            z.extractall(root / model)
        for binary in (root / model / "binaries" / "linux64").iterdir():
            binary.chmod(0o755)
        dirs[model] = root / model
    return dirs


def run_host(host: Path, args: list[str], **env) -> subprocess.CompletedProcess:
    return subprocess.run([str(host), *args], env={**CLEAN_ENV, **env}, capture_output=True, text=True,
                          timeout=600)


def series(stdout: str) -> dict[str, tuple[list[str], list[list[str]]]]:
    """model -> (output names, rows of printed values without the time)."""
    found: dict[str, tuple[list[str], list[list[str]]]] = {}
    for line in stdout.splitlines():
        fields = line.split(",")
        if line.startswith("#"):
            found[fields[0][1:]] = (fields[2:], [])
        else:
            found[fields[0]][1].append(fields[2:])
    return found


def fmpy_alone(path: Path, steps: int, h: float) -> list[list[str]]:
    """The FMU alone under fmpy, as the C host runs it: default parameters and inputs, outputs after
    initialisation and after each doStep, printed as the C host prints them."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    refs = [v.valueReference for v in outputs]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    rows = [["%.17g" % x for x in fmu.getReal(refs)]]
    for k in range(steps):
        fmu.doStep(k * h, h)
        rows.append(["%.17g" % x for x in fmu.getReal(refs)])
    fmu.terminate()
    fmu.freeInstance()
    return rows


def test_the_fmus_carry_the_loader_exporting_only_the_fmi_functions(fmus, unzipped):
    """The FMI 2.0 functions, and evesc_share_buffers, which the slaves call to share their Reals with it."""
    for model, folder in unzipped.items():
        binaries = folder / "binaries" / "linux64"
        assert (binaries / f"{model}{WRAPPER_SUFFIX}.so").is_file()
        nm = subprocess.run(["nm", "-D", "--defined-only", str(binaries / f"{model}.so")], capture_output=True,
                            text=True)
        if nm.returncode != 0:
            pytest.skip("no nm to list the loader's symbols")
        exported = {line.split()[-1] for line in nm.stdout.splitlines() if line.strip()}
        wrapper = subprocess.run(["nm", "-D", "--defined-only", str(binaries / f"{model}{WRAPPER_SUFFIX}.so")],
                                 capture_output=True, text=True).stdout
        fmi2 = {line.split()[-1] for line in wrapper.splitlines() if line.split()[-1].startswith("fmi2")}
        assert exported == fmi2 | {"evesc_share_buffers"} and len(fmi2) == 34


@pytest.mark.parametrize("model", ["EvVehicle", "Driver", "EscController"])
def test_each_fmu_alone_in_the_c_host_matches_fmpy_bit_for_bit(host, fmus, unzipped, model):
    h, steps = 0.001, 300
    proc = run_host(host, ["--step", repr(h), "--stop", repr(steps * h), "--maps", str(unzipped[model])])
    assert proc.returncode == 0, proc.stderr
    # The loader found the interpreter that built the FMUs: nothing was preloaded.
    mapped = [line.split(" ", 1)[1] for line in proc.stderr.splitlines() if line.startswith("mapped: ")]
    libpython = [p for p in mapped if "libpython" in p]
    assert libpython, proc.stderr
    if build_libpython():   # else the loader found one by name
        assert all(os.path.samefile(p, build_libpython()) for p in libpython), proc.stderr
    names, rows = series(proc.stdout)[model]
    assert len(rows) == steps + 1
    assert rows == fmpy_alone(fmus[model], steps, h)


def test_closed_loop_in_the_c_host_matches_the_fmpy_master_bit_for_bit(host, fmus, unzipped):
    scn = api.load_scenario(SCENARIO, ["duration=2.5"])
    h = scn.cosim.step
    n = int(round(scn.duration / h))
    result = api.run(scn, mode="cosim", fmu_dir=fmus["EvVehicle"].parent)
    sets = []
    for model, values in parameter_values(scn).items():
        for name, value in values.items():
            text = ("true" if value else "false") if isinstance(value, bool) else (
                repr(float(value)) if isinstance(value, float) else str(value))
            sets += ["--set", f"{model}.{name}={text}"]
    # The master's sequence: initialisation in the order vehicle, driver, controller; each communication
    # step driver, controller (they sample the plant at t), then the plant.
    proc = run_host(host, ["--step", repr(h), "--stop", repr(scn.duration), *sets,
                           "--step-order", "Driver,EscController,EvVehicle",
                           *(str(unzipped[m]) for m in ("EvVehicle", "Driver", "EscController"))])
    assert proc.returncode == 0, proc.stderr
    printed = series(proc.stdout)
    columns = list(result.columns)
    assert result.data.shape[0] == n + 1
    # An ESC that acts: the comparison covers its interventions.
    assert max(abs(v) for v in result["yaw_moment_cmd"]) > 0
    for model, (names, rows) in printed.items():
        assert len(rows) == n + 1
        index = [columns.index(name) for name in names]
        # The master's row k holds the plant's outputs at t_k and the sampled blocks' outputs after their
        # step from t_k: the C host's rows k and k + 1.
        shift = 0 if model == "EvVehicle" else 1
        for k in range(n + 1 - shift):
            expected = ["%.17g" % result.data[k, i] for i in index]
            assert rows[k + shift] == expected, f"{model} at t = {k * h:.3f} s"


def test_a_missing_libpython_named_in_the_environment_fails_instantiate_naming_it(host, unzipped):
    missing = "/nonexistent/libpython3.99.so.1.0"
    proc = run_host(host, ["--stop", "0.001", str(unzipped["EvVehicle"])], EVESC_LIBPYTHON=missing)
    assert proc.returncode == 1
    assert "EvVehicle: fmi2Instantiate returned NULL" in proc.stderr
    # The host's logger got the message (and stderr too): the library named, dlerror's reason, no fallback.
    logged = [line for line in proc.stderr.splitlines() if line.startswith("[EvVehicle] ERROR")]
    assert len(logged) == 1
    assert f"EVESC_LIBPYTHON={missing}: {missing}: cannot open shared object file" in logged[0]
    assert "no other library was tried" in logged[0]
    assert build_libpython() not in proc.stderr and "libpython3.1" not in proc.stderr


def test_a_libpython_too_old_for_the_fmu_is_refused_naming_its_version(host, unzipped):
    old = Path("/root/.pyenv/versions/3.9.18/lib/libpython3.9.so.1.0")
    candidates = [old, *sorted(Path("/usr/lib/x86_64-linux-gnu").glob("libpython3.[6-9].so.1.0"))]
    found = next((p for p in candidates if p.is_file()), None)
    if found is None:
        pytest.skip("no libpython older than 3.10 on this machine")
    proc = run_host(host, ["--stop", "0.001", str(unzipped["Driver"])], EVESC_LIBPYTHON=str(found))
    assert proc.returncode == 1
    assert f"{found} is Python 3." in proc.stderr and "not 3.10 or newer" in proc.stderr


def test_without_a_c_compiler_the_fmus_are_built_as_before_and_the_build_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    built = build_fmus(tmp_path, native=False)
    assert "a host that is not a Python process must preload libpython" in capsys.readouterr().err
    with zipfile.ZipFile(built["Driver"]) as z:
        names = z.namelist()
    assert "binaries/linux64/Driver.so" in names
    assert f"binaries/linux64/Driver{WRAPPER_SUFFIX}.so" not in names


def test_without_the_build_interpreter_the_usual_names_are_tried_in_order(host, unzipped, tmp_path):
    """A loader whose build interpreter is gone (and which was built by a 3.13) on a host whose only
    libpython on the library path is 3.12: it tries the recorded path, then 3.13, 3.14, then finds 3.12,
    and says so in the log."""
    from evesc.fmi.build import compile_loader
    runtime = Path("/root/.pyenv/versions/3.12.1/lib/libpython3.12.so.1.0")
    if not runtime.is_file():
        pytest.skip(f"{runtime} is not on this machine")
    fmu = tmp_path / "Driver"
    shutil.copytree(unzipped["Driver"], fmu)
    gone = "/nonexistent/lib/libpython3.13.so.1.0"
    assert compile_loader(fmu / "binaries" / "linux64" / "Driver.so", libpython=gone, minor=13) is not None
    libs = tmp_path / "libs"
    libs.mkdir()
    (libs / runtime.name).symlink_to(runtime)
    proc = run_host(host, ["--log", "--maps", "--stop", "0.01", str(fmu)], LD_LIBRARY_PATH=str(libs))
    assert proc.returncode == 0, proc.stderr
    loaded = proc.stderr[proc.stderr.index("Python 3.12"):]
    assert loaded.startswith("Python 3.12.1 from libpython3.12.so.1.0; not loaded before it:")
    names = (gone, "by name: libpython3.13.so.1.0: ", "by name: libpython3.14.so.1.0: ")
    positions = [loaded.index(name) for name in names]
    assert positions == sorted(positions)
    assert f"mapped: {runtime}" in proc.stderr
    assert not loaded.splitlines()[3].strip() == ""   # the list ends with its last failure


def _other_build(unzipped, model, tmp_path) -> Path:
    """A copy of the unzipped FMU that says it bundles another evesc build."""
    fmu = tmp_path / model
    shutil.copytree(unzipped[model], fmu)
    info = fmu / "resources" / "evesc_build.json"
    data = json.loads(info.read_text())
    data["physics_hash"] = "0" * 64
    info.write_text(json.dumps(data))
    return fmu


def test_a_second_fmu_of_another_evesc_build_refuses_to_share_the_process(host, unzipped, tmp_path):
    other = _other_build(unzipped, "Driver", tmp_path)
    first_hash = json.loads((unzipped["EvVehicle"] / "resources" / "evesc_build.json").read_text())["physics_hash"]
    proc = run_host(host, ["--stop", "0.001", str(unzipped["EvVehicle"]), str(other)])
    assert proc.returncode == 1
    assert "Driver: fmi2Instantiate returned NULL" in proc.stderr
    assert f"this FMU bundles evesc build {'0' * 64}, but this process already runs evesc build {first_hash}" \
        in proc.stderr
    # Alone, the same FMU runs: it is the sharing that is refused.
    assert run_host(host, ["--stop", "0.001", str(other)]).returncode == 0


def test_an_fmu_of_another_build_refuses_a_python_host_running_its_own_evesc(unzipped, tmp_path):
    from fmpy import read_model_description
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    from evesc.fmi.provenance import physics_hash
    other = _other_build(unzipped, "Driver", tmp_path)
    md = read_model_description(str(other / "modelDescription.xml"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(other), modelIdentifier="Driver", instanceName="Driver")
    log = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, message: log.append(message))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
    text = b"\n".join(log).decode()
    assert f"bundles evesc build {'0' * 64}, but this process already runs evesc build {physics_hash()}" in text


def _minor(library: Path) -> int:
    match = re.fullmatch(r"libpython3\.(\d+)\.so\.1\.0", library.name)
    return int(match.group(1)) if match else -1


def _runtimes() -> list[Path]:
    """The shared Python runtimes of 3.10 or newer on this machine (pyenv's and the system's)."""
    found = sorted(Path("/root/.pyenv/versions").glob("3.*/lib/libpython3.*.so.1.0"))
    found += sorted(Path("/usr/lib/x86_64-linux-gnu").glob("libpython3.*.so.1.0"))
    return [p for p in found if _minor(p) >= 10]


@pytest.mark.parametrize("runtime", _runtimes(), ids=str)
def test_the_closed_loop_is_the_same_on_every_python_runtime_here(host, unzipped, runtime):
    """The table of Python versions in docs/fmus_in_other_tools.md: each runtime of 3.10 or newer on the
    machine runs the closed loop with the same output to the last digit; only the build's minor version runs
    the compiled physics."""
    loop = ["--stop", "0.5", "--maps", "--step-order", "Driver,EscController,EvVehicle",
            *(str(unzipped[m]) for m in ("EvVehicle", "Driver", "EscController"))]
    reference = run_host(host, loop)
    proc = run_host(host, loop, EVESC_LIBPYTHON=str(runtime))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == reference.stdout
    mapped = [line for line in proc.stderr.splitlines() if line.startswith("mapped: ")]
    assert f"mapped: {runtime}" in mapped
    compiled = any("/_native/" in line for line in mapped)
    assert compiled == (_minor(runtime) == sys.version_info.minor)


def test_a_library_that_is_not_python_is_refused_naming_it(host, unzipped):
    libm = next((p for p in (Path("/lib/x86_64-linux-gnu/libm.so.6"), Path("/usr/lib/x86_64-linux-gnu/libm.so.6"))
                 if p.is_file()), None)
    if libm is None:
        pytest.skip("no libm.so.6 at the usual places")
    proc = run_host(host, ["--stop", "0.001", str(unzipped["EscController"])], EVESC_LIBPYTHON=str(libm))
    assert proc.returncode == 1
    assert f"EVESC_LIBPYTHON={libm}: {libm} is not a Python runtime (it has no Py_GetVersion)" in proc.stderr
