"""Ctrl-C and SIGTERM during a co-simulation run: the signal lands inside FMU code,
deterministically (the plant's integrator sends it on its 200th call, from inside the vehicle slave's doStep);
the run stops between steps, frees its FMUs, exits 130 (143 for SIGTERM) and leaves no temp folder."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from evesc.fmi.build import build_fmus

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


def interrupted_run(fmu_dir, tmp_path, signum, extra_args=()):
    script = textwrap.dedent(f"""
        import gc, os, sys
        from evesc import cli
        from evesc.fmi import model_steps
        original, calls = model_steps.vehicle_step, [0]
        def vehicle_step(*args):
            calls[0] += 1
            if calls[0] == 200:
                os.kill(os.getpid(), {int(signum)})   # delivered at the next bytecode: inside the slave
            if calls[0] % 50 == 0:
                gc.collect()
            return original(*args)
        model_steps.vehicle_step = vehicle_step   # the plant's slave binds it as its step hook when it loads
        sys.exit(cli.main(["run", "scenarios/sine_with_dwell.toml", "--out", sys.argv[2], "--fmu-dir", sys.argv[1],
                           "--set", "duration=2", *sys.argv[3:]]))
    """)
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "PYTHONMALLOC": "debug", "TMPDIR": str(temp)}
    proc = subprocess.run([sys.executable, "-c", script, str(fmu_dir), str(tmp_path / "out"), *extra_args],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    return proc, sorted(p.name for p in temp.iterdir())


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_inside_fmu_code_stops_the_run_cleanly(fmu_dir, tmp_path, signum, code):
    proc, left = interrupted_run(fmu_dir, tmp_path, signum)
    assert proc.returncode == code, proc.stderr[-3000:]
    if signum == signal.SIGINT:
        assert proc.stderr.strip().splitlines()[-1] == "evesc: interrupted"
    assert left == []
    assert not (tmp_path / "out" / "summary.json").exists()   # no result from a run that was stopped


def test_the_previous_handlers_are_back_after_a_run(fmu_dir):
    from evesc import api
    from evesc.cosim.scenario import load
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    api.run(load(os.path.join(ROOT, "scenarios/sine_with_dwell.toml"), ["duration=0.01"]), fmu_dir=fmu_dir)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_the_program_exits_130_for_a_ctrl_c_inside_an_import_and_ignores_one_after_its_work(tmp_path):
    """As the `evesc` program (main() without arguments): numpy turns a KeyboardInterrupt inside its import
    into ImportError("initialization failed"); the finder below does the same for evesc.api. A Ctrl-C
    after the work (during clean-up) must not kill the process."""
    script = textwrap.dedent("""
        import importlib.abc, os, signal, sys
        class Interrupting(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "evesc.api":
                    try:
                        os.kill(os.getpid(), signal.SIGINT)
                        for _ in range(1000):
                            pass
                    except KeyboardInterrupt:
                        raise ImportError("initialization failed") from None
                return None
        sys.meta_path.insert(0, Interrupting())
        from evesc import cli
        sys.argv = ["evesc", "run", "scenarios/sine_with_dwell.toml", "--mode", "mono", "--out", sys.argv[1]]
        code = cli.main()
        os.kill(os.getpid(), signal.SIGINT)   # the clean-up after the work
        for _ in range(1000):
            pass
        print("after the work", code)
        sys.exit(code)
    """)
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path / "out")], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert proc.stderr.strip() == "evesc: interrupted"
    assert proc.stdout.strip() == "after the work 130"


def test_deferred_keeps_an_ignored_signal_ignored_and_delivers_to_the_previous_handler():
    from evesc.support import interrupts
    saved = signal.getsignal(signal.SIGINT)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with interrupts.deferred():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        seen = []
        signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))   # records, does not raise
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred() as pending:
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):   # the handler runs between bytecodes: only a flag is set
                    pass
                assert seen == [] and pending.signum == signal.SIGINT
                pending.check()          # the master's check between steps unwinds the block
                raise AssertionError("not reached")
        assert seen == [signal.SIGINT]   # delivered to it once the block was left; the run still stopped
    finally:
        signal.signal(signal.SIGINT, saved)


def test_python_m_keeps_the_exit_code_of_a_handled_interrupt(tmp_path):
    """Some interrupted imports leave CPython's _Py_UnhandledKeyboardInterrupt set although evesc handled
    the KeyboardInterrupt; `python -m ...` then ended by SIGINT instead of exit 130 (seen in 12 of 30
    interrupted `python -m evesc.cli run` at 0.1-0.5 s). Here the flag is set directly, at the end of the work."""
    (tmp_path / "as_module.py").write_text(textwrap.dedent(f"""
        import ctypes, sys
        sys.path.insert(0, {ROOT!r})
        from evesc import cli
        from evesc.support import interrupts
        ignore = interrupts.ignore_from_now
        def ignore_and_leave_the_flag_set():   # as an interrupted C-extension import leaves it, after the work
            ignore()
            ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 1
        interrupts.ignore_from_now = ignore_and_leave_the_flag_set
        sys.argv = ["evesc", "run", "no_such.toml"]
        sys.exit(cli.main())
    """))
    proc = subprocess.run([sys.executable, "-m", "as_module"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr   # the command's own code (a missing file), not -SIGINT
    assert proc.stderr.startswith("evesc: error: no_such.toml: no such scenario file")
    assert proc.stderr.count("\n") == 1


def run_with_stopped_csv_helper(fmu_dir, tmp_path, signum):
    """`evesc run` whose CSV helper is stopped (SIGSTOP, as a stalled filesystem would hold it) as soon as it
    starts: the pipe fills, then the blocks that may wait, and the run has to wait for room; the signal is
    sent just before that wait. Prints whether the helper was reaped by the run."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        from evesc import cli
        from evesc.cosim import observers
        observers.CsvStream.QUEUED = 2
        init, send, helper = observers.CsvStream.__init__, observers.CsvStream._send, []
        def stopped_init(self, *args, **kwargs):
            init(self, *args, **kwargs)
            os.kill(self.proc.pid, signal.SIGSTOP)
            helper.append(self.proc.pid)
        def signalled_send(self):
            if len(self.waiting) >= self.QUEUED and len(helper) == 1:   # this block must wait for room
                helper.append("signalled")
                os.kill(os.getpid(), {int(signum)})
            return send(self)
        observers.CsvStream.__init__, observers.CsvStream._send = stopped_init, signalled_send
        try:
            code = cli.main(["run", "scenarios/sine_with_dwell.toml", "--out", sys.argv[2], "--fmu-dir",
                             sys.argv[1], "--no-plots", "--set", "duration=3"])
        finally:
            try:
                os.waitpid(helper[0], os.WNOHANG)
                print("helper not reaped", helper, flush=True)
            except ChildProcessError:
                print("helper reaped", helper, flush=True)
        sys.exit(code)
    """)
    temp = tmp_path / "tmp"
    temp.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", script, str(fmu_dir), str(tmp_path / "out")], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(temp)})
    try:
        out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:   # the run did not end: neither it nor its stopped helper stays behind
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError("the run did not end after the signal") from None
    return proc.returncode, out, err, sorted(p.name for p in temp.iterdir())


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_a_run_whose_csv_helper_is_stopped(fmu_dir, tmp_path, signum, code):
    returncode, out, err, left = run_with_stopped_csv_helper(fmu_dir, tmp_path, signum)
    assert returncode == code, err[-3000:]
    assert "signalled" in out and "helper reaped" in out, out
    if signum == signal.SIGINT:
        assert err.strip().splitlines()[-1] == "evesc: interrupted"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".evesc.lock"]   # no .part, no result
    assert left == []
