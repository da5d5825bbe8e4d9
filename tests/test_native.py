"""The compiled physics (evesc.native): the same numbers as the Python modules, never a stale build.

Skipped only where no build can be made at all (no mypyc or no C compiler); `python3 tasks.py test` installs
the tools, so CI runs these.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from evesc import native
from evesc.native import build as native_build

pytestmark = pytest.mark.skipif(native_build.missing_tools() is not None,
                                reason=f"no native build possible here: {native_build.missing_tools()}")

REPOSITORY = Path(__file__).resolve().parents[1]

# Random plant states and inputs over the whole envelope (standstill, reversing, spinning, locked, split-mu,
# patch, grade, wind), the derivatives and every signal printed exactly (repr keeps -0.0 apart from 0.0).
PROBE = textwrap.dedent("""
    import json, random, sys
    import evesc, evesc.native, evesc.physics.vehicle as V
    from evesc.physics import integrator
    from evesc.physics.parameters import RoadParams, VehicleParams
    rng = random.Random(7)
    p = VehicleParams()
    roads = [RoadParams(), RoadParams(mu=0.3, mu_sliding=0.2, split_mu=0.1, grade=0.05, wind_speed=5.0,
                                      patch_mu=0.5, patch_x_start=-1.0, patch_x_end=3.0)]
    rows = []
    for k in range(3000):
        s = [rng.uniform(-5, 40), rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-5, 5), rng.uniform(-5, 5),
             rng.uniform(-3, 3)]
        s += [rng.uniform(-10, 150) for _ in range(4)] + [rng.uniform(-900, 900) for _ in range(4)]
        s += [rng.uniform(0, 2500) for _ in range(4)] + [rng.uniform(-8, 8), rng.uniform(-8, 8)]
        s += [rng.uniform(-0.25, 0.25) for _ in range(4)]   # tyre deflections, up to beyond full slip
        if k % 7 == 0:
            s[0] = s[1] = 0.0
            s[6:10] = [0.0] * 4
        u = [rng.uniform(-0.5, 0.5)] + [rng.uniform(-900, 900) for _ in range(4)]
        u += [rng.uniform(0, 2500) for _ in range(4)]
        d, sig = V.derivatives_and_signals(s, u, p, roads[k % 2])
        rows.append(repr((d, sig)))
    # A second of integration: the solver and the plant together.
    plant = V.Plant([0.05] + [300.0] * 4 + [0.0] * 4, p, roads[0])
    y, h = V.initial_state(25.0, p), 0.0
    control = integrator.StepControl(1e-7, 1e-7, 0.01)
    for i in range(1000):
        run = integrator.run_to(plant.derivatives, integrator.SolverState(y, h, None, i * 1e-3), (i + 1) * 1e-3,
                                control)
        y, h = run.state.y, run.state.h
    rows.append(repr(y))
    print(json.dumps({"code": evesc.native.describe(), "vehicle": V.__file__, "rows": rows}))
""")


def _probe(env_extra: dict, path: Path | None = None) -> dict:
    env = {**os.environ, **env_extra}
    if path is not None:
        env["PYTHONPATH"] = str(path)
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True,
                          cwd=path or REPOSITORY)
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def build() -> Path:
    return native_build.build()


def test_compiled_physics_gives_the_python_numbers_bit_for_bit(build):
    python = _probe({native.DISABLE_VARIABLE: "0"})
    compiled = _probe({native.DISABLE_VARIABLE: "1"})
    assert python["code"] == "python" and python["vehicle"].endswith("vehicle.py")
    assert compiled["code"].startswith("native") and compiled["vehicle"].endswith(native.abi_tag())
    assert len(compiled["rows"]) == len(python["rows"]) == 3001
    mismatches = [i for i, (a, b) in enumerate(zip(python["rows"], compiled["rows"])) if a != b]
    assert not mismatches, f"{len(mismatches)} of 3001 evaluations differ, first at {mismatches[0]}"


def _package_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "site" / "evesc"
    shutil.copytree(native.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__", "_native"))
    return copy


def test_a_bundled_build_is_used_and_an_edited_source_falls_back_to_python(build, tmp_path):
    copy = _package_copy(tmp_path)
    bundled = native_build.bundle(copy)
    assert bundled is not None and bundled.parent.name == native.BUNDLE_FOLDER
    env = {"XDG_CACHE_HOME": str(tmp_path / "empty-cache"), native.CACHE_VARIABLE: "",
           native.DISABLE_VARIABLE: "1"}   # also when the suite itself runs with EVESC_NATIVE=0
    used = _probe(env, copy.parent)
    assert used["vehicle"].startswith(str(bundled)), used["vehicle"]
    # Any edit of a compiled module changes the key: the build no longer matches and the Python code runs.
    with open(copy / "physics" / "tyre.py", "a", encoding="utf-8") as handle:
        handle.write("\n# edited\n")
    stale = _probe(env, copy.parent)
    assert stale["code"] == "python" and stale["vehicle"] == str(copy / "physics" / "vehicle.py")
    assert stale["rows"] == used["rows"]


def test_the_fmus_carry_the_build_beside_the_python_sources(build, tmp_path):
    from evesc.fmi import build as fmu_build
    paths = fmu_build.build_fmus(tmp_path, native=True)
    key = native.build_key()
    with zipfile.ZipFile(paths["EvVehicle"]) as fmu:
        names = set(fmu.namelist())
    prefix = f"resources/evesc/{native.BUNDLE_FOLDER}/{key}/"
    assert f"{prefix}{native.MANIFEST}" in names
    for module in native.COMPILED_MODULES:
        assert f"{prefix}evesc/{native.module_file(module, native.abi_tag())}" in names
        assert f"resources/evesc/{native.module_file(module)}" in names   # for hosts of another Python
    assert not [n for n in names if n.endswith(native.abi_tag()) and not n.startswith(prefix)]


def test_a_foreign_host_runs_the_fmu_on_its_bundled_build(build, tmp_path):
    """fmpy in a process that never imported evesc: the FMU's own copy of the package is the one imported,
    and it finds the build it carries."""
    from evesc.fmi import build as fmu_build
    paths = fmu_build.build_fmus(tmp_path, native=True)
    script = textwrap.dedent(f"""
        import sys
        from fmpy import simulate_fmu
        result = simulate_fmu({str(paths["EvVehicle"])!r}, stop_time=0.2, step_size=1e-3, output=["vx"])
        module = sys.modules["evesc.physics.vehicle"]
        print(module.__file__)
        print(repr(float(result["vx"][-1])))
    """)
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "empty-cache"), native.CACHE_VARIABLE: "",
           native.DISABLE_VARIABLE: "1"}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True,
                          cwd=tmp_path)
    vehicle_file, vx = proc.stdout.strip().splitlines()[-2:]
    assert f"{native.BUNDLE_FOLDER}/{native.build_key()}/evesc/physics/vehicle{native.abi_tag()}" in vehicle_file
    assert 21.0 < float(vx) < 22.3   # coasting from 22.22 m/s for 0.2 s


def test_a_failing_compiler_is_named_and_the_fmus_fall_back_to_python(tmp_path, monkeypatch):
    monkeypatch.setenv(native.CACHE_VARIABLE, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "false")   # a "compiler" that always fails
    with pytest.raises(native_build.NativeBuildError, match=r"(?i)mypyc failed .*error: command .*false"):
        native_build.build()
    assert not (tmp_path / "cache" / "native" / native.build_key()).exists()   # nothing half-made is left

    from evesc.fmi import build as fmu_build
    with pytest.raises(fmu_build.BuildError, match="mypyc failed"):
        fmu_build.build_fmus(tmp_path / "strict", native=True)
    paths = fmu_build.build_fmus(tmp_path / "fmus")   # default: a note, then the Python physics only
    with zipfile.ZipFile(paths["EvVehicle"]) as fmu:
        names = fmu.namelist()
    assert "resources/evesc/physics/vehicle.py" in names
    assert not [n for n in names if native.BUNDLE_FOLDER in n]


def _damaged_cache(build: Path, tmp_path: Path, damage) -> Path:
    """A copy of the build in a cache of its own, damaged by `damage(folder)`."""
    cache = tmp_path / "cache"
    folder = cache / "native" / build.name
    shutil.copytree(build, folder)
    damage(folder)
    return cache


def _runtime_library(folder: Path) -> Path:
    return next(folder.glob(f"*__mypyc{native.abi_tag()}"))


def _cut_short(path: Path) -> None:
    with open(path, "r+b") as handle:
        handle.truncate(path.stat().st_size // 3)


@pytest.mark.parametrize("damage", ["runtime cut short", "module cut short", "module removed", "bytes flipped",
                                    "manifest garbled"])
def test_a_damaged_build_is_never_loaded_and_every_command_still_answers(build, tmp_path, damage):
    """A shared library cut short kills the process that maps it by SIGBUS, before any Python can answer;
    the build is checked against its manifest first, and the Python physics run with a one-line note."""
    def spoil(folder: Path) -> None:
        module = folder / "evesc" / native.module_file("physics.tyre", native.abi_tag())
        if damage == "runtime cut short":
            _cut_short(_runtime_library(folder))
        elif damage == "module cut short":
            _cut_short(module)
        elif damage == "module removed":
            module.unlink()
        elif damage == "bytes flipped":   # same size: only the checksum tells
            data = bytearray(module.read_bytes())
            data[len(data) // 2] ^= 0xFF
            module.write_bytes(bytes(data))
        else:
            (folder / native.MANIFEST).write_text("{not json")
    cache = _damaged_cache(build, tmp_path, spoil)
    env = {**os.environ, native.CACHE_VARIABLE: str(cache), native.DISABLE_VARIABLE: "1"}
    evesc = [sys.executable, "-m", "evesc.cli"]
    for command in (["--help"], ["native", "status"]):
        proc = subprocess.run([*evesc, *command], env=env, capture_output=True, text=True, cwd=tmp_path)
        assert proc.returncode == 0, (command, proc.returncode, proc.stderr)
        notes = [line for line in proc.stderr.splitlines() if "damaged" in line]
        assert len(notes) == 1 and "evesc native build" in notes[0], proc.stderr
    assert "python: no build" in proc.stdout
    assert native.damaged(cache / "native" / build.name) is not None
    assert native.damaged(build) is None


def test_native_build_replaces_a_damaged_build(build, tmp_path, monkeypatch):
    """The repair command itself: it sees the damage, compiles anew and leaves a sound build in its place.
    mypyc's compile is stood in for by a copy of the sound build's libraries (the compile itself is
    tested above), so that the test checks the decision and the replacement."""
    cache = _damaged_cache(build, tmp_path, lambda folder: _cut_short(_runtime_library(folder)))
    monkeypatch.setenv(native.CACHE_VARIABLE, str(cache))

    def compile_by_copy(command, cwd, **_):
        for library in build.rglob(f"*{native.abi_tag()}"):
            shutil.copy2(library, Path(cwd) / library.relative_to(build))
        return subprocess.CompletedProcess(command, 0, "", "")
    monkeypatch.setattr(native_build.subprocess, "run", compile_by_copy)
    said: list[str] = []
    rebuilt = native_build.build(log=said.append)
    assert rebuilt == cache / "native" / build.name and native.damaged(rebuilt) is None
    assert _runtime_library(rebuilt).read_bytes() == _runtime_library(build).read_bytes()
    assert any("damaged" in line and "compiling it anew" in line for line in said), said
