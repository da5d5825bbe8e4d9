"""Shares of a co-simulation step by part, from a py-spy raw profile of profile_step.py (the tables in NOTES.md).

    py-spy record -r 3000 -f raw -o profile.txt -- \
        .venv/bin/python benchmarks/profile_step.py --no-cprofile --duration 30
    python benchmarks/profile_shares.py profile.txt [--step-us 23.6]

Only the samples inside the master's Gauss-Seidel loop count. Compiled physics (evesc.native) has no Python
frames of its own, so its time shows in the Python frame that called it (EvVehicle.step).
"""

from __future__ import annotations

import argparse
from collections import Counter

LOOP = "run_fixed"   # the fixed-step loop of evesc.cosim.master, whose frames hold the coupling's calls


def part(frames: list[str]) -> str:
    """The part of a step a stack (outermost first, from the loop on) belongs to."""
    stack, last = ";".join(frames), frames[-1]
    if "EvVehicle.step" in stack:
        # The compiled integrator and right-hand side have no Python frames: their time shows in the slave's.
        return "vehicle doStep: compiled solver and right-hand side, and the slave's Python"
    if "Driver.step" in stack or "EscController.step" in stack:
        return "driver and ECU slaves"
    if "fmi/slave.py" in last or "fmi/fmu_state.py" in last:
        return "slave base bookkeeping (doStep checks, get/set, outputs)"
    if any(f"Component.{call}" in last for call in ("pull", "step", "push")):
        return "FMI calls (ctypes and pythonfmu's C++ wrapper)"
    if any(name in last for name in ("master.py", "coupling.py", "observers.py", "extrapolation.py")):
        return "master loop (routing, recorder, checks)"
    return "other: " + last


def shares(lines) -> Counter:
    counts: Counter = Counter()
    for line in lines:
        stack, _, n = line.rstrip("\n").rpartition(" ")
        if LOOP not in stack:
            continue
        frames = stack.split(";")
        start = next(i for i, f in enumerate(frames) if LOOP in f)
        counts[part(frames[start:])] += int(n)
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("profile", help="py-spy record -f raw output")
    ap.add_argument("--step-us", type=float, help="the measured time per step, to print each share in us")
    args = ap.parse_args(argv)
    with open(args.profile, encoding="utf-8") as handle:
        counts = shares(handle)
    total = sum(counts.values()) or 1
    for name, n in counts.most_common():
        us = f"  {n / total * args.step_us:5.1f} us" if args.step_us else ""
        print(f"{100 * n / total:5.1f} %{us}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
