"""The detector conformance check, in the spirit of gymnasium's ``check_env`` and
scikit-learn's ``check_estimator``.

:func:`check_detector` proves, on small episodes, the properties every spoofbench
detector must have and reports each as pass/fail with a one-line reason:

=============  ==========================================================================
api            class attributes are valid; parameters round-trip through ``clone``
latency        the median time of one step (``observe``) is within ``max_step_us``
               (default 2000 µs); measured first and briefly, so a slow detector fails
               in about a second and every other check is skipped
finite         every score is a finite number (a string such as ``"0.75"`` is not) and
               the detector never errors
inputs         ``fit``, ``score_batch`` (and ``score_many``) leave their tables, and
               ``update`` the frame it is given, exactly as they were
determinism    two fresh instances give bit-identical scores on the same data
causality      perturbing frames after t never changes a score up to t (batch and stream)
episode-reset  scoring A then B equals scoring B fresh (batch, and through stacked wrappers
               reset to a new episode)
segment-reset  no state crosses a segment boundary
truth-blind    scores are unchanged when ``info["truth"]`` is perturbed or stripped,
               through a wrapper stack on a real :class:`~spoofbench.env.SpoofEnv`
batch-stream   ``score_batch`` equals stepping the wrapper (to 1e-9)
uses           columns outside ``uses`` (and ``segment``) do not change the scores; with
               ``uses = ()`` (undeclared) it finds and lists the columns that do
=============  ==========================================================================

A check that needs a property that already failed (most need determinism) is skipped,
so a report names the property that is broken rather than everything downstream of it.
Each check runs within :data:`CHECK_TIMEOUT_S`; one past it fails, and the checks after
it are skipped, so a check never takes more than a few minutes whatever the detector.

``uses`` is a declaration, not a requirement: ``uses = ()`` means *undeclared* (the
detector may read any observation column). Fairness does not rest on it — truth-blindness
is proved over every observation column either way — but the quality-blind track of
AV-GPS can only say which hidden columns a detector reads when it declares them, so the
``uses`` check of an undeclared detector passes and names the columns its scores depend
on, ready to paste into ``uses``.

:func:`quick_check` runs the checks that need no long run (determinism, truth-blind,
episode reset, batch = streaming) on two short curvy-road episodes, in about a second,
and returns one line naming the detector and the failed check, or None: the harness's
pre-flight.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import pandas as pd

from spoofbench.detectors.base import DETECTORS, SCORE_KEY, Detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError, one_line
from spoofbench.parallel import TimeLimitExceeded, time_limit

Status = Literal["pass", "fail", "skip"]
#: Batch and streaming may differ by float rounding (vectorised vs per-frame arithmetic).
BATCH_TOLERANCE = 1e-9
_KINDS = ("probability", "statistic")
#: The latency budget: the most a detector's median step (``observe``) may take, in µs
#: (``spoofbench check --max-step-us``). The built-ins take 1-500 µs.
DEFAULT_MAX_STEP_US = 2000.0
#: Steps the latency check times at most; it stops sooner once that many steps at the
#: budget (or 1 s, if longer) have passed, so a detector that sleeps fails in a second.
LATENCY_STEPS = 200
#: The longest one check may run (seconds); past it the check fails, the rest are skipped.
CHECK_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class CheckResult:
    """One property: its name, ``pass``/``fail``/``skip`` and a one-line reason."""

    name: str
    status: Status
    reason: str


@dataclass
class CheckReport:
    """What :func:`check_detector` found; ``str(report)`` is a readable table."""

    detector: str
    results: list[CheckResult] = field(default_factory=list)
    latency_us: float | None = None

    @property
    def passed(self) -> bool:
        return bool(self.results) and all(r.status == "pass" for r in self.results)

    def __getitem__(self, name: str) -> CheckResult:
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(name)

    def __str__(self) -> str:
        width = max(len(r.name) for r in self.results) if self.results else 5
        lines = [f"spoofbench check: {self.detector}", f"  {'check':<{width}}  result  reason"]
        for r in self.results:
            shown = "FAIL" if r.status == "fail" else r.status
            lines.append(f"  {r.name:<{width}}  {shown:<6}  {r.reason}")
        failed = [r.name for r in self.results if r.status == "fail"]
        verdict = "PASSED" if self.passed else f"FAILED ({', '.join(failed) or 'incomplete'})"
        lines.append(f"  {verdict}")
        return "\n".join(lines)


class _CheckFailed(Exception):
    """A property does not hold; the message is the report's reason."""


# -- default data ----------------------------------------------------------------------------
#: The scenario a detector that needs a road map (and the lane camera) is checked on: the
#: hand-made curvy road has neither (docs/lanes.md).
LANE_CHECK_SCENARIO = "highway-lane"
#: Seconds of each of its drives a check episode keeps (one segment per drive).
LANE_CHECK_SEGMENT_S = 30.0


def _two_segments(parts: Sequence[Episode]) -> Episode:
    """The first :data:`LANE_CHECK_SEGMENT_S` of each drive, one segment each (``t``
    restarts per segment, as the schema allows), with their shared road map."""
    frames = []
    for k, ep in enumerate(parts):
        frame = ep.frame[ep.frame["t"] <= LANE_CHECK_SEGMENT_S]
        frames.append(frame.assign(segment=k))
    first = parts[0]
    return Episode(
        pd.concat(frames, ignore_index=True),
        dict(first.meta),
        source=f"{first.source} (check)",
        road_map=first.road_map,
    )


def lane_episodes(seed: int = 0) -> tuple[list[Episode], list[pd.DataFrame]]:
    """:func:`default_episodes` for a detector that needs the road map: synthetic drives
    of :data:`LANE_CHECK_SCENARIO` (lane camera and map), a clean and a ramp-attacked
    episode of two segments each, and a clean drive to fit on."""
    from spoofbench.recipes import make_episode  # the simulator: only for these detectors

    ramp = {"attack": "ramp", "rate": 0.5, "onset_s": 8.0}
    clean = [make_episode(LANE_CHECK_SCENARIO, seed + k) for k in range(2)]
    attacked = [make_episode(LANE_CHECK_SCENARIO, seed + k, **ramp) for k in range(2)]
    fit_on = [make_episode(LANE_CHECK_SCENARIO, seed + 2).observations()]
    return [_two_segments(clean), _two_segments(attacked)], fit_on


def default_episodes(seed: int = 0) -> tuple[list[Episode], list[pd.DataFrame]]:
    """Small hand-made episodes to check on (a clean and a ramp-attacked one, both with
    two segments and a GNSS outage) and a clean calibration table to fit on."""
    kw = dict(duration_s=30.0, segments=2, outage=(12.0, 0.5))
    episodes = [
        handmade_episode(seed, **kw),
        handmade_episode(seed + 1, attack="ramp", rate=0.5, onset_s=8.0, **kw),
    ]
    fit_on = [handmade_episode(seed + 2, duration_s=60.0).observations()]
    return episodes, fit_on


def _as_episode(item: Episode | pd.DataFrame, i: int) -> Episode:
    if isinstance(item, Episode):
        return item
    if isinstance(item, pd.DataFrame):
        frame = item if "label" in item else item.assign(label=0)
        return Episode(frame, source=f"<check episode {i}>")
    raise ConfigError(
        f"check_detector: episodes[{i}] is a {type(item).__name__}; give "
        "Episode objects or observation DataFrames"
    )


# -- scoring helpers --------------------------------------------------------------------------
def _stack(
    dets: Sequence[Detector], episode: Episode, between: Callable[[gym.Env], gym.Env] | None = None
) -> gym.Env:
    """A SpoofEnv replaying ``episode``, then ``between``, then ``dets`` (first innermost)."""
    from spoofbench.env import SpoofEnv  # imported here: the env pulls in highway-env

    env: gym.Env = SpoofEnv(episode)
    if between is not None:
        env = between(env)
    for det in dets:
        env = det.wrap(env)
    return env


def _run(
    env: gym.Env, keys: Sequence[str], n_frames: int, reset_options: dict | None = None
) -> dict[str, np.ndarray]:
    """Reset ``env`` and step it through ``n_frames`` frames; each key's scores."""
    out: dict[str, list[float]] = {key: [] for key in keys}
    _, info = env.reset(options=reset_options)
    for step in range(n_frames):
        if step:
            info = env.step(0)[-1]
        for key in out:
            out[key].append(info[SCORE_KEY][key])
    return {k: np.array(v, dtype=float) for k, v in out.items()}


def _stream(
    dets: Sequence[Detector], episode: Episode, between: Callable[[gym.Env], gym.Env] | None = None
) -> dict[str, np.ndarray]:
    """Scores of stacked detectors stepping a SpoofEnv over ``episode``."""
    return _run(_stack(dets, episode, between), [d.info_key for d in dets], len(episode))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _first_diff(a: np.ndarray, b: np.ndarray) -> str:
    if a.shape != b.shape:
        return f"{len(a)} scores vs {len(b)}"
    diff = ~((a == b) | (np.isnan(a) & np.isnan(b)))
    i = int(np.flatnonzero(diff)[0])
    return f"first difference at step {i}: {float(a[i])!r} vs {float(b[i])!r}"


class _TruthFilter(gym.Wrapper):
    """Sits between the env and the detectors and replaces or removes ``info["truth"]``."""

    def __init__(self, env: gym.Env, mode: str, seed: int) -> None:
        super().__init__(env)
        self.mode = mode
        self.rng = np.random.default_rng(seed)

    def _filter(self, info: dict) -> dict:
        if self.mode == "strip":
            info.pop("truth", None)
        else:
            info["truth"] = {k: float(self.rng.normal(0, 100)) for k in info.get("truth", {})}
        return info

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return obs, self._filter(info)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._filter(info)


def _perturb(
    obs: pd.DataFrame, rows: np.ndarray, columns: Sequence[str], rng: np.random.Generator
) -> pd.DataFrame:
    """Strongly perturb ``columns`` on ``rows``, keeping every value plausible."""
    out = obs.copy()
    k = len(rows)
    for col in columns:
        if col not in out or k == 0:
            continue
        v = out[col].to_numpy(dtype=float).copy()
        if col == "t":
            v = v * 1.37 + 0.5
        elif col in ("gnss_e", "gnss_n"):
            v[rows] = v[rows] + rng.normal(0.0, 50.0, k)
        elif col in ("heading", "gnss_course"):
            v[rows] = rng.uniform(-math.pi, math.pi, k)
        elif col == "gnss_valid":
            v[rows] = 1.0 - v[rows]
        elif col == "gnss_sats":
            v[rows] = rng.integers(0, 20, k)
        elif col == "gnss_hdop":
            v[rows] = rng.uniform(0.5, 150.0, k)
        elif col in ("speed", "gnss_speed"):
            v[rows] = rng.uniform(0.0, 40.0, k)
        elif col == "cam_conf":  # a confidence; a quarter of the rows see no lane
            v[rows] = np.where(rng.random(k) < 0.25, 0.0, rng.uniform(0.1, 1.0, k))
        elif col == "cam_width":
            v[rows] = rng.uniform(2.5, 5.0, k)
        elif col == "cam_lateral":
            v[rows] = rng.uniform(-2.0, 2.0, k)
        elif col == "segment":
            continue
        else:
            v[rows] = rng.uniform(-0.5, 0.5, k)
        out[col] = v
    if "gnss_valid" in columns:
        for col in ("gnss_e", "gnss_n"):
            fix = out[col].to_numpy(dtype=float).copy()
            hole = np.zeros(len(fix), dtype=bool)
            hole[rows] = ~np.isfinite(fix[rows])
            fix[hole] = rng.normal(0.0, 50.0, int(hole.sum()))
            out[col] = fix
    return out


def _with_obs(episode: Episode, obs: pd.DataFrame) -> Episode:
    frame = episode.frame.copy()
    frame[obs.columns] = obs.to_numpy()
    return Episode(frame, episode.meta, source=episode.source, road_map=episode.road_map)


# -- the check --------------------------------------------------------------------------------
class _Checker:
    def __init__(
        self,
        cls: type[Detector],
        params: dict[str, Any],
        episodes: list[Episode],
        fit_on: list[pd.DataFrame],
        seed: int,
        max_step_us: float | None = DEFAULT_MAX_STEP_US,
    ) -> None:
        self.max_step_us = max_step_us
        self.latency_us: float | None = None
        self.cls = cls
        self.params = params
        self.episodes = episodes
        self.fit_on = fit_on
        self.seed = seed
        self.obs = [ep.observations() for ep in episodes]

    def fresh(self, key: str | None = None) -> Detector:
        det = self.cls(**self.params)
        if key is not None:
            det.key = key
        fitted = det.fit([t.copy() for t in self.fit_on])  # what it changes stays its own
        if fitted is not det:
            raise _CheckFailed(f"fit() returned {type(fitted).__name__}, not the detector itself")
        return det

    def batch(self, det: Detector, obs: pd.DataFrame, *, copy: bool = True) -> np.ndarray:
        """``score_batch`` of a copy of ``obs`` (of ``obs`` itself with ``copy=False``),
        refused unless it is one number per frame (a string is not a number, even one that
        reads as one)."""
        values = det.score_batch(obs.copy() if copy else obs)
        raw = np.asarray(values)
        if raw.dtype.kind not in "biuf":
            raise _CheckFailed(
                f"score_batch returned non-numeric scores ({type(values).__name__} of dtype "
                f"{raw.dtype}); return one number per frame"
            )
        if raw.shape != (len(obs),):
            raise _CheckFailed(
                f"score_batch returned shape {raw.shape} for {len(obs)} frames; return one "
                "score per frame"
            )
        return raw.astype(float)

    def rng(self, salt: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, salt])

    # -- properties ----------------------------------------------------------------------
    def api(self) -> str:
        cls = self.cls
        if not isinstance(cls.name, str):
            raise _CheckFailed(f"class attribute name must be a string, got {cls.name!r}")
        desc = cls.description
        if not isinstance(desc, str) or not desc.strip() or "\n" in desc.strip():
            raise _CheckFailed(
                "class attribute description must be one non-empty line; give the class "
                "a docstring (its summary is the default) or set description"
            )
        if cls.score_kind not in _KINDS:
            raise _CheckFailed(f"score_kind {cls.score_kind!r} is not one of {_KINDS}")
        if not isinstance(cls.is_bound, bool):
            raise _CheckFailed(f"is_bound must be a bool, got {cls.is_bound!r}")
        known = (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS)
        if isinstance(cls.uses, str) or not all(isinstance(c, str) for c in cls.uses):
            raise _CheckFailed(f"uses must be a tuple of column names, got {cls.uses!r}")
        odd = [c for c in cls.uses if c not in known]
        if odd:
            raise _CheckFailed(f"uses names non-observation column(s) {', '.join(odd)}")
        det = cls(**self.params)
        if not math.isfinite(det.alarm_threshold):
            raise _CheckFailed(f"alarm threshold {det.alarm_threshold!r} is not finite")
        params = det.get_params()
        if det.clone().get_params() != params:
            raise _CheckFailed(
                "clone() does not reproduce get_params(); store every "
                "constructor keyword under its own name"
            )
        return f"{cls.score_kind}, threshold {det.alarm_threshold:g}, {len(params)} parameter(s)"

    def finite(self) -> str:
        det = self.fresh()
        for ep, obs in zip(self.episodes, self.obs, strict=True):
            for path, scores in (
                ("batch", self.batch(det, obs)),
                ("stream", _stream([det], ep)[det.info_key]),
            ):
                if det.error_ is not None:
                    raise _CheckFailed(f"{path}: {det.error_}")
                bad = np.flatnonzero(~np.isfinite(scores))
                if len(bad):
                    raise _CheckFailed(f"{path}: non-finite score at step {bad[0]} of {ep.source}")
                if len(scores) != len(ep):
                    raise _CheckFailed(f"{path}: {len(scores)} scores for {len(ep)} frames")
        return f"{sum(map(len, self.episodes))} frames x 2 paths, all finite"

    def determinism(self) -> str:
        a, b = self.fresh(), self.fresh()
        for obs in self.obs:
            sa, sb = self.batch(a, obs), self.batch(b, obs)
            if not _same(sa, sb):
                raise _CheckFailed(
                    "two fresh instances disagree (unseeded randomness?): " + _first_diff(sa, sb)
                )
        return "two fresh instances give bit-identical scores"

    def causality(self) -> str:
        cuts = 0
        for i, (ep, obs) in enumerate(zip(self.episodes, self.obs, strict=True)):
            key = self.cls.name or self.cls.__name__
            base_b = self.batch(self.fresh(), obs)
            base_s = _stream([self.fresh(key)], ep)[key]
            n = len(obs)
            for cut in sorted({0, n // 4, n // 2, (3 * n) // 4}):
                if cut >= n - 1:
                    continue
                rows = np.arange(cut + 1, n)
                cols = [c for c in obs.columns if c not in ("t", "segment")]
                pert = _perturb(obs, rows, cols, self.rng(1000 * i + cut))
                pb = self.batch(self.fresh(), pert)
                ps = _stream([self.fresh(key)], _with_obs(ep, pert))[key]
                for path, base, new in (("batch", base_b, pb), ("stream", base_s, ps)):
                    if not _same(base[: cut + 1], new[: cut + 1]):
                        raise _CheckFailed(
                            f"{path}: perturbing frames after step {cut} "
                            "changed an earlier score, "
                            + _first_diff(base[: cut + 1], new[: cut + 1])
                        )
                cuts += 1
        return f"{cuts} cut points, prefixes identical in batch and stream"

    def episode_reset(self) -> str:
        ep_a, ep_b = self.episodes[0], self.episodes[1 % len(self.episodes)]
        det = self.fresh()
        self.batch(det, ep_a.observations())
        after = self.batch(det, ep_b.observations())
        alone = self.batch(self.fresh(), ep_b.observations())
        if not _same(after, alone):
            raise _CheckFailed(
                "batch: state leaked from the previous episode, " + _first_diff(after, alone)
            )
        lower, upper = self.fresh("lower"), self.fresh("upper")
        env = _stack([lower, upper], ep_a)
        _run(env, ["lower", "upper"], len(ep_a))
        stacked = _run(env, ["lower", "upper"], len(ep_b), reset_options={"episode": ep_b})
        solo = _stream([self.fresh("solo")], ep_b)["solo"]
        for key in ("lower", "upper"):
            if not _same(stacked[key], solo):
                raise _CheckFailed(
                    f"stream: after env.reset to a new episode the {key} of "
                    "two stacked instances differs from a fresh one, "
                    + _first_diff(stacked[key], solo)
                )
        return "no state leaks across episodes (batch, and two stacked wrappers reset)"

    def segment_reset(self) -> str:
        obs_a = self.obs[0]
        obs_b = self.obs[1 % len(self.obs)].copy()
        obs_b["segment"] = obs_b["segment"] - obs_b["segment"].min() + obs_a["segment"].max() + 1
        obs_b["t"] = obs_b["t"] - obs_b["t"].iloc[0] + obs_a["t"].iloc[-1] + 1.0
        joined = pd.concat([obs_a, obs_b], ignore_index=True)
        det = self.fresh()
        tail = self.batch(det, joined)[len(obs_a) :]
        alone = self.batch(det, obs_b.reset_index(drop=True))
        if not _same(tail, alone):
            raise _CheckFailed("state crossed a segment boundary, " + _first_diff(tail, alone))
        return "scores after a segment boundary equal the segment scored alone"

    def truth_blind(self) -> str:
        for i, ep in enumerate(self.episodes):
            key = self.cls.name or self.cls.__name__
            base = _stream([self.fresh(key)], ep)[key]
            frame = ep.frame.copy()
            rng = self.rng(77 + i)
            for col in TRUTH_COLUMNS:
                if col == "label":
                    frame[col] = 1 - frame[col]
                elif col in frame:
                    frame[col] = frame[col] + rng.normal(0.0, 100.0, len(frame))
            variants = {
                "falsified in the episode": _stream(
                    [self.fresh(key)],
                    Episode(frame, ep.meta, source=ep.source, road_map=ep.road_map),
                )[key]
            }
            for mode, how in (("strip", "stripped from info"), ("noise", "replaced in info")):
                variants[how] = _stream(
                    [self.fresh(key)], ep, between=partial(_TruthFilter, mode=mode, seed=i)
                )[key]
            for how, scores in variants.items():
                if not _same(base, scores):
                    raise _CheckFailed(
                        f"scores changed when the truth was {how}: " + _first_diff(base, scores)
                    )
        return "unchanged with truth falsified, stripped or replaced (SpoofEnv stack)"

    def batch_stream(self) -> str:
        worst = 0.0
        for ep, obs in zip(self.episodes, self.obs, strict=True):
            det = self.fresh()
            streamed = _stream([det], ep)[det.info_key]
            batch = self.batch(self.fresh(), obs)
            if streamed.shape != batch.shape:
                raise _CheckFailed(f"{len(batch)} batch scores vs {len(streamed)} streamed")
            both = np.isfinite(batch) & np.isfinite(streamed)
            if not np.array_equal(np.isfinite(batch), np.isfinite(streamed)):
                raise _CheckFailed("batch and stream disagree on which scores are finite")
            diff = np.abs(batch[both] - streamed[both])
            scale = np.maximum(1.0, np.abs(streamed[both]))
            if len(diff) and np.any(diff > BATCH_TOLERANCE * scale):
                i = int(np.flatnonzero(both)[np.argmax(diff / scale)])
                raise _CheckFailed(
                    f"score_batch differs from streaming at step {i}: "
                    f"{float(batch[i])!r} vs {float(streamed[i])!r}"
                )
            worst = max(worst, float(diff.max()) if len(diff) else 0.0)
        return f"score_batch equals streaming (max |diff| {worst:.1e})"

    def uses(self) -> str:
        if not self.cls.uses:
            return self.undeclared_uses()
        declared = set(self.cls.uses) | {"segment"}
        for i, obs in enumerate(self.obs):
            other = [c for c in obs.columns if c not in declared]
            if not other:
                continue
            pert = _perturb(obs, np.arange(len(obs)), other, self.rng(5000 + i))
            base, new = self.batch(self.fresh(), obs), self.batch(self.fresh(), pert)
            if not _same(base, new):
                raise _CheckFailed(
                    f"scores depend on undeclared column(s) among "
                    f"{', '.join(other)}; list what it reads in `uses`, " + _first_diff(base, new)
                )
        return f"other columns do not matter (uses: {', '.join(self.cls.uses) or 'none'})"

    def undeclared_uses(self) -> str:
        """``uses = ()``: find, column by column, the ones the scores depend on."""
        read = []
        columns = [c for c in self.obs[0].columns if c != "segment"]
        for j, col in enumerate(columns):
            for i, obs in enumerate(self.obs):
                if col not in obs:
                    continue
                pert = _perturb(obs, np.arange(len(obs)), [col], self.rng(7000 + 100 * i + j))
                if not _same(self.batch(self.fresh(), obs), self.batch(self.fresh(), pert)):
                    read.append(col)
                    break
        if not read:
            return "undeclared (uses = ()); no observation column changes the scores"
        return (
            "undeclared (uses = ()); the scores depend on "
            f"{', '.join(read)}: declare uses = {tuple(read)!r}"
        )

    def latency(self) -> str:
        """The median time of one ``observe`` over at most :data:`LATENCY_STEPS` steps,
        stopped once they have taken as long as that many steps at the budget (or 1 s):
        a detector that sleeps a second a step is measured on one step."""
        det = self.fresh()
        frames = self.obs[0].to_dict("records")[:LATENCY_STEPS]
        det.begin_episode()
        det.road_map = self.obs[0].attrs.get("road_map")  # what a reset would hand it
        budget_us = DEFAULT_MAX_STEP_US if self.max_step_us is None else self.max_step_us
        allowed_ns = max(1e9, budget_us * 1e3 * len(frames))
        times: list[int] = []
        for f in frames:
            t0 = time.perf_counter_ns()
            det.observe(f)
            times.append(time.perf_counter_ns() - t0)
            if sum(times) > allowed_ns:
                break
        self.latency_us = float(np.median(times)) / 1000.0
        if self.max_step_us is None:
            return f"{self.latency_us:.1f} µs per step (median of observe()), not judged"
        if self.latency_us > self.max_step_us:
            raise _CheckFailed(
                f"{self.latency_us:.1f} µs per step (median of {len(times)} steps of "
                f"observe()), over the budget of {self.max_step_us:g} µs (--max-step-us)"
            )
        return (
            f"{self.latency_us:.1f} µs per step (median of observe()), budget "
            f"{self.max_step_us:g} µs"
        )

    def inputs(self) -> str:
        """Tables given to ``fit``/``score_batch``/``score_many`` and frames given to
        ``update`` must come back unchanged: in a run they are shared with the other
        detectors (docs/evaluation.md, 'Failure isolation')."""
        det = self.cls(**self.params)
        given = [t.copy() for t in self.fit_on]
        det.fit(given)
        for i, (mine, ref) in enumerate(zip(given, self.fit_on, strict=True)):
            if not mine.equals(ref):
                raise _CheckFailed(
                    f"fit modified its input table {i + 1} of {len(given)}; work on a copy"
                )
        for obs in self.obs:
            mine = obs.copy()
            self.batch(det, mine, copy=False)
            if not mine.equals(obs):
                raise _CheckFailed("score_batch modified its input table; work on a copy")
        many = getattr(det, "score_many", None)
        if many is not None:
            mine_all = [obs.copy() for obs in self.obs]
            many(mine_all)
            if not all(m.equals(o) for m, o in zip(mine_all, self.obs, strict=True)):
                raise _CheckFailed("score_many modified its input tables; work on a copy")
        det.begin_episode()
        det.road_map = self.obs[0].attrs.get("road_map")  # what a reset would hand it
        for step, frame in enumerate(self.obs[0].to_dict("records")):
            mine_frame = dict(frame)
            det.observe(mine_frame)  # hands update this very dict
            if mine_frame != frame:
                changed = sorted(k for k in frame if mine_frame.get(k) != frame[k])
                changed += sorted(set(mine_frame) - set(frame))
                raise _CheckFailed(
                    f"update modified the frame it was given at step {step} "
                    f"({', '.join(changed)}); work on a copy"
                )
        return "fit, score_batch and update leave their inputs unchanged"


#: Each check (a ``_Checker`` method of the same name) and the checks it needs to pass.
_CHECKS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("api", ()),
    ("latency", ("api",)),
    ("finite", ("latency",)),
    ("inputs", ("finite",)),
    ("determinism", ("latency",)),
    ("causality", ("determinism",)),
    ("episode-reset", ("determinism",)),
    ("segment-reset", ("determinism",)),
    ("truth-blind", ("determinism",)),
    ("batch-stream", ("determinism",)),
    ("uses", ("determinism",)),
)


def _resolve(name_or_cls: str | type[Detector]) -> type[Detector]:
    if isinstance(name_or_cls, str):
        return DETECTORS.get(name_or_cls)
    if isinstance(name_or_cls, type) and issubclass(name_or_cls, Detector):
        return name_or_cls
    raise ConfigError(
        f"check_detector needs a registered detector name or a Detector "
        f"subclass, got {name_or_cls!r}"
    )


def check_detector(
    name_or_cls: str | type[Detector],
    *,
    episodes: Sequence[Episode | pd.DataFrame] | None = None,
    fit_on: Sequence[pd.DataFrame] | None = None,
    seed: int = 0,
    max_step_us: float | None = DEFAULT_MAX_STEP_US,
    **params: Any,
) -> CheckReport:
    """Check a detector (a registered name or a class) built with ``params``.

    ``episodes`` default to :func:`default_episodes` (hand-made, clean and attacked), or
    :func:`lane_episodes` for a detector that ``needs_road_map``;
    the detector is fitted on ``fit_on`` (default: the clean episodes among ``episodes``,
    else a hand-made clean table). ``seed`` drives the perturbations and, unless given in
    ``params``, the detector's own ``seed`` parameter if it has one. ``max_step_us=None``
    measures the latency without judging it: a unit test must not fail on a busy machine's
    timing, so the shipped checkpoints' budgets are checked in
    ``benchmarks/bench_learned_latency.py`` instead.
    """
    cls = _resolve(name_or_cls)
    defaults = lane_episodes if getattr(cls, "needs_road_map", False) else default_episodes
    if episodes is None:
        eps, default_fit = defaults(seed)
    else:
        eps = [_as_episode(e, i) for i, e in enumerate(episodes)]
        if not eps:
            raise ConfigError("check_detector: episodes is empty; give at least one")
        clean = [e.observations() for e in eps if not e.labels.any()]
        default_fit = clean or defaults(seed)[1]
    fit_tables = list(fit_on) if fit_on is not None else default_fit
    names = cls.param_names()
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise ConfigError(
            f"detector {cls.name or cls.__name__!r} has no parameter(s) "
            f"{', '.join(unknown)}; its parameters: {', '.join(names)}"
        )
    if "seed" in names and "seed" not in params:
        params = {**params, "seed": seed}
    cls(**params)  # a bad parameter value is the user's error, raised before checking
    if max_step_us is not None and (
        isinstance(max_step_us, bool)
        or not isinstance(max_step_us, int | float)
        or not max_step_us > 0
    ):
        raise ConfigError(
            f"check_detector: max_step_us must be a positive number of µs, got {max_step_us!r}"
        )
    budget = None if max_step_us is None else float(max_step_us)
    checker = _Checker(cls, params, eps, fit_tables, seed, budget)
    report = CheckReport(detector=cls.name or cls.__name__)
    report.results = _run_checks(checker, _CHECKS)
    report.latency_us = checker.latency_us
    return report


def _run_checks(
    checker: _Checker, checks: Sequence[tuple[str, tuple[str, ...]]]
) -> list[CheckResult]:
    """Run ``checks`` in order, skipping each whose prerequisites did not pass."""
    results = []
    status: dict[str, Status] = {}
    out_of_time = False
    for name, needs in checks:
        missing = [n for n in needs if status.get(n) != "pass"]
        if out_of_time:
            result = CheckResult(name, "skip", "an earlier check ran out of time")
        elif missing:
            result = CheckResult(name, "skip", f"needs {', '.join(missing)}")
        else:
            try:
                with time_limit(CHECK_TIMEOUT_S) as limit:
                    reason = getattr(checker, name.replace("-", "_"))()
                result = CheckResult(name, "pass", reason)
            except _CheckFailed as exc:
                result = CheckResult(name, "fail", str(exc))
            except TimeLimitExceeded as exc:
                if exc.limit is not limit:
                    raise
                out_of_time = True
                result = CheckResult(
                    name, "fail", f"timed out after {CHECK_TIMEOUT_S:g} s (a check's limit)"
                )
            except Exception as exc:
                result = CheckResult(name, "fail", f"raised {one_line(exc)}")
        status[name] = result.status
        results.append(result)
    return results


# -- the pre-flight ---------------------------------------------------------------------------
#: The checks :func:`quick_check` runs: those that need no long run (determinism first, as
#: the others compare fresh instances and would misreport an unseeded detector).
QUICK_CHECKS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("determinism", ()),
    ("truth-blind", ("determinism",)),
    ("episode-reset", ("determinism",)),
    ("batch-stream", ("determinism",)),
)


@functools.lru_cache(maxsize=8)
def quick_episodes(seed: int = 0, rate_hz: float = 10.0) -> tuple[list[Episode], pd.DataFrame]:
    """The pre-flight's data: a 12 s ramp-attacked curvy-road episode with two segments and
    a GNSS outage, a 12 s clean one, and 30 s of clean driving to fit on (cached: callers
    must not modify them)."""
    kw = dict(duration_s=12.0, rate_hz=rate_hz, segments=2)
    episodes = [
        handmade_episode(seed, attack="ramp", rate=1.0, onset_s=3.0, outage=(8.0, 0.5), **kw),
        handmade_episode(seed + 1, **kw),
    ]
    return episodes, handmade_episode(seed + 2, duration_s=30.0, rate_hz=rate_hz).observations()


def quick_check(
    detector: Detector | type[Detector] | str, *, seed: int = 0, rate_hz: float = 10.0
) -> str | None:
    """The conformance checks that need no long run, on short curvy-road episodes.

    ``detector`` is an instance (checked through fresh copies built from its
    :meth:`~Detector.get_params`, so it is never fitted or touched), a class or a
    registered name; ``rate_hz`` is the sensor rate of the episodes (give the run's, for
    detectors such as learned ones that fit to a rate). Returns None when the detector is
    truth-blind, resets between episodes and scores the same in batch as streaming; else
    one line naming it and the failed check. Takes about a second per detector.
    """
    if isinstance(detector, Detector):
        cls, name = type(detector), detector.info_key
        try:
            params = detector.get_params()
        except Exception as exc:
            return (
                f"detector {name!r} failed the quick check (api): get_params() raised "
                f"{one_line(exc)}; store every constructor keyword under its own name"
            )
    else:
        cls = _resolve(detector)
        name, params = (detector if isinstance(detector, str) else cls.name or cls.__name__), {}
    episodes, fit_on = quick_episodes(seed, float(rate_hz))
    checker = _Checker(cls, params, list(episodes), [fit_on], seed)
    for result in _run_checks(checker, QUICK_CHECKS):
        if result.status == "fail":
            return (
                f"detector {name!r} failed the quick check ({result.name}): {result.reason}; "
                f"see 'spoofbench check {name}' for the full report"
            )
    return None
