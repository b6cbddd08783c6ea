"""fork_map: results in index order whatever order the tasks start in; time limits,
hard worker deaths and Ctrl-C never hang it."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time

import pytest

from spoofbench.parallel import TimeLimitExceeded, WorkerDied, fork_map, time_limit


def _task(shared: list[int], index: int) -> tuple[int, int]:
    return shared[index] * 10, os.getpid()


@pytest.mark.parametrize("workers", [1, 2])
def test_results_are_in_index_order_for_any_start_order(workers):
    shared = [3, 1, 4, 1, 5]
    got = fork_map(_task, shared, 5, workers=workers, order=[4, 0, 3, 1, 2])
    assert [value for value, _ in got] == [30, 10, 40, 10, 50]
    if workers == 2:
        assert all(pid != os.getpid() for _, pid in got)  # really forked


def test_an_order_that_is_not_a_permutation_is_refused():
    with pytest.raises(ValueError, match="permutation of range"):
        fork_map(_task, [1, 2], 2, workers=2, order=[0, 0])


def _hostile(shared: None, index: int) -> int:
    """Task 1 hangs, task 2 exits hard, task 3 segfaults; the others return 10 x index."""
    if index == 1:
        time.sleep(60)
    if index == 2:
        os._exit(3)
    if index == 3:
        os.kill(os.getpid(), signal.SIGSEGV)
    return index * 10


def test_a_hung_or_dead_worker_is_reported_and_the_others_finish():
    start = time.monotonic()
    got = fork_map(
        _hostile, None, 6, workers=2, timeout_s=1.0, on_failure=lambda i, why: f"{i}: {why}"
    )
    assert time.monotonic() - start < 20
    assert got == [
        0,
        "1: timed out after 1 s",
        "2: its worker process died (exit code 3)",
        "3: its worker process died (SIGSEGV)",
        40,
        50,
    ]
    assert multiprocessing.active_children() == []
    with pytest.raises(WorkerDied, match="task 2: its worker process died"):
        fork_map(_hostile, None, 3, workers=2, order=[2, 0, 1], timeout_s=[None, 1.0, None])


def _sleepy(shared: None, index: int) -> int:
    if index == 1:
        time.sleep(60)
    return index


def test_the_serial_path_stops_a_task_with_an_alarm():
    start = time.monotonic()
    got = fork_map(_sleepy, None, 3, workers=1, timeout_s=0.5, on_failure=lambda i, why: why)
    assert got == [0, "timed out after 0.5 s", 2]
    assert time.monotonic() - start < 10


def test_nested_time_limits_tell_whose_limit_ran_out():
    with pytest.raises(TimeLimitExceeded) as caught, time_limit(0.3) as outer:
        try:
            with time_limit(5.0):  # the outer one ends first
                time.sleep(2)
        except TimeLimitExceeded as exc:
            assert exc.limit is outer
            raise
    assert caught.value.limit is outer
    with time_limit(5.0) as outer:
        with pytest.raises(TimeLimitExceeded) as inner, time_limit(0.2) as mine:
            time.sleep(2)
        assert inner.value.limit is mine
        time.sleep(0.1)  # the outer limit is re-armed, not fired


def _interrupted(shared: None, index: int) -> int:
    if index == 0:
        raise KeyboardInterrupt
    time.sleep(60)
    return index


def test_ctrl_c_in_a_task_ends_every_worker():
    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        fork_map(_interrupted, None, 3, workers=2)
    assert time.monotonic() - start < 20
    assert multiprocessing.active_children() == []
