"""A junk flood at the remote ECU's master while a run is in progress: the run must give the clean run's
result bit for bit, or fail with RemoteEcuError, never a wrong result.

    .venv/bin/python benchmarks/ecu_junk_flood.py [--datagrams 100000] [--duration 6] [--fmu-dir DIR]

An `evesc ecu-serve` process serves the controller. The sine with dwell runs once against it undisturbed, then
again while another process sends `--datagrams` datagrams, as fast as it can, at the master's UDP port (told
to it as soon as the master's socket exists): a third random bytes, the rest well-formed STEP replies (this
protocol's magic, op STEP, status 0, all-zero outputs) whose sequence numbers run through those of the run's
requests, with a random token or none. Reported: the datagrams sent and their rate, how much of the run the
flood overlapped, what the master counted as dropped, the tries that timed out, and the verdict.
Exit 0: identical, or a named error; 1: a wrong result.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import socket
import subprocess
import sys
import time

import numpy as np


def flood(conn, datagrams: int, max_seq: int) -> None:
    """Wait for the master's address on `conn`, send `datagrams` junk datagrams there, report back."""
    from evesc.cosim.remote_ecu import _N_OUT, _OUTPUTS, _REPLY, MAGIC, OP_STEP
    target = conn.recv()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(1)
    zeros = _OUTPUTS.pack(*(0.0,) * _N_OUT)
    junk = [bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 200))) for _ in range(64)]
    tokens = [bytes(16), *(os.urandom(16) for _ in range(7))]
    # Built before the flood starts, so that it goes as fast as the socket does.
    batch = [junk[i % len(junk)] if i % 3 == 0 else
             _REPLY.pack(MAGIC, OP_STEP, 1 + i % max_seq, 0, tokens[i % len(tokens)]) + zeros
             for i in range(datagrams)]
    sent = errors = 0
    start = time.time()
    for data in batch:
        try:
            sock.sendto(data, target)
            sent += 1
        except OSError:
            errors += 1
    conn.send((sent, errors, start, time.time()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=6.0, help="s of the sine with dwell")
    ap.add_argument("--fmu-dir", help="the built FMUs (default: the repository's, built if stale)")
    args = ap.parse_args()

    from evesc import api
    from evesc.cosim import remote_ecu
    from evesc.cosim.scenario import Scenario
    from evesc.fmi.build import ensure_fmus

    ensure_fmus(args.fmu_dir)
    server = subprocess.Popen([sys.executable, "-m", "evesc.cli", "ecu-serve", "--port", "0",
                               *(["--fmu-dir", args.fmu_dir] if args.fmu_dir else [])],
                              stdout=subprocess.PIPE, text=True)
    try:
        url = server.stdout.readline().split()[-1]
        scn = Scenario(name="sine_with_dwell").with_overrides({"duration": args.duration})
        t0 = time.time()
        clean = api.run(scn, mode="cosim", fmu_dir=args.fmu_dir, ecu=url)
        clean_wall = time.time() - t0
        requests = int(round(args.duration / scn.esc.sample_time)) + 10

        ours, theirs = multiprocessing.Pipe()
        flooder = multiprocessing.Process(target=flood, args=(theirs, args.datagrams, requests), daemon=True)
        flooder.start()
        made = remote_ecu.RemoteController.__init__

        def telling(self, *a, **kw):
            made(self, *a, **kw)
            if self.sock.getsockname()[1] == 0:   # not bound yet (a client that does not connect)
                self.sock.bind(("127.0.0.1", 0))
            ours.send(self.sock.getsockname())
        remote_ecu.RemoteController.__init__ = telling
        run_start = time.time()
        try:
            flooded = api.run(scn, mode="cosim", fmu_dir=args.fmu_dir, ecu=url)
            error = None
        except remote_ecu.RemoteEcuError as exc:
            flooded, error = None, exc
        finally:
            remote_ecu.RemoteController.__init__ = made
        run_end = time.time()
        sent, send_errors, f_start, f_end = ours.recv()
        flooder.join(timeout=30)
    finally:
        server.kill()
        server.wait(timeout=10)

    overlap = max(0.0, min(run_end, f_end) - max(run_start, f_start))
    print(f"clean run: {clean_wall:.2f} s wall; flooded run: {run_end - run_start:.2f} s wall")
    print(f"flood: {sent} datagrams sent ({send_errors} send errors) in {f_end - f_start:.2f} s "
          f"({sent / max(f_end - f_start, 1e-9):,.0f}/s), overlapping {overlap:.2f} s of the run "
          f"({100 * overlap / max(f_end - f_start, 1e-9):.0f} % of the flood)")
    if error is not None:
        print(f"verdict: the flooded run failed with a named error: RemoteEcuError: {error}")
        return 0
    report = flooded.extra.get("remote_ecu", {})
    print(f"master: {report.get('dropped_datagrams')} datagrams dropped, "
          f"{report.get('timed_out_tries')} tries timed out")
    same = np.array_equal(clean.data, flooded.data)
    print(f"verdict: {'identical to the clean run, bit for bit' if same else 'WRONG RESULT'} "
          f"(max sideslip {np.max(np.abs(flooded['beta'])):.4f} rad, clean {np.max(np.abs(clean['beta'])):.4f})")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
