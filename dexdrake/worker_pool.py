"""Worker processes that are replaced by fresh ones after a fixed number of tasks.

Drake 1.51's Python bindings keep part of every diagram built (~1 MB a lift trial's scene, ~160 MB a
whole pipeline), so a long-lived worker grows by gigabytes; `dexdrake evaluate` and the task table run
their trials in processes that give that memory back. `concurrent.futures.ProcessPoolExecutor`'s own
``max_tasks_per_child`` cannot be used for it on Python 3.11-3.13: once a worker exits at its limit
while tasks are queued, the executor may never start its replacement and every queued task waits
forever (CPython gh-115634; measured here: the task table stopped after its first 10 trials). A
`RecyclingPool` instead retires its whole executor after ``workers * tasks_per_worker`` submissions:
the next submission first waits for the old executor's tasks, then starts a new one (spawned processes,
which run ``initializer(*initargs)`` first). The cost is the old executor's tail: its last tasks run
on fewer workers than the pool has.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing


class RecyclingPool:
    """``submit`` and ordered ``map`` on spawned worker processes, replaced every ``workers *
    tasks_per_worker`` tasks (module docstring). A context manager; ``close`` waits for every task."""

    def __init__(self, workers: int, tasks_per_worker: int, initializer=None, initargs: tuple = ()):
        if int(workers) < 1 or int(tasks_per_worker) < 1:
            raise ValueError(f"workers and tasks_per_worker must be >= 1, got {workers} and {tasks_per_worker}")
        self.workers = int(workers)
        self.limit = self.workers * int(tasks_per_worker)
        self._initializer, self._initargs = initializer, tuple(initargs)
        self._context = multiprocessing.get_context("spawn")
        self._executor = None
        self._submitted = 0
        # Executors started so far (the first included): what a test or a log can count.
        self.generations = 0

    def submit(self, function, *args) -> concurrent.futures.Future:
        """``function(*args)`` on a worker; after ``limit`` tasks on the current executor, a fresh one
        (this call waits for the old one's tasks first)."""
        if self._executor is not None and self._submitted >= self.limit:
            self._executor.shutdown(wait=True)
            self._executor = None
        if self._executor is None:
            self._executor = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=self._context, initializer=self._initializer,
                initargs=self._initargs)
            self._submitted = 0
            self.generations += 1
        self._submitted += 1
        return self._executor.submit(function, *args)

    def map(self, function, jobs):
        """``function(job)`` for each job, yielded in the jobs' order as they finish; one executor's
        worth of jobs is submitted at a time."""
        jobs = list(jobs)
        for start in range(0, len(jobs), self.limit):
            futures = [self.submit(function, job) for job in jobs[start:start + self.limit]]
            for future in futures:
                yield future.result()

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self) -> "RecyclingPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
