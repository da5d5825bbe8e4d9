"""The bench ECU on a CAN bus (cosim/can_ecu.py): the same run over python-can's `virtual` bus in one process
and over `udp_multicast` between processes (inside a private network namespace: no frame leaves the
machine), within the FMVSS 126 tolerances of the in-process controller, and a bus log CAN tools read."""

import json
import shutil
import subprocess
import sys
import textwrap

import can
import numpy as np
import pytest

from evesc import api
from evesc.analysis.criteria import fmvss126
from evesc.cosim.can_ecu import Dbc
from evesc.cosim.scenario import Scenario

pytestmark = pytest.mark.usefixtures("checkout_fmus")
SCENARIO = Scenario(name="sine_with_dwell").with_overrides({"duration": 4.8})   # past COS + 1.75 s
NAMESPACE = ("ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo && ")
GROUP = "239.74.163.2"


@pytest.fixture(scope="module")
def in_process():
    return api.run(SCENARIO, mode="cosim")


@pytest.fixture(scope="module")
def over_virtual(tmp_path_factory):
    log = tmp_path_factory.mktemp("virtual") / "bus.asc"
    return api.run(SCENARIO, mode="cosim", ecu="can:virtual:test_can_ecu", ecu_log=log), log


def test_over_can_the_fmvss126_criteria_are_those_of_the_in_process_controller(in_process, over_virtual):
    result = over_virtual[0]
    assert not np.array_equal(result.data, in_process.data)   # the DBC's quantisation is seen
    near, far = fmvss126(in_process, SCENARIO), fmvss126(result, SCENARIO)
    for key in ("yaw_ratio_1s", "yaw_ratio_1_75s"):
        assert abs(far[key]["value"] - near[key]["value"]) <= 0.02, (key, near[key], far[key])
    lateral = far["lateral_displacement"]["value"] - near["lateral_displacement"]["value"]
    assert abs(lateral) <= 0.05, lateral
    assert {k: v["pass"] for k, v in far.items()} == {k: v["pass"] for k, v in near.items()}
    report = result.extra["remote_ecu"]
    assert report["bad_frames"] == {} and report["fallback_at"] is None and report["missed_cycles"] == 0
    assert np.max(np.abs(result["yaw_moment_cmd"])) > 0   # the ECU on the bus really intervened


def test_the_bus_log_is_written_and_python_can_reads_it_back(over_virtual):
    result, log = over_virtual
    frames = list(can.LogReader(str(log)))
    dbc = Dbc()
    ids = {frame.arbitration_id for frame in frames}
    assert ids == {m.frame_id for m in dbc.db.messages}   # every frame of the DBC, both ways, and no other
    cycles = round(SCENARIO.duration / SCENARIO.esc.sample_time)
    steering = [f for f in frames if f.arbitration_id == dbc.db.get_message_by_name("SteeringAngle").frame_id]
    syncs = [dbc.sync.decode(f.data) for f in frames if f.arbitration_id == dbc.sync.frame_id]
    assert len(steering) == sum(s["Command"] in (0, 1) for s in syncs) > cycles   # one per ECU cycle and INIT
    assert [s["Command"] for s in syncs][:1] + [s["Command"] for s in syncs][-1:] == [1, 2]   # INIT ... STOP
    decoded = [dbc.db.decode_message(f.arbitration_id, f.data) for f in steering]
    swa = result["steering_wheel_angle"][::round(SCENARIO.esc.sample_time / SCENARIO.cosim.step)]
    assert max(abs(d["steering_wheel_angle"]) for d in decoded) == pytest.approx(np.max(np.abs(swa)), abs=1e-3)


def _namespace_refusal() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip is not installed"
    probe = subprocess.run(["unshare", "-rn", "sh", "-c", NAMESPACE + "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"a private network namespace is refused here: {probe.stderr.strip()[:200]}"
    return None


MASTER = textwrap.dedent("""
    import subprocess, sys, numpy as np
    from evesc import api
    from evesc.cosim.scenario import Scenario
    ecu = subprocess.Popen([sys.executable, "-m", "evesc.cli", "ecu-serve", "--can", "udp_multicast:{group}",
                            "--once"], stdout=subprocess.PIPE, text=True)
    line = ecu.stdout.readline()
    assert "EscController on can:udp_multicast" in line, line
    scn = Scenario(name="sine_with_dwell").with_overrides({{"duration": {duration}}})
    result = api.run(scn, mode="cosim", ecu="can:udp_multicast:{group}", ecu_log=sys.argv[2])
    np.save(sys.argv[1], result.data)
    print(ecu.wait(timeout=30))
""")


def test_over_udp_multicast_with_the_ecu_in_another_process_the_run_is_the_virtual_ones(over_virtual, tmp_path):
    refused = _namespace_refusal()
    if refused:
        pytest.skip(refused)
    script = tmp_path / "master.py"
    script.write_text(MASTER.format(group=GROUP, duration=SCENARIO.duration))
    data, log = tmp_path / "data.npy", tmp_path / "bus.blf"
    proc = subprocess.run(["unshare", "-rn", "sh", "-c", NAMESPACE + f'exec "{sys.executable}" "{script}" '
                           f'"{data}" "{log}"'], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-1] == "0"                   # the ECU ended with the session
    assert np.array_equal(np.load(data), over_virtual[0].data)
    assert len(list(can.LogReader(str(log)))) > 0            # a BLF log, read back too


def test_the_command_line_speaks_can(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "evesc.cli", "run", "sine_with_dwell", "--set", "duration=0.5",
                           "--no-plots", "--ecu", "can:virtual:cli", "--out", str(out)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (out / "bus.asc").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["remote_ecu"]["url"] == "can:virtual:cli"
    bad = subprocess.run([sys.executable, "-m", "evesc.cli", "run", "sine_with_dwell", "--no-plots", "--ecu",
                          "udp://127.0.0.1:9", "--out", str(tmp_path / "bad")], capture_output=True, text=True)
    assert bad.returncode == 2 and "expected can:INTERFACE:CHANNEL" in bad.stderr


def test_over_socketcan_where_a_vcan_device_exists(over_virtual, tmp_path):
    from pathlib import Path
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 device here (modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0)")
    ecu = subprocess.Popen([sys.executable, "-m", "evesc.cli", "ecu-serve", "--can", "socketcan:vcan0", "--once"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert "EscController on can:socketcan:vcan0" in ecu.stdout.readline()
        result = api.run(SCENARIO, mode="cosim", ecu="can:socketcan:vcan0")
        assert ecu.wait(timeout=30) == 0
    finally:
        ecu.kill()
        ecu.wait(timeout=10)
    assert np.array_equal(result.data, over_virtual[0].data)
