"""Guard of the redesign (issue 14): every scenario's whole time series, bit for bit.

A SHA-256 of each run's column names and float64 data, co-simulation and monolithic, for every TOML scenario
and for the master's other paths on the sine with dwell (Jacobi coupling, extrapolated inputs, the adaptive
step). A refactoring must leave every hash as it is. A deliberate change of the physics or of the numerics
changes them: then write the new ones, and say why in the commit,

    .venv/bin/python tests/test_timeseries_hashes.py --write

The hashes are those of the compiled physics and of the Python modules alike (tests/test_native.py holds
the two to the same numbers); a difference between the two builds is itself a failure here.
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


def digest(result) -> str:
    sha = hashlib.sha256("\x1f".join(result.columns).encode())
    sha.update(result.data.astype("<f8", copy=False).tobytes())
    return sha.hexdigest()


def run_digest(path: str, overrides: list[str], mode: str, fmu_dir) -> str:
    return digest(api.run(api.load_scenario(path, overrides), mode=mode, fmu_dir=fmu_dir))


@pytest.fixture(scope="module")
def pinned() -> dict[str, str]:
    return json.loads(HASHES.read_text())


@pytest.mark.parametrize("case, path, overrides, mode", cases(), ids=[c[0] for c in cases()])
def test_time_series_unchanged(case, path, overrides, mode, pinned, built_fmus):
    assert case in pinned, f"no pinned hash for {case}: write them ({__doc__.split('    ')[1].strip()})"
    assert run_digest(path, overrides, mode, built_fmus) == pinned[case], (
        f"{case}: the time series changed; a refactoring must not change it")


def test_every_pinned_case_still_runs(pinned):
    assert sorted(pinned) == sorted(c[0] for c in cases())


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    from evesc.fmi.build import build_fmus
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        build_fmus(tmp)
        hashes = {case: run_digest(path, overrides, mode, tmp) for case, path, overrides, mode in cases()}
    HASHES.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(hashes)} hashes to {HASHES}")
