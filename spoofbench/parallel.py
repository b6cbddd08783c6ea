"""Run independent tasks over forked worker processes that inherit their inputs, with a
time limit per task and no hang when a worker dies.

The main job's tasks (build an episode, judge a detector) read large in-memory inputs
(cached trajectories, hours of calibration tables). Forking hands those to the workers
without pickling them; only each task's result travels back. Tasks are independent and
seeded by their own inputs, so the results do not depend on the number of workers. Where
fork is unavailable (or one worker is asked for), the tasks run here, one after another.

Why not ``multiprocessing.Pool``: a pool whose worker is killed (``os._exit``, a
segfault, the OOM killer) waits for its result forever, and it cannot stop one task
that runs too long. Here each worker is watched: a task past its limit has its worker
killed, a worker that dies has its task reported, and in both cases a fresh worker takes
the remaining tasks (docs/evaluation.md, 'Failure isolation').

In-process (the serial path) a limit is a ``SIGALRM`` timer (:func:`time_limit`): it
stops Python code that runs past it, sleeps included, but not code blocked inside a C
call that never returns to the interpreter, nor a task that catches ``BaseException``;
and nothing in-process survives a hard crash of the process itself.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from multiprocessing.connection import Connection, wait
from typing import Any, TypeVar

from tqdm import tqdm

S = TypeVar("S")
R = TypeVar("R")

#: What the forked workers read: (task function, shared inputs). Set only inside fork_map.
_JOB: tuple[Callable[[Any, int], Any], Any] | None = None

#: ``on_failure(index, reason)``: the result of a task that timed out or whose worker died.
OnFailure = Callable[[int, str], Any]


class TimeLimitExceeded(BaseException):  # noqa: N818 (reads as what happened)
    """A task ran past its limit in-process. A ``BaseException``, so that a task's own
    ``except Exception`` (a detector trapping its errors) does not swallow it. ``limit``
    is the :class:`Limit` that ran out (an outer one may end inside an inner block)."""

    def __init__(self, limit: Limit) -> None:
        super().__init__(f"timed out after {limit.seconds:g} s")
        self.limit = limit


class Limit:
    """What :func:`time_limit` yields: compare ``exc.limit is limit`` to tell whose it was."""

    def __init__(self, seconds: float | None) -> None:
        self.seconds = math.inf if seconds is None else float(seconds)


class WorkerDied(RuntimeError):
    """A task's worker process died or ran past its limit and no ``on_failure`` was given."""


@contextmanager
def time_limit(seconds: float | None) -> Iterator[Limit]:
    """Raise :class:`TimeLimitExceeded` in this block once ``seconds`` have passed.

    A ``SIGALRM`` timer, so only in the main thread of a POSIX process (elsewhere the
    block runs unlimited; callers check the elapsed time afterwards). Nests: an outer
    limit that ends sooner still applies, and it is re-armed, less the time spent here,
    when the block ends.
    """
    limit = Limit(seconds)
    usable = (
        math.isfinite(limit.seconds)
        and hasattr(signal, "setitimer")
        and threading.current_thread() is threading.main_thread()
    )
    if not usable:
        yield limit
        return
    outer_left, _ = signal.getitimer(signal.ITIMER_REAL)
    if outer_left and outer_left <= limit.seconds:
        yield limit  # the outer limit ends first and is still armed
        return

    def alarm(signum: int, frame: Any) -> None:
        raise TimeLimitExceeded(limit)

    started = time.monotonic()
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, max(limit.seconds, 1e-6))
    try:
        yield limit
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
        if outer_left:
            left = outer_left - (time.monotonic() - started)
            signal.setitimer(signal.ITIMER_REAL, max(left, 1e-6))


def _limits(timeout_s: float | Sequence[float | None] | None, n: int) -> list[float | None]:
    if timeout_s is None or isinstance(timeout_s, int | float):
        return [None if timeout_s is None else float(timeout_s)] * n
    limits = [None if t is None else float(t) for t in timeout_s]
    if len(limits) != n:
        raise ValueError(f"timeout_s has {len(limits)} limits for {n} tasks")
    return limits


def _timed_out(index: int, limit: float, on_failure: OnFailure | None) -> Any:
    reason = f"timed out after {limit:g} s"
    if on_failure is None:
        raise WorkerDied(f"task {index} {reason}")
    return on_failure(index, reason)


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
    timeout_s: float | Sequence[float | None] | None = None,
    on_failure: OnFailure | None = None,
) -> list[R]:
    """``[func(shared, i) for i in range(n_tasks)]``, over up to ``workers`` processes.

    ``order`` is the order the tasks are started in (the costliest first keeps a worker
    from starting the longest task last); the results are in index order regardless.
    ``timeout_s`` (one limit for every task, or one per task; None: none) bounds each
    task from its start. A task past its limit, or whose worker dies, gets
    ``on_failure(index, reason)`` as its result (``reason``: ``"timed out after 5 s"``,
    ``"its worker process died (signal 11)"``); without ``on_failure`` it raises
    :class:`WorkerDied`. An exception raised by ``func`` itself propagates, as in a loop.
    """
    global _JOB
    bar = {"desc": desc, "unit": unit, "total": n_tasks, "disable": not progress, "leave": False}
    workers = min(workers, n_tasks)
    started = list(range(n_tasks)) if order is None else list(order)
    if sorted(started) != list(range(n_tasks)):
        raise ValueError(f"order must be a permutation of range({n_tasks}), got {started}")
    limits = _limits(timeout_s, n_tasks)
    if (
        workers <= 1
        or "fork" not in multiprocessing.get_all_start_methods()
        or multiprocessing.current_process().daemon  # a daemon may not have children
    ):
        return [_here(func, shared, i, limits[i], on_failure) for i in tqdm(range(n_tasks), **bar)]
    _JOB = (func, shared)
    try:
        with tqdm(**bar) as shown:
            done = _supervise(started, workers, limits, on_failure, shown.update)
        return [done[i] for i in range(n_tasks)]
    finally:
        _JOB = None


def _here(
    func: Callable[[S, int], R],
    shared: S,
    index: int,
    limit: float | None,
    on_failure: OnFailure | None,
) -> R:
    """One task in this process, stopped by :func:`time_limit` (and checked after it, where
    no timer can run)."""
    start = time.monotonic()
    try:
        with time_limit(limit) as mine:
            result = func(shared, index)
    except TimeLimitExceeded as exc:
        if exc.limit is not mine:
            raise
        return _timed_out(index, limit or 0.0, on_failure)
    if limit is not None and time.monotonic() - start > limit:
        return _timed_out(index, limit, on_failure)
    return result


# -- the watched workers -------------------------------------------------------------------


def _worker(conn: Connection) -> None:
    """A worker's loop: take a task index, send back ``(ok, value)``; None ends it."""
    # Ctrl-C reaches the whole process group: the parent handles it and ends the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    assert _JOB is not None
    func, shared = _JOB
    while True:
        index = conn.recv()
        if index is None:
            return
        try:
            message: tuple[bool, Any] = (True, func(shared, index))
        except BaseException as exc:  # noqa: BLE001 (handed to the parent to raise)
            message = (False, exc)
        try:
            conn.send(message)
        except Exception as exc:  # an unpicklable result or exception
            conn.send((False, RuntimeError(f"task {index}: cannot send its result: {exc}")))


class _Worker:
    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child,), daemon=True)
        self.proc.start()
        child.close()
        self.task: int | None = None
        self.deadline = math.inf

    def give(self, index: int, limit: float | None) -> None:
        self.task = index
        self.deadline = math.inf if limit is None else time.monotonic() + limit
        self.conn.send(index)

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()
        self.conn.close()


def _death(proc: Any) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return f"its worker process died ({signal.Signals(-code).name})"
        except ValueError:
            return f"its worker process died (signal {-code})"
    return f"its worker process died (exit code {code})"


def _supervise(
    started: Sequence[int],
    workers: int,
    limits: Sequence[float | None],
    on_failure: OnFailure | None,
    advance: Callable[[int], Any],
) -> dict[int, Any]:
    ctx = multiprocessing.get_context("fork")
    pending = deque(started)
    done: dict[int, Any] = {}
    pool: list[_Worker] = []
    try:
        while pending or any(w.task is not None for w in pool):
            # One worker per pending task, up to ``workers`` (an idle one takes the next).
            while len(pool) < workers and sum(w.task is None for w in pool) < len(pending):
                pool.append(_Worker(ctx))
            for w in pool:
                if w.task is None and pending:
                    index = pending.popleft()
                    w.give(index, limits[index])
            busy = [w for w in pool if w.task is not None]
            now = time.monotonic()
            wait_s = max(0.0, min(w.deadline for w in busy) - now)
            ready = wait(
                [w.conn for w in busy] + [w.proc.sentinel for w in busy],
                timeout=None if math.isinf(wait_s) else wait_s,
            )
            for w in busy:
                index = w.task
                assert index is not None
                failure: str | None = None
                if w.conn in ready or w.proc.sentinel in ready:
                    try:
                        ok, value = w.conn.recv()
                    except (EOFError, OSError):
                        w.proc.join()
                        failure = _death(w.proc)
                    else:
                        if not ok:
                            raise value
                        done[index] = value
                        w.task = None
                        advance(1)
                        continue
                elif time.monotonic() >= w.deadline:
                    failure = f"timed out after {limits[index]:g} s"
                else:
                    continue
                w.kill()
                pool.remove(w)
                if on_failure is None:
                    raise WorkerDied(f"task {index}: {failure}")
                done[index] = on_failure(index, failure)
                advance(1)
        for w in pool:
            w.conn.send(None)
        for w in pool:
            w.proc.join(timeout=5)
    finally:
        for w in pool:  # Ctrl-C, a task's exception: no worker outlives the call
            w.kill()
    return done
