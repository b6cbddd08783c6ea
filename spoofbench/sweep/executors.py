"""Where a sweep's tasks run: this process, local worker processes, or a Dask cluster.

An executor runs one function over many payloads and yields ``(index, result)`` as each
finishes, so the sweep writes every cell the moment it exists (a kill loses only the
tasks in flight). The tasks are independent and deterministic (:mod:`spoofbench.sweep.
cells`), so which executor ran them, and in which order, changes no byte of a result.

- :class:`SerialExecutor` — one worker: everything in this process.
- :class:`LocalExecutor` — the default: forked worker processes (every core unless told
  otherwise). They are forked once the parent has built the clean episodes, so they
  inherit them instead of building their own; on Linux each worker dies with the sweep
  (``PR_SET_PDEATHSIG``), so a SIGKILLed sweep leaves no worker behind.
- :class:`DaskExecutor` — ``--executor dask``: a ``dask.distributed`` scheduler at
  ``--scheduler ADDRESS``, or a LocalCluster of ``workers`` processes (one thread each).
  Its workers build what they need themselves (the trajectory cache on their disk).
  Dask is an optional extra (``pip install 'spoofbench[dask]'``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from spoofbench.errors import ConfigError, one_line

#: Executor names of ``--executor``.
EXECUTORS: tuple[str, ...] = ("local", "dask")
#: Seconds to wait for a Dask scheduler to answer before giving up (fail fast).
CONNECT_TIMEOUT_S = 5.0
#: How to get Dask, in every message that needs it.
DASK_HINT = "install it with pip install 'spoofbench[dask]'"


class SerialExecutor:
    """Every task here, one after another."""

    name = "serial"
    shares_memory = True

    def __init__(self) -> None:
        self.workers = 1

    def run(self, func: Callable[[Any], Any], payloads: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for i, payload in enumerate(payloads):
            yield i, func(payload)

    def close(self) -> None:
        pass


def _die_with_parent() -> None:
    """A worker's initialiser: on Linux, ask the kernel to SIGKILL it when the sweep dies;
    ignore Ctrl-C (the sweep handles it and stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class LocalExecutor:
    """Forked worker processes; results in the order they finish."""

    name = "local"
    shares_memory = True

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None

    def _start(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_die_with_parent,
            )
        return self._pool

    def run(self, func: Callable[[Any], Any], payloads: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if not payloads:
            return
        pool = self._start()
        futures = {pool.submit(func, p): i for i, p in enumerate(payloads)}
        try:
            for future in cf.as_completed(futures):
                try:
                    result = future.result()
                except cf.process.BrokenProcessPool:
                    raise ConfigError(
                        "a sweep worker process died (killed, or out of memory); rerun the "
                        "same command to resume: finished cells are kept"
                    ) from None
                yield futures[future], result
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:  # a task still running is not waited for
            if proc.is_alive():
                proc.kill()
        for proc in processes:
            proc.join(timeout=5)


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ConfigError(
            f"--executor dask needs dask.distributed, which is not installed; {DASK_HINT}"
        ) from None
    return distributed


class DaskExecutor:
    """A Dask client: on the scheduler at ``address``, or on a LocalCluster."""

    name = "dask"
    shares_memory = False

    def __init__(self, workers: int, address: str | None = None) -> None:
        distributed = _distributed()
        self.address = address
        self._cluster = None
        if address:
            try:
                self.client = distributed.Client(address, timeout=f"{CONNECT_TIMEOUT_S:g}s")
            except Exception as exc:  # noqa: BLE001 (OSError, TimeoutError, ValueError…)
                raise ConfigError(
                    f"--scheduler {address}: no Dask scheduler answered within "
                    f"{CONNECT_TIMEOUT_S:g} s ({one_line(exc)}); check the address and that "
                    "the scheduler runs, or leave --scheduler out for a local cluster"
                ) from None
        else:
            self._cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self.client = distributed.Client(self._cluster)
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))

    def run(self, func: Callable[[Any], Any], payloads: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if not payloads:
            return
        distributed = _distributed()
        futures = [self.client.submit(func, p, pure=False) for p in payloads]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future in distributed.as_completed(futures):
                yield index[future.key], future.result()
        finally:
            self.client.cancel(futures)

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(name: str, workers: int | None, scheduler: str | None = None) -> Any:
    """The executor ``--executor name`` asks for, with ``workers`` processes (default:
    every core)."""
    if name not in EXECUTORS:
        raise ConfigError(f"--executor {name!r}: give one of {', '.join(EXECUTORS)}")
    if scheduler and name != "dask":
        raise ConfigError("--scheduler is for --executor dask; add --executor dask")
    n = workers or os.cpu_count() or 1
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"--workers must be a positive integer, got {workers!r}")
    if name == "dask":
        return DaskExecutor(n, scheduler)
    return SerialExecutor() if n == 1 else LocalExecutor(n)
