"""Run independent tasks over forked worker processes that inherit their inputs.

The main job's tasks (build an episode, judge a detector) read large in-memory inputs
(cached trajectories, hours of calibration tables). Forking hands those to the workers
without pickling them; only each task's result travels back. Tasks are independent and
seeded by their own inputs, so the results do not depend on the number of workers. Where
fork is unavailable (or one worker is asked for), the tasks run here, one after another.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from tqdm import tqdm

S = TypeVar("S")
R = TypeVar("R")

#: What the forked workers read: (task function, shared inputs). Set only inside fork_map.
_JOB: tuple[Callable[[Any, int], Any], Any] | None = None


def _run_task(index: int) -> Any:
    assert _JOB is not None
    func, shared = _JOB
    return func(shared, index)


def fork_map(
    func: Callable[[S, int], R],
    shared: S,
    n_tasks: int,
    *,
    workers: int,
    desc: str = "",
    unit: str = "task",
    progress: bool = False,
    order: Sequence[int] | None = None,
) -> list[R]:
    """``[func(shared, i) for i in range(n_tasks)]``, over up to ``workers`` processes.

    ``order`` is the order the tasks are started in (the costliest first keeps a worker
    from starting the longest task last); the results are in index order regardless.
    """
    global _JOB
    bar = {"desc": desc, "unit": unit, "total": n_tasks, "disable": not progress, "leave": False}
    workers = min(workers, n_tasks)
    started = list(range(n_tasks)) if order is None else list(order)
    if sorted(started) != list(range(n_tasks)):
        raise ValueError(f"order must be a permutation of range({n_tasks}), got {started}")
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [func(shared, i) for i in tqdm(range(n_tasks), **bar)]
    _JOB = (func, shared)
    try:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            done = dict(zip(started, tqdm(pool.imap(_run_task, started), **bar), strict=True))
        return [done[i] for i in range(n_tasks)]
    finally:
        _JOB = None
