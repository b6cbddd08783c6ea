"""The drive: one seeded highway-env episode of a scenario, one policy step of truth at a time.

**The ego.** After ``env.reset(seed=seed)`` the :class:`~spoofbench.world.ego.EgoVehicle`
replaces the env's controlled vehicle in place (same slot in ``road.vehicles``, and
``env.vehicle``), so the road steps it exactly once per simulation step, like every other
car. It re-draws its desired speed from ``speed_range`` every ``speed_change_every_s``
seconds, as drivers do, so speed varies even on an empty road. Its only randomness besides
the env's is that speed plan, drawn from a generator seeded by ``seed``.

**Traffic** is highway-env's IDM/MOBIL cars, which collide with the ego but not with each
other (as in highway-env's ``highway-fast``): they have no give-way rules, and their
wrecks would otherwise block roundabouts for the rest of an episode. Only the ego's
crashes matter for truth, and the default scenarios have none on seeds 0–19.

**Stepping.** :class:`Drive` advances the road itself (``road.act(); road.step(dt)`` for
each simulation step of a policy step, which is what ``AbstractEnv.step`` does) and skips
the observation and reward that ``env.step`` would compute for an RL agent: nobody reads
them, and the default ``Kinematics`` observation costs about twice the physics. After each
reset the road and its IDM cars become :mod:`spoofbench.world.traffic`'s fast classes,
which compute highway-env's arithmetic bit for bit in a fraction of the time;
``reference=True`` keeps highway-env's own classes (the reference they are tested against).
A closed drive leaves its env to the next drive of the same env id and config in its
thread: a reset rebuilds the road and vehicles from the seed, and ``gym.make`` costs
~10 ms a drive (docs/sensors.md, 'Fast traffic').

**Truth rows** (:data:`TRAJ_COLUMNS`) come at ``policy_hz``, ``t`` from 0. East = x, north = y,
heading wrapped to (−π, π]. Steering δ and longitudinal acceleration are the commands the
ego applied over the last simulation step; yaw rate is the kinematic bicycle's
ψ̇ = v sin β / (L/2), β = atan(½ tan δ), and lateral acceleration is v ψ̇.
"""

from __future__ import annotations

import copy
import json
import math
import threading
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import pandas as pd

from spoofbench.errors import ConfigError
from spoofbench.world.scenario import Scenario

if TYPE_CHECKING:
    from spoofbench.world.ego import EgoHabits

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
    "lane_lateral",
    "lane_width",
    "lane_heading",
    "crashed",
)
#: Salt that separates the ego's speed-plan random stream from any other stream of `seed`.
_EGO_STREAM_SALT = 0x5B0E60


#: The IDM constants highway-env's intersection env overwrites on the ``IDMVehicle`` class
#: itself whenever it makes its vehicles (``vehicle_type.DISTANCE_WANTED = 7``, …): after
#: one intersection env, every later drive of any scenario in the process would follow with
#: other gaps and accelerations. :func:`_restore_idm_constants` puts back, at every drive's
#: reset, the values the class had at the process's first drive (:data:`_IDM_CONSTANTS`).
IDM_CLASS_CONSTANTS: tuple[str, ...] = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
_IDM_CONSTANTS: dict[str, float] = {}


def _restore_idm_constants() -> None:
    """Give ``IDMVehicle`` back the class constants it had at the process's first drive,
    if an env (the intersection) changed them process-wide since."""
    from highway_env.vehicle.behavior import IDMVehicle

    if not _IDM_CONSTANTS:
        _IDM_CONSTANTS.update({k: getattr(IDMVehicle, k) for k in IDM_CLASS_CONSTANTS})
    for name, value in _IDM_CONSTANTS.items():
        if getattr(IDMVehicle, name) != value:
            setattr(IDMVehicle, name, value)


#: highway-env envs that closed drives left, for the next drive of the same env id and
#: config in this thread (see :func:`_take_env`).
_SPARE_ENVS = threading.local()


def _env_key(env_id: str, config: dict[str, Any]) -> str:
    return json.dumps([env_id, config], sort_keys=True, default=repr)


def _take_env(env_id: str, config: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """An unwrapped ``gym.make(env_id, config=config)`` and a copy of its resolved config:
    a spare one that a closed drive left in this thread, if its config is unchanged, else
    a new one.

    ``env.reset(seed=s)`` reseeds the env and rebuilds its road, vehicles and spaces from
    its config and that seed alone, so a drive on a reused env is the drive on a new one,
    bit for bit (``tests/test_world.py``); making one costs ~10 ms, 2 % of a drive.
    """
    spare = getattr(_SPARE_ENVS, "envs", None)
    found = spare.pop(_env_key(env_id, config), None) if spare else None
    if found is not None:
        env, resolved = found
        if env.config == resolved:
            return env, resolved
        env.close()
    import highway_env  # noqa: F401  (registers its envs; loaded only to simulate)

    env = gym.make(env_id, config=config, render_mode=None).unwrapped
    return env, copy.deepcopy(env.config)


def _give_back_env(key: str, env: Any, resolved: dict[str, Any]) -> None:
    """Keep a closed drive's env for this thread's next drive of its key (one per key)."""
    spare = getattr(_SPARE_ENVS, "envs", None)
    if spare is None:
        spare = _SPARE_ENVS.envs = {}
    old = spare.pop(key, None)
    if old is not None and old[0] is not env:
        old[0].close()
    spare[key] = (env, resolved)


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class Drive:
    """One seeded highway-env drive of a scenario, one policy step of truth at a time."""

    def __init__(self, scenario: Scenario, seed: int, *, reference: bool = False) -> None:
        self.scenario = scenario
        self.seed = _check_seed(seed)
        self.reference = bool(reference)
        self.n_steps = scenario.n_rows - 1
        self._substeps = scenario.env_config["simulation_frequency"] // scenario.policy_hz
        self._sim_dt = 1.0 / scenario.env_config["simulation_frequency"]
        self._env: Any = None
        self._ego: EgoHabits | None = None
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
    def vehicle(self) -> EgoHabits:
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
            self._env_key = _env_key(self.scenario.env_id, config)
            self._env, self._resolved = _take_env(self.scenario.env_id, config)
        _restore_idm_constants()  # before the reset: an env that sets its own sets them there
        self._env.reset(seed=self.seed)
        self._speed_rng = np.random.default_rng([_EGO_STREAM_SALT, self.seed])
        self._ego = self._install_ego(self._draw_speed())
        if not self.reference:
            from spoofbench.world import traffic

            traffic.install(self._env)
        self._ego.settle_speed()
        self._next_speed_change = self._draw_interval()
        self._k = 0
        return self._row()

    def step(self) -> dict[str, float]:
        """Advance one policy step (``simulation_frequency / policy_hz`` simulation steps)."""
        self._advance()
        return self._row()

    def _advance(self) -> None:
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

    def close(self) -> None:
        """End the drive. Its env is kept for this thread's next drive of the same env id
        (a reset rebuilds it from the seed), unless its config was changed."""
        if self._env is not None:
            env, self._env = self._env, None
            if env.config == self._resolved:
                _give_back_env(self._env_key, env, self._resolved)
            else:
                env.close()

    def _draw_speed(self) -> float:
        return float(self._speed_rng.uniform(*self.scenario.ego["speed_range"]))

    def _draw_interval(self) -> float:
        return float(self._speed_rng.uniform(*self.scenario.ego["speed_change_every_s"]))

    def _install_ego(self, desired_speed: float) -> EgoHabits:
        """Put the ego (an EgoVehicle, or a ReferenceEgoVehicle for ``reference``) in the
        controlled vehicle's place (road slot and env.vehicle)."""
        from spoofbench.world.ego import EgoVehicle, ReferenceEgoVehicle

        env, old = self._env, self._env.vehicle
        ego_class = ReferenceEgoVehicle if self.reference else EgoVehicle
        ego = ego_class(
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
        return dict(zip(TRAJ_COLUMNS, self._values(), strict=True))

    def _values(self) -> tuple[float, ...]:
        """The truth row now, in :data:`TRAJ_COLUMNS` order."""
        from spoofbench.world.ego import _wrap_angle

        ego = self._ego
        steering = float(ego.action["steering"])
        speed = float(ego.speed)
        beta = math.atan(0.5 * math.tan(steering))
        yaw_rate = speed * math.sin(beta) / (ego.LENGTH / 2)
        x, y = ego.position.tolist()
        return (
            self._k / self.scenario.policy_hz,
            x,
            y,
            _wrap_angle(float(ego.heading)),
            speed,
            yaw_rate,
            float(ego.action["acceleration"]),
            speed * yaw_rate,
            steering,
            *_lane_truth(ego),
            float(ego.crashed),
        )


def _lane_truth(ego: EgoHabits) -> tuple[float, float, float]:
    """Where the true car is in the lane highway-env assigns it now (``ego.lane``, its
    closest lane, updated after every simulation step): highway-env's own lateral
    coordinate, width and heading at the car's longitudinal position, as
    (``lane_lateral``, ``lane_width``, ``lane_heading``).

    highway-env measures ``lateral`` along the lane's left normal (−sin θ, cos θ) in
    (x, y) = (east, north), the direction of an attack's ``lateral`` offset (checked in
    tests/test_world.py), so harm can add the two (see :mod:`spoofbench.harm`). On fast
    traffic the coordinates are the fast road's projection, ``lane.local_coordinates``
    bit for bit (docs/sensors.md, 'Fast traffic').
    """
    from spoofbench.world.ego import _wrap_angle
    from spoofbench.world.traffic import FastRoad

    lane = ego.lane
    road = ego.road
    if road.__class__ is FastRoad:
        longitudinal, lateral = road.coords(lane, ego)
    else:
        longitudinal, lateral = lane.local_coordinates(ego.position)
    return (
        float(lateral),
        float(lane.width_at(longitudinal)),
        _wrap_angle(float(lane.heading_at(longitudinal))),
    )


def simulate(scenario: Scenario, seed: int, *, reference: bool = False) -> pd.DataFrame:
    """Run one Drive to the end; a crash is recorded in ``crashed``, not raised.
    ``reference=True`` drives highway-env's own classes (bit-identical, and slower)."""
    drive = Drive(scenario, seed, reference=reference)
    drive.reset()
    rows = [drive._values()]
    while not drive.done:
        drive._advance()
        rows.append(drive._values())
    drive.close()
    return pd.DataFrame(np.array(rows, dtype=np.float64), columns=list(TRAJ_COLUMNS))
