"""Guard of every refactoring: every scenario's whole time series, bit for bit.

A SHA-256 of each run's column names and float64 data, co-simulation and monolithic, for every TOML scenario
and for the master's other paths on the sine with dwell (Jacobi coupling, extrapolated inputs, the adaptive
step, the plant's dense output). A refactoring must leave every hash as it is. A deliberate change of the
physics or of the numerics changes them: then write the new ones, and say why in the commit,

    .venv/bin/python tests/test_timeseries_hashes.py --write

The hashes are those of the compiled physics and of the Python modules alike (tests/test_native.py holds
the two to the same numbers); a difference between the two builds is itself a failure here.

The monolithic runs are pinned by a fingerprint instead (every column's minimum, maximum, mean and last
value, to 1e-9 of the column's largest magnitude): they go through numpy and scipy (RK45), whose kernels are
chosen by the CPU at import, so their last bits may differ between machines of one kind (with and without
AVX-512, say), where the co-simulation's hashes hold. A perturbation of the step-size control,
rtol x (1 + 1e-9), moves no scenario by more than 3e-13 of a column's scale
(`.venv/bin/python benchmarks/mono_fingerprint_margin.py`); a change of the physics moves it far more
(test_the_mono_fingerprint_sees_a_change_of_the_physics).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from evesc import api

ROOT = Path(__file__).resolve().parent.parent
HASHES = Path(__file__).resolve().parent / "data" / "timeseries_hashes.json"

# The master's paths besides the default one (Gauss-Seidel, extrapolation of the scenario, fixed step).
VARIANTS = {
    "jacobi": ["cosim.coupling=jacobi"],
    "extrapolation_2": ["cosim.extrapolation=2"],
    "adaptive": ["cosim.adaptive=true", "duration=3.0"],
    "dense_output": ["solver.dense_output=true"],
}


def cases() -> list[tuple[str, str, list[str], str]]:
    """(case id, scenario file, overrides, mode)"""
    found = []
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        for mode in api.MODES:
            found.append((f"{path.stem}-{mode}", str(path), [], mode))
    for name, overrides in VARIANTS.items():
        found.append((f"sine_with_dwell-{name}-cosim", str(ROOT / "scenarios" / "sine_with_dwell.toml"),
                      overrides, "cosim"))
    return found


MONO_TOLERANCE = 1e-9   # of a column's largest magnitude


def digest(result) -> str:
    sha = hashlib.sha256("\x1f".join(result.columns).encode())
    sha.update(result.data.astype("<f8", copy=False).tobytes())
    return sha.hexdigest()


def fingerprint(result) -> dict:
    data = result.data.astype("<f8", copy=False)
    return {"columns": list(result.columns), "rows": len(data), "min": data.min(axis=0).tolist(),
            "max": data.max(axis=0).tolist(), "mean": data.mean(axis=0).tolist(), "last": data[-1].tolist()}


def run_digest(path: str, overrides: list[str], mode: str, fmu_dir):
    """The SHA-256 of a co-simulation, the fingerprint of a monolithic run."""
    result = api.run(api.load_scenario(path, overrides), mode=mode, fmu_dir=fmu_dir)
    return fingerprint(result) if mode == "mono" else digest(result)


def differences(now: dict, pinned: dict) -> list[str]:
    """What of a monolithic fingerprint moved beyond MONO_TOLERANCE."""
    if now["columns"] != pinned["columns"] or now["rows"] != pinned["rows"]:
        return [f"columns or rows differ ({now['rows']} rows now, {pinned['rows']} pinned)"]
    found = []
    for j, name in enumerate(pinned["columns"]):
        scale = max(abs(pinned["min"][j]), abs(pinned["max"][j]))
        for stat in ("min", "max", "mean", "last"):
            if abs(now[stat][j] - pinned[stat][j]) > MONO_TOLERANCE * scale:
                found.append(f"{name} {stat}: {now[stat][j]!r} now, {pinned[stat][j]!r} pinned")
    return found


@pytest.fixture(scope="module")
def pinned() -> dict[str, str]:
    return json.loads(HASHES.read_text())


@pytest.mark.parametrize("case, path, overrides, mode", cases(), ids=[c[0] for c in cases()])
def test_time_series_unchanged(case, path, overrides, mode, pinned, built_fmus):
    assert case in pinned, f"no pinned hash for {case}: write them ({__doc__.split('    ')[1].strip()})"
    now = run_digest(path, overrides, mode, built_fmus)
    if mode == "mono":
        moved = differences(now, pinned[case])
        assert not moved, f"{case}: the time series changed; a refactoring must not change it: {moved[:5]}"
    else:
        assert now == pinned[case], f"{case}: the time series changed; a refactoring must not change it"


def test_the_mono_fingerprint_sees_a_change_of_the_physics(pinned):
    """A 0.1 % change of one parameter moves the monolithic fingerprint beyond the tolerance."""
    path = str(ROOT / "scenarios" / "sine_with_dwell.toml")
    scn = api.load_scenario(path)
    now = run_digest(path, [f"vehicle.mass={scn.vehicle.body.mass * 1.001!r}"], "mono", None)
    assert differences(now, pinned["sine_with_dwell-mono"])


def test_every_pinned_case_still_runs(pinned):
    assert sorted(pinned) == sorted(c[0] for c in cases())


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    import tempfile

    from evesc.fmi.build import build_fmus
    with tempfile.TemporaryDirectory() as tmp:
        build_fmus(tmp)
        hashes = {case: run_digest(path, overrides, mode, tmp) for case, path, overrides, mode in cases()}
    HASHES.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(hashes)} hashes to {HASHES}")
