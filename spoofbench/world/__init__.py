"""Ground truth: scenario specs (``envs/*.toml``), highway-env drives, and their disk cache.

One module per job, in the order the data take:

- :mod:`~spoofbench.world.scenario`: a spec file loaded, validated and resolved into a
  :class:`Scenario` (with the hash the cache keys on);
- :mod:`~spoofbench.world.ego`: the :class:`EgoVehicle`, highway-env's IDM + MOBIL driver
  with the spec's ``[ego]`` parameters and the habits plausible truth needs;
- :mod:`~spoofbench.world.drive`: a seeded :class:`Drive` that steps the road one policy
  step at a time and returns truth rows (:data:`TRAJ_COLUMNS`); :func:`simulate` runs one
  to the end;
- :mod:`~spoofbench.world.cache`: the on-disk trajectory cache (:func:`load_trajectory`,
  :func:`load_trajectories`), keyed by sha256 of (spec, seed, spoofbench version,
  highway-env version).

The names below are the world's public API; import them from here. The models and
their figures are described in ``docs/sensors.md``, 'The world'.
"""

from spoofbench.world.cache import (
    CACHE_FORMAT,
    load_trajectories,
    load_trajectory,
    trajectory_cache_dir,
    trajectory_key,
    trajectory_path,
)
from spoofbench.world.drive import TRAJ_COLUMNS, Drive, simulate
from spoofbench.world.scenario import Scenario, load_scenario, scenario_names


def __getattr__(name: str) -> object:
    """:class:`EgoVehicle` subclasses a highway-env vehicle, so it (and highway-env) load
    on first use: reading the trajectory cache needs neither."""
    if name == "EgoVehicle":
        from spoofbench.world.ego import EgoVehicle

        return EgoVehicle
    raise AttributeError(f"module 'spoofbench.world' has no attribute {name!r}")


__all__ = [
    "CACHE_FORMAT",
    "TRAJ_COLUMNS",
    "Drive",
    "EgoVehicle",
    "Scenario",
    "load_scenario",
    "load_trajectories",
    "load_trajectory",
    "scenario_names",
    "simulate",
    "trajectory_cache_dir",
    "trajectory_key",
    "trajectory_path",
]
