"""The bench's hard cases on the CAN bus (cosim/can_ecu.py), over python-can's `virtual` bus in one process:
bad frames are counted and logged and change nothing, a sensor gap is bridged by the last valid inputs and a
longer one hands the actuators back to the driver, as the plant does when the ECU's frames stop, and a second
ECU on the bus is refused."""

import can
import numpy as np
import pytest

from evesc import api
from evesc.cosim import can_ecu
from evesc.cosim.can_ecu import INPUT_TIMEOUT_S, CanEcu, RemoteEcuError, SecondEcuError, open_bus
from evesc.cosim.scenario import Scenario

pytestmark = pytest.mark.usefixtures("checkout_fmus")
SCENARIO = Scenario(name="sine_with_dwell").with_overrides({"duration": 3.0})
CYCLE = SCENARIO.esc.sample_time


@pytest.fixture(scope="module")
def clean():
    return api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_clean")


def recorded(monkeypatch):
    """The CanController and CanEcu instances the next run makes."""
    made = {"controllers": [], "ecus": []}
    for cls, key in ((can_ecu.CanController, "controllers"), (can_ecu.CanEcu, "ecus")):
        original = cls.__init__

        def init(self, *args, _original=original, _key=key, **kwargs):
            _original(self, *args, **kwargs)
            made[_key].append(self)
        monkeypatch.setattr(cls, "__init__", init)
    return made


def test_unknown_ids_wrong_lengths_and_out_of_range_values_are_counted_logged_and_never_taken(
        clean, monkeypatch, capfd):
    made = recorded(monkeypatch)
    polled = can_ecu.CanEcu.poll
    junk_bus, junk_cycles = [], set()

    def poll_with_junk(self, timeout=0.0):
        """Before the ECU reads the bus: a frame of every bad kind, the third one of this very session and
        cycle, so that only its out-of-range value tells it from the master's."""
        if not made["controllers"] or made["controllers"][0].counter in junk_cycles:
            return polled(self, timeout)   # the ECU's announce, before the master is there; once a cycle
        junk_cycles.add(made["controllers"][0].counter)
        if not junk_bus:
            junk_bus.append(open_bus("virtual", "faults_junk"))
        controller = made["controllers"][0]
        sync = self.dbc.sync
        good = sync.encode({"Session": controller.session, "Counter": controller.counter, "Command": 0,
                            "StepUs": 10000, "Segments": 0})
        bad_command = bytes([good[0], good[1], (good[2] & 0xF0) | 0x7]) + good[3:]
        for frame in (can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),
                      can.Message(arbitration_id=sync.frame_id, data=good[:3], is_extended_id=False),
                      can.Message(arbitration_id=sync.frame_id, data=bad_command, is_extended_id=False)):
            junk_bus[0].send(frame)
        return polled(self, timeout)
    monkeypatch.setattr(can_ecu.CanEcu, "poll", poll_with_junk)
    try:
        result = api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_junk")
    finally:
        for bus in junk_bus:
            bus.shutdown()
    assert np.array_equal(result.data, clean.data)          # nothing of the junk was taken
    report = result.extra["remote_ecu"]
    for side in (report["bad_frames"], report["ecu_bad_frames"]):
        assert side["unknown_id"] >= 255 and side["wrong_length"] >= 255 and side["out_of_range"] >= 255
    err = capfd.readouterr().err
    for kind in ("unknown_id", "wrong_length", "out_of_range"):
        assert f"bad frame ({kind})" in err
    assert "frame ID 0x7FF is not in the DBC" in err and "EcuSync.Command = 7 outside [0, 2]" in err


def dropping_sensor_frames(monkeypatch, start: float, length: float):
    """The master's sensor frames of the ECU cycles in [start, start + length) never reach the bus."""
    sent = can_ecu.CanController._send

    def send(self, message, values):
        if message in self.dbc.sensor_frames and start - 1e-9 <= self.t < start + length - 1e-9 \
                and self.counter != 0:
            return
        sent(self, message, values)
    monkeypatch.setattr(can_ecu.CanController, "_send", send)


def inputs_seen(monkeypatch) -> list:
    """(cycle, the inputs the ECU stepped with, its fallback) for every cycle of the next run."""
    seen = []
    taken = can_ecu.CanEcu._take

    def take(self, cycle):
        taken(self, cycle)
        if self.component is not None:
            seen.append((self.n, tuple(self._inputs()), self.fallback))
    monkeypatch.setattr(can_ecu.CanEcu, "_take", take)
    return seen


def test_a_50_ms_sensor_gap_is_bridged_by_the_last_valid_inputs(clean, monkeypatch):
    start, gap = 1.5, 0.05
    assert gap < INPUT_TIMEOUT_S
    dropping_sensor_frames(monkeypatch, start, gap)
    seen = inputs_seen(monkeypatch)
    result = api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_gap")
    first = round(start / CYCLE) + 1             # the ECU cycle that steps at t = start (cycle n steps at (n-1) h)
    held = [inputs for n, inputs, _ in seen if first <= n < first + round(gap / CYCLE)]
    before = next(inputs for n, inputs, _ in seen if n == first - 1)
    after = next(inputs for n, inputs, _ in seen if n == first + round(gap / CYCLE))
    assert len(held) == 5 and all(inputs == before for inputs in held)   # held, all five cycles
    assert after != before                                               # and read again after the gap
    assert not any(fallback for _, _, fallback in seen)
    report = result.extra["remote_ecu"]
    assert report["ecu_fallback_at"] is None and report["fallback_at"] is None
    assert np.array_equal(result.data[: round(start / SCENARIO.cosim.step)],
                          clean.data[: round(start / SCENARIO.cosim.step)])


def test_a_longer_sensor_gap_hands_the_actuators_back_to_the_driver_and_says_so(monkeypatch, capfd):
    start = 1.5
    dropping_sensor_frames(monkeypatch, start, 0.5)
    seen = inputs_seen(monkeypatch)
    result = api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_long_gap")
    fell = next(n for n, _, fallback in seen if fallback)
    # held for INPUT_TIMEOUT_S, then the driver's commands
    assert (fell - (round(start / CYCLE) + 1)) * CYCLE == pytest.approx(INPUT_TIMEOUT_S)
    assert all(fallback for n, _, fallback in seen if n >= fell)     # for the rest of the session
    report = result.extra["remote_ecu"]
    assert report["ecu_fallback_at"] is not None and report["fallback_at"] is None
    after = result.time > report["ecu_fallback_at"] + CYCLE
    # the driver coasts: his commands are no torque at all, and the ECU no longer intervenes
    for name in ("motor_torque_cmd_fl", "motor_torque_cmd_rr", "brake_torque_cmd_fr", "yaw_moment_cmd",
                 "esc_active"):
        assert np.all(result[name][after] == 0.0), name
    assert np.any(result["esc_active"][~after] == 1.0)               # it did intervene before
    assert "the actuators go back to the driver's commands" in capfd.readouterr().err


def test_when_the_ecus_frames_stop_the_plant_gets_the_drivers_commands(clean, monkeypatch, capfd):
    made = recorded(monkeypatch)
    stop = 1.6
    original = can_ecu.CanEcu.announce

    def announce(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.drop_commands_after = round(stop / CYCLE) + 1
    monkeypatch.setattr(can_ecu.CanEcu, "announce", announce)
    result = api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_silent")
    report = result.extra["remote_ecu"]
    assert report["fallback_at"] == pytest.approx(stop + INPUT_TIMEOUT_S, abs=1e-9)
    assert report["missed_cycles"] == round(INPUT_TIMEOUT_S / CYCLE) + 1
    k_stop, k_fall = (round(t / SCENARIO.cosim.step) for t in (stop, report["fallback_at"]))
    held = result["motor_torque_cmd_fl"][k_stop:k_fall]
    assert np.all(held == held[0])                                   # the last commands held meanwhile
    after = slice(k_fall + 1, None)
    for name in ("motor_torque_cmd_fl", "brake_torque_cmd_rl", "yaw_moment_cmd", "esc_active"):
        assert np.all(result[name][after] == 0.0), name              # the coasting driver's: none
    assert np.array_equal(result.data[:k_stop], clean.data[:k_stop])
    assert made["controllers"][0].log and "the plant gets the driver's commands" in capfd.readouterr().err


def test_a_second_ecu_on_the_bus_is_refused():
    buses = [open_bus("virtual", "faults_two") for _ in range(2)]
    try:
        first = CanEcu(buses[0], log=lambda text: None)
        first.announce(peers=[])
        second = CanEcu(buses[1], log=lambda text: None)
        with pytest.raises(SecondEcuError, match=f"another ECU \\(id {first.ecu_id}\\) is on this bus"):
            second.announce(peers=[first])
    finally:
        for bus in buses:
            bus.shutdown()


def test_two_ecus_answering_one_master_stop_the_run(monkeypatch):
    """Two ECUs that did not hear each other's announce (say, started at once) both answer: the master sees two
    EcuIds for its session and stops, never mixing their commands."""
    original = can_ecu.CanController.__init__
    seconds = []

    def with_a_second(self, *args, **kwargs):
        original(self, *args, **kwargs)
        seconds.append(CanEcu(open_bus(self.interface, self.channel), dbc=self.dbc, log=lambda text: None,
                              ecu_id=self.own_ecu.ecu_id % 255 + 1))
        self.peers.append(seconds[-1])
    monkeypatch.setattr(can_ecu.CanController, "__init__", with_a_second)
    try:
        with pytest.raises(RemoteEcuError, match="two ECUs answer on can:virtual:faults_race"):
            api.run(SCENARIO, mode="cosim", ecu="can:virtual:faults_race")
    finally:
        for ecu in seconds:
            ecu.close()
            ecu.bus.shutdown()
