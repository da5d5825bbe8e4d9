"""evesc as a user installs it: the wheel built from the working tree, installed into a fresh venv, run from an
empty folder outside the checkout. Each command works there and writes the same time series, bit for bit,
as the same command run from the checkout.

The venv gets the wheel alone (--no-deps --no-index: no registry is asked); its dependencies are this
interpreter's, on a path file, which adds their folder without its .pth files, so the checkout's editable
evesc is not seen there."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from evesc import native
from evesc.fmi import provenance

REPOSITORY = Path(__file__).resolve().parents[1]
CHECKOUT_EVESC = Path(sys.executable).parent / "evesc"
# (name, arguments): the commands, with the output folders the comparison reads.
COMMANDS = (("run", ["run", "sine_with_dwell", "--no-plots", "--out", "r"]),
            ("fmvss126", ["fmvss126", "--amplitudes", "1.5,5", "--out", "f"]),
            ("demo", ["demo", "--out", "d"]))


def working_tree_copy(target: Path) -> Path:
    """The working tree's files (tracked and untracked, not ignored), so that the wheel is built from them and
    no build/ folder is left in the checkout."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=REPOSITORY, capture_output=True, check=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"{REPOSITORY} is not a git working tree: its files cannot be listed")
    for name in filter(None, listed):
        source = REPOSITORY / name
        if source.is_file():   # a deleted tracked file is still listed
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            (target / name).write_bytes(source.read_bytes())
    return target


def run(command: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    proc = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, \
        f"{' '.join(map(str, command))} in {cwd}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


def without_wall_times(value):
    if isinstance(value, dict):
        return {k: without_wall_times(v) for k, v in value.items() if k != "wall_time_s"}
    if isinstance(value, list):
        return [without_wall_times(v) for v in value]
    return value


def results(folder: Path) -> dict[str, bytes]:
    """Every timeseries.csv under `folder`, and fmvss126.json without its wall times: path -> content."""
    found = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("timeseries.csv"))}
    for path in folder.rglob("fmvss126.json"):
        found[str(path.relative_to(folder))] = json.dumps(without_wall_times(json.loads(path.read_text())),
                                                          sort_keys=True).encode()
    return found


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the venv's evesc, its environment, the wheel): the wheel of the working tree in a fresh venv."""
    tmp = tmp_path_factory.mktemp("installed")
    source = working_tree_copy(tmp / "source")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "--no-index",
         "--wheel-dir", str(tmp / "wheel"), str(source)], tmp, env)
    wheel, = (tmp / "wheel").glob("evesc-*.whl")
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, env)
    python = venv / "bin" / "python"
    site = run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp, env)
    dependencies = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (Path(site.stdout.strip()) / "evesc_test_dependencies.pth").write_text("\n".join(sorted(dependencies)) + "\n")
    run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps", "--no-index",
         str(wheel)], tmp, env)
    # A user cache of its own, so that the FMUs are built on demand; the compiled physics is the real cache's.
    cache = tmp / "cache"
    cache.mkdir()
    if (Path(native.cache_root()) / "native").is_dir():
        (cache / "native").symlink_to(Path(native.cache_root()) / "native")
    env[native.CACHE_VARIABLE] = str(cache)
    return venv / "bin" / "evesc", env, wheel


def test_the_wheel_carries_what_the_commands_need(installed):
    names = set(zipfile.ZipFile(installed[2]).namelist())
    wanted = {"evesc/_repository/vehicle_fmu/evesc_vehicle_slave.py",
              "evesc/_repository/controller_fmu/evesc_controller_slave.py",
              "evesc/_repository/driver_fmu/evesc_driver_slave.py",
              "evesc/cosim/c_executor.c", "evesc/cosim/dbc/evesc_ecu.dbc",
              "evesc/physics/vehicle.py", "evesc/control/esc.py",
              *(f"evesc/fmi/loader/{p.name}" for p in (REPOSITORY / "fmu_src/evesc/fmi/loader").iterdir()
                if p.suffix in (".c", ".h")),
              *(f"evesc/_repository/scenarios/{p.name}" for p in (REPOSITORY / "scenarios").glob("*.toml"))}
    assert wanted <= names, sorted(wanted - names)
    assert not any(name.endswith((".fmu", ".so")) for name in names)


def test_every_command_works_outside_the_checkout_and_writes_what_the_checkouts_does(installed, tmp_path):
    evesc, env, _ = installed
    user = tmp_path / "user"   # an empty folder outside the checkout
    user.mkdir()
    where = run([str(evesc.parent / "python"), "-c", "import evesc; print(evesc.__file__)"], user, env)
    assert not where.stdout.startswith(str(REPOSITORY)), where.stdout   # the installed package runs

    built = run([str(evesc), "build", "--dest", "fmus"], user, env)
    assert sorted(p.name for p in (user / "fmus").iterdir()) == ["Driver.fmu", "EscController.fmu", "EvVehicle.fmu"]
    assert "built EvVehicle" in built.stdout
    for fmu in (user / "fmus").iterdir():   # the package as the FMU bundles it, without the wheel's extra files
        assert not any("_repository" in name for name in zipfile.ZipFile(fmu).namelist()), fmu
    listed = run([str(evesc), "scenarios"], user, env)
    assert listed.stdout.splitlines()[0].startswith("braking_in_turn_wet ")

    checkout = tmp_path / "checkout"
    checkout.mkdir()
    run([str(CHECKOUT_EVESC), "build", "--dest", str(checkout / "fmus")], REPOSITORY, env)
    for model in ("EvVehicle", "EscController", "Driver"):   # built from the same sources
        assert (provenance.fmu_physics_hash(user / "fmus" / f"{model}.fmu")
                == provenance.fmu_physics_hash(checkout / "fmus" / f"{model}.fmu"))
    for name, arguments in COMMANDS:
        proc = run([str(evesc), *arguments], user, env)
        if name == "run":   # the first command given no FMUs builds them into the user cache, and says so
            said = [line for line in proc.stderr.splitlines() if "building the FMUs into" in line]
            assert len(said) == 1 and said[0].startswith("evesc: ") and env[native.CACHE_VARIABLE] in said[0]
            # the other commands given no FMUs use that build
            again = run([str(evesc), "build"], user, env)
            assert again.stdout.count(env[native.CACHE_VARIABLE]) == 3 and "building" not in again.stderr
            assert run([str(evesc), "validate"], user, env).stdout.count(": clean") == 3
            unknown = subprocess.run([str(evesc), "run", "sine_with_dwel"], cwd=user, env=env, capture_output=True,
                                     text=True, timeout=120)
            assert unknown.returncode == 2 and "sine_with_dwell, smooth_sine" in unknown.stderr, unknown.stderr
        else:
            assert "building the FMUs into" not in proc.stderr   # built once, then used
        out = arguments[arguments.index("--out") + 1]
        mine = results(user / out)
        assert mine, f"{name} wrote no time series in {user / out}"
        # The same command from the checkout, on FMUs built there (a fresh clone has none in *_fmu/).
        checkout_arguments = [*arguments[:-1], str(checkout / out), "--fmu-dir", str(checkout / "fmus")]
        run([str(CHECKOUT_EVESC), *checkout_arguments], REPOSITORY, env)
        theirs = results(checkout / out)
        assert sorted(mine) == sorted(theirs), name
        different = [path for path in mine if mine[path] != theirs[path]]
        assert not different, f"{name}: differs from the checkout's in {different}"
