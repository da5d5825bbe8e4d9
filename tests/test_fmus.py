"""The three co-simulation FMUs, built once into a temporary folder and run under fmpy."""

from __future__ import annotations

import math
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest
from fmpy import calloc, extract, free, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.validation import validate_fmu

from evesc import native
from evesc.control import driver, esc
from evesc.fmi.build import MODELS, build_fmus
from evesc.fmi.provenance import StaleFmuError, check_fmu_hash, physics_hash
from evesc.fmi.signals import SIGNALS
from evesc.physics import vehicle
from evesc.physics.parameters import DriverParams, EscParams

pytestmark = pytest.mark.pure_python

STEP = 0.001   # s


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def unzipped(fmus, tmp_path_factory):
    root = tmp_path_factory.mktemp("unzipped")
    return {name: extract(str(path), unzipdir=str(root / name)) for name, path in fmus.items()}


class Instance:
    """One FMU instance under fmpy with its log captured and variables by name."""

    def __init__(self, fmus, unzipped, model: str, name: str = "instance"):
        self.md = read_model_description(str(fmus[model]))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log: list[tuple[int, str]] = []
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipped[model], modelIdentifier=model,
                               instanceName=name)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(self.callbacks))
        except Exception:  # pragma: no cover - fmpy without its logging helper
            pass
        self.slave.instantiate(callbacks=self.callbacks, loggingOn=True)

    def _log(self, env, instance, status, category, message):
        self.log.append((status, message.decode("utf-8", "replace")))

    def log_text(self) -> str:
        return "\n".join(message for _, message in self.log)

    def initialize(self, real=None, boolean=None, string=None, inputs=None):
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        for values, setter in ((real, self.slave.setReal), (boolean, self.slave.setBoolean),
                               (string, self.slave.setString), (inputs, self.slave.setReal)):
            if values:
                setter([self.vr[n] for n in values], list(values.values()))
        self.slave.exitInitializationMode()

    def set(self, **values):
        self.slave.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, names):
        return self.slave.getReal([self.vr[n] for n in names])

    def run(self, steps: int, t: float, names):
        for k in range(steps):
            self.slave.doStep(t + k * STEP, STEP)
        return self.get(names)

    def free(self):
        self.slave.terminate()
        self.slave.freeInstance()


def test_fmus_pass_fmpy_validation(fmus):
    assert set(fmus) == set(MODELS)
    for path in fmus.values():
        assert validate_fmu(str(path)) == []


def test_model_descriptions_carry_units_descriptions_and_documentation(fmus):
    for model, path in fmus.items():
        md = read_model_description(str(path))
        units = {u.name for u in md.unitDefinitions}
        assert float(md.defaultExperiment.stepSize) == STEP
        for v in md.modelVariables:
            assert v.description, f"{model}.{v.name} has no description"
            if v.name in SIGNALS and SIGNALS[v.name][0]:
                assert v.unit == SIGNALS[v.name][0], f"{model}.{v.name}"
            if v.unit:
                assert v.unit in units
        with zipfile.ZipFile(path) as archive:
            page = archive.read("documentation/index.html").decode()
            assert "resources/evesc/physics/vehicle.py" in archive.namelist()
            xml = archive.read("modelDescription.xml").decode()
        # No direct feedthrough: every output declares that it depends on no input.
        assert xml.count('dependencies=""') == len(md.outputs) > 0
        assert all(f"<code>{v.name}</code>" in page for v in md.modelVariables)
    md = read_model_description(str(fmus["EvVehicle"]))
    assert {v.name: v.unit for v in md.modelVariables}["mass"] == "kg"
    # Units written down here, not read from evesc.fmi.signals (the table the slaves declare from).
    expected = {
        "EvVehicle": {"yaw_rate": "rad/s", "vx": "m/s", "ay": "m/s2", "fz_fl": "N", "delta": "rad",
                      "motor_torque_cmd_fl": "N.m", "brake_torque_cmd_rr": "N.m", "omega_fl": "rad/s",
                      "psi": "rad", "motor_power": "W"},
        "EscController": {"yaw_rate": "rad/s", "motor_torque_cmd_fl": "N.m", "yaw_moment_cmd": "N.m",
                          "delta": "rad"},
        "Driver": {"delta": "rad", "steering_wheel_angle": "rad", "vx": "m/s", "drive_torque_demand": "N.m"},
    }
    for model, units in expected.items():
        declared = {v.name: v.unit for v in read_model_description(str(fmus[model])).modelVariables}
        assert {name: declared.get(name) for name in units} == units, model


def test_vehicle_alone_yaws_left_for_left_steer(fmus):
    steer = np.array([(0.0, 0.02), (1.0, 0.02)], dtype=[("time", float), ("delta", float)])
    result = simulate_fmu(str(fmus["EvVehicle"]), input=steer, output=["yaw_rate", "vx", "ay"],
                          stop_time=1.0, step_size=STEP, output_interval=STEP)
    assert result["yaw_rate"][0] == 0.0   # outputs at t = 0 come from the initial state
    assert result["yaw_rate"][-1] > 0.1 and result["ay"][-1] > 2.0
    assert 21.0 < result["vx"][-1] < 22.22   # coasting: drag and tyre forces slow the car


def test_driver_alone_steers_the_fmvss126_sine_with_dwell(fmus):
    p = DriverParams()
    h = 0.01
    result = simulate_fmu(str(fmus["Driver"]), output=["steering_wheel_angle", "delta"],
                          stop_time=4.0, step_size=h, output_interval=h)
    t = result["time"]
    # The sample taken at each communication point t_k is held over the step and read at t_k+1.
    sampled_at = np.concatenate(([t[0]], t[:-1]))
    expected = [p.direction * driver.sine_with_dwell(s - p.start_time, p.amplitude, p.frequency, p.dwell)
                for s in sampled_at]
    np.testing.assert_allclose(result["steering_wheel_angle"], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result["delta"], np.asarray(expected) / p.steering_ratio, rtol=0, atol=1e-12)
    assert result["steering_wheel_angle"].min() == -p.amplitude   # the dwell


def test_controller_alone_passes_the_demand_through_when_disabled(fmus):
    wheel_speed = 22.22 / 0.28
    names = ("yaw_rate", "drive_torque_demand", "brake_torque_demand", *(f"omega_{w}" for w in vehicle.WHEELS))
    row = (0.3, 400.0, 1000.0, *[wheel_speed] * 4)   # far more yaw than the straight-ahead reference
    signals = np.array([(0.0, *row), (1.0, *row)], dtype=[("time", float)] + [(n, float) for n in names])
    outputs = list(esc.OUTPUT_NAMES)
    off = simulate_fmu(str(fmus["EscController"]), start_values={"enabled": False}, input=signals,
                       output=outputs, stop_time=0.1, step_size=STEP, output_interval=STEP)
    # The drive demand split by the static load share (0.55 front), half to each wheel of an axle.
    for w, torque in zip(vehicle.WHEELS, (110.0, 110.0, 90.0, 90.0)):
        assert np.allclose(off[f"motor_torque_cmd_{w}"], torque, rtol=1e-12)
    # The brake demand shared by the axle loads at the deceleration it asks for, 1000 / (r m) = 2.41 m/s^2 (EBD):
    # the front share (l_r + h a / g) / L = 0.5867. (At the first sample: a yaw rate without lateral
    # acceleration is a car sliding on no grip, and the friction estimate, which caps that deceleration, falls.)
    assert off["brake_torque_cmd_fl"][0] == pytest.approx(293.36, rel=1e-4)
    assert off["brake_torque_cmd_rr"][0] == pytest.approx(206.64, rel=1e-4)
    assert np.allclose(off["brake_torque_cmd_fl"] + off["brake_torque_cmd_rl"], 500.0, rtol=1e-12)
    assert np.all(off["yaw_moment_cmd"] == 0.0) and np.all(off["esc_active"] == 0.0)
    # Braked wheels only bound the speed from below: the estimate is the accelerometer's (zero) integral, with
    # the small Vy r the sideslip estimate makes of a yaw without lateral acceleration.
    assert np.allclose(off["vx_est"], 22.22, rtol=2e-3)
    on = simulate_fmu(str(fmus["EscController"]), input=signals, output=outputs, stop_time=0.1,
                      step_size=STEP, output_interval=STEP)
    assert np.all(on["esc_active"] == 1.0) and np.all(on["yaw_moment_cmd"] < 0.0)   # clockwise


def test_two_vehicle_instances_in_one_process_stay_independent(fmus, unzipped):
    left, right, twin = (Instance(fmus, unzipped, "EvVehicle", name) for name in ("left", "right", "twin"))
    try:
        for instance, delta in ((left, 0.03), (right, -0.03), (twin, 0.03)):
            instance.initialize(inputs={"delta": delta})
        for k in range(50):   # interleaved, as a master steps them
            for instance in (left, right, twin):
                instance.slave.doStep(k * STEP, STEP)
        names = list(vehicle.SIGNAL_NAMES)
        a, b, c = (instance.get(names) for instance in (left, right, twin))
        assert a[names.index("yaw_rate")] > 0.0 > b[names.index("yaw_rate")]
        assert a == c
    finally:
        for instance in (left, right, twin):
            instance.free()


@pytest.mark.parametrize("model, parameters, inputs", [
    ("EvVehicle", {}, {"delta": 0.04, "motor_torque_cmd_fl": 300.0, "brake_torque_cmd_rr": 500.0}),
    ("EscController", {}, {"delta": 0.05, "yaw_rate": 0.4, "ay": 6.0, "omega_fl": 79.0, "omega_fr": 80.0,
                           "omega_rl": 79.5, "omega_rr": 80.5}),
    ("Driver", {"speed_control": "cruise"}, {"vx": 20.0}),
])
def test_fmu_state_round_trips_exactly(fmus, unzipped, model, parameters, inputs):
    instance = Instance(fmus, unzipped, model)
    try:
        instance.initialize(string=parameters, inputs=inputs)
        names = [v.name for v in instance.md.modelVariables if v.causality == "output"]
        at_save = instance.run(7, 0.0, names)
        t = 7 * STEP
        saved = instance.slave.getFMUstate()
        first = instance.run(30, t, names)
        instance.slave.setFMUstate(saved)
        again = instance.run(30, t, names)
        serialized = instance.slave.serializeFMUstate(saved)
        instance.slave.setFMUstate(instance.slave.deSerializeFMUstate(serialized))
        from_bytes = instance.run(30, t, names)
        instance.slave.freeFMUstate(saved)
        assert first == again == from_bytes   # bitwise
        assert first != at_save
    finally:
        instance.free()


def test_a_restored_state_interpolates_inside_the_step_it_saved(fmus, unzipped):
    """With dense output the saved state holds the interpolant of a step that ran past the communication
    point; a shorter step after restoring it (the adaptive master's retry) ends inside that step."""
    instance = Instance(fmus, unzipped, "EvVehicle")
    try:
        instance.initialize(boolean={"dense_output": True}, inputs={"motor_torque_cmd_fl": 20.0})
        names = [v.name for v in instance.md.modelVariables if v.causality == "output"]
        instance.run(7, 0.0, names)
        saved = instance.slave.getFMUstate()
        results = []
        for state in (None, saved, instance.slave.deSerializeFMUstate(instance.slave.serializeFMUstate(saved))):
            if state is not None:
                instance.slave.setFMUstate(state)
            instance.slave.doStep(7 * STEP, STEP / 4)
            results.append(instance.get(names))
        instance.slave.freeFMUstate(saved)
        assert results[0] == results[1] == results[2]   # bitwise
    finally:
        instance.free()


def test_nan_input_is_refused_and_the_host_survives(fmus, unzipped):
    instance = Instance(fmus, unzipped, "EvVehicle")
    instance.initialize()
    before = instance.get(vehicle.SIGNAL_NAMES)
    instance.set(delta=math.nan)
    with pytest.raises(FMICallException):
        instance.slave.doStep(0.0, STEP)
    assert "delta = nan is not finite" in instance.log_text()
    assert instance.get(vehicle.SIGNAL_NAMES) == before   # the failed step changed nothing
    instance.set(delta=0.0)
    instance.slave.doStep(0.0, STEP)   # still usable
    instance.free()
    other = Instance(fmus, unzipped, "EvVehicle", "after")
    other.initialize()
    other.free()


def test_invalid_parameter_fails_at_initialisation_naming_it(fmus, unzipped):
    instance = Instance(fmus, unzipped, "EvVehicle")
    instance.slave.setupExperiment(startTime=0.0)
    instance.slave.enterInitializationMode()
    instance.slave.setReal([instance.vr["mass"]], [-1.0])
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        instance.slave.exitInitializationMode()
    assert "invalid parameter mass" in instance.log_text()
    instance.slave.freeInstance()
    missing = Instance(fmus, unzipped, "Driver")
    with pytest.raises(FMICallException):
        missing.initialize(string={"maneuver": "table", "table_file": "no/such/steering.csv"})
    assert "no/such/steering.csv" in missing.log_text()
    missing.slave.freeInstance()


def test_parameters_are_fixed_after_initialisation(fmus, unzipped):
    instance = Instance(fmus, unzipped, "EvVehicle")
    instance.initialize()
    with pytest.raises(FMICallException):
        instance.slave.setReal([instance.vr["mass"]], [1500.0])
    assert "parameter mass is fixed" in instance.log_text()
    assert "only the tunable calibration parameters can" in instance.log_text()
    instance.slave.freeInstance()


def test_esc_calibration_is_tunable_between_steps(fmus, unzipped):
    """An ESC gain set between two doSteps changes the command at the ECU's next sample, and it travels in the
    FMU state; a fixed parameter of the same FMU is still refused, by name."""
    wheel_speed = 22.22 / 0.28
    sensors = {"yaw_rate": 0.3, **{f"omega_{w}": wheel_speed for w in vehicle.WHEELS}}   # far too much yaw
    instance = Instance(fmus, unzipped, "EscController")
    instance.initialize(inputs=sensors)
    md = instance.md
    variability = {v.name: v.variability for v in md.modelVariables if v.causality == "parameter"}
    assert variability["yaw_moment_gain"] == "tunable" and variability["sample_time"] == "fixed"
    assert variability["mass"] == "fixed"
    # The ECU samples at the start of the doStep that begins each 10 ms period.
    before = instance.run(11, 0.0, ["yaw_moment_cmd"])[0]    # the samples at 0 and 10 ms
    assert before < 0.0
    state = instance.slave.getFMUstate()
    instance.set(yaw_moment_gain=0.5 * EscParams().yaw_moment_gain)
    held = instance.run(9, 11 * STEP, ["yaw_moment_cmd"])[0]  # 11-20 ms: the ECU holds its last command
    assert held == before
    after = instance.run(1, 20 * STEP, ["yaw_moment_cmd"])[0]  # the sample at 20 ms uses the new gain
    assert after == pytest.approx(0.5 * before, rel=1e-9)
    # The FMU state carries the calibration: restoring it brings the old gain back.
    instance.slave.setFMUstate(state)
    assert instance.get(["yaw_moment_gain"])[0] == EscParams().yaw_moment_gain
    assert instance.run(10, 11 * STEP, ["yaw_moment_cmd"])[0] == pytest.approx(before, rel=1e-9)
    instance.slave.freeFMUstate(state)
    instance.free()


def test_a_bad_tunable_value_is_refused_and_nothing_changes(fmus, unzipped):
    instance = Instance(fmus, unzipped, "EscController")
    instance.initialize()
    instance.run(1, 0.0, ["yaw_moment_cmd"])
    with pytest.raises(FMICallException):
        instance.set(dead_band=-1.0)
    assert "invalid parameter dead_band" in instance.log_text()
    instance.slave.freeInstance()


def test_driver_speed_target_is_tunable(fmus, unzipped):
    instance = Instance(fmus, unzipped, "Driver")
    instance.initialize(string={"maneuver": "constant", "speed_control": "cruise"}, inputs={"vx": 20.0})
    demand = instance.run(1, 0.0, ["drive_torque_demand"])[0]
    instance.set(speed=30.0)
    faster = instance.run(1, STEP, ["drive_torque_demand"])[0]   # the next 1 ms sample
    assert faster > demand
    instance.free()


def test_outputs_follow_inputs_in_initialization_mode(fmus, unzipped):
    instance = Instance(fmus, unzipped, "EvVehicle")
    try:
        instance.slave.setupExperiment(startTime=0.0)
        instance.slave.enterInitializationMode()
        straight = instance.get(["fy_fl"])[0]
        instance.set(delta=0.05)
        steered = instance.get(["fy_fl"])[0]
        instance.slave.exitInitializationMode()
        assert straight == 0.0 < steered == instance.get(["fy_fl"])[0]
    finally:
        instance.free()


def test_physics_hash_check_rejects_a_tampered_fmu(fmus, unzipped, tmp_path):
    installed = physics_hash()
    for path in fmus.values():
        assert check_fmu_hash(path) == installed
    instance = Instance(fmus, unzipped, "Driver")
    reported = instance.slave.getString([instance.vr["physics_hash"]])[0]
    assert (reported.decode() if isinstance(reported, bytes) else reported) == installed
    instance.slave.freeInstance()
    tampered = tmp_path / "EvVehicle.fmu"
    with zipfile.ZipFile(fmus["EvVehicle"]) as source, zipfile.ZipFile(tampered, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(installed.encode(), b"0" * 64)
            target.writestr(item, data)
    with pytest.raises(StaleFmuError, match=r"EvVehicle.fmu was built from other physics sources .*evesc build"):
        check_fmu_hash(tampered)


@pytest.fixture()
def vehicle_slave():
    """The EvVehicle slave class instantiated directly in Python, initialised at t = 0."""
    from evesc.fmi.build import _load_slave_class, slave_script
    slave = _load_slave_class(slave_script("EvVehicle"), "EvVehicle")(instance_name="direct", resources=None)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    return slave


def test_solver_failure_names_the_time_and_the_state():
    """Brakes 1e20 times quicker than any step the solver can make: the first brake command underflows the
    step, and the refusal names the time and the state that drove it down."""
    from evesc.fmi.build import _load_slave_class, slave_script
    slave = _load_slave_class(slave_script("EvVehicle"), "EvVehicle")(instance_name="direct", resources=None)
    vr = {var.name: ref for ref, var in slave.vars.items()}
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.set_real([vr["brake_time_constant"]], [1e-20])
    slave.exit_initialization_mode()
    slave.set_real([vr["brake_torque_cmd_fl"]], [500.0])
    assert slave.do_step(0.0, STEP) is False
    message = slave.log_queue[-1].msg
    assert "step size underflow at t = 0 s" in message
    assert "fastest-changing state at t = 0.0 s: brake_torque_fl = 0.0" in message


# The compiled step hook (evesc.fmi.model_steps) calls the compiled integrator directly, past any monkeypatch:
# this one makes the integrator return a state no real step gives, so it runs where the Python modules do
# (CI's second pass).
@pytest.mark.skipif(native.active_build is not None,
                    reason="replaces the integrator, which the compiled step hook calls natively; runs with "
                           "EVESC_NATIVE=0")
def test_non_finite_state_names_the_state(vehicle_slave, monkeypatch):
    from evesc.physics import integrator
    def diverged(f, state, t, t_end, *rest):
        y = [math.inf] + state.y[1:]
        return integrator.Run(integrator.SolverState(y, 0.001, state.y, t_end), y, None, 7)
    monkeypatch.setattr(integrator, "integrate", diverged)
    assert vehicle_slave.do_step(0.0, STEP) is False
    assert "state vx = inf at t = 0.001 s is not finite" in vehicle_slave.log_queue[-1].msg


def _refused(instance, call, *args) -> str:
    before = len(instance.log)
    with pytest.raises(FMICallException):
        call(*args)
    return "\n".join(message for _, message in instance.log[before:])


def test_calls_out_of_the_fmi_state_machine_are_refused(fmus, unzipped):
    """ALLOWED in fmi_slave.py, the Reference FMUs' table: each case below is a call that table forbids. Where the
    refusal is fmi2Fatal (pythonfmu's status for a failed initialisation call) the instance is finished: the
    FMU's loader refuses everything after it, so each such case gets its own instance."""
    def refusal(prepare, call_name, *args):
        instance = Instance(fmus, unzipped, "EvVehicle", call_name)
        prepare(instance)
        message = _refused(instance, getattr(instance.slave, call_name), *args)
        instance.slave.freeInstance()
        return message

    def stepping(instance):
        instance.initialize()
        instance.slave.doStep(0.0, STEP)

    assert "fmi2ExitInitializationMode is not allowed in the instantiated state (only initialization)" in \
        refusal(lambda instance: None, "exitInitializationMode")
    assert "fmi2EnterInitializationMode is not allowed in the stepping state" in \
        refusal(stepping, "enterInitializationMode")
    assert "fmi2SetupExperiment is not allowed in the stepping state" in refusal(stepping, "setupExperiment", None, 0.0)
    def terminated(instance):
        stepping(instance)
        instance.slave.terminate()

    assert "fmi2DoStep is not allowed in the terminated state (only stepping)" in \
        refusal(terminated, "doStep", STEP, STEP)
    delta = next(v.valueReference for v in read_model_description(str(fmus["EvVehicle"])).modelVariables
                 if v.name == "delta")
    assert "fmi2SetReal is not allowed in the terminated state" in refusal(terminated, "setReal", [delta], [0.1])
    assert "fmi2Terminate is not allowed in the terminated state" in refusal(terminated, "terminate")
    instance = Instance(fmus, unzipped, "EvVehicle")
    terminated(instance)
    assert len(instance.get(["vx"])) == 1   # reading stays allowed
    instance.slave.freeInstance()


def _hosted_slave(name: str):
    from evesc.fmi.slave import EvescSlave
    return next(slave for slave in list(EvescSlave._hosted_instances) if slave.instance_name == name)


def test_the_loader_answers_the_stepping_exchange_from_the_slaves_own_buffer(fmus, unzipped):
    """While stepping, the FMU's loader answers fmi2GetReal and fmi2SetReal of the inputs from the slave's
    Real list (fmi/loader/shared_buffers.c: evesc_share_buffers): the values are the slave's, set inputs
    reach it, and whatever the loader does not answer (a parameter, another state) still goes to the slave's
    checks."""
    instance = Instance(fmus, unzipped, "EvVehicle", "shared-exchange")
    slave = _hosted_slave("shared-exchange")
    assert slave._reals_shared, "the loader did not take the slave's Reals"
    instance.initialize()
    assert slave._stepping_flag.value == 1
    outputs = [v.name for v in instance.md.modelVariables if v.causality == "output" and v.type == "Real"]
    instance.run(20, 0.0, ["vx"])
    assert instance.get(outputs) == [slave._real[instance.vr[n]] for n in outputs]
    instance.set(delta=0.05, motor_torque_cmd_fl=12.5)
    assert (slave._real[instance.vr["delta"]], slave._real[instance.vr["motor_torque_cmd_fl"]]) == (0.05, 12.5)
    yaw_before = instance.get(["yaw_rate"])[0]
    assert instance.run(50, 20 * STEP, ["yaw_rate"])[0] > yaw_before   # the plant steps with them
    # A parameter is not an input: the slave refuses it by name, as before.
    assert "parameter mass is fixed" in _refused(instance, instance.slave.setReal, [instance.vr["mass"]], [1.0])
    instance.slave.freeInstance()


def test_the_step_status_is_pythonfmus(fmus, unzipped):
    """fmi2GetRealStatus(fmi2LastSuccessfulTime) and fmi2GetBooleanStatus(fmi2Terminated) as pythonfmu's
    fmi2DoStep records them (the loader makes the steps of a shared instance): NaN before the first step, the
    end of the last good step, and after a refused step its start, with the instance asking to terminate."""
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
    instance = Instance(fmus, unzipped, "EvVehicle", "step-status")
    instance.initialize()
    assert math.isnan(instance.slave.getRealStatus(fmi2LastSuccessfulTime))
    instance.run(3, 0.0, ["vx"])
    assert instance.slave.getRealStatus(fmi2LastSuccessfulTime) == 2 * STEP + STEP
    assert instance.slave.getBooleanStatus(fmi2Terminated) is False
    instance.set(delta=math.nan)
    with pytest.raises(FMICallException):
        instance.slave.doStep(3 * STEP, STEP)
    assert instance.slave.getRealStatus(fmi2LastSuccessfulTime) == 3 * STEP
    assert instance.slave.getBooleanStatus(fmi2Terminated) is True
    instance.slave.freeInstance()


def test_a_reset_instance_steps_as_a_new_one(fmus, unzipped):
    """pythonfmu's fmi2Reset replaces the Python slave by a new one: the loader must then share the new
    slave's Reals, not keep answering from the old one's."""
    def stepped(instance):
        instance.initialize()
        instance.set(delta=0.05)
        return instance.run(100, 0.0, ["yaw_rate", "vy", "x"])

    fresh = Instance(fmus, unzipped, "EvVehicle", "never-reset")
    expected = stepped(fresh)
    fresh.free()
    instance = Instance(fmus, unzipped, "EvVehicle", "reset")
    instance.initialize()
    instance.set(delta=-0.1)
    instance.run(30, 0.0, ["vx"])
    instance.slave.reset()
    assert stepped(instance) == expected
    instance.free()


def test_the_loader_lets_go_of_the_slaves_buffer_when_the_instance_is_freed(fmus, unzipped):
    import gc
    import sys
    instance = Instance(fmus, unzipped, "Driver", "shared-free")
    real = _hosted_slave("shared-free")._real
    instance.initialize()
    instance.run(3, 0.0, ["delta"])
    instance.free()
    gc.collect()
    assert sys.getrefcount(real) == 2, "something still holds the freed slave's Real list"   # `real` and the call
    from evesc.fmi.slave import EvescSlave
    assert all(slave.instance_name != "shared-free" for slave in list(EvescSlave._hosted_instances))


def test_a_step_beyond_the_documented_maximum_is_refused_at_once(fmus, unzipped):
    from evesc.fmi.slave import MAX_STEP_SIZE
    instance = Instance(fmus, unzipped, "EvVehicle")
    instance.initialize()
    refused = _refused(instance, instance.slave.doStep, 0.0, 1e308)
    assert f"1e+308 s is beyond the maximum {MAX_STEP_SIZE:g} s" in refused
    instance.slave.doStep(0.0, STEP)   # still usable
    instance.free()


def test_the_loaders_log_messages_are_formatted_for_any_logger(fmus, unzipped):
    """FMI 2.0's logger takes a printf format and arguments, but a host may print the format alone (fmpy's
    ctypes callbacks cannot take the arguments): every message the loader logs is formatted already, its
    '%' doubled, with no arguments after it."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    log = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, name, status, category, message: log.append((status, message.decode())))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    md = read_model_description(str(fmus["Driver"]))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped["Driver"], modelIdentifier="Driver", instanceName="raw")
    fmu.instantiate(callbacks=callbacks, loggingOn=True)
    import sys
    version = "%d.%d.%d" % sys.version_info[:3]
    assert log[0][1].startswith(f"Python {version} from "), log[0]
    refused = len(log)
    from fmpy.fmi2 import fmi2Real, fmi2ValueReference
    assert fmu.dll.fmi2GetReal(fmu.component, (fmi2ValueReference * 1)(0xFFFFFFFF), 1, (fmi2Real * 1)()) == 3
    messages = [message for _, message in log[refused:]]
    assert any("value reference 4294967295 is not a Real variable" in m for m in messages), messages
    assert all("%s" not in m and "%u" not in m for _, m in log), log
    fmu.freeInstance()


# -- value references that name no variable: fmi2Error, the instance usable (FMI 2.0, 2.1.7)

_TYPE_CTYPES = {"Real": "fmi2Real", "Integer": "fmi2Integer", "Boolean": "fmi2Boolean", "String": "fmi2String"}


def _raw_call(instance, function: str, kind: str, refs, values=None):
    """fmi2Get<kind> or fmi2Set<kind> as a C host calls it: value references of any 32-bit pattern (fmpy's own
    methods take Python ints only), the status returned rather than raised."""
    import fmpy.fmi2 as fmi2
    ctype = getattr(fmi2, _TYPE_CTYPES[kind])
    vr = (fmi2.fmi2ValueReference * len(refs))(*refs)
    if values is None:
        buffer = (ctype * len(refs))()
    elif kind == "String":
        buffer = (ctype * len(refs))(*(v.encode() for v in values))
    else:
        buffer = (ctype * len(refs))(*values)
    status = getattr(instance.slave.dll, f"fmi2{function}{kind}")(instance.slave.component, vr, len(refs), buffer)
    return status, list(buffer)


def _layout(instance) -> dict[str, list[int]]:
    refs: dict[str, list[int]] = {kind: [] for kind in _TYPE_CTYPES}
    for v in instance.md.modelVariables:
        refs[v.type].append(v.valueReference)
    return refs


@pytest.mark.parametrize("state", ["instantiated", "initialization", "stepping"])
def test_a_value_reference_of_no_variable_is_an_error_and_the_instance_stays_usable(fmus, unzipped, state):
    """0xFFFFFFFF (pythonfmu reads it as -1: the last Real), the vrs below it, one past the Reals and any vr
    of another type: each get and set refuses with fmi2Error, names the value reference, sets nothing, and a
    good call after it answers the slave's own values; in every state (the loader answers the stepping
    exchange itself and forwards the rest)."""
    instance = Instance(fmus, unzipped, "EvVehicle", f"bad-vr-{state}")
    slave = _hosted_slave(f"bad-vr-{state}")
    if state != "instantiated":
        instance.slave.setupExperiment(startTime=0.0)
        instance.slave.enterInitializationMode()
    if state == "stepping":
        instance.slave.exitInitializationMode()
        instance.run(3, 0.0, ["vx"])
    refs = _layout(instance)
    n_real, every = len(refs["Real"]), sum(len(r) for r in refs.values())
    assert refs["Real"] == list(range(n_real)) and not refs["Integer"]
    last = 0xFFFFFFFF
    bad = {"Real": [last, last - 1, last - 100, 2 ** 31, n_real, every],
           "Integer": [0, refs["Boolean"][0], last],
           "Boolean": [0, n_real - 1, refs["String"][0], last, last - n_real],
           "String": [0, refs["Boolean"][0], every, last]}
    delta = instance.vr["delta"]
    good = {"Real": ([delta], [0.02]), "Boolean": ([instance.vr["dense_output"]], [1]), "Integer": ([], []),
            "String": ([], [])}
    outputs = [v.valueReference for v in instance.md.modelVariables if v.causality == "output"]
    for kind, vrs in bad.items():
        for vr in vrs:
            for function in ("Get", "Set"):
                before = len(instance.log)
                if function == "Get":
                    status, _ = _raw_call(instance, "Get", kind, [vr])
                else:
                    # a good value reference first: nothing of a refused call is set
                    good_refs, good_values = good[kind] if state != "stepping" or kind == "Real" else ([], [])
                    values = [*good_values, "x" if kind == "String" else 7]
                    before_values = [list(buffer) for buffer in slave._buffers.values()]
                    status, _ = _raw_call(instance, "Set", kind, [*good_refs, vr], values)
                    assert [list(b) for b in slave._buffers.values()] == before_values, \
                        f"fmi2Set{kind} of {vr} set something"
                assert status == 3, f"fmi2{function}{kind} of value reference {vr} in the {state} state: {status}"
                logged = "\n".join(message for _, message in instance.log[before:])
                assert f"value reference {vr} " in logged, logged
                # The instance stays usable: a good get answers the slave's values.
                status, values = _raw_call(instance, "Get", "Real", outputs)
                assert status == 0 and values == [slave._real[r] for r in outputs]
    if state == "stepping":
        instance.set(delta=0.01)
        instance.run(3, 3 * STEP, ["vx"])
        assert slave._real[delta] == 0.01
    instance.slave.freeInstance()


def test_the_step_status_after_a_refused_step_is_pythonfmus(fmus, unzipped):
    """A doStep the slave refuses out of the stepping state (pythonfmu: fmi2Discard, the instance usable) is
    recorded as pythonfmu's fmi2DoStep records any discard: its start is the last successful time and the
    slave asks to terminate (FMI 2.0: fmi2Terminated after fmi2Discard). The loader answers both status
    queries itself and must agree with pythonfmu's own (its wrapper library, asked directly)."""
    import ctypes

    from fmpy.fmi2 import fmi2Boolean, fmi2LastSuccessfulTime, fmi2Real, fmi2Terminated
    wrapper = ctypes.CDLL(str(Path(unzipped["EvVehicle"]) / "binaries" / "linux64" / "EvVehicle_pythonfmu.so"))

    def statuses(instance):
        terminated, last = fmi2Boolean(), fmi2Real()
        c = ctypes.c_void_p(instance.slave.component)
        assert wrapper.fmi2GetBooleanStatus(c, fmi2Terminated, ctypes.byref(terminated)) == 0
        assert wrapper.fmi2GetRealStatus(c, fmi2LastSuccessfulTime, ctypes.byref(last)) == 0
        pythonfmus = (bool(terminated.value), last.value)
        ours = (instance.slave.getBooleanStatus(fmi2Terminated), instance.slave.getRealStatus(fmi2LastSuccessfulTime))
        return ours, pythonfmus

    before = Instance(fmus, unzipped, "EvVehicle", "step-before-initialisation")
    with pytest.raises(FMICallException, match="discard"):
        before.slave.doStep(0.0, STEP)
    ours, pythonfmus = statuses(before)
    assert ours == pythonfmus == (True, 0.0)
    before.slave.freeInstance()

    after = Instance(fmus, unzipped, "EvVehicle", "step-after-terminate")
    after.initialize()
    after.run(2, 0.0, ["vx"])
    after.slave.terminate()
    with pytest.raises(FMICallException, match="discard"):
        after.slave.doStep(2 * STEP, STEP)
    ours, pythonfmus = statuses(after)
    assert ours == pythonfmus == (True, 2 * STEP)
    after.slave.freeInstance()


@pytest.mark.parametrize("arguments, named", [
    ((False, 0.0, math.nan, False, 0.0), "startTime = nan"),
    ((False, 0.0, math.inf, False, 0.0), "startTime = inf"),
    ((False, 0.0, 0.0, True, math.nan), "stopTime = nan"),
    ((False, 0.0, 0.0, True, -math.inf), "stopTime = -inf"),
    ((True, math.nan, 0.0, False, 0.0), "tolerance = nan"),
    ((True, math.inf, 0.0, False, 0.0), "tolerance = inf"),
])
def test_a_non_finite_experiment_is_an_error_and_the_instance_stays_usable(fmus, unzipped, arguments, named):
    instance = Instance(fmus, unzipped, "EvVehicle", "experiment")
    tolerance_defined, tolerance, start, stop_defined, stop = arguments
    status = instance.slave.dll.fmi2SetupExperiment(instance.slave.component, tolerance_defined, tolerance, start,
                                                    stop_defined, stop)
    assert status == 3
    assert f"{named} is not finite" in instance.log_text()
    # A value that is not defined is not looked at; then a good experiment runs.
    assert instance.slave.dll.fmi2SetupExperiment(instance.slave.component, False, math.nan, 0.0, False,
                                                  math.nan) == 0
    instance.slave.enterInitializationMode()
    instance.slave.exitInitializationMode()
    instance.run(2, 0.0, ["vx"])
    instance.free()



def test_a_slave_without_its_loader_refuses_a_non_finite_experiment_and_a_negative_value_reference():
    """Where the binary is pythonfmu's wrapper alone, the slave's own checks are what stands (pythonfmu makes
    them fmi2Fatal): no NaN start time is taken, and -1 (0xFFFFFFFF as pythonfmu passes it) reads no Real."""
    from evesc.fmi.build import _load_slave_class, slave_script
    from evesc.fmi.slave import SlaveError
    slave = _load_slave_class(slave_script("EvVehicle"), "EvVehicle")(instance_name="alone", resources=None)
    with pytest.raises(SlaveError, match="startTime = nan is not finite"):
        slave.setup_experiment(math.nan)
    with pytest.raises(SlaveError, match="stopTime = inf is not finite"):
        slave.setup_experiment(0.0, math.inf)
    with pytest.raises(SlaveError, match="value reference 4294967295 is not a Real variable"):
        slave.get_real([0, -1])
    slave.setup_experiment(0.0, 10.0, 1e-6)
    assert slave.get_real([0]) == [slave._real[0]]


def test_an_fmu_state_with_an_integer_beyond_double_range_is_refused(fmus, unzipped):
    import json

    from evesc.fmi import fmu_state
    kinds = [(float, 2), (bool, 1), (str, 1)]
    good = {"mode": "stepping", "start_time": 0, "time": 0.5, "dirty": False,
            "buffers": [[1, 2.5], [True], ["x"]], "model": None}
    fmu_state.check(good, kinds, "EvVehicle", {"stepping"})   # integers in double range stand for Reals
    for huge in (10 ** 400, -(10 ** 309), 2 ** 1024):
        for damaged in ({**good, "buffers": [[huge, 2.5], [True], ["x"]]}, {**good, "time": huge},
                        {**good, "start_time": huge}):
            with pytest.raises(fmu_state.FmuStateError):
                fmu_state.check(damaged, kinds, "EvVehicle", {"stepping"})
    # Through the FMU: bytes whose Real is such an integer are refused naming why; one a double holds is a Real.
    for value, refused in ((10 ** 400, True), (3, False)):
        instance = Instance(fmus, unzipped, "EvVehicle", f"state-{refused}")
        instance.initialize()
        instance.run(2, 0.0, ["vx"])
        state = json.loads(instance.slave.serializeFMUstate(instance.slave.getFMUstate()))
        state["buffers"][0][instance.vr["vx"]] = value
        restored = instance.slave.deSerializeFMUstate(json.dumps(state).encode())
        if refused:
            assert "a Real beyond the range of a double" in _refused(instance, instance.slave.setFMUstate, restored)
            instance.slave.freeInstance()
        else:
            instance.slave.setFMUstate(restored)
            assert instance.get(["vx"]) == [3.0]
            instance.run(2, 2 * STEP, ["vx"])
            instance.free()
