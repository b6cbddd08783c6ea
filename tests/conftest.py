"""Shared fixtures: short scenario specs, one private trajectory cache per test run, and
what lets the suite run on two pytest-xdist workers (``-n 2 --dist loadscope``).

The cache: every test and every ``spoofbench`` subprocess of a run reads and writes one
private trajectory cache (also ``$SPOOFBENCH_CACHE``), shared by the run's xdist workers,
so each (scenario, seed) is simulated once per run and nothing comes from, or goes to,
the user's cache (its key does not cover unversioned code changes, see
spoofbench.world.cache). Parallel builders of one key are harmless (atomic writes).

Under xdist, ``--dist loadscope`` gives each module (each class, where a module has test
classes) to one worker, so a module's expensive fixtures are built once; a test marked
``alone`` runs while no other worker runs a test (wall-clock limits, signal timing).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from spoofbench.catalog import catalog_dir


def short_spec(folder: Path, name: str, duration_s: float) -> Path:
    """A copy of a catalog scenario with a shorter duration (fast simulation in tests)."""
    text = (catalog_dir("envs") / f"{name}.toml").read_text()
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s}", text)
    assert n == 1, f"{name}.toml has no top-level duration_s"
    path = folder / f"{name}-short.toml"
    path.write_text(text)
    return path


def _run_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary folder of this test run: under xdist, the one above every worker's own
    (each worker's basetemp is ``<run>/popen-gwN``)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session", autouse=True)
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The run's trajectory cache, also as ``$SPOOFBENCH_CACHE`` for every test (autouse:
    a test that passes no cache, and the CLI it starts, use it too)."""
    path = _run_root(tmp_path_factory) / "trajectory-cache"
    path.mkdir(exist_ok=True)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SPOOFBENCH_CACHE", str(path))
        yield path


@pytest.fixture(scope="session")
def highway_short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Each worker writes its own copy; the cache key hashes the content, so all share.
    return short_spec(tmp_path_factory.mktemp("specs"), "highway", 20)


@pytest.fixture
def interruptible() -> Iterator[None]:
    """Subprocesses take Ctrl-C as a terminal gives it: a test process started in the
    background may ignore SIGINT, and an ignored signal stays ignored in its children, so
    a handler is set here (exec gives the child the default, which Python turns into
    ``KeyboardInterrupt``)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


# -- parallel runs (pytest-xdist) -------------------------------------------------------------


class _Turns:
    """A test marked ``alone`` runs while no other worker runs one: every test holds a
    shared lock from setup to teardown, an ``alone`` test an exclusive one. A gate taken
    before either keeps the shared holders from starving the exclusive one."""

    def __init__(self, folder: Path) -> None:
        flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC
        self.gate = os.open(folder / "alone.gate", flags, 0o600)
        self.room = os.open(folder / "alone.room", flags, 0o600)

    @contextlib.contextmanager
    def hold(self, alone: bool) -> Iterator[None]:
        fcntl.flock(self.gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(self.room, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            fcntl.flock(self.gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(self.room, fcntl.LOCK_UN)


_TURNS = pytest.StashKey[_Turns]()


def pytest_configure(config: pytest.Config) -> None:
    basetemp = config.getoption("basetemp", None)
    if os.environ.get("PYTEST_XDIST_WORKER") and basetemp:  # xdist gives each worker one
        config.stash[_TURNS] = _Turns(Path(basetemp).parent)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    turns = item.config.stash.get(_TURNS, None)
    if turns is None:  # one process: every test runs alone anyway
        yield
        return
    with turns.hold(alone=item.get_closest_marker("alone") is not None):
        yield
