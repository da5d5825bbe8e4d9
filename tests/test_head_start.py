"""The head start of a local cluster (procedures/head_start.py): it runs the first items while the cluster
starts, the cluster runs the rest, every item once; an item it dies running runs again on the cluster, before
or after the cluster is ready; an interrupted pool kills it instead of waiting for its run."""

import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import cloudpickle
import pytest

from evesc.procedures import head_start
from evesc.procedures.run_pool import RunPool

cloudpickle.register_pickle_by_value(sys.modules[__name__])   # as the sweep's tests: pickled whole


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


def in_head_start() -> bool:
    return multiprocessing.current_process().name == "evesc-head-start"


def slow_square(item):
    time.sleep(0.2)
    return item * item, os.getpid(), in_head_start()


ITEMS = 20   # 4 s of them one after another: far longer than a cluster takes to start, even on a slow machine


def test_the_head_start_runs_the_first_items_and_the_cluster_the_rest():
    with RunPool(2, mode="mono") as pool:
        found = dict(pool.unordered(slow_square, list(range(ITEMS))))
        ran_ahead = pool.head_start_items
    assert sorted(found) == list(range(ITEMS))
    assert [found[i][0] for i in range(ITEMS)] == [i * i for i in range(ITEMS)]
    ahead = [i for i in range(ITEMS) if found[i][2]]
    # The first items, one process; the cluster (0.2 s at least to start) ran the others on its workers.
    assert ahead == list(range(len(ahead))) and len(ahead) == ran_ahead >= 1
    assert len({found[i][1] for i in ahead}) == 1
    assert len(ahead) < ITEMS and not any(found[i][2] for i in range(len(ahead), ITEMS))


def test_a_second_call_runs_on_the_cluster_only():
    with RunPool(2, mode="mono") as pool:
        first = dict(pool.unordered(slow_square, [1, 2]))
        second = dict(pool.unordered(slow_square, [3, 4, 5]))
    assert [first[i][0] for i in (0, 1)] == [1, 4]
    assert [second[i][0] for i in (0, 1, 2)] == [9, 16, 25] and not any(second[i][2] for i in (0, 1, 2))


def die_in_head_start(item):
    if in_head_start():
        os._exit(3)
    return item + 100, in_head_start()


def test_an_item_the_head_start_dies_on_before_the_cluster_is_ready_runs_on_the_cluster():
    with RunPool(2, mode="mono") as pool:
        found = dict(pool.unordered(die_in_head_start, list(range(5))))
        assert pool.head_start_items == 0           # it died on its first item, which went back to the cluster
    assert found == {i: (i + 100, False) for i in range(5)}


def die_once_the_cluster_runs(marker, item):
    """In the head start: wait until the cluster has run an item (the marker), then die. On the cluster:
    mark and answer."""
    if in_head_start():
        for _ in range(6000):
            if os.path.exists(marker):
                os._exit(3)
            time.sleep(0.01)
        return "the cluster never ran an item"
    Path(marker).touch()
    return item + 100


def test_an_item_the_head_start_dies_on_after_the_cluster_is_ready_runs_on_the_cluster(tmp_path):
    import functools
    task = functools.partial(die_once_the_cluster_runs, str(tmp_path / "cluster_ran"))
    with RunPool(2, mode="mono") as pool:
        found = dict(pool.unordered(task, list(range(5))))
        assert pool.head_start_items == 1           # item 0: taken, lost, run again by the cluster
    assert found == {i: i + 100 for i in range(5)}


def sleep_in_head_start(item):
    if in_head_start():
        time.sleep(600)
    return item


def test_an_interrupted_pool_kills_the_head_start_instead_of_waiting_for_its_run():
    pool = RunPool(2, mode="mono")
    with pool:
        ahead = pool.head_start
        results = pool.unordered(sleep_in_head_start, list(range(4)))
        got = [next(results) for _ in range(3)]      # items 1-3 from the cluster; item 0 sleeps ahead
        results.close()                              # the caller stops (as a Ctrl-C would)
        leaving = time.perf_counter()
    # Killed at once, not after the grace a process told to stop gets (nor after its 600 s run).
    assert time.perf_counter() - leaving < head_start.JOIN_S
    assert sorted(index for index, _ in got) == [1, 2, 3]
    assert not ahead.process.is_alive() and ahead.process.exitcode == -9


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_that_cannot_travel_runs_in_process_and_is_refused_by_dask_not_ahead(workers):
    unpicklable = lambda item, lock=__import__("threading").Lock(): item   # noqa: E731
    with RunPool(workers, mode="mono") as pool:
        if workers == 1:   # in this process nothing travels
            assert dict(pool.unordered(unpicklable, [7])) == {0: 7}
            return
        with pytest.raises(Exception, match="(?i)pickle|serial"):   # Dask's refusal, not swallowed ahead
            dict(pool.unordered(unpicklable, [7]))
        assert pool.head_start_items == 0


def test_a_cluster_start_cut_short_keeps_what_the_head_start_finished(monkeypatch):
    def start_then_interrupted(pool):
        time.sleep(1.0)            # the head start finishes a few 0.2 s items meanwhile
        raise KeyboardInterrupt
    monkeypatch.setattr(RunPool, "_start_local", start_then_interrupted)
    got = []
    with pytest.raises(KeyboardInterrupt):
        with RunPool(2, mode="mono") as pool:
            for index, value in pool.unordered(slow_square, list(range(12))):
                got.append((index, value[0]))   # a sweep writes its row here
    assert got and got == [(i, i * i) for i in range(len(got))]


def test_a_ctrl_c_while_the_cluster_starts_ends_the_sweep_cleanly_with_the_rows_done(tmp_path):
    """`evesc sweep --workers 2` as a program, a terminal's Ctrl-C (SIGINT to the whole process group) while the
    cluster starts: exit 130, the rows the head start finished in runs.csv, no process of the group left and no
    temp folder."""
    import subprocess
    import textwrap
    script = textwrap.dedent("""
        import os, signal, sys, time
        from evesc import cli
        from evesc.procedures.run_pool import RunPool
        original = RunPool._start_local
        def start_late(pool):
            time.sleep(2.0)                        # the head start finishes a few 0.2 s runs meanwhile
            os.killpg(0, signal.SIGINT)            # a terminal's Ctrl-C: the whole group
            time.sleep(30.0)
            return original(pool)
        RunPool._start_local = start_late
        sys.argv = ["evesc", "sweep", "scenarios/sine_with_dwell.toml", "--mode", "mono", "--set", "duration=1",
                    "--grid", "road.mu=" + ",".join(str(0.3 + 0.02 * k) for k in range(30)), "--workers", "2",
                    "--no-progress",
                    "--out", sys.argv[1]]
        sys.exit(cli.main())
    """)
    temp = tmp_path / "tmp"
    temp.mkdir()
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "out")], cwd=root, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(temp)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert err.strip().splitlines()[-1] == "evesc: interrupted"
    rows = (tmp_path / "out" / "runs.csv").read_text().splitlines()[1:]
    assert 1 <= len(rows) < 30                           # what the head start finished, kept
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):              # nothing of the command's group is left
        os.killpg(proc.pid, 0)
    assert [p.name for p in temp.iterdir()] == []


class Unreadable:
    """Pickles in the head start; reading it back raises."""

    def __reduce__(self):
        return (_refuse, ())


def _refuse():
    raise ValueError("cannot be read back")


def unreadable_ahead(item):
    return Unreadable() if in_head_start() else item


def test_a_result_that_cannot_be_read_back_is_its_items_error_not_a_hang():
    with RunPool(2, mode="mono") as pool:
        found = dict(pool.unordered(unreadable_ahead, list(range(3))))
    assert sorted(found) == [0, 1, 2]
    assert isinstance(found[0], ValueError) and "cannot be read back" in str(found[0])
    # The head start took item 0 at once, and perhaps the others before the cluster was ready.
    assert all(found[i] == i or isinstance(found[i], ValueError) for i in (1, 2))
