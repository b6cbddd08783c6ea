"""SpoofEnv: a gymnasium environment that presents an episode one sensor frame per step.

Registered as ``spoofbench/SpoofEnv-v0``. The observation is a ``Dict`` of scalar
``Box`` spaces, one per observation column (what a car sees). Truth — label, true
position, attack offset — is only in ``info["truth"]``; detectors are wrappers that read
the observation and must not look there.

While a frame has no fix (``gnss_valid = 0``) its GNSS fields read 0.0, since a
gymnasium space cannot hold NaN; the Episode table keeps NaN there.

Two modes give the same frames for the same seeds:

- ``replay`` (default, fast): steps a prebuilt :class:`~spoofbench.episode.Episode`,
  given directly or built from the trajectory cache.
- ``live``: steps highway-env, the sensors and the attack once per frame, for users who
  want the simulator in the loop.

The action is the agent's alarm (``Discrete(2)``); it does not change the world and the
reward is always 0 — spoofbench scores detectors from ``info``, not from rewards.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from spoofbench import recipes
from spoofbench.attacks import Attack
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError
from spoofbench.sensors import SensorSuite, get_profile
from spoofbench.world import Drive, Scenario

ENV_ID = "spoofbench/SpoofEnv-v0"
#: The ``info`` key holding this frame's truth (scoring only).
TRUTH_KEY = "truth"
MODES = ("replay", "live")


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
}


def observation_space(columns: list[str]) -> spaces.Dict:
    return spaces.Dict(
        {
            c: spaces.Box(*BOUNDS.get(c, (-np.inf, np.inf)), shape=(), dtype=np.float64)
            for c in columns
        }
    )


class SpoofEnv(gym.Env):
    """Replays (or simulates live) one attacked episode, one frame per step.

    Parameters
    ----------
    episode:
        A prebuilt episode to replay (synthetic or AV-GPS). ``reset`` replays it again.
    scenario, seed, sensor_seed, profile, attack:
        Otherwise the episode recipe. ``reset(seed=s)`` switches to traffic and sensor
        seed ``s``; a plain ``reset()`` moves on to the next seed.
    mode:
        ``"replay"`` or ``"live"`` (live needs a recipe, not an episode).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        episode: Episode | None = None,
        *,
        scenario: str | Path | Scenario = "highway",
        seed: int = 0,
        sensor_seed: int | None = None,
        profile: str | None = None,
        attack: str | Attack | None = None,
        attack_options: dict | None = None,
        mode: str = "replay",
        cache_dir: str | Path | None = None,
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"unknown SpoofEnv mode {mode!r}; known: {', '.join(MODES)}")
        if mode == "live" and episode is not None:
            raise ConfigError(
                "live mode simulates its own episode; pass a scenario and "
                "seed instead of an episode"
            )
        self.mode = mode
        self.cache_dir = cache_dir
        self._fixed = episode
        self._sensor_offset = 0 if sensor_seed is None else int(sensor_seed) - int(seed)
        if episode is None:
            self._recipe = recipes.recipe(
                scenario,
                seed,
                sensor_seed=sensor_seed,
                profile=profile,
                attack=recipes.as_attack(attack, **(attack_options or {})),
            )
            columns = [*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS]
        else:
            self._recipe = None
            columns = episode.obs_columns
        self.columns = columns
        self.observation_space = observation_space(columns)
        self.action_space = spaces.Discrete(2)
        self.episode: Episode | None = None
        self._index = 0
        self._n = 0
        self._resets = 0

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "episode" in options:
            self._fixed = options["episode"]
        if self._recipe is not None and self._fixed is None:
            if seed is not None:
                self._recipe = self._with_seed(int(seed))
            elif self._resets:
                self._recipe = self._with_seed(self._recipe.seed + 1)
        self._resets += 1
        self._index = 0
        if self.mode == "live":
            frame = self._start_live()
        else:
            self.episode = (
                self._fixed
                if self._fixed is not None
                else recipes.build(self._recipe, cache_dir=self.cache_dir)
            )
            self._load_arrays(self.episode)
            frame = None
        return self._emit(frame)

    def step(self, action: Any):
        if self._index >= self._n - 1:
            raise gym.error.ResetNeeded("the episode has ended; call reset()")
        self._index += 1
        frame = self._live_step() if self.mode == "live" else None
        obs, info = self._emit(frame)
        terminated = self._index >= self._n - 1
        return obs, 0.0, terminated, False, info

    # -- internals -----------------------------------------------------------------------
    def _with_seed(self, seed: int) -> recipes.EpisodeRecipe:
        rec = self._recipe
        return recipes.EpisodeRecipe(
            rec.scenario, seed, seed + self._sensor_offset, rec.profile, rec.attack
        )

    def _load_arrays(self, episode: Episode) -> None:
        frame = episode.frame
        self._obs = np.nan_to_num(frame[self.columns].to_numpy(dtype=np.float64), nan=0.0)
        truth_cols = [c for c in TRUTH_COLUMNS if c in frame]
        self._truth_cols = truth_cols
        self._truth = frame[truth_cols].to_numpy(dtype=np.float64)
        self._t = frame["t"].to_numpy()
        self._n = len(frame)

    def _emit(self, frame: dict[str, float] | None):
        i = self._index
        if frame is None:
            row = self._obs[i]
            obs = {c: row[j, ...] for j, c in enumerate(self.columns)}
            truth = dict(zip(self._truth_cols, self._truth[i].tolist(), strict=True))
        else:
            obs = {
                c: np.array(np.nan_to_num(frame[c], nan=0.0), dtype=np.float64)
                for c in self.columns
            }
            truth = {c: float(frame[c]) for c in TRUTH_COLUMNS if c in frame}
        return obs, {TRUTH_KEY: truth, "step": i, "t": float(obs["t"])}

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
            rec.attack.reset(sc.duration_s)
        return self._attacked(self._suite.step([self._source.reset()]))

    def _live_step(self) -> dict[str, float]:
        rows = [self._source.step() for _ in range(self._ratio)]
        return self._attacked(self._suite.step(rows))

    def _attacked(self, frame: dict[str, float]) -> dict[str, float]:
        attack = self._recipe.attack
        return attack.step(frame) if attack is not None else frame


def register_envs() -> None:
    """Register ``spoofbench/SpoofEnv-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="spoofbench.env:SpoofEnv")


register_envs()
