#!/usr/bin/env python3
"""Stress check of the user cache: commands run with one random cache file damaged before each, and none may
end by a signal.

    .venv/bin/python tests/stress_caches.py [--runs 200] [--seed 1]

Works on a copy of the cache in a temporary folder (EVESC_CACHE_DIR), restored before each command, so the
user's own cache is never touched. Each time one file (of a part drawn first, each alike) of the compiled
physics (native/), the extracted FMUs (fmus/) or the master's compiled loop (master/) is cut short, removed,
or replaced by random bytes of the same or another size; then one of `evesc --help`, `evesc native status`, a
co-simulation run or a monolithic run (the sine with dwell, 1 s) runs. Every command must end by exit, not by
a signal; a run must pass as an undamaged one does. Prints one line per outcome kind and exits 1 if any
command ended by a signal or a run did not give the undamaged result. Not part of the suite: about 4 minutes
on two cores.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "sine_with_dwell.toml"
EVESC = [sys.executable, "-m", "evesc.cli"]


def run(command: list[str], cache: Path, out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "EVESC_CACHE_DIR": str(cache)}
    env.pop("EVESC_FMU_CACHE_DIR", None)
    return subprocess.run([*EVESC, *command], env=env, capture_output=True, text=True, cwd=out.parent,
                          timeout=600)


def commands(out: Path) -> dict[str, list[str]]:
    common = [str(SCENARIO), "--no-plots", "--set", "duration=1.0", "--out", str(out)]
    return {"help": ["--help"], "native status": ["native", "status"], "run cosim": ["run", *common],
            "run mono": ["run", *common, "--mode", "mono"]}


def damage(rng: random.Random, path: Path) -> str:
    kind = rng.choice(["cut short", "removed", "same-size garbage", "other-size garbage"])
    size = path.stat().st_size
    if kind == "cut short":
        with open(path, "r+b") as handle:
            handle.truncate(rng.randrange(size) if size else 0)
    elif kind == "removed":
        path.unlink()
    else:
        path.write_bytes(rng.randbytes(size if kind == "same-size garbage" else rng.randrange(1, 2 * size + 2)))
    return kind


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="evesc-stress-") as tmp:
        tmp = Path(tmp)
        pristine, cache, out = tmp / "pristine", tmp / "cache", tmp / "out"
        # The pristine cache: the current native build, and what one co-simulation run extracts and compiles.
        from evesc import native
        key = native.build_key()
        if native.find_build(key):
            shutil.copytree(native.cache_folder(key), pristine / "native" / key)
        first = run(commands(out)["run cosim"], pristine, out)
        if first.returncode != 0:
            print(f"the undamaged run failed: {first.stderr.strip()}")
            return 1
        expected = json.loads((out / "summary.json").read_text())
        files = sorted(p for p in pristine.rglob("*") if p.is_file())
        print(f"{len(files)} cache files in {', '.join(sorted({p.relative_to(pristine).parts[0] for p in files}))}")
        outcomes: collections.Counter = collections.Counter()
        bad = []
        for i in range(args.runs):
            shutil.rmtree(cache, ignore_errors=True)
            shutil.rmtree(out, ignore_errors=True)
            shutil.copytree(pristine, cache, symlinks=True)
            part = rng.choice(sorted({f.relative_to(pristine).parts[0] for f in files}))   # each part alike
            target = rng.choice([f for f in files if f.relative_to(pristine).parts[0] == part])
            kind = damage(rng, cache / target.relative_to(pristine))
            name, command = rng.choice(list(commands(out).items()))
            proc = run(command, cache, out)
            notes = [line for line in proc.stderr.splitlines() if "damaged" in line]
            if proc.returncode < 0:
                outcome = f"SIGNAL {-proc.returncode}"
            elif proc.returncode != 0:
                outcome = f"exit {proc.returncode}"
            else:
                outcome = "exit 0" + (" with a note" if notes else "")
            if name.startswith("run") and proc.returncode == 0:
                summary = json.loads((out / "summary.json").read_text())
                if summary["mode"] == "cosim" and summary["criteria"] != expected["criteria"]:
                    outcome = "WRONG RESULT"
            outcomes[(name, part, outcome)] += 1
            if outcome.startswith(("SIGNAL", "WRONG")) or proc.returncode not in (0,):
                bad.append(f"{i}: {name} with {target.relative_to(pristine)} {kind}: {outcome}: "
                           f"{(proc.stderr.strip().splitlines() or [''])[-1][:200]}")
        for (name, part, outcome), count in sorted(outcomes.items()):
            print(f"{count:4d}  {name:14s} {part + '/':8s} {outcome}")
        for line in bad:
            print("  " + line)
        signals = sum(c for (_, _, o), c in outcomes.items() if o.startswith(("SIGNAL", "WRONG")))
        print(f"{args.runs} commands: {signals} ended by a signal or with a wrong result, "
              f"{len(bad)} did not exit 0")
        return 1 if signals else 0


if __name__ == "__main__":
    sys.exit(main())
