"""How far below its tolerance a last-bit disturbance leaves the monolithic fingerprint
(tests/test_timeseries_hashes.py: MONO_TOLERANCE, 1e-9 of a column's largest magnitude).

    .venv/bin/python benchmarks/mono_fingerprint_margin.py [--relative 1e-9]

Every TOML scenario runs monolithically twice, the second time with solver.rtol x (1 + relative): a
disturbance of the step-size control of the kind another CPU's numpy and scipy kernels make. Printed per
scenario: the largest difference of any value, over that column's largest magnitude. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from evesc import api

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--relative", type=float, default=1e-9, help="relative change of solver.rtol")
    args = ap.parse_args(argv)
    worst = 0.0
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        base = api.load_scenario(path)
        a = api.run(base, mode="mono")
        b = api.run(api.load_scenario(path, [f"solver.rtol={base.solver.rtol * (1 + args.relative)!r}"]),
                    mode="mono")
        scale = np.maximum(np.abs(a.data).max(axis=0), np.finfo(float).tiny)
        moved = (np.abs(a.data - b.data) / scale).max(axis=0)
        j = int(moved.argmax())
        worst = max(worst, float(moved[j]))
        print(f"{path.stem:28s} {moved[j]:9.2e} of the scale of {a.columns[j]}")
    print(f"largest: {worst:.2e} (the tolerance is 1e-9)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
