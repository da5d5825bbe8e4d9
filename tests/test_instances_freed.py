"""An FMU instance, once freed, leaves nothing behind in the host: not a sys.path entry, not its ports, not
its slave object or class; nor does an INIT of the bench ECU that fails. Counts of objects, no timings."""

import gc
import json
import sys

import pytest

from evesc.cosim.can_ecu import PAYLOAD_BYTES, STATE_REFUSED, CanEcu
from evesc.cosim.component import Component
from evesc.cosim.scenario import Scenario
from evesc.cosim.system import BY_NAME, parameter_values
from evesc.fmi import pythonfmu_compat
from evesc.fmi.build import build_fmus
from evesc.fmi.model_description import Port
from evesc.fmi.slave import EvescSlave

MODELS = ("EvVehicle", "EscController", "Driver")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_fmus(tmp_path_factory.mktemp("fmus"))


def counts():
    """What a freed instance must not leave: sys.path entries, ports, slave instances and slave classes."""
    gc.collect()
    objects = gc.get_objects()
    return {"sys.path": len(sys.path),
            "ports": sum(isinstance(o, Port) for o in objects),
            "slave instances": sum(isinstance(o, EvescSlave) for o in objects),
            "slave classes": sum(_is_slave_class(o) for o in objects)}


def _is_slave_class(o) -> bool:
    try:
        return isinstance(o, type) and issubclass(o, EvescSlave)
    except TypeError:   # a generic alias such as list[int] passes isinstance(o, type) but is no class
        return False


def one_instance(fmus, model):
    fmu = BY_NAME[model]
    comp = Component(model, fmus[model], fmu.inputs, fmu.outputs)
    comp.call("fmi2Instantiate", comp.instantiate)
    comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
    comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)
    comp.call("fmi2ExitInitializationMode", comp.slave.exitInitializationMode)
    comp.step(0.0, 0.001)
    comp.get_outputs()
    comp.free()


def module_dict_references():
    """References to each slave module's namespace: pythonfmu's wrapper drops one it does not own at every
    instantiation, which the slave gives back; a drift either way would end in a leak or a crash."""
    return {name: sys.getrefcount(vars(module)) for name, module in sys.modules.items()
            if name.startswith("evesc_") and name.endswith("_slave")}


@pytest.mark.parametrize("model", MODELS)
def test_instances_freed_leave_nothing(fmus, model):
    for _ in range(2):   # the first instance imports the slave's modules
        one_instance(fmus, model)
    before, refs = counts(), module_dict_references()
    objects = len(gc.get_objects())
    for _ in range(30):
        one_instance(fmus, model)
    after = counts()
    assert after == before
    assert module_dict_references() == refs
    # What pythonfmu's wrapper itself keeps of each instance: one list (the slave class's MRO, never released).
    assert len(gc.get_objects()) - objects <= 30 + 5


def test_an_instance_freed_before_its_initialisation_is_freed(fmus):
    """fmi2Terminate is not allowed before initialisation, and pythonfmu makes its refusal fmi2Fatal, after
    which the instance cannot be freed: a component freed early (another FMU failed) only frees it."""
    fmu = BY_NAME["Driver"]

    def early():
        comp = Component("Driver", fmus["Driver"], fmu.inputs, fmu.outputs)
        comp.call("fmi2Instantiate", comp.instantiate)
        comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
        comp.free()
    early()
    before = counts()
    for _ in range(20):
        early()
    assert counts() == before


def test_an_instance_whose_initialisation_failed_keeps_only_a_shell(fmus):
    """pythonfmu answers a failed call with fmi2Fatal, and such an instance's free is not forwarded (the
    loader), so it stays for the process's life: it keeps no buffers, variables or stepping state."""
    fmu = BY_NAME["EscController"]

    def failing():
        comp = Component("EscController", fmus["EscController"], fmu.inputs, fmu.outputs)
        comp.call("fmi2Instantiate", comp.instantiate)
        comp.call("fmi2SetupExperiment", comp.slave.setupExperiment, None, 0.0, None)
        comp.set_parameters({"mass": -1.0})
        comp.call("fmi2EnterInitializationMode", comp.slave.enterInitializationMode)
        with pytest.raises(Exception, match="mass"):
            comp.call("fmi2ExitInitializationMode", comp.slave.exitInitializationMode)
        comp.free()

    for _ in range(2):
        failing()
    before = counts()
    objects_before = len(gc.get_objects())
    for _ in range(30):
        failing()
    after = counts()
    assert (after["ports"], after["slave classes"], after["sys.path"]) == \
        (before["ports"], before["slave classes"], before["sys.path"])
    assert (len(gc.get_objects()) - objects_before) / 30 < 15    # a shell: a few objects, not hundreds
    shells = [o for o in gc.get_objects() if isinstance(o, EvescSlave) and getattr(o, "_mode", 0) is None]
    assert len(shells) >= 30
    assert all(set(vars(shell)) <= pythonfmu_compat.KEPT_WHEN_FAILED for shell in shells)


class Frames:
    """A bus that keeps what the ECU sends."""

    def __init__(self):
        self.sent = []

    def send(self, frame):
        self.sent.append(frame)

    def recv(self, timeout=0.0):
        return None


def bad_init(ecu, counter, parameters=None, raw=None):
    """The calibration of one INIT, then its EcuSync, straight into the ECU; the ECU's state answer."""
    blob = raw if raw is not None else json.dumps(parameters).encode()
    segments = -(-len(blob) // PAYLOAD_BYTES)
    blob = blob.ljust(segments * PAYLOAD_BYTES, b"\0")
    ecu.segments = {i: int.from_bytes(blob[i * PAYLOAD_BYTES:(i + 1) * PAYLOAD_BYTES], "little")
                    for i in range(segments)}
    ecu.bus.sent.clear()
    ecu._init({"Session": ecu.session, "Counter": counter, "Command": 1, "StepUs": 1, "Segments": segments}, {})
    return ecu.dbc.state.decode(ecu.bus.sent[-1].data)


def test_failing_inits_of_the_bench_ecu_retain_nothing(fmus):
    """Anything on the bus can send an INIT; one that fails (a bad value, an unknown parameter, broken JSON)
    leaves the ECU as it was: no instance, no growth."""
    ecu = CanEcu(Frames(), fmu_dir=fmus["EscController"].parent, log=lambda text: None)
    good = parameter_values(Scenario())["EscController"]
    kinds = [dict(parameters={**good, "mass": -1.0}),             # the FMU would refuse it at initialisation
             dict(parameters={**good, "mass": float("nan")}),
             dict(parameters={**good, "no_such_parameter": 1.0}),
             dict(raw=b"{not json")]

    def send_all(rounds):
        for i in range(rounds):
            for kind in kinds:
                assert bad_init(ecu, i % 256, **kind)["State"] == STATE_REFUSED
    send_all(3)
    before = counts()
    objects_before = len(gc.get_objects())
    send_all(50)   # 200 bad INITs
    assert counts() == before
    assert len(gc.get_objects()) - objects_before < 40   # not one object per failed INIT
    assert ecu.component is None
