"""The host process survives whatever reaches the FMUs.

pythonfmu 0.7 turns an exception leaving a slave call into fmi2Fatal and, on the way, drops its references to
the instance, its class and its log queue; fmi2FreeInstance drops them again (evesc.fmi.pythonfmu_compat).
Each case runs in a fresh interpreter with PYTHONMALLOC=debug and gc.collect() between calls, so freed
objects are overwritten and reused at once: without pythonfmu_compat's repairs every case here ends by SIGSEGV.
"""

import os
import re
import subprocess
import sys
import textwrap

import pytest

from evesc.fmi.build import build_fmus


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


PRELUDE = """
import gc, math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

FMUS = sys.argv[1]
def load(model):
    path = f"{FMUS}/{model}.fmu"
    return read_model_description(path), extract(path)
vehicle = load("EvVehicle")

def instance(name, fmu=vehicle):
    md, unzipdir = fmu
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    f.instantiate()
    gc.collect()
    return f

def initialised(name, fmu=vehicle):
    f = instance(name, fmu)
    f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
    gc.collect()
    return f

def fails(call, *args):
    try:
        call(*args)
    except FMICallException as exc:
        gc.collect()
        return str(exc)
    raise AssertionError(f"{call.__name__} did not fail")

def cycles(n, steps=10):
    for i in range(n):
        f = initialised(f"cycle{i}")
        for k in range(steps):
            f.doStep(k * 0.001, 0.001)
        f.terminate(); gc.collect(); f.freeInstance(); gc.collect()

def slave_class():
    return sys.modules["evesc_vehicle_slave"].EvVehicle
"""


def run_host(fmu_dir, body: str, with_stderr: bool = False) -> str:
    script = PRELUDE + textwrap.dedent(body) + "\nprint('host survived')\n"
    env = {**os.environ, "PYTHONMALLOC": "debug", "PYTHONFAULTHANDLER": "1"}
    proc = subprocess.run([sys.executable, "-c", script, str(fmu_dir)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, f"host ended with {proc.returncode}:\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert "host survived" in proc.stdout
    return proc.stdout + proc.stderr if with_stderr else proc.stdout


def test_a_keyboard_interrupt_inside_do_step_is_a_discard_and_the_host_survives(fmu_dir):
    out = run_host(fmu_dir, """
        first = initialised("first")   # loads the slave's class
        original, interrupt = slave_class().step, []
        def step(*args):
            if interrupt:
                raise KeyboardInterrupt
            return original(*args)
        slave_class().step = staticmethod(step)   # an instance binds its step hook when it is made
        car = initialised("car")
        car.doStep(0.0, 0.001)
        interrupt.append(True)
        print(fails(car.doStep, 0.001, 0.001))
        interrupt.clear()
        car.doStep(0.001, 0.001)   # the instance is still usable
        slave_class().step = staticmethod(original)
        first.terminate(); gc.collect(); first.freeInstance(); gc.collect()
        car.terminate(); gc.collect(); car.freeInstance(); gc.collect()
        cycles(20)
    """)
    assert "status 2 (discard)" in out


@pytest.mark.parametrize("exception", ["KeyboardInterrupt", "SystemExit(3)", "GeneratorExit"])
def test_any_exception_in_initialisation_is_fatal_and_the_host_survives(fmu_dir, exception):
    out = run_host(fmu_dir, f"""
        car = instance("car")
        original = slave_class().configure
        car.setupExperiment(startTime=0.0); car.enterInitializationMode()
        def broken(*args):
            raise {exception}
        slave_class().configure = broken
        print(fails(car.exitInitializationMode))
        slave_class().configure = original
        car.freeInstance(); gc.collect()
        cycles(20)
    """)
    assert "status 4 (fatal)" in out


def test_bad_state_bytes_are_refused_and_the_host_survives(fmu_dir):
    """Bad state bytes are fmi2Fatal (pythonfmu maps every failure of its deserializer to it). The FMU's loader
    then refuses every further call on that instance and does not forward its free; other instances go on."""
    out = run_host(fmu_dir, """
        other = initialised("other")
        other.doStep(0.0, 0.001)
        for i, junk in enumerate((b"not json at all", b"\\xff\\xfe", b"[1, 2]", b'{"mode": "stepping"}',
                                  b"[" * 100000)):
            car = initialised(f"car{i}")
            car.doStep(0.0, 0.001)
            print(fails(car.deSerializeFMUstate, junk))
            print(fails(car.doStep, 0.001, 0.001))     # refused by the loader, not forwarded
            car.freeInstance(); gc.collect()          # not forwarded either
        # A state of another model is refused when it is applied, naming why.
        driver = load("Driver")
        d = initialised("driver", driver)
        car = initialised("car")
        foreign = car.deSerializeFMUstate(d.serializeFMUstate(d.getFMUstate()))
        print(fails(car.setFMUstate, foreign))
        car.freeInstance(); gc.collect()
        d.terminate(); d.freeInstance(); gc.collect()
        other.doStep(0.001, 0.001); other.terminate(); gc.collect(); other.freeInstance(); gc.collect()
        cycles(20)
    """, with_stderr=True)
    assert out.count("fmi2DeSerializeFMUstate failed with status 4 (fatal)") == 5
    assert "fmi2SetFMUstate failed with status 4 (fatal)" in out
    assert out.count("fmi2DoStep failed with status 4 (fatal)") == 5
    assert out.count("fmi2DoStep refused: this instance returned fmi2Fatal before") == 5
    assert out.count("fmi2FreeInstance not forwarded") == 6


def test_the_nan_input_recipe_then_fifty_cycles(fmu_dir):
    run_host(fmu_dir, """
        car = initialised("car")
        ref = [v.valueReference for v in vehicle[0].modelVariables if v.name == "delta"]
        car.setReal(ref, [math.nan])
        print(fails(car.doStep, 0.0, 0.001))
        car.terminate(); gc.collect(); car.freeInstance(); gc.collect()
        cycles(50)
    """)


@pytest.mark.parametrize("freed", [True, False], ids=["instances-freed", "instances-left-to-exit"])
def test_nothing_touches_freed_memory_when_the_host_exits(fmu_dir, freed):
    """The abort at the end of interrupted runs ("corrupted double-linked list" in a free at exit, under
    OpenBLAS's gotoblas_quit): pythonfmu's wrapper, kept loaded by the FMU loader, frees its PyState block in
    its C++ static destructor (an exit handler) and then, in its library destructor finalizePythonInterpreter,
    decrements a reference count inside the freed block. An abort only when the freed block sits in a malloc
    bin; valgrind sees the access every time. Both a host that frees its instance (fmpy then unloads the
    loader) and one that exits with it alive."""
    import shutil
    valgrind = shutil.which("valgrind")
    if valgrind is None or not sys.platform.startswith("linux"):
        pytest.skip("needs valgrind")
    script = PRELUDE + textwrap.dedent(f"""
        f = initialised("driver", load("Driver"))
        f.doStep(0.0, 0.001)
        if {freed!r}:
            f.terminate(); f.freeInstance()
        print("host done")
    """)
    log = fmu_dir / f"valgrind-{freed}.log"
    env = {**os.environ, "PYTHONMALLOC": "malloc"}
    proc = subprocess.run([valgrind, "--error-exitcode=0", f"--log-file={log}", "--num-callers=30",
                           sys.executable, "-c", script, str(fmu_dir)], capture_output=True, text=True, env=env,
                          timeout=900)
    assert proc.returncode == 0 and "host done" in proc.stdout, proc.stderr[-3000:]
    # valgrind's error blocks: a header line ("Invalid read of size 4"), then the stacks, then a blank "==N== ".
    blocks = re.split(r"\n==\d+== \n", log.read_text())
    ours = [b for b in blocks if re.search(r"== (Invalid (read|write|free)|Mismatched free)", b)
            and ("_pythonfmu.so" in b or "/binaries/linux64/" in b)]
    assert not ours, "\n\n".join(ours)[:4000]


def test_null_arrays_are_errors_and_the_host_survives(fmu_dir):
    """nvr > 0 with vr = NULL or value = NULL (a C host's slip) is fmi2Error for every get and set, in the
    stepping exchange the loader answers and in the calls it forwards; nvr = 0 with NULL stays fmi2OK; the
    instance answers a good call after it."""
    out = run_host(fmu_dir, """
        import ctypes
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference
        statuses = []
        for stepping in (False, True):
            car = instance(f"car{stepping}") if not stepping else initialised("car")
            if stepping:
                car.doStep(0.0, 0.001)
            dll, c = car.dll, car.component
            vr = (fmi2ValueReference * 1)(0)
            for kind in ("Real", "Integer", "Boolean", "String"):
                for function in ("Get", "Set"):
                    call = getattr(dll, f"fmi2{function}{kind}")
                    value = (call.argtypes[3]._type_ * 1)()
                    statuses.append((call(c, None, 1, value), call(c, vr, 1, None), call(c, None, 0, None)))
                    gc.collect()
            good = (fmi2Real * 1)()
            statuses.append((dll.fmi2GetReal(c, vr, 1, good), car.getReal([0]) == [good[0]]))
            # The other pointers the wrapper reads or writes through.
            state = car.getFMUstate()
            others = (dll.fmi2GetRealStatus(c, 2, None), dll.fmi2GetBooleanStatus(c, 4, None),
                      dll.fmi2GetFMUstate(c, None), dll.fmi2SetFMUstate(c, None), dll.fmi2FreeFMUstate(c, None),
                      dll.fmi2SerializedFMUstateSize(c, state, None), dll.fmi2SerializedFMUstateSize(c, None, None),
                      dll.fmi2SerializeFMUstate(c, state, None, 10), dll.fmi2DeSerializeFMUstate(c, None, 10, None),
                      dll.fmi2SetDebugLogging(c, 1, 2, None), dll.fmi2GetReal(None, vr, 1, good),
                      dll.fmi2DoStep(None, 0.0, 0.001, 1))
            gc.collect()
            statuses.append(others)
            car.freeFMUstate(state)
            statuses.append((dll.fmi2GetReal(c, vr, 1, good), car.getReal([0]) == [good[0]]))
            car.freeInstance(); gc.collect()
        print("statuses", statuses)
        cycles(5)
    """)
    statuses = eval(out.split("statuses ", 1)[1].splitlines()[0])
    for first in (0, 11):
        assert all(s == (3, 3, 0) for s in statuses[first:first + 8]), statuses
        assert statuses[first + 8] == statuses[first + 10] == (0, True), statuses
        assert all(s == 3 for s in statuses[first + 9]), statuses
