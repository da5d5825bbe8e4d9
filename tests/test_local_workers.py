"""Local worker processes (execution/local_workers.py): every item once, fed one at a time so that a slow
item holds up no other; an item whose worker dies runs again on a replacement, and after RETRIES is
WorkerLost; a caller that leaves kills the workers that are running instead of waiting; nothing that cannot
travel hangs the pool; workers do not outlive the command, even one killed outright; and a terminal's Ctrl-C
ends `evesc sweep --workers 2` with the rows done and nothing left behind."""

import functools
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cloudpickle
import pytest

from evesc.execution import local_workers
from evesc.execution.local_workers import RETRIES, LocalWorkers, WorkerLost
from evesc.execution.run_pool import RunPool, _warm_worker

cloudpickle.register_pickle_by_value(sys.modules[__name__])   # as the sweep's tests: pickled whole
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def no_wait_for_ever():
    """A pool that waits for an item nobody runs fails the test instead of hanging it."""
    def waited(signum, frame):
        raise TimeoutError("the pool waits for an item that nobody runs")
    previous = signal.signal(signal.SIGALRM, waited)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def prepare():
    return _warm_worker(None, None, "mono")


def square_where(item):
    time.sleep(0.05)
    return item * item, os.getpid(), multiprocessing.current_process().name


def _workers(count, before_fork=None):
    return LocalWorkers(count, prepare, before_fork)


def test_every_item_once_on_both_workers():
    with _workers(2) as workers:
        found = dict(workers.run(square_where, range(20)))
    assert sorted(found) == list(range(20))
    assert [found[i][0] for i in range(20)] == [i * i for i in range(20)]
    assert len({found[i][1] for i in found}) == 2 and os.getpid() not in {found[i][1] for i in found}
    assert {found[i][2] for i in found} == {"evesc-worker-1", "evesc-worker-2"}


def slow_first(item):
    time.sleep(1.5 if item == 0 else 0.05)
    return item


def test_a_slow_item_holds_up_no_other():
    with _workers(2) as workers:
        order = [index for index, _ in workers.run(slow_first, range(10))]
    # One item at a time per worker, not batches: the other worker ran all nine while item 0 took 1.5 s.
    assert sorted(order) == list(range(10)) and order[-1] == 0


def die_once(marker, item):
    if item == 2:
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return item
        os._exit(17)
    return item


def test_an_item_whose_worker_dies_runs_again_on_a_replacement(tmp_path):
    import threading
    # The replacement is forked by the caller's thread (never by a feeding one, whose fork would hand the child
    # the locks the caller's thread holds), once the caller's other threads allow it (an import finished).
    asked = []
    with _workers(2, before_fork=lambda: asked.append(threading.current_thread())) as workers:
        found = dict(workers.run(functools.partial(die_once, str(tmp_path / "died")), range(6)))
        assert (tmp_path / "died").exists() and workers.replaced == 1
        assert asked == [threading.main_thread()]
        again = dict(workers.run(square_where, range(20)))
    assert found == {i: i for i in range(6)}
    assert [again[i][0] for i in range(20)] == [i * i for i in range(20)]
    assert len({again[i][1] for i in again}) == 2   # both slots work afterwards


def always_die(item):
    if item == 1:
        os._exit(9)
    return item


def test_an_item_that_kills_every_worker_is_worker_lost_and_no_other_is():
    with _workers(2) as workers:
        found = dict(workers.run(always_die, range(5)))
        again = dict(workers.run(square_where, range(20)))   # the last dead worker is replaced by now
    assert isinstance(found[1], WorkerLost) and f"{RETRIES + 1} times" in str(found[1])
    assert {i: found[i] for i in (0, 2, 3, 4)} == {0: 0, 2: 2, 3: 3, 4: 4}
    assert [again[i][0] for i in range(20)] == [i * i for i in range(20)]
    assert len({again[i][1] for i in again}) == 2


def sleep_on_zero(item):
    if item == 0:
        time.sleep(600)
    return item


def test_a_caller_that_leaves_kills_the_running_workers_at_once_and_the_pool_goes_on():
    with _workers(2) as workers:
        results = workers.run(sleep_on_zero, list(range(4)))
        got = [next(results) for _ in range(3)]      # items 1-3 from one worker; item 0 sleeps on the other
        sleeping = [w.process for w in workers._workers if w.running == 0]
        leaving = time.perf_counter()
        results.close()                              # the caller stops (as a Ctrl-C would)
        left_after = time.perf_counter() - leaving
        again = dict(workers.run(square_where, range(4)))   # the killed one is replaced
    # Killed at once, not after the grace a worker told to stop gets (nor after its 600 s run).
    assert left_after < local_workers.JOIN_S
    assert sorted(index for index, _ in got) == [1, 2, 3]
    assert len(sleeping) == 1 and sleeping[0].exitcode == -signal.SIGKILL
    assert [again[i][0] for i in range(4)] == [0, 1, 4, 9]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_that_cannot_travel_runs_in_process_and_is_refused_on_workers(workers):
    unpicklable = lambda item, lock=__import__("threading").Lock(): item   # noqa: E731
    with RunPool(workers, mode="mono") as pool:
        if workers == 1:   # in this process nothing travels
            assert dict(pool.unordered(unpicklable, [7])) == {0: 7}
            return
        with pytest.raises(TypeError, match="pickle"):   # refused before anything runs, not swallowed
            dict(pool.unordered(unpicklable, [7]))
        assert dict(pool.unordered(abs, [-7])) == {0: 7}   # and the pool goes on


class Unreadable:
    """Pickles on a worker; reading it back raises."""

    def __reduce__(self):
        return (_refuse, ())


def _refuse():
    raise ValueError("cannot be read back")


def unreadable_on_one(item):
    return Unreadable() if item == 1 else item


def test_what_cannot_travel_is_its_items_error_not_a_hang():
    import threading
    items = [0, 1, threading.Lock(), 3]   # item 1's result cannot be read back; item 2 cannot be sent
    with RunPool(2, mode="mono") as pool:
        found = dict(pool.unordered(unreadable_on_one, items))
    assert sorted(found) == [0, 1, 2, 3] and found[0] == 0 and found[3] == 3
    assert isinstance(found[1], ValueError) and "cannot be read back" in str(found[1])
    assert isinstance(found[2], TypeError) and "pickle" in str(found[2])


def test_spawned_workers_where_there_is_no_fork(monkeypatch):
    monkeypatch.setattr(local_workers, "start_method", lambda: "spawn")
    with _workers(2) as workers:
        found = dict(workers.run(square_where, range(6)))
        spawned = {type(w.process).__name__ for w in workers._workers}
    assert spawned == {"SpawnProcess"}   # not forked ones that happen to give the same results
    assert [found[i][0] for i in range(6)] == [i * i for i in range(6)]


def test_workers_end_with_a_command_that_is_killed_outright():
    """SIGKILL leaves the command no chance to stop its workers: each sees its pipe close and exits (a forked
    worker closes its copies of the other workers' pipes, or they would keep one another waiting)."""
    script = textwrap.dedent("""
        import sys, time
        from evesc.execution.local_workers import LocalWorkers
        from evesc.execution.run_pool import _warm_worker
        import functools
        workers = LocalWorkers(3, functools.partial(_warm_worker, None, None, "mono"))
        print(" ".join(str(w.process.pid) for w in workers._workers), flush=True)
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 3
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_running(pid) for pid in pids):
        time.sleep(0.1)
    assert not any(_running(pid) for pid in pids)


def test_workers_whose_command_is_killed_mid_item_exit_without_a_traceback(tmp_path):
    """SIGKILL while both workers run an item: each finishes it, finds no one to send the result to, and
    exits quietly (it printed a BrokenPipeError traceback each)."""
    script = textwrap.dedent("""
        import functools, os, sys, time
        from evesc.execution.local_workers import LocalWorkers
        from evesc.execution.run_pool import _warm_worker
        folder = sys.argv[1]
        def held(item):
            open(os.path.join(folder, f"started-{item}"), "w").close()
            while not os.path.exists(os.path.join(folder, "go")):
                time.sleep(0.01)
            return item
        with LocalWorkers(2, functools.partial(_warm_worker, None, None, "mono")) as workers:
            for _ in workers.run(held, range(2)):
                pass
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not all((tmp_path / f"started-{i}").exists() for i in range(2)):
        assert proc.poll() is None and time.monotonic() < deadline, "the workers did not start their items"
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    (tmp_path / "go").touch()   # the items end now, with their command gone
    err = proc.stderr.read()    # to its end: once both workers, which hold the pipe too, have exited
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's exit may wait for a reaper that a container does not have)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not hasattr(os, "killpg"), reason="process groups")
def test_a_ctrl_c_ends_the_sweep_cleanly_with_the_rows_done(tmp_path):
    """`evesc sweep --workers 2` as a program, a terminal's Ctrl-C (SIGINT to the whole process group) while
    its workers run: exit 130, the rows done in runs.csv, no process of the group left and no temp folder."""
    script = textwrap.dedent("""
        import os, signal, sys, threading, time
        from evesc import cli

        def ctrl_c_after_the_first_row(rows):
            # A terminal's Ctrl-C (the whole group) once a row is done, however fast this machine is.
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                try:
                    with open(rows) as handle:
                        if len(handle.read().splitlines()) >= 2:
                            break
                except OSError:
                    pass
                time.sleep(0.05)
            os.killpg(0, signal.SIGINT)

        threading.Thread(target=ctrl_c_after_the_first_row, args=(os.path.join(sys.argv[1], "runs.csv"),),
                         daemon=True).start()
        sys.argv = ["evesc", "sweep", "scenarios/sine_with_dwell.toml", "--mode", "mono",
                    "--grid", "road.mu=" + ",".join(str(0.3 + 0.02 * k) for k in range(40)), "--workers", "2",
                    "--no-progress", "--out", sys.argv[1]]
        sys.exit(cli.main())
    """)
    temp = tmp_path / "tmp"
    temp.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "out")], cwd=ROOT, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(temp)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert err.strip().splitlines()[-1] == "evesc: interrupted"
    rows = (tmp_path / "out" / "runs.csv").read_text().splitlines()[1:]
    assert 1 <= len(rows) < 40                           # what the workers finished, kept
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):              # nothing of the command's group is left
        os.killpg(proc.pid, 0)
    assert [p.name for p in temp.iterdir()] == []


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity here")
def test_by_default_as_many_workers_as_cores_this_process_may_run_on():
    script = textwrap.dedent("""
        import os
        from evesc.execution.run_pool import RunPool
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})   # as `taskset -c 0` or a container's cpuset
        pool = RunPool()
        print(pool.workers, pool.in_process)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.stdout.split() == ["1", "True"], proc.stderr[-2000:]


def test_workers_are_forked_only_on_linux(monkeypatch):
    for platform, method in (("linux", "fork"), ("darwin", "spawn"), ("win32", "spawn")):
        monkeypatch.setattr(sys, "platform", platform)
        assert local_workers.start_method() == method
