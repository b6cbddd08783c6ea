"""Ground truth: scenario specs (``envs/*.toml``), highway-env drives, and their disk cache.

**The ego.** A detector benchmark needs an ego that drives like a person: it keeps its
lane, follows traffic, changes lanes and speed and takes curves. A learned or scripted
policy would be one more thing to validate, so the ego is highway-env's own IDM + MOBIL
driver (:class:`EgoVehicle`, a subclass of ``IDMVehicle``) with the parameters of the
spec's ``[ego]`` table. It re-draws its desired speed from ``speed_range`` every
``speed_change_every_s`` seconds, as drivers do, so speed varies even on an empty road.
highway-env's driver is tuned for RL traffic, not for IMU truth, so the ego adds what a
plausible trajectory needs: softer lateral control (lane changes over ~5 s instead of
~1 s, which at default gains reach 2 rad/s of yaw rate), a lateral-acceleration limit,
slowing for curves and lane corners, giving way at roundabout entries (``yield_at``),
brakes that stop rather than reverse, and no phantom braking for the far-away "leaders"
that highway-env's lane projection invents on curved roads. After
``env.reset(seed=seed)`` the ego replaces the env's controlled vehicle in place (same
slot in ``road.vehicles``, and ``env.vehicle``), so the road steps it exactly once per
simulation step, like every other car. Its only randomness besides the env's is its
speed plan, drawn from a generator seeded by ``seed``.

**Traffic** is highway-env's IDM/MOBIL cars, which collide with the ego but not with each
other (as in highway-env's ``highway-fast``): they have no give-way rules, and their
wrecks would otherwise block roundabouts for the rest of an episode. Only the ego's
crashes matter for truth, and the default scenarios have none on seeds 0–19.

**Stepping.** :class:`Drive` advances the road itself (``road.act(); road.step(dt)`` for
each simulation step of a policy step, which is what ``AbstractEnv.step`` does) and skips
the observation and reward that ``env.step`` would compute for an RL agent: nobody reads
them, and the default ``Kinematics`` observation costs about twice the physics.

**Truth rows** (:data:`TRAJ_COLUMNS`) come at ``policy_hz``, ``t`` from 0. East = x, north = y,
heading wrapped to (−π, π]. Steering δ and longitudinal acceleration are the commands the
ego applied over the last simulation step; yaw rate is the kinematic bicycle's
ψ̇ = v sin β / (L/2), β = atan(½ tan δ), and lateral acceleration is v ψ̇.

**Cache.** Simulation is the slow stage, so every (scenario, seed) is simulated once and
stored as ``trajectories/<scenario>_s<seed>_<key>.npz`` under ``cache_dir``,
``$SPOOFBENCH_CACHE`` or the platformdirs user cache. The key hashes the scenario's
resolved spec, the seed, and the spoofbench and highway-env versions, so any change that
could alter a trajectory misses. Files hold float64 arrays (exact round trip), a format
version and a sha256 of the data; a truncated, bit-flipped or foreign file is reported
with a warning and rebuilt, never trusted. Writes are atomic, so parallel builders of the
same key are harmless.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import os
import warnings
import zipfile
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env
import numpy as np
import pandas as pd
import platformdirs
from gymnasium.envs.registration import load_env_creator
from highway_env.vehicle.behavior import IDMVehicle

from spoofbench import atomic, catalog
from spoofbench.errors import ConfigError
from spoofbench.sensors import PROFILES

#: Truth columns of a trajectory, one row per policy step.
TRAJ_COLUMNS: tuple[str, ...] = (
    "t",
    "true_e",
    "true_n",
    "true_heading",
    "true_speed",
    "yaw_rate",
    "accel_long",
    "accel_lat",
    "steering",
    "crashed",
)
#: Version of the ``.npz`` trajectory layout; bump it when the layout changes.
CACHE_FORMAT = 1

#: env_config keys that spoofbench sets itself (the spec has its own key or none applies).
_RESERVED_ENV_KEYS = {
    "policy_frequency": "set the top-level policy_hz instead",
    "offscreen_rendering": "spoofbench always runs highway-env headless",
    "manual_control": "the ego is driven by IDM/MOBIL",
    "real_time_rendering": "spoofbench always runs highway-env headless",
}
#: Salt that separates the ego's speed-plan random stream from any other stream of `seed`.
_EGO_STREAM_SALT = 0x5B0E60


# --------------------------------------------------------------------------- scenarios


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


# --------------------------------------------------------------------------- driving


class EgoVehicle(IDMVehicle):
    """highway-env's IDM + MOBIL driver with the ``[ego]`` parameters, plus a few habits.

    * **Curve speed**: the desired speed is capped at √(a_lat / κ) for the sharpest
      curvature κ within a few seconds ahead, so the ego slows before curves instead of
      taking them at the IDM speed (highway-env's racetrack asks ~7 m/s² otherwise); a
      corner where two lanes meet at an angle counts as a short curve.
    * **Smooth steering**: lateral acceleration never exceeds ``lateral_accel_max``.
    * **No phantom braking** for "leaders" that lane projection invents on curves.
    * **Give way**: approaching the end of a road listed in ``yield_at`` (a roundabout
      entry), it stops at the line while a vehicle on another road into the same node
      would arrive within ``yield_gap_s`` of it; IDM alone never yields.
    """

    #: How much farther [m] a leader may be in a straight line than its lane gap says
    #: (lateral offset of a neighbouring lane); beyond that it is a projection artefact.
    LEADER_SLACK_M = 6.0
    #: Free-road deceleration [m/s²] when the ego is above the speed it wants.
    EASE_OFF_ACCEL = 1.5
    #: Preview horizon for the curve speed, and its sampling step along the lanes.
    CURVE_PREVIEW_S = 4.0
    CURVE_STEP_M = 2.0
    #: A corner where two lanes meet at an angle counts as a curve of this length [m].
    CORNER_LENGTH_M = 5.0
    #: Where the ego stops to give way: this far [m] before the end of its road, so it
    #: stays clear of the traffic it yields to (half-way past it, it is committed); a
    #: vehicle that reaches the node this much [s] before the ego is no conflict; a yield
    #: decision holds this long [s]; traffic up to this far [m] from the node is watched,
    #: unless it stands still [m/s] or its route turns off before the node.
    STOP_LINE_SETBACK_M = 6.0
    STOP_LINE_JAM_M = 1.0
    PASSED_S = 1.5
    YIELD_HOLD_S = 1.0
    YIELD_LOOKBACK_M = 80.0
    STANDING_MPS = 0.5

    def configure(self, ego: dict[str, Any], desired_speed: float) -> EgoVehicle:
        self.desired_speed = desired_speed
        self.POLITENESS = ego["politeness"]
        self.enable_lane_change = ego["lane_change"]
        self.LANE_CHANGE_MIN_ACC_GAIN = ego["lane_change_min_gain"]
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = ego["lane_change_max_braking"]
        self.LANE_CHANGE_DELAY = ego["lane_change_delay_s"]
        self.TIME_WANTED = ego["time_wanted_s"]
        self.DISTANCE_WANTED = ego["distance_wanted_m"]
        self.COMFORT_ACC_MAX = ego["comfort_accel"]
        self.COMFORT_ACC_MIN = -ego["comfort_decel"]
        self.KP_LATERAL = 1.0 / ego["lateral_tau_s"]
        self.KP_HEADING = 1.0 / ego["heading_tau_s"]
        self.TAU_PURSUIT = ego["heading_tau_s"]
        self.curve_accel = ego["curve_accel"]
        self.lateral_accel_max = ego["lateral_accel_max"]
        self.yield_at = {tuple(road) for road in ego["yield_at"]}
        self.yield_gap_s = ego["yield_gap_s"]
        self.yield_hold = 0.0
        self._feeder_cache: dict[tuple[str, str], dict[tuple[str, str], float]] = {}
        return self

    def settle_speed(self) -> None:
        """Start at the fastest speed up to the desired one at which the leader asks for
        no more than gentle braking, so a drive does not open with an emergency stop."""
        front, _ = self.road.neighbour_vehicles(self, self.lane_index)
        self.target_speed = self.desired_speed
        for speed in np.linspace(self.desired_speed, 0.0, 41):
            self.speed = float(speed)
            if self.acceleration(self, front) >= -self.EASE_OFF_ACCEL:
                return

    def act(self, action: dict | str | None = None) -> None:
        if self.crashed:
            return
        # IDM brakes hard when well above its target speed (-6 m/s² at 1.4×); a driver who
        # wants to go slower eases off, so the target it sees is at most a step below.
        wanted = min(self.desired_speed, self._curve_speed())
        self.target_speed = max(
            wanted,
            self.speed / (1 + self.EASE_OFF_ACCEL / self.COMFORT_ACC_MAX) ** (1 / self.DELTA),
        )
        super().act(action)
        if self.lane_index[:2] not in self.yield_at:
            return
        lane = self.road.network.get_lane(self.lane_index)
        to_node = max(lane.length - lane.local_coordinates(self.position)[0], 0.0)
        to_line = to_node - self.LENGTH / 2 - self.STOP_LINE_SETBACK_M
        if to_line > -self.STOP_LINE_SETBACK_M / 2 and self._must_yield(to_node):
            self.yield_hold = self.YIELD_HOLD_S
        if self.yield_hold > 0:
            self.action["acceleration"] = float(
                np.clip(
                    min(self.action["acceleration"], self._stop_line_accel(to_line)),
                    -self.ACC_MAX,
                    self.ACC_MAX,
                )
            )

    def step(self, dt: float) -> None:
        self.yield_hold = max(self.yield_hold - dt, 0.0)
        if not self.crashed and self.speed >= 0:  # brakes stop a car; they do not reverse it
            self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)
        super().step(dt)

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        """IDM, ignoring a "leader" whose lane gap contradicts where it actually is.

        highway-env finds leaders by projecting vehicles onto the follower's lane and the
        lanes after it; on curved lanes that projection can put a vehicle 40 m away at a
        5 m (or negative) gap, and IDM then brakes at full force for nothing. A real
        leader is never farther away in a straight line than along the road.
        """
        if front_vehicle is not None and ego_vehicle is not None:
            gap = ego_vehicle.lane_distance_to(front_vehicle)
            distance = float(np.linalg.norm(front_vehicle.position - ego_vehicle.position))
            if gap <= 0 or distance > gap + self.LEADER_SLACK_M:
                front_vehicle = None
        return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)

    def steering_control(self, target_lane_index: tuple[str, str, int]) -> float:
        """IDM's lane-following steering, limited to ``lateral_accel_max``.

        highway-env's roads have corners where lanes meet (roundabout entries and exits);
        unlimited, the controller turns through them at over 1 rad/s.
        """
        steering = super().steering_control(target_lane_index)
        speed = max(abs(self.speed), 1e-3)
        sin_beta = self.lateral_accel_max * self.LENGTH / (2 * speed * speed)  # a = v² sinβ/(L/2)
        if sin_beta >= 1:
            return steering
        limit = math.atan(2 * math.tan(math.asin(sin_beta)))
        return float(np.clip(steering, -limit, limit))

    def _curve_speed(self) -> float:
        """√(a_lat / κ_max) over the lanes the ego will drive in the next few seconds."""
        network = self.road.network
        index, route = self.target_lane_index, list(self.route or [])
        lane = network.get_lane(index)
        s = max(lane.local_coordinates(self.position)[0], 0.0)
        remaining = max(self.speed, self.desired_speed) * self.CURVE_PREVIEW_S
        kappa = 0.0
        for _ in range(4):  # a few lanes ahead at most
            end = min(lane.length, s + remaining)
            samples = np.arange(s, end, self.CURVE_STEP_M)
            if len(samples) > 1:
                headings = np.unwrap([lane.heading_at(x) for x in samples])
                kappa = max(kappa, float(np.max(np.abs(np.diff(headings)))) / self.CURVE_STEP_M)
            remaining -= max(end - s, 0.0)
            following = network.next_lane(
                index, route=route, position=lane.position(lane.length, 0.0)
            )
            if remaining <= 0 or following == index:
                break
            after = network.get_lane(following)
            corner = abs(_wrap_angle(after.heading_at(0.0) - lane.heading_at(lane.length)))
            kappa = max(kappa, corner / self.CORNER_LENGTH_M)
            index, lane, s = following, after, 0.0
        return math.sqrt(self.curve_accel / kappa) if kappa > 1e-6 else math.inf

    def _must_yield(self, to_node: float) -> bool:
        """Whether a vehicle on another road into the node ahead would arrive with the ego."""
        start, node = self.lane_index[:2]
        speed, accel = max(self.speed, 0.0), self.COMFORT_ACC_MAX  # time to the node if it goes
        t_ego = (math.sqrt(speed * speed + 2 * accel * to_node) - speed) / accel
        feeders = self._feeders(start, node)
        for vehicle in self.road.vehicles:
            extra = feeders.get(vehicle.lane_index[:2]) if vehicle is not self else None
            if extra is None or vehicle.speed < self.STANDING_MPS:
                continue
            route = getattr(vehicle, "route", None)
            if route and all(node not in road[:2] for road in route):
                continue  # it turns off before the node
            other = vehicle.lane
            distance = other.length - other.local_coordinates(vehicle.position)[0] + extra
            t_other = distance / max(vehicle.speed, 1.0)
            if t_ego - self.PASSED_S < t_other < t_ego + self.yield_gap_s:
                return True
        return False

    def _feeders(self, start: str, node: str) -> dict[tuple[str, str], float]:
        """Roads into ``node`` other than ``start -> node``, with the distance from their end
        to the node, searched backwards until traffic there could not reach it in time."""
        if (start, node) in self._feeder_cache:
            return self._feeder_cache[(start, node)]
        graph = self.road.network.graph
        feeders: dict[tuple[str, str], float] = {}
        frontier = [(node, 0.0)]
        while frontier:
            end, extra = frontier.pop()
            for before in graph:
                road = (before, end)
                if end in graph[before] and road != (start, node) and road not in feeders:
                    feeders[road] = extra
                    length = graph[before][end][0].length
                    if extra + length < self.YIELD_LOOKBACK_M:
                        frontier.append((before, extra + length))
        self._feeder_cache[(start, node)] = feeders
        return feeders

    def _stop_line_accel(self, to_line: float) -> float:
        """IDM acceleration towards a standing obstacle at the give-way line."""
        gap = max(to_line + self.STOP_LINE_JAM_M, 0.1)
        speed = max(self.speed, 0.0)
        # No time headway: a line does not move, stopping distance is all that matters.
        wanted = self.STOP_LINE_JAM_M + speed * speed / (
            2 * math.sqrt(-self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN)
        )
        free = 1 - (speed / max(self.target_speed, 0.1)) ** self.DELTA
        return self.COMFORT_ACC_MAX * (free - (wanted / gap) ** 2)


def _wrap_angle(angle: float) -> float:
    """Wrap to (−π, π]."""
    return angle - 2 * math.pi * math.ceil((angle - math.pi) / (2 * math.pi))


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class Drive:
    """One seeded highway-env drive of a scenario, one policy step of truth at a time."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = _check_seed(seed)
        self.n_steps = scenario.n_rows - 1
        self._substeps = scenario.env_config["simulation_frequency"] // scenario.policy_hz
        self._sim_dt = 1.0 / scenario.env_config["simulation_frequency"]
        self._env: Any = None
        self._ego: EgoVehicle | None = None
        self._k = -1

    @property
    def done(self) -> bool:
        """Whether the last row (t = duration_s) has been produced."""
        return self._k >= self.n_steps

    @property
    def crashed(self) -> bool:
        """Whether the ego has crashed so far in this drive (sticky)."""
        return bool(self._ego is not None and self._ego.crashed)

    @property
    def vehicle(self) -> EgoVehicle:
        """The ego vehicle (for inspection: lane, ``on_road``, …)."""
        if self._ego is None:
            raise RuntimeError("call Drive.reset() first")
        return self._ego

    @property
    def env(self) -> Any:
        """The unwrapped highway-env environment (for inspection or rendering)."""
        if self._env is None:
            raise RuntimeError("call Drive.reset() first")
        return self._env

    def reset(self) -> dict[str, float]:
        """Start (or restart) the drive; return the truth row at t = 0."""
        if self._env is None:
            config = copy.deepcopy(self.scenario.env_config)
            config.update(policy_frequency=self.scenario.policy_hz, offscreen_rendering=True)
            self._env = gym.make(self.scenario.env_id, config=config, render_mode=None).unwrapped
        self._env.reset(seed=self.seed)
        self._speed_rng = np.random.default_rng([_EGO_STREAM_SALT, self.seed])
        self._ego = self._install_ego(self._draw_speed())
        self._ego.settle_speed()
        self._next_speed_change = self._draw_interval()
        self._k = 0
        return self._row()

    def step(self) -> dict[str, float]:
        """Advance one policy step (``simulation_frequency / policy_hz`` simulation steps)."""
        if self._k < 0:
            raise RuntimeError("call Drive.reset() before Drive.step()")
        if self.done:
            raise RuntimeError("the drive is over (done is True); call reset() to restart")
        t = self._k / self.scenario.policy_hz
        if t >= self._next_speed_change:
            self._ego.desired_speed = self._draw_speed()
            self._next_speed_change += self._draw_interval()
        road = self._env.road
        for _ in range(self._substeps):
            road.act()
            road.step(self._sim_dt)
        self._env.steps += self._substeps
        self._env.time += 1.0 / self.scenario.policy_hz
        self._k += 1
        return self._row()

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None

    def _draw_speed(self) -> float:
        return float(self._speed_rng.uniform(*self.scenario.ego["speed_range"]))

    def _draw_interval(self) -> float:
        return float(self._speed_rng.uniform(*self.scenario.ego["speed_change_every_s"]))

    def _install_ego(self, desired_speed: float) -> EgoVehicle:
        """Put an EgoVehicle in the controlled vehicle's place (road slot and env.vehicle)."""
        env, old = self._env, self._env.vehicle
        ego = EgoVehicle(
            env.road,
            old.position,
            heading=old.heading,
            speed=old.speed,
            target_lane_index=getattr(old, "target_lane_index", None),
            target_speed=desired_speed,
            route=self._route(old),
        )
        ego.configure(self.scenario.ego, desired_speed)
        if hasattr(old, "color"):
            ego.color = old.color
        env.road.vehicles[env.road.vehicles.index(old)] = ego
        env.vehicle = ego
        for vehicle in env.road.vehicles:  # traffic collides with the ego only (see module doc)
            vehicle.check_collisions = vehicle is ego
        return ego

    def _route(self, old: Any) -> list[tuple[str, str, int | None]] | None:
        """The spec's route as lane indices, else the env's own route for its ego."""
        nodes = self.scenario.ego["route"]
        edges = list(zip(nodes, nodes[1:], strict=False))
        self._check_roads(edges + [tuple(road) for road in self.scenario.ego["yield_at"]])
        if not nodes:
            route = getattr(old, "route", None)
            return list(route) if route else None
        if edges[0] != tuple(old.lane_index[:2]):
            raise ConfigError(
                f"scenario {self.scenario.name!r}: ego.route must start on the "
                f"ego's road, {old.lane_index[0]!r} -> {old.lane_index[1]!r}"
            )
        return [(a, b, None) for a, b in edges]

    def _check_roads(self, roads: list[tuple[str, str]]) -> None:
        graph = self._env.road.network.graph
        for a, b in roads:
            if b not in graph.get(a, {}):
                raise ConfigError(
                    f"scenario {self.scenario.name!r}: the ego's route or "
                    f"yield_at names a road {a!r} -> {b!r} that "
                    f"{self.scenario.env_id} does not have; its nodes: "
                    f"{', '.join(sorted(graph))}"
                )

    def _row(self) -> dict[str, float]:
        ego = self._ego
        steering = float(ego.action["steering"])
        speed = float(ego.speed)
        beta = math.atan(0.5 * math.tan(steering))
        yaw_rate = speed * math.sin(beta) / (ego.LENGTH / 2)
        return {
            "t": self._k / self.scenario.policy_hz,
            "true_e": float(ego.position[0]),
            "true_n": float(ego.position[1]),
            "true_heading": _wrap_angle(float(ego.heading)),
            "true_speed": speed,
            "yaw_rate": yaw_rate,
            "accel_long": float(ego.action["acceleration"]),
            "accel_lat": speed * yaw_rate,
            "steering": steering,
            "crashed": float(ego.crashed),
        }


def simulate(scenario: Scenario, seed: int) -> pd.DataFrame:
    """Run one Drive to the end; a crash is recorded in ``crashed``, not raised."""
    drive = Drive(scenario, seed)
    rows = [drive.reset()]
    while not drive.done:
        rows.append(drive.step())
    drive.close()
    data = np.array([[row[c] for c in TRAJ_COLUMNS] for row in rows], dtype=np.float64)
    return pd.DataFrame(data, columns=list(TRAJ_COLUMNS))


# --------------------------------------------------------------------------- cache


def trajectory_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """``cache_dir``, else ``$SPOOFBENCH_CACHE``, else the user cache; plus ``trajectories``."""
    root = (
        cache_dir or os.environ.get("SPOOFBENCH_CACHE") or platformdirs.user_cache_dir("spoofbench")
    )
    return Path(root) / "trajectories"


def trajectory_key(scenario: Scenario, seed: int) -> str:
    """sha256 over everything that determines a trajectory."""
    from spoofbench import __version__

    parts = {
        "spec": scenario.spec_hash,
        "seed": _check_seed(seed),
        "spoofbench": __version__,
        "highway_env": highway_env.__version__,
        "format": CACHE_FORMAT,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def trajectory_path(scenario: Scenario, seed: int, cache_dir: str | Path | None = None) -> Path:
    key = trajectory_key(scenario, seed)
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
            with ProcessPoolExecutor(max_workers=n_workers) as pool:
                futures = {pool.submit(_build, scenario, seed, root): seed for seed in missing}
                for future in as_completed(futures):
                    frames[futures[future]] = future.result()
                    bar.update()
    return [frames[seed] for seed in seeds]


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
    """The cached frame, or None when absent; a damaged file is warned about and ignored."""
    path = trajectory_path(scenario, seed, cache_dir)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            fmt, key = int(npz["format"]), str(npz["key"])
            columns, data = tuple(npz["columns"].tolist()), npz["data"]
            checksum = str(npz["checksum"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        return _corrupt(path, f"unreadable: {exc}")
    if fmt != CACHE_FORMAT or key != trajectory_key(scenario, seed):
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
