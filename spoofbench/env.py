"""SpoofEnv: a gymnasium environment that presents an episode one sensor frame per step.

Registered on ``import spoofbench`` as ``spoofbench/SpoofEnv-v0`` (``Dict`` observation)
and ``spoofbench/SpoofEnvFlat-v0`` (flat float32 ``Box``, ``obs_mode="box"``). The
observation is what a car sees; truth (label, true position, attack offset) is only in
``info["truth"]``, and not even there with ``truth_in_info=False`` (what the streaming
harness uses). Detectors are wrappers that read the observation and never ``info``.
docs/environment.md is the reference for the spaces, the seeding and every keyword.

While a frame has no fix (``gnss_valid = 0``) its GNSS fields read 0.0, since a
gymnasium space cannot hold NaN; the Episode table keeps NaN there.

Two modes give the same frames for the same seeds:

- ``replay`` (default, fast): steps a prebuilt :class:`~spoofbench.episode.Episode`,
  given directly or built from the trajectory cache.
- ``live``: steps highway-env, the sensors and the attack once per frame, for users who
  want the simulator in the loop.

A third, ``closed-loop``, steps :class:`~spoofbench.closed_loop.ClosedLoop`: the ego steers
by its fused estimate, so the spoof moves the real car, and truth has the car's harm.

The action is the agent's alarm (``Discrete(2)``); it does not change the world (in closed
loop with ``mitigation=True`` it makes the ego fall back to dead reckoning) and the reward
is always 0 — spoofbench scores detectors from ``info``, not from rewards.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from spoofbench import recipes
from spoofbench.attacks import Attack
from spoofbench.env_ids import ENV_ID, FLAT_ENV_ID, register_envs
from spoofbench.episode import TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError
from spoofbench.harm import closed_loop_harm
from spoofbench.roadmap import RoadMap
from spoofbench.sensors import SensorSuite, get_profile, observation_columns
from spoofbench.world import Drive, Scenario
from spoofbench.world.roadmap_export import road_map

__all__ = ["ENV_ID", "FLAT_ENV_ID", "MODES", "OBS_MODES", "SpoofEnv", "register_envs"]

#: The ``info`` key holding this frame's truth (scoring only).
TRUTH_KEY = "truth"
MODES = ("replay", "live", "closed-loop")
#: The ``info`` key of a closed-loop episode's harm, on its last frame (with truth in info).
HARM_KEY = "harm"
#: ``"dict"``: a ``Dict`` of scalar ``Box``es; ``"box"``: one flat float32 ``Box``.
OBS_MODES = ("dict", "box")
#: Unseeded resets draw the next traffic seed uniformly below this bound (from np_random).
SEED_BOUND = 2**31


#: Observation bounds, SI units. Positions are local east/north metres.
BOUNDS: dict[str, tuple[float, float]] = {
    "t": (0.0, 1e9),
    "segment": (0.0, 1e9),
    "gnss_e": (-1e8, 1e8),
    "gnss_n": (-1e8, 1e8),
    "gnss_valid": (0.0, 1.0),
    "gnss_hdop": (0.0, 1000.0),
    "gnss_sats": (0.0, 200.0),
    "speed": (-5.0, 90.0),
    "yaw_rate": (-6.0, 6.0),
    "heading": (-2 * np.pi, 2 * np.pi),
    "accel_long": (-100.0, 100.0),
    "accel_lat": (-100.0, 100.0),
    "steering": (-np.pi / 2, np.pi / 2),
    "gnss_speed": (0.0, 200.0),
    "gnss_course": (-2 * np.pi, 2 * np.pi),
    "cam_lateral": (-100.0, 100.0),
    "cam_heading": (-2 * np.pi, 2 * np.pi),
    "cam_width": (0.0, 100.0),
    "cam_conf": (0.0, 1.0),
}


def observation_space(columns: list[str] | tuple[str, ...]) -> spaces.Dict:
    """The ``Dict`` space: one float64 scalar ``Box`` per column, in column order."""
    return spaces.Dict(
        {
            c: spaces.Box(*BOUNDS.get(c, (-np.inf, np.inf)), shape=(), dtype=np.float64)
            for c in columns
        }
    )


def flat_observation_space(columns: list[str] | tuple[str, ...]) -> spaces.Box:
    """The flat space: a float32 vector, entry ``j`` is ``columns[j]`` (same bounds)."""
    low, high = zip(*(BOUNDS.get(c, (-np.inf, np.inf)) for c in columns), strict=True)
    return spaces.Box(
        np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32
    )


class SpoofEnv(gym.Env):
    """Replays (or simulates live) one attacked episode, one frame per step.

    Parameters (docs/environment.md, "Constructor keywords", has the full story)
    ----------
    episode:
        A prebuilt episode to replay (synthetic or AV-GPS). Every ``reset`` replays it.
    scenario, seed, sensor_seed, profile, attack, attack_options:
        Otherwise the episode recipe. ``reset(seed=s)`` gives the episode with traffic
        seed ``s`` and sensor seed ``s + (sensor_seed - seed)`` and seeds ``np_random``;
        an unseeded ``reset()`` draws the next traffic seed from ``np_random``. ``seed``
        (default None) is what the first unseeded reset uses: ``SpoofEnv(seed=4).reset()``
        is ``SpoofEnv().reset(seed=4)``.
    mode:
        ``"replay"`` or ``"live"`` (live needs a recipe, not an episode).
    cache_dir:
        The trajectory cache (default ``$SPOOFBENCH_CACHE`` or the per-user cache).
    obs_mode:
        ``"dict"`` (default) or ``"box"``: a float32 vector in :attr:`columns` order,
        the form stable-baselines3 and other RL libraries take as it is.
    truth_in_info:
        True (default): ``info["truth"]`` holds the frame's truth. False: ``info`` has no
        ``truth`` key, so a wrapper stacked on the env cannot read it; the streaming
        harness scores from its own copy of the episodes (docs/environment.md,
        'Truth in info').
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        episode: Episode | None = None,
        *,
        scenario: str | Path | Scenario = "highway",
        seed: int | None = None,
        sensor_seed: int | None = None,
        profile: str | None = None,
        attack: str | Attack | None = None,
        attack_options: dict | None = None,
        mode: str = "replay",
        cache_dir: str | Path | None = None,
        obs_mode: str = "dict",
        truth_in_info: bool = True,
        mitigation: bool = False,
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"unknown SpoofEnv mode {mode!r}; known: {', '.join(MODES)}")
        if obs_mode not in OBS_MODES:
            raise ConfigError(
                f"unknown SpoofEnv obs_mode {obs_mode!r}; known: {', '.join(OBS_MODES)}"
            )
        if mode == "live" and episode is not None:
            raise ConfigError(
                "live mode simulates its own episode; pass a scenario and "
                "seed instead of an episode"
            )
        if mode == "closed-loop" and episode is not None:
            raise ConfigError(
                "closed-loop mode drives the car by its own estimate, and a given episode "
                "(AV-GPS, a saved CSV) is a replay that cannot react; pass a scenario and "
                "seed instead of an episode"
            )
        if not isinstance(mitigation, bool):
            raise ConfigError(f"SpoofEnv: mitigation must be True or False, got {mitigation!r}")
        if mitigation and mode != "closed-loop":
            raise ConfigError(
                "SpoofEnv: mitigation acts on the car, which only mode='closed-loop' drives; "
                "pass mode='closed-loop' or leave mitigation out"
            )
        if sensor_seed is not None and seed is None:
            raise ConfigError(
                "SpoofEnv: sensor_seed needs seed too (the sensor seed follows the traffic "
                "seed at the offset sensor_seed - seed); pass seed= as well"
            )
        if not isinstance(truth_in_info, bool):
            raise ConfigError(
                f"SpoofEnv: truth_in_info must be True or False, got {truth_in_info!r}"
            )
        seed = _seed_value(seed, "SpoofEnv(seed=...)")
        sensor_seed = _seed_value(sensor_seed, "SpoofEnv(sensor_seed=...)")
        self.mode = mode
        self.mitigation = mitigation
        #: The closed-loop drive of the current episode (mode ``"closed-loop"``; its
        #: ``episode()`` and ``estimates()`` are complete once the episode has ended).
        self.closed_loop: Any = None
        #: What ``info["truth"]`` holds of a simulated frame: the truth columns, and in
        #: closed loop its own (the real car's offset from its kept lane, whether it crashed).
        self._truth_keys: tuple[str, ...] = TRUTH_COLUMNS
        self.obs_mode = obs_mode
        self.truth_in_info = truth_in_info
        self.cache_dir = cache_dir
        self._fixed = episode
        self._first_seed = None if seed is None else int(seed)
        self._sensor_offset = 0 if sensor_seed is None else int(sensor_seed) - int(seed)
        if episode is None:
            self._recipe: recipes.EpisodeRecipe | None = recipes.recipe(
                scenario,
                0 if seed is None else seed,
                sensor_seed=sensor_seed,
                profile=profile,
                attack=recipes.as_attack(attack, **(attack_options or {})),
            )
            names = observation_columns(self._recipe.profile)
            if mode == "closed-loop":
                _warn_if_lane_is_lost(self._recipe)
        else:
            self._recipe = None
            names = tuple(episode.obs_columns)
        #: Observation column names in the order of the flat ``Box``: the ``Dict``'s key
        #: order (gymnasium sorts it), so ``FlattenObservation`` gives the same order.
        self.columns: tuple[str, ...] = tuple(observation_space(names).spaces)
        columns = self.columns
        self.observation_space = (
            flat_observation_space(columns) if obs_mode == "box" else observation_space(columns)
        )
        self.action_space = spaces.Discrete(2)
        self.episode: Episode | None = None
        self._index = 0
        self._n = 0
        self._started = False

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = _seed_value(seed, "SpoofEnv.reset(seed=...)")
        if options is not None and not isinstance(options, dict):
            raise ConfigError(
                f"SpoofEnv.reset(options=...) takes a dict, got {type(options).__name__}; "
                "e.g. options={'episode': episode}"
            )
        if seed is None and self._first_seed is not None:
            seed = self._first_seed
        self._first_seed = None
        super().reset(seed=seed)
        options = options or {}
        if "episode" in options:
            self._fixed = self._check_episode(options["episode"])
        seeds: dict[str, int] = {}
        if self._fixed is None:
            traffic = int(seed) if seed is not None else self._draw_seed()
            self._recipe = self._with_seed(traffic)
            seeds = {"traffic_seed": self._recipe.seed, "sensor_seed": self._recipe.sensor_seed}
        self._index = 0
        if self.mode == "live":
            frame = self._start_live()
        elif self.mode == "closed-loop":
            frame = self._start_closed_loop()
        else:
            self.episode = (
                self._fixed
                if self._fixed is not None
                else recipes.build(self._recipe, cache_dir=self.cache_dir)
            )
            self._load_arrays(self.episode)
            frame = None
        obs, info = self._emit(frame)
        info.update(seeds)
        self._started = True
        return obs, info

    def step(self, action: Any):
        if not self._started:
            raise gym.error.ResetNeeded("SpoofEnv.step() before reset(); call reset() first")
        if self._index >= self._n - 1:
            raise gym.error.ResetNeeded("the episode has ended; call reset()")
        self._index += 1
        if self.mode == "closed-loop":
            frame = self._closed_loop_step(action)
        else:
            frame = self._live_step() if self.mode == "live" else None
        obs, info = self._emit(frame)
        terminated = self._index >= self._n - 1
        if terminated and self.closed_loop is not None and self.truth_in_info:
            info[HARM_KEY] = dataclasses.asdict(closed_loop_harm(self.closed_loop.episode().frame))
        return obs, 0.0, terminated, False, info

    @property
    def road_map(self) -> RoadMap | None:
        """The static road map of the current episode (read-only; docs/environment.md,
        'The road map'): the scenario's in live mode, the episode's in replay (the given
        episode's before the first reset; None for a recipe before it, and for an episode
        without one, such as AV-GPS)."""
        if self.mode in ("live", "closed-loop"):
            return road_map(self._recipe.scenario) if self._recipe is not None else None
        episode = self.episode if self.episode is not None else self._fixed
        return None if episode is None else episode.road_map

    # -- internals -----------------------------------------------------------------------
    def _draw_seed(self) -> int:
        """The next traffic seed, from ``np_random`` (so sub-envs seeded apart stay apart)."""
        low = max(0, -self._sensor_offset)  # the sensor seed must not go negative
        return int(self.np_random.integers(low, SEED_BOUND))

    def _with_seed(self, seed: int) -> recipes.EpisodeRecipe:
        rec = self._recipe
        return recipes.EpisodeRecipe(
            rec.scenario, seed, seed + self._sensor_offset, rec.profile, rec.attack
        )

    def _check_episode(self, episode: Any) -> Episode:
        if self.mode != "replay":
            raise ConfigError(
                f"reset(options={{'episode': ...}}) replays an episode; {self.mode} mode "
                "cannot, make the env with mode='replay'"
            )
        if not isinstance(episode, Episode):
            raise ConfigError(
                f"reset(options={{'episode': ...}}) needs a spoofbench Episode, got "
                f"{type(episode).__name__} {_short(episode)}; pass an Episode (e.g. from "
                "spoofbench.make_episode or Episode.read_csv)"
            )
        if tuple(observation_space(episode.obs_columns).spaces) != self.columns:
            raise ConfigError(
                f"reset(options={{'episode': ...}}): the episode's observation columns "
                f"({', '.join(episode.obs_columns)}) differ from this env's "
                f"({', '.join(self.columns)}); make a new SpoofEnv(episode) for it"
            )
        return episode

    def _load_arrays(self, episode: Episode) -> None:
        frame = episode.frame
        obs = np.nan_to_num(frame[list(self.columns)].to_numpy(dtype=np.float64), nan=0.0)
        self._obs = obs.astype(np.float32) if self.obs_mode == "box" else obs
        truth_cols = [c for c in TRUTH_COLUMNS if c in frame]
        self._truth_cols = truth_cols
        self._truth = frame[truth_cols].to_numpy(dtype=np.float64)
        self._t = frame["t"].to_numpy(dtype=np.float64)
        self._n = len(frame)

    def _emit(self, frame: dict[str, float] | None):
        """This frame's observation and info, as new objects (callers may keep them)."""
        i = self._index
        if frame is None:
            row = self._obs[i]
            t = float(self._t[i])
            truth = dict(zip(self._truth_cols, self._truth[i].tolist(), strict=True))
        else:
            row = np.nan_to_num(np.array([frame[c] for c in self.columns], dtype=np.float64))
            t = float(frame["t"])
            truth = {c: float(frame[c]) for c in self._truth_keys if c in frame}
        if self.obs_mode == "box":
            obs: Any = np.array(row, dtype=np.float32)
        else:
            obs = {c: np.array(row[j], dtype=np.float64) for j, c in enumerate(self.columns)}
        if not self.truth_in_info:
            return obs, {"step": i, "t": t}
        return obs, {TRUTH_KEY: truth, "step": i, "t": t}

    def _start_live(self) -> dict[str, float]:
        rec = self._recipe
        sc = rec.scenario
        self._source = Drive(sc, rec.seed)
        self._suite = SensorSuite(
            get_profile(rec.profile), sc.gnss_hz, sc.policy_hz, rec.sensor_seed
        )
        self._ratio = sc.policy_hz // sc.gnss_hz
        self._n = round(sc.duration_s * sc.gnss_hz) + 1
        self._suite.reset()
        if rec.attack is not None:
            # The recipe's seeds, as Attack.apply reads them from the episode's meta: a
            # ranged onset draws the same onset live as in replay.
            # A lane-following attack walks the road map (docs/attacks.md, 'Directions that
            # know the road'): the live stream passes the scenario's, as replay has it.
            rec.attack.reset(
                sc.duration_s,
                episode_seed=(rec.seed, rec.sensor_seed),
                road_map=self.road_map if rec.attack.needs_road_map else None,
            )
        return self._attacked(self._suite.step([self._source.reset()]))

    def _start_closed_loop(self) -> dict[str, Any]:
        """Start the closed-loop drive of the recipe (docs/environment.md, 'Closed loop')."""
        from spoofbench.closed_loop import LOOP_TRUTH_COLUMNS, ClosedLoop  # only when used

        if self.closed_loop is not None:
            self.closed_loop.close()
        self.closed_loop = ClosedLoop(self._recipe, mitigation=self.mitigation)
        self._truth_keys = (*TRUTH_COLUMNS, *LOOP_TRUTH_COLUMNS)
        self._n = self.closed_loop.n_frames
        return self.closed_loop.reset()

    def _closed_loop_step(self, action: Any) -> dict[str, Any]:
        """The agent's alarm (action 1) reaches the car: with ``mitigation`` it falls back
        to dead reckoning (+ lane camera) from the next frame on."""
        if int(action) == 1:
            self.closed_loop.alarm()
        frame = self.closed_loop.step()
        if self.closed_loop.done:
            self.closed_loop.close()  # the highway-env env goes back to the spares
        return frame

    def _live_step(self) -> dict[str, float]:
        rows = [self._source.step() for _ in range(self._ratio)]
        return self._attacked(self._suite.step(rows))

    def _attacked(self, frame: dict[str, float]) -> dict[str, float]:
        attack = self._recipe.attack
        return attack.step(frame) if attack is not None else frame


def _warn_if_lane_is_lost(rec: recipes.EpisodeRecipe) -> None:
    """One warning where the closed-loop car cannot keep its lane with no attack (its
    profile has no lane camera and no RTK-grade GNSS; `spoofbench run --closed-loop`
    refuses it): its harm would be the sensors', not the attack's."""
    from spoofbench.closed_loop.many import keeps_its_lane

    if not keeps_its_lane(rec.profile):
        warnings.warn(
            f"SpoofEnv(mode='closed-loop'): on profile {rec.profile!r} the car leaves its "
            "lane by its GNSS bias with no attack (no lane camera); use profile 'rtk' or "
            "'automotive-lane' to measure the attack's harm (docs/closed-loop.md)",
            UserWarning,
            stacklevel=3,
        )


def _seed_value(seed: Any, where: str) -> int | None:
    """``seed`` as an int (None stays None), or a one-line error: a bool is not a seed
    (``True`` would silently be seed 1), nor is a negative number or a float."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(
            f"{where}: a seed is a non-negative integer or None, got {_short(seed)} "
            f"({type(seed).__name__})"
        )
    return int(seed)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
