"""`evesc run --realtime` at H = 1 ms over the CAN bus against in process, interleaved.

    .venv/bin/python benchmarks/can_realtime.py [--runs 3] [--duration 6] [--json FILE]

The sine with dwell, paced to the wall clock, `--runs` times with the in-process controller and as many times
with the bench ECU in another process over `udp_multicast`, alternating. The script re-runs itself inside a
private network namespace with only loopback (`unshare -rn`), so that no multicast frame leaves the machine,
and starts one `evesc ecu-serve` there for all the CAN runs. For each run: the overruns (steps whose work
ended after their deadline), and the lateness of each step (when the pacer released it, against its
deadline; for an overrun, how late it ended) at p50, p99, p99.9 and max. Nothing is asserted; the figures go
to benchmarks/NOTES.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2"
INSIDE = "EVESC_CAN_REALTIME_NAMESPACE"
NAMESPACE = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo && exec "


def paced_run(duration: float, ecu: str | None) -> dict:
    """One realtime run; the lateness of every step, from the pacer's own clock."""
    from evesc import api
    from evesc.cosim import observers
    from evesc.cosim.scenario import Scenario
    late: list[float] = []
    original = observers.RealtimePacer.wait

    def wait(self, k):
        deadline = self.start + k * self.wall_step
        original(self, k)
        late.append(self.last - deadline)
    observers.RealtimePacer.wait = wait
    try:
        scn = Scenario(name="sine_with_dwell").with_overrides({"duration": duration, "cosim.step": 0.001})
        result = api.run(scn, mode="cosim", realtime=True, **({"ecu": ecu} if ecu else {}))
    finally:
        observers.RealtimePacer.wait = original
    report = result.extra["realtime"]
    values = np.asarray(late)
    return {"overruns": report["overruns"], "steps": len(values),
            **{f"lateness_{name}_us": float(np.percentile(values, q)) * 1e6
               for name, q in (("p50", 50), ("p99", 99), ("p99.9", 99.9), ("max", 100))}}


def inside(args) -> int:
    ecu = subprocess.Popen([sys.executable, "-m", "evesc.cli", "ecu-serve", "--can", f"udp_multicast:{GROUP}"],
                           stdout=subprocess.PIPE, text=True)
    try:
        line = ecu.stdout.readline()
        if "EscController on can:" not in line:
            print(f"the ECU did not start: {line!r}", file=sys.stderr)
            return 1
        rows = []
        for i in range(args.runs):
            order = (None, f"can:udp_multicast:{GROUP}") if i % 2 == 0 else (f"can:udp_multicast:{GROUP}", None)
            for ecu_spec in order:
                row = {"run": i, "where": "can" if ecu_spec else "in process", **paced_run(args.duration, ecu_spec)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        ecu.terminate()
        ecu.wait(timeout=10)
    summary = {}
    for where in ("in process", "can"):
        mine = [r for r in rows if r["where"] == where]
        summary[where] = {key: float(np.median([r[key] for r in mine]))
                          for key in mine[0] if key not in ("run", "where")}
    ratio = summary["can"]["lateness_p50_us"] / summary["in process"]["lateness_p50_us"]
    out = {"machine": {"cpus": os.cpu_count(), "load": os.getloadavg()}, "date": time.strftime("%Y-%m-%d"),
           "duration_s": args.duration, "rows": rows, "medians": summary, "p50_ratio_can_to_in_process": ratio}
    print(json.dumps({"medians": summary, "p50_ratio_can_to_in_process": ratio}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--json", help="write the rows and medians here")
    args = parser.parse_args()
    if os.environ.get(INSIDE):
        return inside(args)
    if shutil.which("unshare") is None:
        print("unshare is not installed: no private network namespace for the multicast", file=sys.stderr)
        return 2
    command = [sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]]
    quoted = " ".join(f"'{part}'" for part in command)
    return subprocess.run(["unshare", "-rn", "sh", "-c", NAMESPACE + quoted],
                          env={**os.environ, INSIDE: "1"}).returncode


if __name__ == "__main__":
    sys.exit(main())
