"""Scenario specs: ``envs/*.toml`` loaded, validated and resolved into a :class:`Scenario`.

A spec names a highway-env environment and its options (``env_config``), the duration,
the policy (truth) and GNSS rates, the sensor profile and the ego's driving parameters
(``[ego]``). Validation checks every key's type and range, rejects options spoofbench sets
itself, checks ``env_config`` against the environment's own defaults, and requires
``simulation_frequency`` to be a multiple of ``policy_hz`` and ``policy_hz`` a multiple of
``gnss_hz`` (if the policy were faster than the simulation the car would not move). Every
error is one :class:`~spoofbench.errors.ConfigError` line naming the file and the key.

The resolved spec (defaults filled in, numbers as floats) is hashed into
:attr:`Scenario.spec_hash`, so two spellings of the same content hash the same and the
trajectory cache (:mod:`spoofbench.world.cache`) misses on any change of content.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from spoofbench import catalog
from spoofbench.errors import ConfigError
from spoofbench.sensors import PROFILES

#: env_config keys that spoofbench sets itself (the spec has its own key or none applies).
_RESERVED_ENV_KEYS = {
    "policy_frequency": "set the top-level policy_hz instead",
    "offscreen_rendering": "spoofbench always runs highway-env headless",
    "manual_control": "the ego is driven by IDM/MOBIL",
    "real_time_rendering": "spoofbench always runs highway-env headless",
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario spec; ``env_config`` and ``ego`` are fully resolved."""

    name: str
    env_id: str
    env_config: dict[str, Any]
    duration_s: float
    policy_hz: int
    gnss_hz: int
    profile: str
    ego: dict[str, Any]
    spec_hash: str

    def __hash__(self) -> int:  # the dict fields are not hashable; the hash covers them
        return hash((self.name, self.spec_hash))

    @property
    def n_rows(self) -> int:
        """Rows of a trajectory: one per policy step, plus the row at t = 0."""
        return round(self.duration_s * self.policy_hz) + 1


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive(value: Any) -> bool:
    return _is_number(value) and value > 0


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _interval(value: Any) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 2
        and all(_positive(v) for v in value)
        and value[0] <= value[1]
    )


def _node_list(value: Any) -> bool:
    return (
        isinstance(value, list) and len(value) >= 2 and all(isinstance(v, str) and v for v in value)
    )


def _road_list(value: Any) -> bool:
    return isinstance(value, list) and all(
        isinstance(v, list) and len(v) == 2 and all(isinstance(n, str) and n for n in v)
        for v in value
    )


#: Top-level spec keys: (check, what a valid value is, required).
_TOP_KEYS: dict[str, tuple[Callable[[Any], bool], str, bool]] = {
    "env_id": (lambda v: isinstance(v, str) and bool(v), "a highway-env id string", True),
    "duration_s": (_positive, "a positive number of seconds", True),
    "policy_hz": (_positive_int, "a positive integer (Hz)", True),
    "gnss_hz": (_positive_int, "a positive integer (Hz)", True),
    "profile": (
        lambda v: isinstance(v, str) and v in PROFILES,
        f"a sensor profile: one of {', '.join(PROFILES)}",
        True,
    ),
    "env_config": (lambda v: isinstance(v, dict), "a table of highway-env options", False),
    "ego": (lambda v: isinstance(v, dict), "a table of ego-behaviour parameters", True),
}

#: ``[ego]`` keys: (check, what a valid value is, default; None = required).
_EGO_KEYS: dict[str, tuple[Callable[[Any], bool], str, Any]] = {
    "speed_range": (_interval, "[low, high] desired speeds in m/s, 0 < low <= high", None),
    "speed_change_every_s": (_interval, "[low, high] seconds, 0 < low <= high", [20.0, 40.0]),
    "politeness": (lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]", 0.0),
    "lane_change": (lambda v: isinstance(v, bool), "true or false", True),
    "lane_change_min_gain": (
        lambda v: _is_number(v) and v >= 0,
        "a non-negative acceleration gain in m/s²",
        0.2,
    ),
    "lane_change_max_braking": (_positive, "a positive deceleration in m/s²", 2.0),
    "lane_change_delay_s": (_positive, "a positive number of seconds", 1.0),
    "time_wanted_s": (_positive, "a positive time gap in seconds", 1.5),
    "distance_wanted_m": (_positive, "a positive jam distance in metres", 10.0),
    "comfort_accel": (_positive, "a positive acceleration in m/s²", 3.0),
    "comfort_decel": (_positive, "a positive deceleration in m/s²", 5.0),
    "lateral_tau_s": (_positive, "a positive time constant in seconds", 2.5),
    "heading_tau_s": (_positive, "a positive time constant in seconds", 0.6),
    "curve_accel": (_positive, "a positive lateral acceleration in m/s²", 3.0),
    "lateral_accel_max": (_positive, "a positive lateral acceleration in m/s²", 4.0),
    "route": (_node_list, "a list of at least two road-network node names", []),
    "yield_at": (_road_list, "a list of [from, to] road-network node pairs", []),
    "yield_gap_s": (_positive, "a positive time gap in seconds", 3.0),
}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by catalog name (``highway``) or ``.toml`` path."""
    name, table, path = catalog.resolve("envs", name_or_path)
    return _scenario_from_table(name, table, path)


def scenario_names() -> list[str]:
    """Names of the packaged scenarios (``envs/*.toml``)."""
    return catalog.catalog_names("envs")


def _scenario_from_table(name: str, table: dict[str, Any], path: Path) -> Scenario:
    for key in table:
        if key not in _TOP_KEYS:
            raise ConfigError(f"{path}: unknown key {key!r}; known keys: {', '.join(_TOP_KEYS)}")
    for key, (check, what, required) in _TOP_KEYS.items():
        if key not in table:
            if required:
                raise ConfigError(f"{path}: missing key {key!r} ({what})")
            continue
        if not check(table[key]):
            raise ConfigError(f"{path}: {key} must be {what}, got {table[key]!r}")
    policy_hz, gnss_hz = table["policy_hz"], table["gnss_hz"]
    if policy_hz % gnss_hz:
        raise ConfigError(
            f"{path}: policy_hz ({policy_hz}) must be a multiple of gnss_hz ({gnss_hz})"
        )
    duration_s = float(table["duration_s"])
    if abs(duration_s * gnss_hz - round(duration_s * gnss_hz)) > 1e-9:
        raise ConfigError(
            f"{path}: duration_s ({duration_s:g}) must be a whole number of "
            f"GNSS intervals (1/gnss_hz = {1 / gnss_hz:g} s)"
        )
    env_config = _resolve_env_config(table["env_id"], table.get("env_config", {}), policy_hz, path)
    ego = _resolve_ego(table["ego"], path)
    resolved = {
        "env_id": table["env_id"],
        "env_config": env_config,
        "duration_s": duration_s,
        "policy_hz": policy_hz,
        "gnss_hz": gnss_hz,
        "profile": table["profile"],
        "ego": ego,
    }
    canonical = json.dumps(resolved, sort_keys=True, separators=(",", ":"))
    return Scenario(name=name, spec_hash=hashlib.sha256(canonical.encode()).hexdigest(), **resolved)


def _highway_env_ids() -> list[str]:
    """The single-agent highway-env ids (importing highway-env registers them; it loads
    here, when a spec is checked, not when the package is imported)."""
    import highway_env  # noqa: F401

    return sorted(
        env_id
        for env_id, spec in gym.registry.items()
        if isinstance(spec.entry_point, str)
        and spec.entry_point.startswith("highway_env.")
        and "multi-agent" not in env_id
    )


def _resolve_env_config(
    env_id: str, config: dict[str, Any], policy_hz: int, path: Path
) -> dict[str, Any]:
    """Check ``env_config`` against the env's own defaults; add ``simulation_frequency``."""
    known_ids = _highway_env_ids()
    if env_id not in known_ids:
        raise ConfigError(
            f"{path}: env_id {env_id!r} is not a highway-env environment; "
            f"known: {', '.join(known_ids)}"
        )
    defaults = load_env_creator(gym.spec(env_id).entry_point).default_config()
    for key, value in config.items():
        if key in _RESERVED_ENV_KEYS:
            raise ConfigError(f"{path}: env_config.{key} is not allowed: {_RESERVED_ENV_KEYS[key]}")
        if key not in defaults:
            raise ConfigError(
                f"{path}: env_config.{key} is not an option of {env_id}; "
                f"known: {', '.join(sorted(defaults))}"
            )
        expected = _same_kind(defaults[key], value)
        if expected:
            raise ConfigError(
                f"{path}: env_config.{key} must be {expected} like {env_id}'s "
                f"default {defaults[key]!r}, got {value!r}"
            )
    resolved = copy.deepcopy(config)
    sim_hz = resolved.setdefault("simulation_frequency", defaults["simulation_frequency"])
    if not _positive_int(sim_hz) or sim_hz % policy_hz:
        source = "" if "simulation_frequency" in config else f" ({env_id}'s default)"
        raise ConfigError(
            f"{path}: env_config.simulation_frequency ({sim_hz!r}{source}) "
            f"must be a positive integer multiple of policy_hz ({policy_hz})"
        )
    return resolved


def _same_kind(default: Any, value: Any) -> str:
    """Return what ``value`` should be if its type does not match ``default``, else ''."""
    if default is None:
        return ""
    if isinstance(default, bool):
        return "" if isinstance(value, bool) else "true or false"
    if _is_number(default):
        return "" if _is_number(value) else "a number"
    for kind, label in ((str, "a string"), (dict, "a table"), (list | tuple, "a list")):
        if isinstance(default, kind):
            return "" if isinstance(value, kind) else label
    return ""


def _resolve_ego(table: dict[str, Any], path: Path) -> dict[str, Any]:
    for key in table:
        if key not in _EGO_KEYS:
            raise ConfigError(f"{path}: unknown key ego.{key}; known: {', '.join(_EGO_KEYS)}")
    ego: dict[str, Any] = {}
    for key, (check, what, default) in _EGO_KEYS.items():
        if key not in table:
            if default is None:
                raise ConfigError(f"{path}: missing key ego.{key} ({what})")
            ego[key] = copy.deepcopy(default)
            continue
        if not check(table[key]):
            raise ConfigError(f"{path}: ego.{key} must be {what}, got {table[key]!r}")
        ego[key] = _as_floats(table[key])
    return ego


def _as_floats(value: Any) -> Any:
    """Numbers as floats (in lists too), so ``1`` and ``1.0`` hash the same."""
    if isinstance(value, list):
        return [_as_floats(v) for v in value]
    return float(value) if _is_number(value) else value
