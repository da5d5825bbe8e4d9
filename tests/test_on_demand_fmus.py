"""The FMUs built on demand into the user cache (evesc.fmi.on_demand), for commands given none outside a
checkout: keyed by what they are built from, and whole even when two processes build them at once."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

from evesc import native
from evesc.fmi import build, on_demand, provenance
from evesc.support import extracted_fmus

MODELS = ("EvVehicle", "EscController", "Driver")


def cache_with_the_compiled_physics(tmp_path: Path) -> Path:
    """A fresh user cache that shares the compiled physics of the real one (not compiled again)."""
    cache = tmp_path / "cache"
    cache.mkdir()
    real = Path(native.cache_root()) / "native"
    if real.is_dir():
        (cache / "native").symlink_to(real)
    return cache


def test_the_folder_is_in_the_user_cache_named_by_the_sources_key(monkeypatch, tmp_path):
    monkeypatch.setenv(native.CACHE_VARIABLE, str(tmp_path))
    monkeypatch.delenv(extracted_fmus.EXTRACTED_VARIABLE, raising=False)
    assert on_demand.folder() == tmp_path / on_demand.FOLDER / build.sources_key()
    assert build.sources_key() == build.sources_key()
    # Not among the extracted FMUs, which are pruned by age and count.
    (tmp_path / "EvVehicle.fmu").write_bytes(zip_of({"modelDescription.xml": b"<x/>"}))
    extracted = Path(extracted_fmus.extracted(tmp_path / "EvVehicle.fmu")).parent
    assert not on_demand.folder().is_relative_to(extracted)


def test_inside_a_checkout_the_fmus_are_its_folders():
    assert on_demand.fmus() == build.fmu_paths()
    assert on_demand.fmus() == {model: build.REPOSITORY / folder / f"{model}.fmu"
                                for model, (folder, _) in build.MODELS.items()}


def test_two_processes_building_at_once_both_end_with_the_same_whole_build(tmp_path):
    cache = cache_with_the_compiled_physics(tmp_path)
    go = tmp_path / "go"
    # Both wait for the same moment, then ask for the on-demand FMUs of an empty cache.
    script = textwrap.dedent(f"""
        import os, sys, time
        from evesc.fmi import on_demand
        while not os.path.exists({str(go)!r}):
            time.sleep(0.01)
        paths = on_demand.ensure()
        print(*(f"{{m}}={{p}}" for m, p in sorted(paths.items())))
    """)
    env = {**os.environ, native.CACHE_VARIABLE: str(cache)}
    procs = [subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    go.touch()
    results = [proc.communicate(timeout=600) for proc in procs]
    for proc, (out, err) in zip(procs, results):
        assert proc.returncode == 0, err
    assert results[0][0] == results[1][0]   # the same paths
    announced = [line for _, err in results for line in err.splitlines() if "building the FMUs into" in line]
    assert len(announced) == 1, announced   # one built (and said so in one line), the other waited for it
    folder = on_demand_folder(cache)
    assert sorted(p.name for p in folder.parent.iterdir() if not p.name.endswith(".lock")) == [folder.name]
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{m}.fmu" for m in MODELS)
    for model in MODELS:
        path = folder / f"{model}.fmu"
        assert f"{model}={path}" in results[0][0]
        with zipfile.ZipFile(path) as archive:
            assert archive.testzip() is None
        assert provenance.check_fmu_hash(path) == provenance.physics_hash()


def test_a_build_is_reused_and_a_broken_one_is_built_anew(tmp_path, monkeypatch, capsys):
    cache = cache_with_the_compiled_physics(tmp_path)
    monkeypatch.setenv(native.CACHE_VARIABLE, str(cache))
    first = on_demand.ensure()
    assert "building the FMUs into" in capsys.readouterr().err
    digests = {m: hashlib.sha256(p.read_bytes()).hexdigest() for m, p in first.items()}
    assert on_demand.ensure() == first
    assert capsys.readouterr().err == ""   # reused, nothing said
    assert {m: hashlib.sha256(p.read_bytes()).hexdigest() for m, p in first.items()} == digests
    first["Driver"].write_bytes(first["Driver"].read_bytes()[:1000])   # cut short, as a full disk leaves it
    again = on_demand.ensure()
    assert "building the FMUs into" in capsys.readouterr().err
    assert on_demand.complete(again)


def zip_of(members: dict[str, bytes]) -> bytes:
    import io
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def on_demand_folder(cache: Path) -> Path:
    env = {**os.environ, native.CACHE_VARIABLE: str(cache)}
    out = subprocess.run([sys.executable, "-c", "from evesc.fmi import on_demand; print(on_demand.folder())"],
                         env=env, capture_output=True, text=True, check=True).stdout
    return Path(out.strip())


def test_a_killed_builds_temporary_folder_goes_with_the_next_build(tmp_path, monkeypatch):
    cache = cache_with_the_compiled_physics(tmp_path)
    monkeypatch.setenv(native.CACHE_VARIABLE, str(cache))
    target = on_demand.folder()
    left = target.parent / f".{target.name}-killed"   # as a build killed by SIGKILL leaves it
    (left / "fmus").mkdir(parents=True)
    (left / "fmus" / "EvVehicle.fmu").write_bytes(b"cut short")
    on_demand.ensure()
    assert sorted(p.name for p in target.parent.iterdir()) == sorted([target.name, f"{target.name}.lock"])


def test_building_after_hosting_an_fmu_in_the_process_builds_whole_fmus(built_fmus, tmp_path):
    """An FMU hosted in-process brings its own pythonfmu, without the wrapper binaries; building with it made
    FMUs without binaries, which the loader's install then failed on. The build goes to a fresh process."""
    import subprocess
    import sys
    import zipfile
    script = ("import sys\n"
              "from evesc.cosim import master\n"
              "from evesc.cosim.scenario import Scenario\n"
              "from evesc.fmi.build import _pythonfmu_cannot_build, build_fmus\n"
              "master.simulate(Scenario(name='sine_with_dwell').with_overrides({'duration': 0.01}), "
              "fmu_dir=sys.argv[1])\n"
              "assert _pythonfmu_cannot_build()\n"
              "print(sorted(build_fmus(sys.argv[2], native=False)))\n")
    done = subprocess.run([sys.executable, "-c", script, str(built_fmus), str(tmp_path)], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "['Driver', 'EscController', 'EvVehicle']"
    for model in ("EvVehicle", "EscController", "Driver"):
        names = zipfile.ZipFile(tmp_path / f"{model}.fmu").namelist()
        assert f"binaries/linux64/{model}.so" in names, names
