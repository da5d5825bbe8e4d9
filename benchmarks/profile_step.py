"""Where a co-simulation step's time goes: cProfile over one run of the sine with dwell.

    .venv/bin/python benchmarks/profile_step.py [--duration 6] [--step 0.001] [--coupling jacobi] [--dense]
                                                [--python-loop]

cProfile adds a fixed cost to every Python call, so it exaggerates small functions; for shares without that
bias, sample the same run with py-spy (`pip install py-spy`):

    py-spy record -r 1000 -f raw -o profile.txt -- .venv/bin/python benchmarks/profile_step.py --no-cprofile

The FMUs run inside this interpreter, so both see the slaves' and the physics' Python frames.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--step", type=float, default=0.001)
    ap.add_argument("--coupling", default="gauss-seidel", choices=("gauss-seidel", "jacobi"))
    ap.add_argument("--dense", action="store_true", help="with solver.dense_output")
    ap.add_argument("--mode", default="cosim", choices=("cosim", "mono"))
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--no-cprofile", action="store_true", help="just run (for an outside sampler)")
    ap.add_argument("--python-loop", action="store_true",
                    help="the master's Python executor, not its C one (cosim/c_executor.py)")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(HERE))
    from measure import scenario

    from evesc import api
    scn = scenario(args.duration, args.step, args.coupling, args.dense)
    options = {"executor": "python"} if args.python_loop and args.mode == "cosim" else {}
    api.run(scenario(10 * args.step, args.step, args.coupling, args.dense), mode=args.mode, **options)  # imports
    if args.no_cprofile:
        result = api.run(scn, mode=args.mode, **options)
        print(f"wall {result.wall_time_s:.3f} s")
        return 0
    profiler = cProfile.Profile()
    profiler.enable()
    result = api.run(scn, mode=args.mode, **options)
    profiler.disable()
    print(f"{args.mode}, {args.coupling}, H = {args.step * 1000:g} ms, {args.duration:g} s"
          f"{', dense output' if args.dense else ''}: wall {result.wall_time_s:.3f} s under cProfile")
    stats = pstats.Stats(profiler)
    stats.sort_stats("tottime").print_stats(args.top)
    stats.sort_stats("cumulative").print_stats(args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
