"""The FMVSS 126 procedure on local worker processes and on a Dask cluster (run_pool.py) gives the serial
procedure's results bit for bit, in its order; the batches sent to a cluster cover every item once, and a
failing item is its own result, not the end."""

import json
import re

import numpy as np
import pytest

from evesc import cli
from evesc.execution.run_pool import MAX_BATCH, RunPool, batch_sizes
from evesc.procedures import fmvss126


def without_timings(value):
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k != "wall_time_s"}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


@pytest.mark.parametrize("where", ["local", "dask"])
def test_two_workers_give_the_serial_procedure_bit_for_bit(built_fmus, where, request):
    base = fmvss126.base_scenario()
    outcomes = {}
    pools = {"serial": {"workers": 1}, "pooled": {"workers": 2} if where == "local" else
             {"scheduler": request.getfixturevalue("dask_scheduler")}}
    for name, pool in pools.items():
        lines = []
        report, kept = fmvss126.run_procedure(base, mode="cosim", fmu_dir=built_fmus, amplitudes=[5, 6],
                                              log=lines.append, **pool)
        outcomes[name] = (report, kept, [re.sub(r"[0-9.]+ s wall", "", line) for line in lines])
    (serial, serial_kept, serial_log), (pooled, pooled_kept, pooled_log) = outcomes["serial"], outcomes["pooled"]
    # bitwise: JSON keeps every digit of a float
    assert json.dumps(without_timings(pooled)) == json.dumps(without_timings(serial))
    assert pooled_log == serial_log and len(serial_log) == 2 + 1 + 8
    assert sorted(pooled_kept) == sorted(serial_kept) == ["sis_left", "sis_right", "swd_off", "swd_on"]
    for name, result in serial_kept.items():
        for signal in ("yaw_rate", "ay", "steering_wheel_angle"):
            assert np.array_equal(pooled_kept[name][signal], result[signal])


def test_batches_cover_every_item_once_and_shrink_to_single_ones():
    for count, workers in ((1, 2), (16, 2), (120, 2), (7, 4)):
        sizes = batch_sizes(count, workers)
        assert sum(sizes) == count and max(sizes) <= MAX_BATCH and sizes[-1] == 1
        assert sizes == sorted(sizes, reverse=True)


def fails_on_three(item):
    if item == 3:
        raise ValueError(f"no {item}")
    return item * item


@pytest.mark.parametrize("where", ["in process", "local", "dask"])
def test_a_failing_item_is_its_result_and_the_order_is_kept(where, request):
    scheduler = request.getfixturevalue("dask_scheduler") if where == "dask" else None
    with RunPool(1 if where == "in process" else 2, scheduler, mode="mono") as pool:
        assert pool.in_process is (where == "in process")
        found = dict(pool.unordered(fails_on_three, list(range(6))))
        ordered = pool.ordered(fails_on_three, list(range(6)))
        assert [next(ordered) for _ in range(3)] == [0, 1, 4]
        with pytest.raises(ValueError, match="no 3"):
            next(ordered)
    assert sorted(found) == list(range(6)) and isinstance(found[3], ValueError)
    assert [found[i] for i in (0, 1, 2, 4, 5)] == [0, 1, 4, 16, 25]


def test_fmvss126_refuses_no_workers(capsys, tmp_path):
    assert cli.main(["fmvss126", "--workers", "0", "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip().endswith("--workers 0: expected 1 or more")
