"""The main job: score detectors on attacked synthetic episodes at a calibrated FAR.

One run is:

1. **episodes** — ``episodes`` test seeds of one scenario, each built twice (paired):
   attacked and clean, from the same cached traffic and the same sensor noise;
2. **calibration** — clean episodes on the *same cached traffic* with *fresh sensor
   seeds* (disjoint from the test's), repeated until ``calibration_hours`` of driving:
   sensor noise costs no simulation. Each detector is fitted (reference statistics such
   as Σ) and, if its score is a statistic, thresholded to ``target_far_per_hour`` there.
   Labels are never used;
3. **scoring** — every detector scores the same frames of each test episode: by default
   through its batch path (equal to streaming, which :func:`~spoofbench.check_detector`
   proves for every built-in), or with ``stream=True`` stacked as gymnasium wrappers on
   a :class:`~spoofbench.env.SpoofEnv` replaying the episode, one frame per step;
4. **metrics** — per step, per attack event, and false alarms per hour on the paired
   clean episodes (held out from calibration), written to a run folder.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from spoofbench import atomic, scoring
from spoofbench.detectors import DETECTORS, Detector, builtin_detectors, make_detector
from spoofbench.env import SpoofEnv
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.parallel import fork_map
from spoofbench.provenance import provenance
from spoofbench.recipes import EpisodeRecipe, as_attack, build_many, recipe
from spoofbench.run_config import CALIBRATION_SEED_BASE, RunConfig
from spoofbench.world import load_scenario

__all__ = ["CALIBRATION_SEED_BASE", "DetectorResult", "RunConfig", "RunResult", "run"]


@dataclass
class DetectorResult:
    """Everything measured about one detector in one run."""

    name: str
    description: str
    score_kind: str
    is_bound: bool
    threshold: float
    calibration: dict[str, Any] | None
    step: dict[str, float]
    events: dict[str, Any]
    false_alarms_per_hour: float
    error: str | None = None

    def row(self) -> dict[str, Any]:
        """The leaderboard row printed by ``spoofbench run``."""
        return {
            "detector": self.name + (" (bound)" if self.is_bound else ""),
            "detection_rate": self.events.get("detection_rate", math.nan),
            "median_delay_s": self.events.get("median_delay_s", math.nan),
            "median_offset_m": self.events.get("median_offset_at_detection_m", math.nan),
            "false_alarms_per_h": self.false_alarms_per_hour,
            "f1": self.step.get("f1", math.nan),
            "roc_auc": self.step.get("roc_auc", math.nan),
            "error": self.error or "",
        }


@dataclass
class RunResult:
    config: RunConfig
    folder: Path
    detectors: list[DetectorResult]
    calibration_hours: float
    timings: dict[str, float]

    def table(self) -> pd.DataFrame:
        """One row per detector, ranked: within the false-alarm budget first (detection
        rate, then delay, then ROC-AUC), then those over it, then bounds, never ranked."""
        rows = [d.row() for d in self.detectors]
        frame = pd.DataFrame(rows)
        frame["_bound"] = [d.is_bound for d in self.detectors]
        frame["_over"] = ~(frame["false_alarms_per_h"] <= self.over_budget_far)
        frame = frame.sort_values(
            ["_bound", "_over", "detection_rate", "median_delay_s", "roc_auc"],
            ascending=[True, True, False, True, False],
            na_position="last",
            kind="stable",
        )
        return frame.drop(columns=["_bound", "_over"]).reset_index(drop=True)

    @property
    def over_budget_far(self) -> float:
        """False alarms per hour above which a detector is ranked after the others: twice
        the calibration target (a calibrated threshold lands near the target on held-out
        clean driving; a fixed γ = 0.5 may land anywhere)."""
        return 2.0 * self.config.target_far_per_hour

    def to_json(self) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "folder": str(self.folder),
            "calibration_hours": self.calibration_hours,
            "detectors": [asdict(d) for d in self.detectors],
            "timings_s": self.timings,
        }


def score_stack(
    episode: Episode, detectors: Sequence[Detector]
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Stream one episode through a stack of detector wrappers.

    Returns the scores per detector key, and the failure message of every detector that
    raised or returned a non-finite score (its later scores are NaN; the others go on).
    """
    env: Any = SpoofEnv(episode)
    for det in detectors:
        env = det.wrap(env)
    scores: dict[str, list[float]] = {d.info_key: [] for d in detectors}
    _, info = env.reset()
    done = False
    while True:
        for key, value in info["spoof_score"].items():
            scores[key].append(value)
        if done:
            break
        _, _, terminated, truncated, info = env.step(0)
        done = terminated or truncated
    errors = {d.info_key: str(d.error_) for d in detectors if d.error_ is not None}
    return {k: np.asarray(v, dtype=float) for k, v in scores.items()}, errors


def batch_scores(det: Detector, obs: pd.DataFrame) -> tuple[np.ndarray, str | None]:
    """``det.score_batch(obs)``, with a failure turned into NaN scores and its message."""
    try:
        values = np.asarray(det.score_batch(obs), dtype=float)
    except Exception as exc:  # one broken detector must not sink the run
        return np.full(len(obs), np.nan), f"detector {det.info_key!r} failed: {exc}"
    return values, None if det.error_ is None else str(det.error_)


def resolve_detectors(names: Iterable[str]) -> list[str]:
    names = list(names) or builtin_detectors()
    for name in names:
        DETECTORS.get(name)  # unknown names fail here, listing the known ones
    return names


def _stretches(
    episodes: Sequence[Episode], values: Sequence[np.ndarray]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Split per-episode arrays into continuous stretches (segments) with their times."""
    out_v, out_t = [], []
    for ep, v in zip(episodes, values, strict=True):
        t = ep.frame["t"].to_numpy()
        for _, sl in ep.segments():
            out_v.append(v[sl])
            out_t.append(t[sl])
    return out_v, out_t


def _offset_norm(ep: Episode) -> np.ndarray:
    if "offset_e" not in ep.frame:
        return np.full(len(ep), np.nan)
    return np.hypot(ep.frame["offset_e"].to_numpy(), ep.frame["offset_n"].to_numpy())


def check_writable(folder: Path) -> None:
    """Fail early, before any work, if the run folder cannot be written."""
    probe = folder / ".spoofbench-write-test"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            f"--out {folder}: cannot write there ({exc.strerror}); choose a writable folder"
        ) from None


def run(
    config: RunConfig, progress: bool = True, log: Callable[[str], None] | None = None
) -> RunResult:
    """Execute one run and write its folder; see the module docstring for the steps."""
    say = log or (lambda _msg: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    folder = Path(config.out) if config.out else Path("results") / "runs" / config.run_name
    check_writable(folder)
    scenario = load_scenario(config.env)
    attack = as_attack(config.attack, **config.attack_options)
    names = resolve_detectors(config.detectors)
    seeds = list(range(config.seed, config.seed + config.episodes))

    test = [recipe(scenario, s, profile=config.profile, attack=attack) for s in seeds]
    clean = [recipe(scenario, s, profile=config.profile) for s in seeds]
    passes = max(
        1, math.ceil(config.calibration_hours * 3600 / (scenario.duration_s * config.episodes))
    )
    calib = [
        recipe(
            scenario,
            s,
            sensor_seed=CALIBRATION_SEED_BASE + k * config.episodes + i,
            profile=config.profile,
        )
        for k in range(passes)
        for i, s in enumerate(seeds)
    ]
    say(
        f"building {len(test)} attacked + {len(clean)} clean test episodes and "
        f"{len(calib)} clean calibration episodes ({scenario.name})"
    )
    built = build_many(
        [*test, *clean, *calib],
        cache_dir=config.cache_dir,
        workers=config.workers,
        progress=progress,
    )
    test_eps, clean_eps = built[: len(test)], built[len(test) : 2 * len(test)]
    calib_eps = built[2 * len(test) :]
    calib_hours = sum(ep.frame["t"].iloc[-1] + 1 / ep.rate_hz for ep in calib_eps) / 3600
    timings["episodes"] = time.perf_counter() - clock

    clock = time.perf_counter()
    detectors = [
        make_detector(n, **{**_context_params(n, attack, scenario), **config.params.get(n, {})})
        for n in names
    ]
    calib_obs = [ep.observations() for ep in calib_eps]
    # Streaming stacks every fitted detector on one env, so they must be fitted here; the
    # batch path judges each detector on its own, in parallel processes.
    scored = [] if config.stream else [*test_eps, *clean_eps]
    judged = judge_all(
        detectors,
        (calib_obs, calib_eps, scored, config.target_far_per_hour),
        workers=1 if config.stream else config.workers,
        progress=progress,
    )
    pairs = list(zip(detectors, judged, strict=True))
    failures = {d.info_key: j.failure for d, j in pairs if j.failure is not None}
    calibrations = {d.info_key: j.calibration for d, j in pairs if j.calibration is not None}
    for det, j in pairs:
        det.threshold = j.threshold
    n = len(test_eps) if scored else 0
    attacked_scores = [{d.info_key: j.scores[i] for d, j in pairs} for i in range(n)]
    clean_scores = [{d.info_key: j.scores[n + i] for d, j in pairs} for i in range(n)]
    timings["detectors"] = time.perf_counter() - clock  # fit, calibrate and (batch) score

    if config.stream:
        clock = time.perf_counter()
        for ep_a, ep_c in tqdm(
            list(zip(test_eps, clean_eps, strict=True)),
            desc="streaming",
            unit="episode",
            disable=not progress,
            leave=False,
        ):
            for ep, bucket in ((ep_a, attacked_scores), (ep_c, clean_scores)):
                scores, errors = score_stack(ep, detectors)
                bucket.append(scores)
                for key, msg in errors.items():
                    failures.setdefault(key, msg)
        timings["streaming"] = time.perf_counter() - clock

    results = [
        _summarise(
            det,
            calibrations.get(det.info_key),
            failures.get(det.info_key),
            test_eps,
            clean_eps,
            attacked_scores,
            clean_scores,
        )
        for det in detectors
    ]
    result = RunResult(config, folder, results, calib_hours, timings)
    _write_folder(result, test, test_eps, clean_eps, attacked_scores, clean_scores)
    return result


def _context_params(name: str, attack: Any, scenario: Any) -> dict[str, Any]:
    """Bounds (oracles) are told the true attack shape; competitors are told nothing."""
    cls = DETECTORS.get(name)
    if cls.is_bound and attack is not None and hasattr(cls, "params_for_attack"):
        return cls.params_for_attack(attack)
    return {}


@dataclass
class Judged:
    """One detector's calibration and scores (what a worker process sends back)."""

    threshold: float | None
    calibration: scoring.Calibration | None
    scores: list[np.ndarray]
    failure: str | None


def judge(
    det: Detector,
    calib_obs: Sequence[pd.DataFrame],
    calib_eps: Sequence[Episode],
    episodes: Sequence[Episode],
    target: float,
) -> Judged:
    """Fit ``det`` on clean calibration tables, set a statistic's threshold to the target
    FAR there (labels are never read), then batch-score ``episodes``.

    A detector that fails anywhere gets NaN scores from there on and a message; it never
    sinks the run.
    """
    nan_scores = [np.full(len(ep.frame), np.nan) for ep in episodes]
    try:
        det.fit(calib_obs)
    except Exception as exc:
        return Judged(
            det.threshold, None, nan_scores, f"detector {det.info_key!r} failed to fit: {exc}"
        )
    cal = None
    if det.score_kind != "probability":
        values = []
        for obs in calib_obs:
            scores, error = batch_scores(det, obs)
            if error is not None:
                return Judged(det.threshold, None, nan_scores, f"{error} (calibration)")
            values.append(scores)
        stretches, times = _stretches(calib_eps, values)
        cal = scoring.calibrate_threshold(stretches, times, target_per_hour=target)
        det.threshold = cal.threshold
    out, failure = [], None
    for ep in episodes:
        scores, error = batch_scores(det, ep.observations())
        out.append(scores)
        failure = failure or error
    return Judged(det.threshold, cal, out, failure)


def _judge_task(shared: tuple[Sequence[Detector], tuple[Any, ...]], index: int) -> Judged:
    detectors, args = shared
    return judge(detectors[index], *args)


def judge_all(
    detectors: Sequence[Detector], args: tuple[Any, ...], *, workers: int, progress: bool
) -> list[Judged]:
    """:func:`judge` every detector on its own, over ``workers`` forked processes.

    Each detector is judged alone on the same frames, so the numbers do not depend on
    ``workers``.
    """
    return fork_map(
        _judge_task,
        (detectors, args),
        len(detectors),
        workers=workers,
        desc="calibrating and scoring",
        unit="detector",
        progress=progress,
    )


def _summarise(
    det: Detector,
    cal: scoring.Calibration | None,
    error: str | None,
    test_eps,
    clean_eps,
    attacked_scores,
    clean_scores,
) -> DetectorResult:
    key = det.info_key
    thr = det.alarm_threshold
    a_scores = [s[key] for s in attacked_scores]
    c_scores = [s[key] for s in clean_scores]
    step: dict[str, float] = {}
    events: dict[str, Any] = {}
    far = math.nan
    if error is None:
        labels = np.concatenate([ep.labels for ep in test_eps])
        scores = np.concatenate(a_scores)
        step = scoring.step_metrics(labels, scoring.alarms_from_scores(scores, thr), scores)
        tables = [
            scoring.event_metrics(
                ep.labels,
                scoring.alarms_from_scores(s, thr),
                ep.frame["t"].to_numpy(),
                ep.frame["segment"].to_numpy(),
                _offset_norm(ep),
            )
            for ep, s in zip(test_eps, a_scores, strict=True)
        ]
        events = scoring.summarize_events(pd.concat(tables, ignore_index=True))
        values, times = _stretches(clean_eps, c_scores)
        far = scoring.false_alarms_per_hour(
            [scoring.alarms_from_scores(v, thr) for v in values], times
        )
    return DetectorResult(
        name=key,
        description=type(det).description,
        score_kind=det.score_kind,
        is_bound=det.is_bound,
        threshold=thr,
        calibration=asdict(cal) if cal is not None else None,
        step=step,
        events=events,
        false_alarms_per_hour=far,
        error=error,
    )


def _write_folder(
    result: RunResult,
    recipes: Sequence[EpisodeRecipe],
    test_eps,
    clean_eps,
    attacked_scores,
    clean_scores,
) -> None:
    folder = result.folder
    config = {
        "options": asdict(result.config),
        "scenario": {"name": recipes[0].scenario.name, "spec_hash": recipes[0].scenario.spec_hash},
        "seeds": {
            "traffic": [r.seed for r in recipes],
            "sensor": [r.sensor_seed for r in recipes],
            "calibration_sensor_seed_base": CALIBRATION_SEED_BASE,
        },
        "attack": test_eps[0].meta.get("attack"),
        "detectors": {
            d.name: {"threshold": d.threshold, "calibration": d.calibration}
            for d in result.detectors
        },
        "provenance": provenance(),
    }
    atomic.write_json(folder / "config.json", config)
    frames = []
    for kind, eps, scores in (
        ("attacked", test_eps, attacked_scores),
        ("clean", clean_eps, clean_scores),
    ):
        for rec, ep, sc in zip(recipes, eps, scores, strict=True):
            table = pd.DataFrame(
                {
                    "kind": kind,
                    "seed": rec.seed,
                    "t": ep.frame["t"],
                    "label": ep.labels,
                    "offset_m": _offset_norm(ep),
                }
            )
            for key, values in sc.items():
                table[key] = values
            frames.append(table)
    scores_table = pd.concat(frames, ignore_index=True)
    atomic.write_with(
        folder / "scores.csv.gz",
        lambda tmp: scores_table.to_csv(tmp, index=False, compression="gzip"),
    )
    atomic.write_json(folder / "metrics.json", result.to_json())
    atomic.write_text(folder / "table.txt", format_table(result.table()) + "\n")


def format_table(table: pd.DataFrame) -> str:
    """A fixed-width table a person can read (NaN shown as '-')."""
    shown = table.copy()
    if not shown["error"].astype(bool).any():
        shown = shown.drop(columns="error")
    formats = {
        "detection_rate": "{:.2f}",
        "median_delay_s": "{:.1f}",
        "median_offset_m": "{:.2f}",
        "false_alarms_per_h": "{:.2f}",
        "f1": "{:.3f}",
        "roc_auc": "{:.3f}",
    }
    for col, fmt in formats.items():
        shown[col] = [
            ("-" if (isinstance(v, float) and math.isnan(v)) else fmt.format(v)) for v in shown[col]
        ]
    return shown.to_string(index=False)
