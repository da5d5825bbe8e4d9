"""The co-simulation master against the monolithic reference: coupling semantics that must hold."""

import dataclasses
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evesc import api
from evesc.cosim import c_executor, master, system
from evesc.cosim.scenario import Scenario
from evesc.fmi import provenance
from evesc.fmi.build import build_fmus

pytestmark = pytest.mark.pure_python

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


def sine(**overrides) -> Scenario:
    values = {"duration": 4.0}
    values.update(overrides)
    return Scenario(name="sine_with_dwell").with_overrides(values)


def max_diff(a, b, name):
    assert np.allclose(a.time, b.time)
    return float(np.max(np.abs(a[name] - b[name])))


@pytest.mark.parametrize("step", [0.001, 0.002, 0.005])
def test_gauss_seidel_reproduces_the_monolithic_run_when_h_divides_the_sample_periods(fmu_dir, step):
    # H divides both the ECU's and the steering robot's period (10 ms here).
    scn = sine(**{"cosim.step": step, "driver.sample_time": 0.01})
    co = api.run(scn, mode="cosim", fmu_dir=fmu_dir)
    mono = api.run(scn, mode="mono")
    peak = np.max(np.abs(mono["yaw_rate"]))
    # Same sampling instants, same solver: only integration tolerance separates them.
    assert max_diff(co, mono, "yaw_rate") < 1e-5 * peak
    assert max_diff(co, mono, "y") < 1e-4
    assert max_diff(co, mono, "yaw_moment_cmd") < 1e-3 * np.max(np.abs(mono["yaw_moment_cmd"]))
    assert co.columns == mono.columns


def test_done_criterion_at_one_millisecond(fmu_dir):
    scn = sine(duration=6.0)
    co, mono = api.run(scn, mode="cosim", fmu_dir=fmu_dir), api.run(scn, mode="mono")
    assert max_diff(co, mono, "yaw_rate") <= 0.01 * np.max(np.abs(mono["yaw_rate"]))
    assert max_diff(co, mono, "y") <= 0.02


def test_jacobi_delays_by_one_step_and_converges_as_h_shrinks(fmu_dir):
    # ESC off: the steering path alone, sampled every step, so the delay is the coupling's.
    errors = []
    for step in (0.004, 0.002, 0.001):
        scn = sine(**{"cosim.step": step, "cosim.coupling": "jacobi", "esc.enabled": False, "duration": 2.5})
        co, mono = api.run(scn, mode="cosim", fmu_dir=fmu_dir), api.run(scn, mode="mono")
        errors.append(max_diff(co, mono, "yaw_rate"))
        # what the plant is given at t is what the driver sampled one communication step earlier
        assert np.allclose(co["delta"][1:], mono["delta"][:-1], rtol=0, atol=1e-12)
        assert not np.allclose(co["delta"], mono["delta"], rtol=0, atol=1e-6)
    assert errors[0] > errors[1] > errors[2] > 0
    # zero-order hold: first order in H
    order = np.log(errors[0] / errors[2]) / np.log(4.0)
    assert 0.7 < order < 1.3, errors


def test_same_files_as_mono_and_connections_by_name(fmu_dir, tmp_path, capsys):
    scn = sine(duration=1.0)
    co = api.run(scn, mode="cosim", fmu_dir=fmu_dir, debug=True)
    printed = capsys.readouterr().out
    assert "Driver.delta -> EvVehicle.delta" in printed
    assert "EscController.motor_torque_cmd_fl -> EvVehicle.motor_torque_cmd_fl" in printed
    api.write_run(co, scn, tmp_path / "co")
    api.write_run(api.run(scn, mode="mono"), scn, tmp_path / "mono")
    headers = [(tmp_path / d / "timeseries.csv").read_text().splitlines()[0] for d in ("co", "mono")]
    assert headers[0] == headers[1]
    assert sorted(p.name for p in (tmp_path / "co").iterdir()) == sorted(p.name for p in (tmp_path / "mono").iterdir())


def test_a_stale_fmu_is_refused(fmu_dir, tmp_path):
    stale = tmp_path / "stale"
    shutil.copytree(fmu_dir, stale)
    src = stale / "EscController.fmu"
    tampered = stale / "tampered.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(tampered, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                # as if built from other sources: another hash in the constant String variable
                head, tail = data.split(b'name="physics_hash"', 1)
                start = tail.index(b'start="') + len(b'start="')
                data = head + b'name="physics_hash"' + tail[:start] + b"0" * 64 + tail[start + 64:]
            zout.writestr(item, data)
    tampered.replace(src)
    with pytest.raises(Exception, match="other physics sources|stale|hash"):
        api.run(sine(duration=0.1), mode="cosim", fmu_dir=stale)
    # The refusal is the provenance check's own error, naming the FMU, both hashes and the fix.
    installed = provenance.physics_hash()
    with pytest.raises(provenance.StaleFmuError,
                       match=rf"^EscController\.fmu was built from other physics sources "
                             rf"\(hash {'0' * 12}, installed {installed[:12]}\): run `evesc build`$"):
        api.run(sine(duration=0.1), mode="cosim", fmu_dir=stale)


def test_an_fmu_error_is_reported_with_its_log(fmu_dir):
    scn = sine(duration=0.1)
    body = dataclasses.replace(scn.vehicle.body)
    object.__setattr__(body, "mass", -5.0)  # bypass the scenario's own check to reach the FMU's
    broken = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, body=body))
    with pytest.raises(master.CosimError) as info:
        api.run(broken, mode="cosim", fmu_dir=fmu_dir)
    assert "EvVehicle" in str(info.value) and "mass" in str(info.value)


def test_extrapolation_orders_run_and_stay_close(fmu_dir):
    base = sine(**{"cosim.step": 0.002, "cosim.coupling": "jacobi", "esc.enabled": False, "duration": 2.5})
    mono = api.run(base, mode="mono")
    errs = {}
    for order in (0, 1, 2):
        co = api.run(base.with_overrides({"cosim.extrapolation": order}), mode="cosim", fmu_dir=fmu_dir)
        errs[order] = max_diff(co, mono, "yaw_rate")
    # on this smooth path, predicting the held input beats holding the last one
    assert errs[1] < errs[0] and errs[2] < errs[0], errs


def test_dense_output_stays_within_the_solver_tolerance_of_the_monolithic_run(fmu_dir):
    # The vehicle's steps run past communication points while its inputs hold (between ECU samples).
    scn = sine(**{"driver.sample_time": 0.01})
    mono = api.run(scn, mode="mono")
    dense = api.run(scn.with_overrides({"solver.dense_output": True}), mode="cosim", fmu_dir=fmu_dir)
    peak = np.max(np.abs(mono["yaw_rate"]))
    assert max_diff(dense, mono, "yaw_rate") < 1e-5 * peak
    assert max_diff(dense, mono, "y") < 1e-4


def test_sampled_blocks_step_once_per_whole_period():
    assert system.decimation(0.01, 0.001) == 10       # the ECU at H = 1 ms
    assert system.decimation(0.001, 0.001) == 1
    assert system.decimation(0.01, 0.003) == 1        # not a whole number of steps: every step
    assert system.decimation(0.001, 0.005) == 1       # faster than H: every step
    assert system.decimation(0.0, 0.001) == 1         # continuous


def test_multirate_stepping_counts_its_doSteps(fmu_dir):
    co = api.run(sine(duration=0.1), mode="cosim", fmu_dir=fmu_dir)
    assert co.extra["decimation"] == {"Driver": 1, "EscController": 10}
    assert co.extra["fmu_steps"] == 100 + 101 + 11


# --------------------------------------------------------------------------- the loop in C (c_executor.py)

c_executor_only = pytest.mark.skipif(c_executor.available() is None,
                                     reason="no C executor here (EVESC_NATIVE=0 or no C compiler): the Python one runs")


@c_executor_only
@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("overrides", [{}, {"driver.sample_time": 0.01, "cosim.step": 0.002},
                                       {"esc.enabled": False, "road.mu": 0.3}])
def test_the_c_executor_runs_the_python_executors_results_bit_for_bit(fmu_dir, monkeypatch, coupling, overrides):
    """The same calls in the same order on the same buffers: every recorded value and count the same, with the
    sampled blocks at their own periods (ECU every 10 ms, the driver every step or every 5 steps)."""
    ran = []
    real_run = c_executor.run
    monkeypatch.setattr(c_executor, "run", lambda *args: ran.append(True) or real_run(*args))
    # 1.3 s: five blocks of steps and a part of one
    scn = sine(duration=1.3, **{"cosim.coupling": coupling, **overrides})
    in_c = master.simulate(scn, fmu_dir=fmu_dir)
    in_python = master.simulate(scn, fmu_dir=fmu_dir, executor="python")
    assert ran == [True]
    assert in_c.data.shape == in_python.data.shape
    assert in_c.data.tobytes() == in_python.data.tobytes()
    assert in_c.extra == in_python.extra



def test_an_unknown_executor_is_named_before_any_fmu_is_instantiated(fmu_dir):
    with pytest.raises(master.CosimError, match=r"^executor 'c': expected one of auto, python$"):
        master.simulate(sine(duration=0.1), fmu_dir=fmu_dir, executor="c")

@c_executor_only
@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
def test_a_doStep_refused_inside_the_c_executor_says_what_the_python_one_says(fmu_dir, coupling):
    """The plant refuses a step its solver cannot make; the error names the FMU, the call and the time, with
    the FMU's log, from either executor."""
    # Brakes 1e20 times too quick for any step: the first brake command (the ESC's, at 1.71 s) underflows it.
    scn = sine(duration=2.0, **{"vehicle.brake_time_constant": 1e-20, "cosim.coupling": coupling})
    messages = []
    for executor in ("auto", "python"):
        with pytest.raises(master.CosimError) as info:
            master.simulate(scn, fmu_dir=fmu_dir, executor=executor)
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    # Jacobi: the ECU sees the plant a step late, and its first brake command comes a sample (10 ms) later
    t = {"gauss-seidel": "1.71", "jacobi": "1.721"}[coupling]
    assert messages[0].startswith(f"EvVehicle: fmi2DoStep at t = {t} s returned an error")
    assert f"step size underflow at t = {t} s" in messages[0] and "brake_torque_fr" in messages[0]


_LOOP_PROBE = ("import sys\nfrom evesc.cosim import c_executor\n"
               "print('c' if c_executor.available() else 'python')\n")


def _loop_in_a_new_process(cache: Path, **env) -> tuple[str, str]:
    """Which loop a newly started process runs with the user cache `cache`: ("c" or "python", its stderr);
    a process that does not end normally fails the test."""
    import os
    import subprocess
    import sys
    environment = {k: v for k, v in os.environ.items() if k != "CC"}
    proc = subprocess.run([sys.executable, "-c", _LOOP_PROBE], capture_output=True, text=True,
                          env={**environment, "EVESC_CACHE_DIR": str(cache), **env})
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    return proc.stdout.strip(), proc.stderr


def _address_sanitizer_builds() -> bool:
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "a.c").write_text("int f(void) { return 0; }\n")
        return subprocess.run(["cc", "-fsanitize=address", "-shared", "-fPIC", "-o", f"{tmp}/a.so", f"{tmp}/a.c"],
                              capture_output=True).returncode == 0


@c_executor_only
def test_a_compiler_flag_cannot_poison_the_c_executor_of_later_runs(tmp_path):
    """One run with CC="cc -fsanitize=address" cached a library that no plain Python can load, and every
    later run, without CC, then exited 1: the cache key ignored the compiler. Now the compiler is in the key
    and a library is loaded in a fresh interpreter before it is cached."""
    if not _address_sanitizer_builds():
        pytest.skip("cc cannot build with -fsanitize=address here")
    loop, said = _loop_in_a_new_process(tmp_path, CC="cc -fsanitize=address")
    assert loop == "python" and "does not load in a Python process" in said, said
    assert _loop_in_a_new_process(tmp_path)[0] == "c"
    assert _loop_in_a_new_process(tmp_path, CC="cc -fsanitize=address")[0] == "python"   # never cached


@c_executor_only
@pytest.mark.parametrize("damage", ["cut short", "another library"])
def test_a_damaged_c_executor_in_the_cache_is_compiled_anew(tmp_path, damage):
    """A library cut short was never rebuilt (every run then took the slower loop), and one without the entry
    points ended the run by AttributeError. Each is told by its recorded SHA-256 and compiled anew."""
    import _ctypes
    assert _loop_in_a_new_process(tmp_path)[0] == "c"
    (library,) = (tmp_path / "master").glob("*/c_executor.so")
    if damage == "cut short":
        with open(library, "r+b") as handle:
            handle.truncate(library.stat().st_size // 2)
    else:
        shutil.copy(_ctypes.__file__, library)   # a sound shared library, without the loop's entry points
    loop, said = _loop_in_a_new_process(tmp_path)
    assert loop == "c" and "damaged; compiling it anew" in said, said
    assert _loop_in_a_new_process(tmp_path) == ("c", "")


# --------------------------------------------------------------------------- extracted FMUs (support/extracted_fmus.py)

def test_an_fmu_is_extracted_once_for_every_later_command(fmu_dir, tmp_path, monkeypatch):
    """The user cache keeps an FMU's files by their content: the next command (here: the next call, with the
    process's own memo cleared) uses the same folder, and an FMU with other content gets its own."""
    from evesc.support import extracted_fmus
    monkeypatch.delenv(extracted_fmus.EXTRACTED_VARIABLE, raising=False)   # the user cache, a temporary one
    monkeypatch.setenv("EVESC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(extracted_fmus, "_UNZIPPED", {})
    fmu = fmu_dir / "Driver.fmu"
    folder, md = extracted_fmus.unzipped(fmu)
    assert Path(folder).parent == tmp_path / "cache" / "fmus" and md.modelName == "Driver"
    (Path(folder) / "marker").write_text("the same folder")
    extracted_fmus._UNZIPPED.clear()
    copy = tmp_path / "copy" / "Driver.fmu"    # the same content elsewhere: the same files
    copy.parent.mkdir()
    shutil.copy(fmu, copy)
    assert extracted_fmus.unzipped(copy)[0] == folder
    other = tmp_path / "other" / "Driver.fmu"   # one member changed: another folder, extracted whole
    other.parent.mkdir()
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(other, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            target.writestr(item, data + b"\n" if item.filename == "modelDescription.xml" else data)
    changed = extracted_fmus.unzipped(other)[0]
    assert changed != folder and (Path(changed) / "modelDescription.xml").read_bytes().endswith(b"\n")
    assert not (Path(changed) / "marker").exists()
    staging = [p for p in (tmp_path / "cache" / "fmus").iterdir() if p.name.startswith(".") and p.name != ".locks"]
    assert not staging


def test_old_extracted_fmus_are_removed_but_not_recent_ones(fmu_dir, tmp_path, monkeypatch):
    import os
    import time

    from evesc.support import extracted_fmus
    root = tmp_path / "fmus"
    monkeypatch.setenv(extracted_fmus.EXTRACTED_VARIABLE, str(root))
    monkeypatch.setattr(extracted_fmus, "_UNZIPPED", {})
    day = time.time() - 86400
    for i in range(30):
        (root / f"old-{i:02d}").mkdir(parents=True)
        os.utime(root / f"old-{i:02d}", (day + i, day + i))
    for i in range(5):
        (root / f"recent-{i}").mkdir()
    folder = Path(extracted_fmus.unzipped(fmu_dir / "Driver.fmu")[0])
    left = sorted(p.name for p in root.iterdir() if p.name != extracted_fmus._LOCKS)
    # The new one, the five used within the hour, and the newest old ones up to 16 in all.
    assert folder.name in left and all(f"recent-{i}" in left for i in range(5))
    assert len(left) == extracted_fmus.EXTRACTED_KEPT and "old-29" in left and "old-00" not in left
    # Used within the hour or not, never more than EXTRACTED_MAX: every build of the FMUs is another.
    for i in range(2 * extracted_fmus.EXTRACTED_MAX):
        (root / f"built-{i:03d}").mkdir()
        os.utime(root / f"built-{i:03d}", (time.time() - i, time.time() - i))
    extracted_fmus._UNZIPPED.clear()
    shutil.rmtree(folder)
    folder = Path(extracted_fmus.unzipped(fmu_dir / "Driver.fmu")[0])
    left = sorted(p.name for p in root.iterdir() if p.name != extracted_fmus._LOCKS)
    assert len(left) == extracted_fmus.EXTRACTED_MAX and folder.name in left and "built-000" in left


@pytest.mark.parametrize("damage", ["wrapper cut short", "slave script removed", "model description flipped"])
def test_a_damaged_extracted_fmu_is_extracted_anew_and_the_run_goes_on(fmu_dir, tmp_path, damage):
    """The cache is trusted by content, not by name: pythonfmu's wrapper cut short killed `evesc run` by
    SIGBUS, a slave script removed by SIGSEGV. Each file is checked against the zip's size and CRC-32."""
    import os
    import subprocess
    import sys

    from evesc.support import extracted_fmus
    env = {**os.environ, extracted_fmus.EXTRACTED_VARIABLE: str(tmp_path / "fmus")}
    command = [sys.executable, "-m", "evesc.cli", "run", str(ROOT / "scenarios" / "sine_with_dwell.toml"),
               "--no-plots", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "out")]
    first = subprocess.run(command, env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    vehicle = next((tmp_path / "fmus").glob("EvVehicle-*"))
    if damage == "wrapper cut short":
        wrapper = next((vehicle / "binaries").rglob("*.so*"))
        with open(wrapper, "r+b") as handle:
            handle.truncate(wrapper.stat().st_size // 4)
    elif damage == "slave script removed":
        next((vehicle / "resources").glob("*slave*.py")).unlink()
    else:
        data = bytearray((vehicle / "modelDescription.xml").read_bytes())
        data[100] ^= 0x01
        (vehicle / "modelDescription.xml").write_bytes(bytes(data))
    again = subprocess.run(command, env=env, capture_output=True, text=True)
    assert again.returncode == 0, (again.returncode, again.stderr)
    notes = [line for line in again.stderr.splitlines() if "damaged" in line]
    assert len(notes) == 1 and "extracting it anew" in notes[0] and "EvVehicle" in notes[0], again.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["passed"]
    assert extracted_fmus._damage(vehicle, _members(fmu_dir / "EvVehicle.fmu")) is None


def _members(fmu: Path):
    with zipfile.ZipFile(fmu) as archive:
        return [(i.filename, i.file_size, i.CRC) for i in archive.infolist() if not i.is_dir()]


def test_an_extracted_fmu_in_use_by_a_running_command_is_never_pruned(fmu_dir, tmp_path):
    """A sweep that started over an hour ago, once newer builds exist: another command's pruning removed
    its FMUs under it (\"Cannot find shared library\"). The running process holds them by a shared lock."""
    import os
    import subprocess
    import sys
    import time

    from evesc.support import extracted_fmus
    root = tmp_path / "fmus"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from evesc.support import extracted_fmus; "
         f"print(extracted_fmus.extracted(Path({str(fmu_dir / 'Driver.fmu')!r})), flush=True); sys.stdin.read()"],
        env={**os.environ, extracted_fmus.EXTRACTED_VARIABLE: str(root)}, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, text=True)
    try:
        used = Path(holder.stdout.readline().strip())
        assert used.is_dir()
        hours_ago = time.time() - 2 * 3600
        os.utime(used, (hours_ago, hours_ago))
        for i in range(extracted_fmus.EXTRACTED_MAX + 4):   # newer builds, enough to prune by rank
            (root / f"newer-{i:02d}").mkdir()
        extracted_fmus._prune(root, keep=root / "newer-00")
        assert used.is_dir() and (used / "modelDescription.xml").is_file()
        assert len([p for p in root.iterdir() if not p.name.startswith(".")]) == extracted_fmus.EXTRACTED_MAX + 1
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    extracted_fmus._prune(root, keep=root / "newer-00")   # once the command has ended, it may go
    assert not used.exists()


def test_an_fmu_runs_from_a_temporary_folder_where_the_cache_cannot_be_written(fmu_dir, tmp_path, monkeypatch):
    from evesc.support import extracted_fmus
    blocked = tmp_path / "not-a-folder"
    blocked.write_text("")
    monkeypatch.setenv(extracted_fmus.EXTRACTED_VARIABLE, str(blocked / "fmus"))
    monkeypatch.setattr(extracted_fmus, "_UNZIPPED", {})
    folder = Path(extracted_fmus.unzipped(fmu_dir / "Driver.fmu")[0])
    assert (folder / "modelDescription.xml").is_file() and blocked not in folder.parents


# --------------------------------------------------------------------------- the step plan (plan.py)

def _stand_ins():
    """Three FMUs as the couplings see them (buffers and calls), for the plans without instantiating any."""
    import ctypes
    from types import SimpleNamespace
    comps = {}
    for fmu in system.FMUS:
        comps[fmu.name] = SimpleNamespace(name=fmu.name, in_buf=(ctypes.c_double * len(fmu.inputs))(),
                                          out_buf=(ctypes.c_double * len(fmu.outputs))(),
                                          set_inputs=lambda: None, get_outputs=lambda: None,
                                          step=lambda t, h: None)
    return comps


@pytest.mark.parametrize("extrapolation", [0, 1])
def test_each_coupling_builds_its_step_plan_once_with_the_fmus_by_index(extrapolation):
    """Gauss-Seidel: the plant steps from k H, then at (k + 1) H each sampled block samples, steps over its
    period and is read, then the row. Jacobi: everything from k H, the row at (k + 1) H. Extrapolation is
    the only Python-only operation."""
    from evesc.cosim import coupling, plan
    from evesc.cosim.plan import EXTRAPOLATE, GET, RECORD, ROUTE, SAMPLE, SET, STEP, Op
    every = {"EvVehicle": 1, "Driver": 1, "EscController": 10}
    gs = coupling.GaussSeidel(_stand_ins(), extrapolation, every, 0.001)
    inputs = [Op(ROUTE, 0)] if extrapolation == 0 else [Op(SAMPLE, 0), Op(EXTRAPOLATE, 0)]
    assert gs.plan.start == (*inputs, Op(SET, 0), Op(STEP, 0), Op(GET, 0))
    assert gs.plan.end == (*(Op(kind, 1, 1, True) for kind in (ROUTE, SET, STEP, GET)),
                           *(Op(kind, 2, 10, True) for kind in (ROUTE, SET, STEP, GET)), Op(RECORD, -1, 1, True))
    jacobi = coupling.Jacobi(_stand_ins(), extrapolation, every, 0.001)
    assert jacobi.plan.start == (
        *([Op(ROUTE, 0)] if extrapolation == 0 else []),
        Op(ROUTE, 1, 1), Op(SET, 1, 1), Op(ROUTE, 2, 10), Op(SET, 2, 10),
        *([] if extrapolation == 0 else [Op(EXTRAPOLATE, 0)]), Op(SET, 0),
        Op(STEP, 1, 1), Op(STEP, 2, 10), Op(STEP, 0), Op(GET, 1, 1), Op(GET, 2, 10), Op(GET, 0),
        *([] if extrapolation == 0 else [Op(SAMPLE, 0)]))
    assert jacobi.plan.end == (Op(RECORD, -1, 1, True),)
    assert [c.name for c in gs.plan.components] == ["EvVehicle", "Driver", "EscController"]
    assert gs.plan.python_only == jacobi.plan.python_only == (extrapolation > 0)
    assert gs.plan.python_only == (set(plan.PYTHON_ONLY) & {op.kind for op in gs.plan.ops} != set())


def test_the_c_executor_knows_no_coupling():
    """The order of Gauss-Seidel and Jacobi is written in the plan builders only: the C file has one
    executor of plans, no loop per coupling."""
    source = c_executor.SOURCE.read_text()
    assert c_executor._ENTRY_POINTS == ("evesc_run_plan", "evesc_layout")
    assert "gauss" not in source.lower() and "jacobi" not in source.lower()


@c_executor_only
def test_the_c_records_are_laid_out_as_the_ctypes_ones_and_a_drift_is_refused(monkeypatch, capsys):
    """The structs of c_executor.c are written again in ctypes; the library reports its own layout, and one
    that differs (a field added on one side only) is never called: the Python executor runs instead."""
    import ctypes
    library = ctypes.PyDLL(str(c_executor._compiled()))
    assert c_executor.c_layout(library) == c_executor.python_layout()
    assert len(c_executor.python_layout()) == 3 + sum(len(r._fields_) for r in (c_executor.Fmu, c_executor.Op,
                                                                                  c_executor.Failure))
    drifted = c_executor.python_layout()
    drifted[-1] += 8   # Failure.time moved, as a field inserted before it in one file would move it
    monkeypatch.setattr(c_executor, "python_layout", lambda: drifted)
    assert c_executor._load() is None
    said = capsys.readouterr().err
    assert "note: the master runs its Python executor (its records differ from c_executor.py's" in said


@c_executor_only
def test_both_executors_run_a_plan_no_coupling_was_written_for_bit_for_bit(fmu_dir, monkeypatch):
    """A Gauss-Seidel plan with the sampled blocks in the other order (the controller samples before the
    driver): the C executor and the Python one make the same rows, and they differ from the usual order's."""
    from evesc.cosim import coupling
    usual = coupling.GaussSeidel.operations

    def controller_first(self):
        ops = list(usual(self))
        blocks = [op for op in ops if op.at_end and op.fmu > 0]
        swapped = sorted(blocks, key=lambda op: -op.fmu)
        return [op for op in ops if op not in blocks][:-1] + swapped + ops[-1:]
    scn = sine(duration=2.0)
    before = master.simulate(scn, fmu_dir=fmu_dir)
    monkeypatch.setattr(coupling.GaussSeidel, "operations", controller_first)
    ran = []
    real_run = c_executor.run
    monkeypatch.setattr(c_executor, "run", lambda *args: ran.append(True) or real_run(*args))
    in_c = master.simulate(scn, fmu_dir=fmu_dir)
    in_python = master.simulate(scn, fmu_dir=fmu_dir, executor="python")
    assert ran == [True]
    assert in_c.data.tobytes() == in_python.data.tobytes()
    assert in_c.extra == in_python.extra
    assert in_c.data.tobytes() != before.data.tobytes()


def test_the_recorder_is_not_an_observer_its_rows_are_the_plans():
    """Nothing watches the run to copy its rows: RECORD, an operation of the plan, makes them."""
    from evesc.cosim.observers import Recorder
    assert not hasattr(Recorder, "observe") and callable(Recorder.record)
