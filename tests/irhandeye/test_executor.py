"""Tests of irhandeye.executor: the same results in task order whatever the executor and the workers."""

import os

import pytest

from irhandeye.calib.errors import HandeyeError
from irhandeye.executor import map_tasks


def square_and_pid(x):
    return x * x, os.getpid()


def test_local_results_are_in_task_order_whatever_the_workers_and_weights():
    tasks = list(range(12))
    seen = []
    one = map_tasks(square_and_pid, tasks, jobs=1, on_result=lambda d, n: seen.append((d, n)))
    assert [r[0] for r in one] == [x * x for x in tasks]
    assert {r[1] for r in one} == {os.getpid()}               # jobs=1 runs here
    assert seen == [(k, 12) for k in range(1, 13)]
    two = map_tasks(square_and_pid, tasks, jobs=2, weights=[x % 3 for x in tasks])
    assert [r[0] for r in two] == [r[0] for r in one]
    assert os.getpid() not in {r[1] for r in two}
    assert map_tasks(square_and_pid, [], jobs=2) == []


def test_bad_arguments_are_handeye_errors():
    with pytest.raises(HandeyeError, match="executor: expected one of local, ray"):
        map_tasks(square_and_pid, [1], executor="dask")
    with pytest.raises(HandeyeError, match="jobs"):
        map_tasks(square_and_pid, [1], jobs=-1)
    with pytest.raises(HandeyeError, match="address: only with executor 'ray'"):
        map_tasks(square_and_pid, [1], address="auto")
    with pytest.raises(HandeyeError, match="weights"):
        map_tasks(square_and_pid, [1, 2], weights=[1.0])


# Ray: tests/irhandeye/test_cli_simulate.py::test_ray_executor_equals_the_local_one_trial_by_trial starts a
# local Ray instance (about 8 s) and compares a whole simulation with the local pool's.
