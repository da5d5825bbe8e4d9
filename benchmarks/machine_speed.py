"""How steady this machine is: the benchmark's reference loop (run.py: reference_speed) timed again and again,
alone and as two processes at once (what a second worker gets).

    .venv/bin/python benchmarks/machine_speed.py [--rounds 10]

Printed per round: ns per iteration alone, and the two figures of the pair; then the ranges, and the
pairs' speed-up over one process (2 x alone / the slower of the pair). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
LOOP = f"import sys; sys.path.insert(0, {str(HERE)!r}); from run import reference_speed; print(reference_speed())"


def start():
    return subprocess.Popen([sys.executable, "-c", LOOP], stdout=subprocess.PIPE, text=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args(argv)
    alone, pairs = [], []
    for k in range(args.rounds):
        one = float(start().communicate()[0])
        a, b = start(), start()
        pair = (float(a.communicate()[0]), float(b.communicate()[0]))
        alone.append(one)
        pairs.append(pair)
        print(f"round {k + 1}: alone {one:5.1f} ns, two at once {pair[0]:5.1f} / {pair[1]:5.1f} ns")
    speedups = [2 * one / max(pair) for one, pair in zip(alone, pairs)]
    print(f"alone {min(alone):.1f}-{max(alone):.1f} ns per iteration; two processes at once "
          f"{min(speedups):.2f}-{max(speedups):.2f}x the throughput of one")
    return 0


if __name__ == "__main__":
    sys.exit(main())
