"""A stress check of the FMUs' value-reference and pointer checks (fmi/loader/shared_buffers.c, forward.c),
outside the suite.

    .venv/bin/python benchmarks/stress_value_references.py [--calls 120000] [--seeds 4] [--null 0.05]

Each seed runs in a fresh interpreter (PYTHONMALLOC=debug) that makes about `--calls` random fmi2Get* and
fmi2Set* calls of every type on instances of the three FMUs, through ctypes as a C host would, moving each
instance through instantiated, initialization and stepping (with doSteps) as it goes. A call names 0 to 5 value
references drawn from that type's variables, other types' variables, 0xFFFFFFFF and the 200 below it, 2^31
and its neighbours, the ones just past the last variable and any 32-bit pattern; with probability `--null` its
value-reference or value array is NULL. Sets that name only valid value references are made of Real inputs only
(whether a parameter or output may be set is the slave's question, not this one's).

Expected of each call: fmi2Error with nothing set if an array is NULL with nvr > 0 or a value reference is no
variable of the type; else fmi2OK, and a get of Reals answers the slave's own values. After every call a good
fmi2GetReal must answer the slave's values. Printed per seed: the calls, those refused and answered as
expected, the wrong ones (the first few named) and how the interpreter ended; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys


def child(fmu_dir: str, calls: int, seed: int, null_probability: float) -> None:
    import gc

    import fmpy.fmi2 as fmi2
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    ctypes_of = {"Real": fmi2.fmi2Real, "Integer": fmi2.fmi2Integer, "Boolean": fmi2.fmi2Boolean,
                 "String": fmi2.fmi2String}
    rng = random.Random(seed)
    tally = {"calls": 0, "refused as expected": 0, "answered as expected": 0, "wrong": 0, "fatal": 0}
    wrong: list[tuple] = []

    def hosted(name):
        from evesc.fmi.slave import EvescSlave
        return next(s for s in list(EvescSlave._hosted_instances) if s.instance_name == name)

    for model in ("EvVehicle", "Driver", "EscController"):
        path = os.path.join(fmu_dir, f"{model}.fmu")
        md = read_model_description(path)
        unzipdir = extract(path)
        refs = {kind: [] for kind in ctypes_of}
        for v in md.modelVariables:
            refs[v.type].append(v.valueReference)
        inputs = {v.valueReference for v in md.modelVariables if v.causality == "input"}
        total = sum(len(r) for r in refs.values())
        serial = 0

        def fresh():
            nonlocal serial
            serial += 1
            name = f"{model}-{serial}"
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=model, instanceName=name)
            fmu.instantiate()
            return fmu, hosted(name), "instantiated", 0.0

        fmu, slave, state, t = fresh()
        for k in range(calls // 3):
            if k % 500 == 499:   # on through the life cycle
                try:
                    if state == "instantiated":
                        fmu.setupExperiment(startTime=0.0)
                        fmu.enterInitializationMode()
                        state = "initialization"
                    elif state == "initialization":
                        fmu.exitInitializationMode()
                        state = "stepping"
                    else:
                        fmu.doStep(t, 0.001)
                        t += 0.001
                except Exception:
                    fmu.freeInstance()
                    fmu, slave, state, t = fresh()
            kind = rng.choice(list(ctypes_of))
            function = rng.choice(("Get", "Set"))
            n = rng.choice((0, 1, 1, 2, 3, 5))
            others = [x for other, xs in refs.items() if other != kind for x in xs]

            def pick():
                r = rng.random()
                if r < 0.4 and refs[kind]:
                    return rng.choice(refs[kind])
                if r < 0.55:
                    return 0xFFFFFFFF - rng.randrange(200)
                if r < 0.65:
                    return 2 ** 31 + rng.randrange(-3, 3)
                if r < 0.8:
                    return total + rng.randrange(50)
                if r < 0.9 and others:
                    return rng.choice(others)
                return rng.randrange(2 ** 32)
            vrs = [pick() for _ in range(n)]
            valid = all(v in refs[kind] for v in vrs)
            if function == "Set" and valid and not (kind == "Real" and all(v in inputs for v in vrs)):
                continue
            null = n > 0 and rng.random() < null_probability
            vr_array = (fmi2.fmi2ValueReference * max(n, 1))(*vrs)
            values = (ctypes_of[kind] * max(n, 1))(*([b"x"] * max(n, 1) if kind == "String" else []))
            null_vr = null and rng.random() < 0.5
            before = [list(b) for b in slave._buffers.values()]
            status = getattr(fmu.dll, f"fmi2{function}{kind}")(fmu.component, None if null_vr else vr_array, n,
                                                                None if null and not null_vr else values)
            tally["calls"] += 1
            if n > 0 and (null or not valid):
                ok = status == 3 and [list(b) for b in slave._buffers.values()] == before
                tally["refused as expected" if ok else "wrong"] += 1
            else:
                ok = status == 0 and (function == "Set" or kind != "Real"
                                      or list(values)[:n] == [slave._real[v] for v in vrs])
                tally["answered as expected" if ok else "wrong"] += 1
            if not ok and len(wrong) < 5:
                wrong.append((model, state, f"fmi2{function}{kind}", vrs, "NULL" if null else "", status))
            if status == 4:   # fmi2Fatal: the instance is finished
                tally["fatal"] += 1
                fmu.freeInstance()
                fmu, slave, state, t = fresh()
                continue
            good = refs["Real"][:5]
            out = (fmi2.fmi2Real * len(good))()
            if (fmu.dll.fmi2GetReal(fmu.component, (fmi2.fmi2ValueReference * len(good))(*good), len(good), out) != 0
                    or list(out) != [slave._real[v] for v in good]):
                tally["wrong"] += 1
                if len(wrong) < 5:
                    wrong.append((model, state, "a good fmi2GetReal after it", vrs))
        fmu.freeInstance()
        gc.collect()
    print(tally)
    print("first wrong:", wrong)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=120000)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--null", type=float, default=0.05, help="probability of a NULL array")
    parser.add_argument("--fmu-dir", help="the FMUs (default: the repository's, built if stale)")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.fmu_dir, int(args.child[0]), int(args.child[1]), float(args.child[2]))
        return 0
    fmu_dir = args.fmu_dir
    if fmu_dir is None:
        from evesc.fmi.build import ensure_fmus
        fmus = ensure_fmus()
        import shutil
        import tempfile
        fmu_dir = tempfile.mkdtemp(prefix="evesc-stress-vr-")
        for path in fmus.values():
            shutil.copy(path, fmu_dir)
    env = {**os.environ, "PYTHONMALLOC": "debug", "PYTHONFAULTHANDLER": "1"}
    for seed in range(1, args.seeds + 1):
        proc = subprocess.run([sys.executable, __file__, "--fmu-dir", fmu_dir, "--child", str(args.calls),
                               str(seed), str(args.null)], capture_output=True, text=True, env=env)
        ended = f"exit {proc.returncode}" if proc.returncode >= 0 else f"signal {-proc.returncode}"
        report = [line for line in proc.stdout.splitlines() if line.startswith(("{", "first wrong"))]
        print(f"seed {seed}: {ended}; " + ("; ".join(report) if report else "(no tally: it ended early)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
