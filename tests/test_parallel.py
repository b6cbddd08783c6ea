"""fork_map: results in index order whatever order the tasks start in."""

from __future__ import annotations

import os

import pytest

from spoofbench.parallel import fork_map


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
