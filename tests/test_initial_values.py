"""The model descriptions say what the values are after initialisation (FMI 2.0, initial): every `exact`
variable the host did not set equals its declared start after fmi2ExitInitializationMode, whatever the
parameters; the outputs, which follow the parameters and inputs, are `calculated` InitialUnknowns."""

from __future__ import annotations

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from evesc.fmi.build import build_fmus

# Non-default parameters per FMU; for the car and the driver they move outputs at t = 0 (other wheel loads; a
# held steer), so that an output declared exact would be caught. The controller's outputs at t = 0 follow
# its inputs, not its parameters.
CHANGED = {"EvVehicle": {"mass": 2000.0}, "EscController": {"mass": 2000.0, "yaw_moment_gain": 1000.0},
           "Driver": {"maneuver": "constant", "steer": 0.1}}
MOVED = {"EvVehicle": True, "EscController": False, "Driver": True}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_fmus(tmp_path_factory.mktemp("fmus"))


def initial(v) -> str | None:
    """The variable's `initial`, with FMI 2.0's defaults (parameters and constants: exact)."""
    if v.initial:
        return v.initial
    if v.causality == "parameter" or v.variability == "constant":
        return "exact"
    return None


def read(fmu, v):
    vr = [v.valueReference]
    if v.type == "String":
        return fmu.getString(vr)[0].decode()
    return {"Real": fmu.getReal, "Integer": fmu.getInteger, "Enumeration": fmu.getInteger,
            "Boolean": fmu.getBoolean, "String": fmu.getString}[v.type](vr)[0]


def declared(v):
    if v.type == "Real":
        return float(v.start)
    if v.type in ("Integer", "Enumeration"):
        return int(v.start)
    if v.type == "Boolean":
        return v.start if isinstance(v.start, bool) else str(v.start).lower() == "true"
    return v.start.decode() if isinstance(v.start, bytes) else v.start


@pytest.mark.parametrize("model", ["EvVehicle", "EscController", "Driver"])
def test_exact_variables_equal_their_start_after_initialisation_with_other_parameters(fmus, model):
    path = fmus[model]
    md = read_model_description(str(path))
    variables = {v.name: v for v in md.modelVariables}
    changed = CHANGED[model]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=model, instanceName=model)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in changed.items():
        vr = [variables[name].valueReference]
        fmu.setString(vr, [value]) if isinstance(value, str) else fmu.setReal(vr, [value])
    fmu.exitInitializationMode()
    exact = [v for v in md.modelVariables if initial(v) == "exact" and v.name not in changed]
    assert exact
    wrong = {v.name: (read(fmu, v), declared(v)) for v in exact if read(fmu, v) != declared(v)}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    # The change is visible: some output differs from what the defaults give (so "exact" would be a lie).
    defaults = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=model,
                         instanceName=model + "_defaults")
    defaults.instantiate()
    defaults.setupExperiment(startTime=0.0)
    defaults.enterInitializationMode()
    defaults.exitInitializationMode()
    moved = [v.name for v in outputs if read(fmu, v) != read(defaults, v)]
    for f in (fmu, defaults):
        f.terminate()
        f.freeInstance()
    assert wrong == {}
    assert bool(moved) == MOVED[model], f"{changed} changed {moved} of {model} at t = 0"


@pytest.mark.parametrize("model", ["EvVehicle", "EscController", "Driver"])
def test_outputs_are_calculated_initial_unknowns(fmus, model):
    md = read_model_description(str(fmus[model]))
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert outputs and all(v.initial == "calculated" and v.start is None for v in outputs)
    assert [u.variable.name for u in md.initialUnknowns] == [v.name for v in outputs]
