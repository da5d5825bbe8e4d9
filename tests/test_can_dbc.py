"""The bench ECU's DBC file: every signal the controller takes and gives is in a frame cantools encodes and
decodes, at the DBC's scaling; a DBC that lacks a signal or cannot hold its values is refused at load."""

import re

import pytest

from evesc.cosim.can_ecu import BUS_INPUTS, DBC_PATH, NEEDED_RANGES, Dbc, DbcError
from evesc.cosim.system import BY_NAME

SHIPPED = DBC_PATH.read_text()


def test_every_input_and_output_of_the_controller_is_in_a_frame_with_a_period_and_its_source():
    dbc = Dbc()
    carried = {s.name for m in dbc.db.messages for s in m.signals}
    controller = BY_NAME["EscController"]
    assert set(BUS_INPUTS) <= carried and set(controller.outputs) <= carried
    assert "steering_wheel_angle" in BUS_INPUTS   # the sensor reads the steering wheel, as a car's does
    for message in (*dbc.sensor_frames, *dbc.command_frames, dbc.sync, dbc.state):
        assert message.cycle_time and message.cycle_time > 0, message.name
        assert message.comment and ("gap" in message.comment or "source" in message.comment), message.name


def test_cantools_encodes_and_decodes_every_frame_to_the_dbcs_quantisation():
    dbc = Dbc()
    for message in dbc.db.messages:
        values = {}
        for i, signal in enumerate(message.signals):
            needed_low, needed_high = NEEDED_RANGES.get(signal.name, (signal.minimum, signal.maximum))
            values[signal.name] = needed_low + (needed_high - needed_low) * (0.37 + 0.05 * i)   # inside
            if signal.length <= 8 or signal.name in ("Session", "Counter", "EcuId", "Segment", "Segments",
                                                      "StepUs", "Payload", "Faults"):
                values[signal.name] = round(values[signal.name])
        frame = dbc.encode(message, values, saturated := [0])
        assert saturated == [0] and len(frame.data) == message.length
        decoded = dbc.decode(frame, faults := {}, print)
        assert faults == {} and decoded[0] is message
        for signal in message.signals:
            assert abs(decoded[1][signal.name] - values[signal.name]) <= signal.scale / 2 + 1e-9, signal.name


def edited(tmp_path, old, new):
    assert old in SHIPPED
    path = tmp_path / "edited.dbc"
    path.write_text(SHIPPED.replace(old, new))
    return path


def refusal(path) -> str:
    with pytest.raises(DbcError) as caught:
        Dbc(path)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_a_dbc_without_a_signal_the_ecu_needs_is_refused_naming_it(tmp_path):
    message = refusal(edited(tmp_path, " SG_ yaw_rate :", " SG_ yaw_rate_sensor :"))
    assert re.search(r"no signal 'yaw_rate'", message), message
    message = refusal(edited(tmp_path, " SG_ brake_torque_cmd_rr :", " SG_ brake_rr :"))
    assert "'brake_torque_cmd_rr'" in message, message


def test_a_range_that_cannot_hold_the_values_is_refused_naming_the_signal(tmp_path):
    # a declared range narrower than the wheel speeds the ECU must read
    message = refusal(edited(tmp_path, "omega_rl : 16|16@1- (0.01,0) [-327.67|327.67]",
                             "omega_rl : 16|16@1- (0.01,0) [-100|100]"))
    assert "'omega_rl'" in message and "cannot hold" in message, message
    # a declared range wider than its 16 bits hold at that scale
    message = refusal(edited(tmp_path, "motor_torque_cmd_fr : 32|16@1- (0.05,0) [-1638.35|1638.35]",
                             "motor_torque_cmd_fr : 32|16@1- (0.01,0) [-1638.35|1638.35]"))
    assert "'motor_torque_cmd_fr'" in message and "16 bits" in message, message


def test_a_file_cantools_cannot_read_is_one_line(tmp_path):
    path = tmp_path / "broken.dbc"
    path.write_text("BO_ 256 EcuSync: 8 Master\n SG_ Session : 0|8@1+ (1,0 [1|255]\n")
    assert str(path) in refusal(path)
