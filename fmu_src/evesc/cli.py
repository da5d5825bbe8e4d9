"""The `evesc` command line (docs/interface.md). Bad input exits 2 with one message; --debug shows tracebacks."""

from __future__ import annotations

import difflib
import errno
import gc
import os
import sys

# Standard library only, like this module's own imports: main() imports the rest, so that a Ctrl-C landing in
# those imports is already its to handle.
from .support import interrupts


def _imports() -> None:
    global argparse, json, Path, OutputError, Scenario, ScenarioError, load
    import argparse
    import json
    from pathlib import Path

    from .cosim.scenario import Scenario, ScenarioError, load
    from .support.outputs import OutputError


class UsageError(Exception):
    """Bad input on the command line: exit code 2, one message."""


def _overrides(args, with_esc: bool = True) -> list[str]:
    """The scenario overrides the options say: --set, then the shorthands (--esc, --step, ...)."""
    overrides = list(args.set or [])
    if with_esc and getattr(args, "esc", None):
        overrides.append(f"esc.enabled={'true' if args.esc == 'on' else 'false'}")
    step = getattr(args, "step", None)
    if step == "auto":
        overrides.append("cosim.adaptive=true")
        args.step = None
    elif step is not None:
        try:
            args.step = float(step)
        except ValueError:
            raise UsageError(f"--step {step!r}: expected a step size in seconds or 'auto'") from None
    if getattr(args, "tolerance", None) is not None:
        overrides.append(f"cosim.tolerance={args.tolerance}")
    for option, key in (("step", "cosim.step"), ("coupling", "cosim.coupling"),
                        ("extrapolation", "cosim.extrapolation")):
        value = getattr(args, option, None)
        if value is not None:
            overrides.append(f"{key}={json.dumps(value) if isinstance(value, str) else value}")
    return overrides


def _scenario(args) -> Scenario:
    overrides = _overrides(args)
    if args.scenario is None:
        return Scenario(name="sine_with_dwell").with_overrides(overrides)
    return load(args.scenario, overrides)


def _out_dir(path: str) -> Path:
    """The output directory, created, writable and locked for this command (results.lock_output_dir)."""
    from .support.outputs import lock_output_dir
    return lock_output_dir(path)


def cmd_run(args) -> int:
    plotter = None
    if not args.no_plots and not args.compare_esc:
        # Started first, so that it imports matplotlib on the other core while this process gets ready.
        from .analysis.plotter import PlotProcess
        plotter = PlotProcess(Path(args.out))
    try:
        return _run(args, plotter)
    finally:
        if plotter is not None:
            plotter.abort()


def _run(args, plotter) -> int:
    from . import api
    scn = _scenario(args)
    try:
        api.rows_every(scn, args.mode, args.output_interval)
    except ValueError as exc:
        raise UsageError(f"--output-interval: {exc}") from None
    api.check_run_size(scn, args.mode, args.output_interval, args.out)   # before anything is written
    out = _out_dir(args.out)
    if args.realtime_factor is not None and not args.realtime_factor > 0:
        raise UsageError(f"--realtime-factor {args.realtime_factor}: expected a positive number")
    if (args.realtime or args.realtime_factor) and args.mode == "mono":
        raise UsageError("--realtime paces the co-simulation; it does not apply to --mode mono")
    options = {}
    if args.realtime or args.realtime_factor:
        options = {"realtime": True, "realtime_factor": args.realtime_factor or 1.0}
    if args.ecu:
        if args.mode == "mono":
            raise UsageError("--ecu runs the controller in another process; it does not apply to --mode mono")
        from .cosim.can_ecu import parse_can
        if not args.ecu.startswith("can:"):
            raise UsageError(f"--ecu {args.ecu!r}: expected can:INTERFACE:CHANNEL (e.g. can:virtual:bench, "
                             f"can:udp_multicast:239.74.163.2)")
        try:
            parse_can(args.ecu)
        except ValueError as exc:
            raise UsageError(f"--ecu {exc}") from None
        options["ecu"] = args.ecu
        options["ecu_log"] = out / "bus.asc"   # beside the run's other outputs
    if args.compare_esc:
        if args.esc:
            raise UsageError("--compare-esc runs the ESC on and off; leave out --esc")
        comparison = api.compare_esc(scn, out, mode=args.mode, fmu_dir=args.fmu_dir, debug=args.debug,
                                     make_plots=not args.no_plots, output_interval=args.output_interval, **options)
        for state in ("on", "off"):
            _print_summary(json.loads((out / f"esc_{state}" / "summary.json").read_text()), out / f"esc_{state}")
        for key, e in comparison["esc_effect"].items():
            if e["reduction"] is not None:
                print(f"  ESC on against off: {key} {e['off']:.4g} -> {e['on']:.4g} ({e['reduction']:+.0%} reduction)")
        print(f"comparison in {out} (esc_comparison.json, report.md, plots)")
        return 0
    from .support.outputs import PartialOutput
    try:
        _, summary = api.run_and_write(scn, out, mode=args.mode, fmu_dir=args.fmu_dir, debug=args.debug,
                                       make_plots=not args.no_plots, output_interval=args.output_interval,
                                       plotter=plotter, **options)
    except PartialOutput as partial:   # the run's summary first, then the line naming what is missing
        _print_summary(partial.summary, out)
        raise
    _print_summary(summary, out)
    return 0


def _full_disk(exc: BaseException) -> OSError | None:
    """The OSError of a full disk (or quota) behind `exc`: itself, or the first of a copy's (shutil.Error,
    which lists every file it could not copy, each as a string), else None."""
    import shutil
    if isinstance(exc, shutil.Error) and exc.args and isinstance(exc.args[0], list) and exc.args[0]:
        entry = exc.args[0][0]
        if len(entry) == 3 and "[Errno 28]" in str(entry[2]):
            return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), entry[1])
        return None
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return exc
    return None


def _no_space(exc: OSError, args) -> str:
    """A full disk named: the file when the error knows it, else the folders evesc writes to."""
    import tempfile
    if exc.filename:
        temporary = str(exc.filename).startswith(tempfile.gettempdir() + os.sep)
        return f"{exc.filename}: {exc.strerror}" + (" (in the temporary folder: TMPDIR)" if temporary else "")
    folders = [f"the temporary folder {tempfile.gettempdir()} (TMPDIR)"]
    if getattr(args, "out", None):
        folders.append(f"the output folder {args.out}")
    return f"no space left on the device ({exc.strerror}) writing to {' or '.join(folders)}"


def _print_summary(summary: dict, out: Path) -> None:
    print(f"{summary['scenario']} [{summary['mode']}, ESC {'on' if summary['esc'] else 'off'}]: "
          f"{summary['duration']:.2f} s simulated in {summary['wall_time_s']:.2f} s "
          f"(real-time factor {summary['real_time_factor']:.1f})")
    for name, c in summary["criteria"].items():
        value = "n/a" if c["value"] is None else f"{c['value']:.3f}"
        limit = f"{c['limit']:.4g}" if isinstance(c["limit"], float) else str(c["limit"])
        print(f"  {name:24s} {value:>8s}  limit {limit:<6}  {'pass' if c['pass'] else 'FAIL'}")
    m = summary["metrics"]
    print(f"  peak yaw rate {m['peak_yaw_rate']:.3f} rad/s, max sideslip {m['max_sideslip']:.3f} rad; "
          f"{'passed' if summary['passed'] else 'failed'}; results in {out}")


def cmd_build(args) -> int:
    from .fmi.on_demand import build_fmus
    if args.dest is not None:
        dest = Path(args.dest)
        if not str(args.dest).strip():
            raise UsageError("--dest: an empty path (give a directory)")
        if dest.exists() and not dest.is_dir():
            raise UsageError(f"--dest {args.dest}: not a directory")
        try:
            dest.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--dest {args.dest}: cannot create it ({exc.strerror or exc})") from None
    paths = build_fmus(args.dest, native=args.native)
    for name, path in paths.items():
        print(f"built {name}: {path}")
    return 0


def cmd_scenarios(args) -> int:
    from .cosim import scenario_library
    listing = scenario_library.listing()
    if not listing:
        raise UsageError("scenarios: no scenario library here (neither a checkout nor an installed package "
                         "carrying one)")
    width = max(len(name) for name, _ in listing)
    for name, summary in listing:
        print(f"{name:{width}s}  {summary}".rstrip())
    return 0


def cmd_native(args) -> int:
    from .native import build as native_build
    if args.action == "build":
        try:
            native_build.build(log=print, force=args.force)
        except native_build.NativeBuildError as exc:
            raise SystemExit(f"evesc native build: {exc}") from None
    print(native_build.status())
    return 0


def cmd_validate(args) -> int:
    from .fmi import on_demand
    from .fmi.build import checkout_root, validate_fmus
    fmu_dir = args.dir
    if fmu_dir is None and checkout_root() is None:
        fmu_dir = on_demand.ensure()["EvVehicle"].parent
    findings = validate_fmus(fmu_dir)
    bad = 0
    for name, problems in findings.items():
        print(f"{name}: {'clean' if not problems else f'{len(problems)} finding(s)'}")
        for problem in problems:
            print(f"  - {problem}")
        bad += len(problems)
    return 1 if bad else 0


def cmd_demo(args) -> int:
    from .procedures.demo import main_job
    main_job(_out_dir(args.out), fmu_dir=args.fmu_dir)
    return 0


def cmd_compare(args) -> int:
    from .procedures.compare import compare
    scn = _scenario(args)
    steps = None
    if args.steps:
        try:
            steps = [float(s) for s in args.steps.split(",")]
        except ValueError:
            raise UsageError(f"--steps {args.steps!r}: expected comma-separated step sizes in seconds") from None
    report = compare(scn, _out_dir(args.out), steps=steps, fmu_dir=args.fmu_dir)
    failed = [r for r in report["runs"] if r.get("error")]
    if report["runs"] and len(failed) == len(report["runs"]):
        print(f"evesc: error: compare: all {len(failed)} co-simulation runs failed; the first: "
              f"{failed[0]['error']}", file=sys.stderr)
        return 1
    return 0


def cmd_fmvss126(args) -> int:
    from .procedures import fmvss126
    overrides = _overrides(args, with_esc=False)  # the procedure runs the ESC states itself
    base = load(args.scenario) if args.scenario else None
    base = fmvss126.base_scenario(overrides, base)
    amplitudes = None
    if args.amplitudes:
        try:
            amplitudes = [float(a) for a in args.amplitudes.split(",")]
        except ValueError:
            raise UsageError(f"--amplitudes {args.amplitudes!r}: expected comma-separated multiples of A "
                             f"(e.g. 1.5,5,6.5)") from None
        if not amplitudes or any(not 0.0 < a <= 20.0 for a in amplitudes):
            raise UsageError(f"--amplitudes {args.amplitudes!r}: multiples of A must be in 0 < value <= 20")
    reference = None
    if args.reference_angle_deg is not None:
        if not 0.0 < args.reference_angle_deg <= 300.0:
            raise UsageError(f"--reference-angle-deg {args.reference_angle_deg}: expected 0 < value <= 300")
        import math
        reference = math.radians(args.reference_angle_deg)
    esc_states = (True, False) if args.esc is None else (args.esc == "on",)
    _check_workers(args.workers)
    out = _out_dir(args.out)
    result, kept = fmvss126.run_procedure(base, esc_states=esc_states, mode=args.mode, fmu_dir=args.fmu_dir,
                                          amplitudes=amplitudes, reference=reference, workers=args.workers,
                                          scheduler=args.scheduler, progress=not args.no_progress)
    command = "evesc " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("evesc") else ""
    fmvss126.write(result, kept, base, out, command=command)
    print()
    print("\n".join(fmvss126.table(result)))
    print(f"\nresults in {out} (fmvss126.json, report.md, plots)")
    return 0


def cmd_ssp(args) -> int:
    from .cosim.ssp import export_ssp
    scn = _scenario(args)
    path = export_ssp(scn, Path(args.out), fmu_dir=args.fmu_dir)
    print(f"wrote {path}")
    return 0


def cmd_sweep(args) -> int:
    from .procedures.sweep import parse_grid, robustness_map, sweep
    scn = _scenario(args)
    grid = parse_grid(args.grid or [])
    if not grid:
        raise UsageError("sweep: give at least one --grid SECTION.KEY=V1,V2,...")
    _check_workers(args.workers)
    if args.point_timeout is not None and not 0 <= args.point_timeout < float("inf"):
        raise UsageError(f"--point-timeout {args.point_timeout}: expected seconds, 0 or more (0: no limit)")
    out = _out_dir(args.out)
    rows = sweep(scn, grid, out, workers=args.workers, scheduler=args.scheduler, mode=args.mode,
                 fmu_dir=args.fmu_dir, fresh=args.fresh, progress=not args.no_progress,
                 point_timeout=args.point_timeout)
    failed = sum(1 for r in rows if r.get("error"))
    passed = sum(1 for r in rows if str(r.get("passed")).lower() == "true")
    if args.metric:
        columns = sorted({c for r in rows if not r.get("error") for c in r} - set(grid) - {"error", "passed"})
        if args.metric not in columns:
            # The likeliest meant first: a typo's near matches, then the rest in order.
            near = difflib.get_close_matches(args.metric, columns, n=3)
            shown = [*near, *(c for c in columns if c not in near)]
            raise UsageError(f"--metric {args.metric!r}: not a column of {out / 'runs.csv'} (the runs are kept; "
                             f"draw the map with one of: {', '.join(shown[:12])}"
                             f"{', ...' if len(shown) > 12 else ''})")
    figure = robustness_map(rows, grid, out, metric=args.metric)
    print(f"sweep: {len(rows)} rows in {out / 'runs.csv'}: {passed} passed, {failed} failed to run"
          + (f"; map {figure}" if figure else ""))
    return 0


def _check_workers(workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise UsageError(f"--workers {workers}: expected 1 or more")


def _add_pool_options(p) -> None:
    """Where the runs of sweep and fmvss126 go (execution/run_pool.py)."""
    p.add_argument("--workers", type=int, help="local worker processes (default: the cores this process may "
                                               "run on; 1 runs in this process)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def cmd_ecu_serve(args) -> int:
    from .cosim.can_ecu import CanEcu, Dbc, DbcError, open_bus, parse_can
    try:
        interface, channel = parse_can(args.can)
        dbc = Dbc(args.dbc) if args.dbc else Dbc()
    except DbcError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:
        raise UsageError(f"--can {exc}") from None
    bus = open_bus(interface, channel)
    try:
        ecu = CanEcu(bus, fmu_dir=args.fmu_dir, dbc=dbc)
        ecu.announce()
        print(f"evesc ecu-serve: EscController on can:{interface}:{channel} (ECU id {ecu.ecu_id}, {dbc.path})",
              flush=True)
        ecu.serve_forever(stop_after_session=args.once)
        ecu.close()
    finally:
        bus.shutdown()
    return 0


def _add_scenario_options(p, with_cosim: bool = True) -> None:
    p.add_argument("scenario", nargs="?", help="scenario TOML file, or the name of one of the library "
                                               "(`evesc scenarios`; default: the built-in sine with dwell)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scenario value")
    p.add_argument("--esc", choices=("on", "off"), help="shorthand for --set esc.enabled=true|false")
    if with_cosim:
        p.add_argument("--step", help="communication step H (s), or 'auto' for the adaptive step")
        p.add_argument("--tolerance", type=float, help="with --step auto: the error tolerance")
        p.add_argument("--coupling", choices=("gauss-seidel", "jacobi"))
        p.add_argument("--extrapolation", type=int, choices=(0, 1, 2))
    p.add_argument("--fmu-dir", help="directory holding the built FMUs (default: the checkout's FMU folders; "
                                     "outside a checkout, FMUs built on demand into the user cache)")


def _version_action() -> type:
    class VersionAction(argparse.Action):
        """Prints provenance.version_text(): the physics hash is read from the sources only when asked for."""

        def __init__(self, option_strings, dest, **kwargs):
            super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                             help="print the evesc version and its physics hash, and exit")

        def __call__(self, parser, namespace, values, option_string=None):
            from .fmi.provenance import version_text
            print(version_text())
            parser.exit()
    return VersionAction


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="evesc", description=__doc__)
    top.add_argument("--debug", action="store_true", help="show tracebacks and the master's connections")
    top.add_argument("--version", action=_version_action())
    sub = top.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="one run, co-simulation (default) or monolithic")
    _add_scenario_options(p)
    p.add_argument("--mode", choices=("cosim", "mono"), default="cosim")
    p.add_argument("--realtime", action="store_true", help="pace the co-simulation to the wall clock")
    p.add_argument("--compare-esc", action="store_true",
                   help="run with the ESC on and off: both runs, one set of plots and a comparison report")
    p.add_argument("--ecu", metavar="can:INTERFACE:CHANNEL",
                   help="use the ECU (`evesc ecu-serve --can`) on this CAN bus; the bus log goes to OUT/bus.asc")
    p.add_argument("--realtime-factor", type=float, metavar="F",
                   help="with --realtime: run F times faster than real time (implies --realtime)")
    p.add_argument("--no-plots", action="store_true", help="write no plots (the fastest run: no matplotlib)")
    p.add_argument("--output-interval", type=float, metavar="DT",
                   help="timeseries.csv holds a row every DT seconds, a whole number of steps (criteria, "
                        "metrics and plots use every step)")
    p.add_argument("--out", default="out/run", help="output directory")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("build", help="build EvVehicle.fmu, EscController.fmu and Driver.fmu")
    p.add_argument("--dest", help="put all three FMUs in this directory")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--native", action="store_true", default=None,
                       help="bundle the compiled physics, or fail (default: bundle it if it can be compiled)")
    group.add_argument("--pure", dest="native", action="store_false", help="bundle the Python physics only")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("scenarios", help="list the scenario library: each name (for evesc run NAME) and what it is")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("native", help="compile the physics with mypyc (evesc.native), or say which runs")
    p.add_argument("action", choices=("build", "status"))
    p.add_argument("--force", action="store_true", help="compile again even if a build exists")
    p.set_defaults(func=cmd_native)

    p = sub.add_parser("validate", help="FMI checks of the built FMUs")
    p.add_argument("dir", nargs="?", help="directory with the FMUs (default: the repository's FMU folders)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("compare", help="co-simulation against the monolithic reference over H")
    _add_scenario_options(p, with_cosim=False)
    p.add_argument("--steps", help="comma-separated communication steps in s (default 0.0005,...,0.02)")
    p.add_argument("--out", default="out/compare")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="a grid of runs on local worker processes or a Dask cluster")
    _add_scenario_options(p)
    p.add_argument("--grid", action="append", metavar="SECTION.KEY=V1,V2,...", help="a grid axis (repeatable)")
    _add_pool_options(p)
    p.add_argument("--mode", choices=("cosim", "mono"), default="cosim")
    p.add_argument("--metric", help="colour the robustness map by this runs.csv column instead of pass/fail")
    p.add_argument("--fresh", action="store_true",
                   help="start over: remove the runs.csv (and sweep.json, robustness_map.png) of an earlier sweep")
    p.add_argument("--point-timeout", type=float, metavar="S",
                   help="seconds a point may run on a local worker process before it is an error row and its "
                        "worker is replaced (default: 2 ms per communication step of the largest point, at "
                        "least 600 s; 0: no limit)")
    p.add_argument("--out", default="out/sweep")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("fmvss126", help="the whole FMVSS 126 procedure: reference angle from the slowly "
                                        "increasing steer, then the sine with dwell series, ESC on and off")
    _add_scenario_options(p)
    p.add_argument("--mode", choices=("cosim", "mono"), default="cosim")
    p.add_argument("--amplitudes", metavar="K1,K2,...",
                   help="a reduced series: these multiples of A instead of the standard's 1.5A ... 270-300 deg")
    p.add_argument("--reference-angle-deg", type=float, metavar="A",
                   help="use this reference angle A (deg) instead of running the slowly increasing steer")
    _add_pool_options(p)
    p.add_argument("--out", default="out/fmvss126", help="output directory")
    p.set_defaults(func=cmd_fmvss126)

    p = sub.add_parser("ecu-serve", help="run the controller FMU as a bench ECU on a CAN bus")
    p.add_argument("--can", required=True, metavar="INTERFACE:CHANNEL",
                   help="the python-can bus, e.g. udp_multicast:239.74.163.2 or socketcan:vcan0")
    p.add_argument("--dbc", help="the bus's DBC file (default: the one evesc ships)")
    p.add_argument("--fmu-dir", help="directory holding EscController.fmu")
    p.add_argument("--once", action="store_true", help="stop after the first session ends")
    p.set_defaults(func=cmd_ecu_serve)

    p = sub.add_parser("ssp", help="export the closed loop as an SSP 1.0 archive")
    _add_scenario_options(p)
    p.add_argument("--out", required=True, help="the .ssp file to write")
    p.set_defaults(func=cmd_ssp)

    p = sub.add_parser("demo", help="the main job: build the FMUs, sine with dwell with and without ESC, "
                                    "co-simulation and monolithic, plots and a report")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--fmu-dir", help="build the FMUs here (default: the repository's FMU folders)")
    p.set_defaults(func=cmd_demo)
    return top


def main(argv: list[str] | None = None) -> int:
    """The command line. Called as the program (argv None), Ctrl-C is remembered from the first instruction,
    so that one landing inside an import (numpy's turns it into ImportError) still exits 130, and once the
    command has finished or given up, SIGINT and SIGTERM are ignored: the clean-up that follows (temp
    folders, atexit) is not cut short, and the process never ends by the signal."""
    program = argv is None
    interrupts.interrupted = False
    if program:
        interrupts.remember_sigint()
    interrupts.exit_on_sigterm()   # SIGTERM unwinds like Ctrl-C: temp folders and partial files are removed
    try:
        _imports()
        args = parser().parse_args(argv)
        try:
            return args.func(args)
        except (ScenarioError, UsageError, OutputError) as exc:
            if args.debug:
                raise
            print(f"evesc: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("evesc: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:  # one clear line for the user; the traceback with --debug
            if interrupts.interrupted:   # a Ctrl-C inside an import surfaces as ImportError
                print("evesc: interrupted", file=sys.stderr)
                return 130
            if args.debug:
                raise
            full = _full_disk(exc)
            if full is not None:
                print(f"evesc: error: {_no_space(full, args)}", file=sys.stderr)
                return 2
            print(f"evesc: error: {exc.__class__.__name__}: {exc} (run with --debug for the traceback)",
                  file=sys.stderr)
            return 1
    except KeyboardInterrupt:   # while importing or parsing the arguments
        print("evesc: interrupted", file=sys.stderr)
        return 130
    finally:
        if program:
            interrupts.ignore_from_now()
            interrupts.forget_handled_interrupt()
            # The interpreter's exit collects every object once more: 0.05 s after `evesc run`, 0.15-0.3 s
            # once dask and matplotlib are loaded. Nothing left needs the collector (files are closed, temp
            # folders go by their own code or atexit, which still runs), so the objects there are frozen.
            gc.freeze()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
