"""The FMVSS 126 verdicts with the ECU on the CAN bus against the in-process controller: the sine with dwell at
points of the procedure's series (1.5A to 270 deg, both directions, ESC on), each run twice, once with the ECU
on python-can's `virtual` bus (its frames quantised by the DBC) and once in process.

    .venv/bin/python scenarios/can_fmvss126_verdicts.py [--reference-angle-deg 17.1]

Prints, per point, whether the three criteria's verdicts are the same and their values both ways.
"""

import argparse
import math

from evesc import api
from evesc.analysis.criteria import fmvss126
from evesc.cosim.scenario import Scenario

MULTIPLES = (1.5, 3.0, 5.0, 8.0)   # of the reference angle A; the series' last point, 270 deg, is added


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference-angle-deg", type=float, default=17.1,
                    help="A, the procedure's reference angle (evesc fmvss126 finds it)")
    args = ap.parse_args()
    a = math.radians(args.reference_angle_deg)
    for amplitude in (*(k * a for k in MULTIPLES), math.radians(270.0)):
        for direction in (1, -1):
            scn = Scenario(name="sine_with_dwell").with_overrides({"driver.amplitude": amplitude,
                                                                   "driver.direction": direction})
            near = fmvss126(api.run(scn, mode="cosim"), scn)
            far = fmvss126(api.run(scn, mode="cosim", ecu=f"can:virtual:verdicts{amplitude:.4f}{direction}"), scn)
            same = {k: v["pass"] for k, v in far.items()} == {k: v["pass"] for k, v in near.items()}
            values = ", ".join(f"{k} {near[k]['value']:.3f} -> {far[k]['value']:.3f}" for k in near)
            print(f"{amplitude / a:5.2f}A, direction {direction:+d}: verdicts the same: {same}; {values}",
                  flush=True)


if __name__ == "__main__":
    main()
