"""The FMUs inside a host: calls out of order, bad steps, many instances; the host never crashes."""

import resource

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from evesc.fmi.build import build_fmus


@pytest.fixture(scope="module")
def vehicle_fmu(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    path = build_fmus(dest)["EvVehicle"]
    return path, extract(str(path)), read_model_description(str(path))


def instance(vehicle_fmu, name="car"):
    _, unzipdir, md = vehicle_fmu
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    return fmu


def initialised(vehicle_fmu, name="car"):
    fmu = instance(vehicle_fmu, name)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def test_a_step_before_initialisation_is_an_error(vehicle_fmu):
    fmu = instance(vehicle_fmu)
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.001)
    fmu.freeInstance()


@pytest.mark.parametrize("step", [0.0, -0.001])
def test_zero_or_negative_steps_are_errors(vehicle_fmu, step):
    fmu = initialised(vehicle_fmu)
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, step)
    fmu.doStep(0.0, 0.001)   # and the instance is still usable
    fmu.terminate()
    fmu.freeInstance()


def test_a_step_out_of_time_order_is_an_error(vehicle_fmu):
    fmu = initialised(vehicle_fmu)
    fmu.doStep(0.0, 0.001)
    with pytest.raises(FMICallException):
        fmu.doStep(0.5, 0.001)          # skips ahead
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.001)          # goes back without restoring a state
    fmu.doStep(0.001, 0.001)
    fmu.terminate()
    fmu.freeInstance()


def test_a_hundred_instantiate_step_free_cycles(vehicle_fmu):
    def rss_mb():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    for _ in range(5):   # warm up: imports, first allocations
        fmu = initialised(vehicle_fmu)
        fmu.doStep(0.0, 0.01)
        fmu.terminate()
        fmu.freeInstance()
    before = rss_mb()
    for i in range(100):
        fmu = initialised(vehicle_fmu, f"car{i}")
        for k in range(10):
            fmu.doStep(k * 0.001, 0.001)
        fmu.terminate()
        fmu.freeInstance()
    assert rss_mb() - before < 50.0
