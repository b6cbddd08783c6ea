"""The closed-loop drive: the ego steers by its fused estimate, so a spoofed GNSS moves the car.

Once per sensor frame :class:`ClosedLoop` does what a car does (docs/closed-loop.md):

1. the world advances ``policy_hz / gnss_hz`` policy steps (:class:`~spoofbench.world.Drive`;
   the ego's path following reads the pose set in step 4, never the simulator's);
2. the sensors measure the true car (:meth:`SensorSuite.step`) and the attack corrupts the
   GNSS fix (:meth:`Attack.step`), exactly as the live environment composes them;
3. an optional ``monitor`` (a streaming detector with its threshold: ``callable(obs) ->
   bool``, e.g. :class:`DetectorMonitor`) sees the frame's observation columns only and
   may raise an alarm; with
   ``mitigation=True`` the estimator falls back to dead reckoning + lane camera from the
   first alarm on (that frame included);
4. the :class:`~spoofbench.closed_loop.estimator.FusedEstimator` fuses the observation and
   the ego gets the estimate (:meth:`EgoHabits.set_pose`) for the next interval.

The result is an :class:`~spoofbench.episode.Episode` of the usual schema, whose truth is the
real simulated car's (``true_e``/``true_n``, ``lane_lateral``, …), plus two truth columns a
closed loop adds (:data:`LOOP_TRUTH_COLUMNS`), and a separate table of the estimate per
frame (:data:`ESTIMATE_COLUMNS`, for plotting; never an observation). Everything is a
function of the recipe's ``(seed, sensor_seed)`` (and the monitor), bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.closed_loop.estimator import Estimate, FusedEstimator
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, Episode
from spoofbench.errors import ConfigError
from spoofbench.harm import ClosedLoopHarm, closed_loop_harm
from spoofbench.recipes import EpisodeRecipe
from spoofbench.sensors import FRAME_COLUMNS, SensorSuite, get_profile
from spoofbench.world import Drive, Scenario
from spoofbench.world.roadmap_export import road_map

#: A monitor: the frame's observation columns in, "alarm now" out (causal by construction:
#: it is called once per frame, in order, and sees nothing else).
Monitor = Callable[[Mapping[str, float]], bool]

#: Truth a closed loop adds to the episode table. ``kept_lateral``: the real car's signed
#: offset [m] from the centre-line of the lane its controller keeps (left positive; equal
#: to ``lane_lateral`` while the car is in that lane, and still meaningful once it has
#: left it); ``crashed``: 1 from the ego's first collision on.
LOOP_TRUTH_COLUMNS: tuple[str, ...] = ("kept_lateral", "crashed")
#: The per-frame estimate table (:meth:`ClosedLoop.estimates`).
ESTIMATE_COLUMNS: tuple[str, ...] = (
    "t",
    "est_e",
    "est_n",
    "est_heading",
    "est_cross_sigma",
    "est_kept_lateral",
    "used_gnss",
    "used_camera",
    "alarm",
    "fallback",
)


class DetectorMonitor:
    """A streaming detector with a frozen threshold as a :data:`Monitor`: it alarms on a
    frame whose score is at least the threshold (``spoofbench.scoring``'s one comparison;
    a NaN score, a failed detector's, never alarms).

    ``detector`` is a fitted spoofbench detector (anything with ``begin_episode()``,
    ``observe(frame) -> score``, ``alarm_threshold`` and a ``road_map`` attribute); the loop
    calls :meth:`begin_episode` with the episode's road map at every reset. ``threshold``
    defaults to the detector's ``alarm_threshold``. :attr:`scores` keeps this episode's.
    """

    def __init__(self, detector: Any, threshold: float | None = None) -> None:
        for needed in ("begin_episode", "observe"):
            if not callable(getattr(detector, needed, None)):
                raise ConfigError(
                    f"DetectorMonitor needs a streaming detector (with {needed}()), got "
                    f"{type(detector).__name__}; pass a fitted spoofbench detector"
                )
        self.detector = detector
        self.threshold = float(detector.alarm_threshold if threshold is None else threshold)
        self.scores: list[float] = []

    def begin_episode(self, road: Any) -> None:
        """Start an episode: the detector's streaming state and its map."""
        self.detector.road_map = road
        self.detector.begin_episode()
        self.scores = []

    def __call__(self, obs: Mapping[str, float]) -> bool:
        score = float(self.detector.observe(obs))
        self.scores.append(score)
        return math.isfinite(score) and score >= self.threshold


def _lane_id(index: tuple[str, str, int]) -> str:
    """The road map's id of a highway-env lane index (``"from>to:index"``)."""
    return f"{index[0]}>{index[1]}:{index[2]}"


def _check_recipe(rec: Any) -> EpisodeRecipe:
    """The recipe, or one line: a closed loop needs a scenario it can simulate."""
    if isinstance(rec, Episode) or not isinstance(getattr(rec, "scenario", None), Scenario):
        what = "an Episode" if isinstance(rec, Episode) else f"{type(rec).__name__}"
        raise ConfigError(
            f"closed loop needs a simulated scenario, got {what} without one: a replayed "
            "episode (AV-GPS or a saved CSV) cannot react to its own estimate; pass a "
            "recipe, e.g. spoofbench.recipes.recipe('highway', seed)"
        )
    return rec


class ClosedLoop:
    """One closed-loop drive of a recipe, one sensor frame per :meth:`step`.

    ``monitor``: see :data:`Monitor`; ``mitigation``: fall back to dead reckoning (+ lane
    camera) from the first alarm on, the monitor's or :meth:`alarm`'s. The estimator
    fuses the camera against the scenario's road map
    (:func:`spoofbench.world.roadmap_export.road_map`), in the lane the ego keeps.
    """

    def __init__(
        self,
        rec: EpisodeRecipe,
        *,
        monitor: Monitor | None = None,
        mitigation: bool = False,
    ) -> None:
        self.recipe = _check_recipe(rec)
        if monitor is not None and not callable(monitor):
            raise ConfigError(
                f"closed loop: monitor must be a callable(observation) -> bool, got "
                f"{type(monitor).__name__}"
            )
        if not isinstance(mitigation, bool):
            raise ConfigError(f"closed loop: mitigation must be True or False, got {mitigation!r}")
        self.monitor = monitor
        self.mitigation = mitigation
        sc = self.recipe.scenario
        self.ratio = sc.policy_hz // sc.gnss_hz
        self.n_frames = round(sc.duration_s * sc.gnss_hz) + 1
        self._drive: Drive | None = None

    # -- stepping ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Whether the last frame (t = duration_s) has been produced."""
        return self._drive is not None and len(self._frames) >= self.n_frames

    @property
    def first_alarm_s(self) -> float | None:
        """``t`` of the first alarm so far (None: none yet)."""
        return self._first_alarm

    def alarm(self) -> None:
        """Raise an alarm now (what a monitor returning True does): with ``mitigation``,
        the next estimator update and every later one ignore GNSS."""
        if self._first_alarm is None:
            self._first_alarm = self._t
        self._alarmed = True

    def reset(self) -> dict[str, Any]:
        """Start the drive; return frame 0 (observation and truth columns, as the live
        environment's frames, plus :data:`LOOP_TRUTH_COLUMNS`)."""
        rec, sc = self.recipe, self.recipe.scenario
        if self._drive is not None:
            self._drive.close()
        self._drive = Drive(sc, rec.seed)
        self._suite = SensorSuite(
            get_profile(rec.profile), sc.gnss_hz, sc.policy_hz, rec.sensor_seed
        )
        if rec.attack is not None:
            # The recipe's seeds, as Attack.apply reads them from an episode's meta, and
            # the road a lane-following attack moves the fix along.
            rec.attack.reset(
                sc.duration_s, episode_seed=(rec.seed, rec.sensor_seed), road_map=road_map(sc)
            )
        self._frames: list[dict[str, Any]] = []
        self._estimates: list[tuple[float, ...]] = []
        self._first_alarm: float | None = None
        self._alarmed = False
        self._t = 0.0
        start = getattr(self.monitor, "begin_episode", None)
        if callable(start):  # a stateful monitor (DetectorMonitor) starts its episode
            start(road_map(sc))
        row = self._drive.reset()
        ego = self._drive.vehicle
        ego.close_loop()
        self._lane_id = _lane_id(ego.target_lane_index)
        self._estimator = FusedEstimator(rec.profile, sc.gnss_hz, road_map(sc), self._lane_id)
        frame, obs = self._measure([row])
        return self._close(frame, self._estimator.reset(obs))

    def step(self) -> dict[str, Any]:
        """Advance one sensor frame (see the module doc); return it."""
        if self._drive is None:
            raise RuntimeError("call ClosedLoop.reset() before step()")
        if self.done:
            raise RuntimeError("the closed-loop drive is over (done is True); call reset()")
        rows = [self._drive.step() for _ in range(self.ratio)]
        lane_id = _lane_id(self._drive.vehicle.target_lane_index)
        if lane_id != self._lane_id:  # the route goes on into its next lane
            self._lane_id = lane_id
            self._estimator.set_lane(lane_id)
        frame, obs = self._measure(rows)
        fallback = self.mitigation and self._alarmed
        return self._close(frame, self._estimator.update(obs, fallback=fallback))

    def _measure(self, rows: list[dict[str, float]]) -> tuple[dict[str, Any], dict[str, Any]]:
        """The frame of these truth rows (attacked), the monitor's verdict on it, and its
        observation columns (what the monitor and the estimator see)."""
        frame = self._suite.step(rows)
        attack = self.recipe.attack
        if attack is not None:
            frame = attack.step(frame)
        self._t = float(frame["t"])
        obs = {c: v for c, v in frame.items() if c in _OBS}
        if self.monitor is not None and bool(self.monitor(dict(obs))):
            self.alarm()
        return frame, obs

    def _close(self, frame: dict[str, Any], est: Estimate) -> dict[str, Any]:
        """Hand the estimate to the ego, record the frame's truth and estimate."""
        from spoofbench.world.ego import EstimatedPose

        ego = self._drive.vehicle
        ego.set_pose(EstimatedPose(est.e, est.n, est.heading, frame["speed"]))
        lane = ego.road.network.get_lane(ego.target_lane_index)
        kept = float(lane.local_coordinates(ego.position)[1])
        est_kept = float(lane.local_coordinates(np.array([est.e, est.n]))[1])
        frame = {**frame, "kept_lateral": kept, "crashed": float(self._drive.crashed)}
        self._frames.append(frame)
        self._estimates.append(
            (
                self._t,
                est.e,
                est.n,
                est.heading,
                est.cross_sigma_m,
                est_kept,
                float(est.used_gnss),
                float(est.used_camera),
                float(self._alarmed),
                float(self.mitigation and self._alarmed),
            )
        )
        return frame

    def close(self) -> None:
        """End the drive (its highway-env env goes back to the thread's spares)."""
        if self._drive is not None:
            self._drive.close()

    # -- results -------------------------------------------------------------------------
    def episode(self) -> Episode:
        """The frames so far as an Episode (observations + truth + :data:`LOOP_TRUTH_COLUMNS`),
        with its scenario's road map as every synthetic episode has."""
        rec, sc = self.recipe, self.recipe.scenario
        names = [c for c in (*FRAME_COLUMNS, *LOOP_TRUTH_COLUMNS) if c in self._frames[0]]
        names += [c for c in self._frames[0] if c not in names]
        columns = {c: np.array([f[c] for f in self._frames]) for c in names}
        meta = {
            "scenario": sc.name,
            "seed": rec.seed,
            "sensor_seed": rec.sensor_seed,
            "profile": get_profile(rec.profile).name,
            "rate_hz": float(sc.gnss_hz),
            "duration_s": float(sc.duration_s),
            "attack": None if rec.attack is None else rec.attack.describe(),
            "closed_loop": {
                "mitigation": self.mitigation,
                "monitor": self.monitor is not None,
                "first_alarm_s": self._first_alarm,
            },
        }
        source = f"{sc.name} closed loop (seed {rec.seed}, sensor seed {rec.sensor_seed})"
        return Episode.from_columns(columns, meta, source=source, road_map=road_map(sc))

    def estimates(self) -> pd.DataFrame:
        """The estimate per frame (:data:`ESTIMATE_COLUMNS`): for plots, not for detectors."""
        return pd.DataFrame(self._estimates, columns=list(ESTIMATE_COLUMNS))


_OBS = frozenset((*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS))


@dataclass
class ClosedLoopRun:
    """A finished closed-loop drive: its episode, its estimate table and its harm."""

    episode: Episode
    estimates: pd.DataFrame
    harm: ClosedLoopHarm

    @property
    def first_alarm_s(self) -> float:
        """``t`` of the first alarm (NaN: none)."""
        value = self.episode.meta["closed_loop"]["first_alarm_s"]
        return math.nan if value is None else float(value)


def run_closed_loop(
    rec: EpisodeRecipe,
    *,
    monitor: Monitor | None = None,
    mitigation: bool = False,
) -> ClosedLoopRun:
    """Drive a recipe in closed loop to the end (see :class:`ClosedLoop`)."""
    loop = ClosedLoop(rec, monitor=monitor, mitigation=mitigation)
    try:
        loop.reset()
        while not loop.done:
            loop.step()
    finally:
        loop.close()
    episode = loop.episode()
    return ClosedLoopRun(episode, loop.estimates(), closed_loop_harm(episode.frame))
