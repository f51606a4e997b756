"""dexdrake.worker_pool.RecyclingPool: tasks in spawned workers that are replaced after a fixed number of
tasks, with work queued beyond it (where ProcessPoolExecutor's max_tasks_per_child hangs on 3.11)."""

from __future__ import annotations

import os

import pytest

from dexdrake.worker_pool import RecyclingPool


def _initialise(path):
    with open(path, "a", encoding="utf-8") as stream:
        stream.write(f"{os.getpid()}\n")


def _pid_and_square(value):
    return os.getpid(), value * value


def test_queued_work_runs_on_fresh_workers_every_few_tasks(tmp_path):
    started = tmp_path / "initialised.txt"
    # One worker, two tasks each, seven tasks queued at once: the CPython executor with
    # max_tasks_per_child=2 runs two and then waits forever (gh-115634).
    with RecyclingPool(1, 2, initializer=_initialise, initargs=(str(started),)) as pool:
        results = list(pool.map(_pid_and_square, range(7)))
    assert [square for _, square in results] == [k * k for k in range(7)]  # in the jobs' order
    pids = [pid for pid, _ in results]
    assert [len(set(pids[k:k + 2])) for k in range(0, 7, 2)] == [1, 1, 1, 1]  # two tasks per process
    assert len(set(pids)) == 4 and pool.generations == 4 and os.getpid() not in pids
    assert sorted(map(int, started.read_text().split())) == sorted(set(pids))  # each ran the initializer

    # submit: the limit counts tasks per executor, whatever mix of submit and map came before.
    with RecyclingPool(2, 1) as pool:
        futures = [pool.submit(_pid_and_square, k) for k in range(5)]
        assert [f.result()[1] for f in futures] == [0, 1, 4, 9, 16] and pool.generations == 3


def test_a_pool_needs_a_worker_and_a_task_each():
    with pytest.raises(ValueError, match="must be >= 1"):
        RecyclingPool(0, 10)
    with pytest.raises(ValueError, match="must be >= 1"):
        RecyclingPool(2, 0)
