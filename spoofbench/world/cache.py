"""The trajectory cache: every (scenario, seed) is simulated once and read back after.

Simulation is the slow stage, so every (scenario, seed) is simulated once and stored as
``trajectories/<scenario>_s<seed>_<key>.npz`` under ``cache_dir``, ``$SPOOFBENCH_CACHE``
or the platformdirs user cache. The key (:func:`trajectory_key`) hashes the scenario's
resolved spec, the seed, and the spoofbench and highway-env versions, so any change that
could alter a trajectory misses. Files hold float64 arrays (exact round trip), a format
version and a sha256 of the data; a truncated, bit-flipped or foreign file is reported
with a warning and rebuilt, never trusted. Writes are atomic, so parallel builders of the
same key are harmless.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import warnings
import zipfile
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pandas as pd
import platformdirs

from spoofbench import atomic
from spoofbench.errors import ConfigError
from spoofbench.world.drive import TRAJ_COLUMNS, _check_seed, simulate
from spoofbench.world.scenario import Scenario, _positive_int

#: Version of the ``.npz`` trajectory layout; bump it when the layout changes
#: (2: the lane truth columns ``lane_lateral``, ``lane_width``, ``lane_heading``).
CACHE_FORMAT = 2


def trajectory_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """``cache_dir``, else ``$SPOOFBENCH_CACHE``, else the user cache; plus ``trajectories``."""
    root = (
        cache_dir or os.environ.get("SPOOFBENCH_CACHE") or platformdirs.user_cache_dir("spoofbench")
    )
    return Path(root) / "trajectories"


@functools.cache
def highway_env_version() -> str:
    """The installed highway-env's version (what ``highway_env.__version__`` reports), read
    from its distribution metadata without importing it: a warm cache never simulates.
    Read once per process: parsing the metadata took more than reading a cached file."""
    return version("highway-env")


def trajectory_key(scenario: Scenario, seed: int) -> str:
    """sha256 over everything that determines a trajectory."""
    from spoofbench import __version__

    parts = {
        "spec": scenario.spec_hash,
        "seed": _check_seed(seed),
        "spoofbench": __version__,
        "highway_env": highway_env_version(),
        "format": CACHE_FORMAT,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def trajectory_path(scenario: Scenario, seed: int, cache_dir: str | Path | None = None) -> Path:
    return _path(scenario, seed, trajectory_key(scenario, seed), cache_dir)


def _path(scenario: Scenario, seed: int, key: str, cache_dir: str | Path | None) -> Path:
    return trajectory_cache_dir(cache_dir) / f"{scenario.name}_s{int(seed)}_{key[:20]}.npz"


def load_trajectory(
    scenario: Scenario, seed: int, cache_dir: str | Path | None = None
) -> pd.DataFrame:
    """The trajectory of ``(scenario, seed)``, from the cache or simulated and cached."""
    frame = _read_cached(scenario, seed, cache_dir)
    return frame if frame is not None else _build(scenario, seed, cache_dir)


def load_trajectories(
    scenario: Scenario,
    seeds: Iterable[int],
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> list[pd.DataFrame]:
    """Trajectories for ``seeds`` in seed order; missing ones are built in parallel processes.

    ``workers`` defaults to ``min(len(missing), os.cpu_count())``; results are identical
    to serial builds because each one depends only on ``(scenario, seed)``.
    """
    from tqdm.auto import tqdm

    seeds = [_check_seed(s) for s in seeds]
    if workers is not None and not _positive_int(workers):
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    root = trajectory_cache_dir(cache_dir).parent
    frames: dict[int, pd.DataFrame] = {}
    missing = []
    for seed in dict.fromkeys(seeds):
        frame = _read_cached(scenario, seed, root)
        if frame is None:
            missing.append(seed)
        else:
            frames[seed] = frame
    n_workers = min(len(missing), workers or os.cpu_count() or 1)
    with tqdm(
        total=len(missing),
        desc=f"simulating {scenario.name}",
        unit="episode",
        disable=not progress or not missing,
    ) as bar:
        if n_workers <= 1:
            for seed in missing:
                frames[seed] = _build(scenario, seed, root)
                bar.update()
        else:
            _preload_simulator()
            with ProcessPoolExecutor(max_workers=n_workers) as pool:
                futures = {pool.submit(_build, scenario, seed, root): seed for seed in missing}
                for future in as_completed(futures):
                    frames[futures[future]] = future.result()
                    bar.update()
    return [frames[seed] for seed in seeds]


def _preload_simulator() -> None:
    """Import highway-env and the fast traffic classes here, before the pool starts: its
    workers fork from this process and share what it has imported, where each would
    otherwise spend ~1 s of CPU importing them (matplotlib included). The wall time is
    the same on an idle machine (the workers' imports run side by side); on a shared one
    it is a second of CPU less per extra worker. Under a start method that does not fork
    it changes nothing."""
    import highway_env  # noqa: F401

    from spoofbench.world import ego, traffic  # noqa: F401


def _build(scenario: Scenario, seed: int, cache_dir: str | Path | None) -> pd.DataFrame:
    """Simulate and store one trajectory (module-level so worker processes can run it)."""
    frame = simulate(scenario, seed)
    data = frame[list(TRAJ_COLUMNS)].to_numpy(dtype=np.float64)
    buffer = io.BytesIO()
    np.savez(
        buffer,
        format=np.int64(CACHE_FORMAT),
        key=np.str_(trajectory_key(scenario, seed)),
        columns=np.array(TRAJ_COLUMNS),
        data=data,
        checksum=np.str_(hashlib.sha256(data.tobytes()).hexdigest()),
    )
    atomic.write_bytes(trajectory_path(scenario, seed, cache_dir), buffer.getvalue())
    return frame


def _read_cached(
    scenario: Scenario, seed: int, cache_dir: str | Path | None
) -> pd.DataFrame | None:
    """The cached frame, or None when absent; a damaged file is warned about and ignored.
    A folder at the file's path is an error, raised before any simulation."""
    expected = trajectory_key(scenario, seed)
    path = _path(scenario, seed, expected, cache_dir)
    if path.is_dir():
        raise ConfigError(
            f"{path}: a folder sits where this trajectory cache file goes; remove it "
            "(spoofbench deletes no folder) or choose another cache (--cache-dir or "
            "$SPOOFBENCH_CACHE)"
        )
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            fmt, key = int(npz["format"]), str(npz["key"])
            columns, data = tuple(npz["columns"].tolist()), npz["data"]
            checksum = str(npz["checksum"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        return _corrupt(path, f"unreadable: {exc}")
    if fmt != CACHE_FORMAT or key != expected:
        return _corrupt(path, "written for another format or key")
    if (
        columns != TRAJ_COLUMNS
        or data.dtype != np.float64
        or data.shape != (scenario.n_rows, len(TRAJ_COLUMNS))
    ):
        return _corrupt(path, f"unexpected columns or shape {data.shape}")
    if hashlib.sha256(data.tobytes()).hexdigest() != checksum:
        return _corrupt(path, "checksum mismatch")
    return pd.DataFrame(data, columns=list(TRAJ_COLUMNS))


def _corrupt(path: Path, reason: str) -> None:
    warnings.warn(
        f"{path}: corrupt trajectory cache file ({reason}); regenerating it",
        RuntimeWarning,
        stacklevel=3,
    )
    return None
