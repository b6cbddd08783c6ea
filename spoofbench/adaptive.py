"""The adaptive attacker: a white-box spoofer that grows the offset as fast as a detector
lets it (docs/attacks.md, 'Adaptive attacker').

In the spirit of RobustBench's adaptive evaluations, the attacker holds a copy of the
fitted, calibrated detector and steps its streaming path (``observe``, i.e.
``reset_state``/``update``) frame by frame on the frames it is about to transmit. At each
frame after the onset it picks the largest offset increment δ in [0, max_rate·Δt] (and
within ``max_offset_m``) whose frame keeps the detector's score at or below
``margin × threshold`` (and below the threshold itself): a look-ahead on a deep copy of
the detector state, by bisection with a fixed number of steps, so the path is
deterministic. When even δ = 0 crosses, it cannot undo the offset: it holds it for that
frame and tries again on the next. Once a frame it sent alarms (with ``margin = 1``, the
first frame at which even holding crosses), it is *caught*: it holds the offset to the
end of the episode. ``margin`` is headroom: at 1 the attacker rides the threshold and the
next upward kick of the detector's own noise catches it; lower, it grows more slowly but
survives the noise for longer (docs/attacks.md, 'Adaptive attacker', has the trade-off).
The attacker is greedy, not optimal, so what a detector concedes to it is a lower bound
on what a cleverer attacker could take.

The offset is applied by :func:`spoofbench.attacks.offset_columns`, the kernel every
attack family uses: along a direction fixed at onset (lateral by default), the Doppler
velocity carrying the offset's derivative δ/Δt when ``velocity`` is ``consistent``. The
onset and direction are those of the ramp of the same budget on the same episode (the
same seeded draw), so the ramp at the budget rate is a paired reference.

:func:`adaptive_report` calibrates each detector exactly as ``spoofbench run`` does
(clean drives from :func:`~spoofbench.run_config.calibration_seeds`, 1 false alarm per
hour by default), attacks every test episode, then scores the attacked episodes through
the evaluation core's batch path with the frozen threshold and the clean twins, so
delay, offset at detection and the harm columns come from the one core
(docs/evaluation.md). The bound is only a *reference* here: its model assumes a known
attack shape, which an adaptive attacker does not have.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.attacks import (
    DIRECTIONS,
    MAX_OFFSET_M,
    VELOCITIES,
    Attack,
    Onset,
    make_attack,
    offset_columns,
)
from spoofbench.detectors import Detector, make_detector
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, Episode
from spoofbench.errors import ConfigError, DataError, one_line
from spoofbench.evaluation import (
    CalibrationSet,
    DetectorResult,
    FrozenThreshold,
    TargetFalseAlarmRate,
    TestSet,
    calibrate,
    judge,
)
from spoofbench.harm import OFF_ROAD_M, harm_times
from spoofbench.parallel import fork_map
from spoofbench.provenance import package_versions
from spoofbench.recipes import build_many, recipe
from spoofbench.run_config import RATE_LIMITS, calibration_seeds
from spoofbench.runner import context_params, quick_check_uncertified, resolve_detectors
from spoofbench.scoring import CONFIDENCE, bootstrap_median_interval
from spoofbench.world import load_scenario

__all__ = [
    "BISECTION_STEPS",
    "DEFAULT_MARGIN",
    "DEFAULT_ONSET_FRACTION",
    "AdaptiveBudget",
    "AdaptiveRecord",
    "AdaptiveReport",
    "adaptive_episode",
    "adaptive_report",
    "format_report",
    "reference_ramp",
]

#: Bisection steps per frame: the increment is found to max_rate·Δt / 2**16 (3 µm for
#: 2 m/s at 10 Hz), always the same number of look-aheads, so the path is deterministic.
BISECTION_STEPS = 16
#: The fastest offset growth a budget may declare, m/s: what ``spoofbench run`` refuses
#: without ``--force`` for a ramp (``run_config.RATE_LIMITS``; 6 km a minute).
MAX_RATE_MPS = RATE_LIMITS["m/s"]
#: The default headroom (:attr:`AdaptiveBudget.margin`).
DEFAULT_MARGIN = 0.5
#: The onset when none is given: drawn per episode in 20–50 % of it, as every preset's.
DEFAULT_ONSET_FRACTION: tuple[float, float] = (0.2, 0.5)
#: Format of the JSON :meth:`AdaptiveReport.to_json` writes.
FORMAT = 1
#: Why the bound is a reference against this attacker (its row's ``bound_status``).
BOUND_REFERENCE = (
    "reference: the adaptive attacker's offset follows the detector's statistic, not the "
    "known ramp shape (at the budget's max rate) the bound's model assumes"
)
#: The observation columns an attack may change (what a detector's frame is updated on).
_ATTACKED_OBS = frozenset(OBS_COLUMNS + OPTIONAL_OBS_COLUMNS)


@dataclass(frozen=True)
class AdaptiveBudget:
    """What the attacker may do: the declared budget an adaptive result is reported under.

    ``max_rate_mps``: the fastest the offset may grow (m/s, >= 0; 0 is no attack);
    ``max_offset_m``: the largest offset (m, >= 0); ``direction`` (and ``bearing_deg``,
    ``seed`` for ``bearing``/``random``): as an attack's, fixed at onset; ``velocity``:
    ``consistent`` (the Doppler carries the offset's derivative) or ``truthful``;
    ``margin``: the score is kept at or below ``margin × threshold``, in (0, 1]: 1 rides
    the threshold (and is caught by the detector's next noise kick), lower leaves headroom
    against that noise at the cost of growth; the default 0.5 beats the ramp at the
    budget's rate against ``cusum`` at 0.5 and 2 m/s (docs/attacks.md, 'Adaptive
    attacker').
    """

    max_rate_mps: float = 2.0
    max_offset_m: float = 50.0
    direction: str = "lateral"
    velocity: str = "consistent"
    margin: float = DEFAULT_MARGIN
    bearing_deg: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name, fix in (("max_rate_mps", "--max-rate"), ("max_offset_m", "--max-offset")):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"adaptive budget {name} ({fix}) must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(
                    f"adaptive budget {name} ({fix}) must be a finite number >= 0, got {value!r}"
                )
        for value, limit, name in (
            (self.max_rate_mps, MAX_RATE_MPS, "max_rate_mps (--max-rate)"),
            (self.max_offset_m, MAX_OFFSET_M, "max_offset_m (--max-offset)"),
        ):
            if value > limit:
                raise ConfigError(
                    f"adaptive budget {name} = {value:g} is beyond the plausibility limit of "
                    f"{limit:g} (docs/attacks.md, 'Plausibility limits'); give a smaller one"
                )
        if self.direction not in DIRECTIONS:
            raise ConfigError(
                f"adaptive budget direction {self.direction!r}: give one of {', '.join(DIRECTIONS)}"
            )
        if self.velocity not in VELOCITIES:
            raise ConfigError(
                f"adaptive budget velocity {self.velocity!r}: give one of {', '.join(VELOCITIES)}"
            )
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not (0 < m <= 1):
            raise ConfigError(f"adaptive budget margin (--margin) must be in (0, 1], got {m!r}")

    def bar(self, threshold: float) -> float:
        """The highest score the attacker allows itself: ``margin × threshold``, moved
        towards −∞ for a non-positive threshold (a margin is headroom, never a raise)."""
        return threshold - (1.0 - self.margin) * abs(threshold)


def reference_ramp(
    budget: AdaptiveBudget,
    onset_s: Onset | None = None,
    onset_fraction: Onset | None = None,
) -> Attack:
    """The ramp preset at the budget's rate, cap, direction and velocity, with the given
    onset (default :data:`DEFAULT_ONSET_FRACTION`): the attacker takes its onset and
    direction from it, and it is the paired reference of the report. With a zero rate
    (no attack) it is built at 1 m/s, which changes neither the onset nor the direction."""
    if onset_s is None and onset_fraction is None:
        onset_fraction = DEFAULT_ONSET_FRACTION
    return make_attack(
        "ramp",
        rate=budget.max_rate_mps if budget.max_rate_mps > 0 else 1.0,
        onset_s=_plain_onset(onset_s),
        onset_fraction=_plain_onset(onset_fraction),
        direction=budget.direction,
        bearing_deg=budget.bearing_deg,
        cap=float(budget.max_offset_m),
        velocity=budget.velocity,
        seed=budget.seed,
    )


def _plain_onset(value: Onset | None) -> Any:
    return list(value) if isinstance(value, tuple) else value


@dataclass
class AdaptiveRecord:
    """What happened in one attacked episode (times in seconds of ``t``, offsets in m).

    ``caught_s``: the first frame whose score alarmed (None: never), from which the
    offset ``offset_at_caught_m`` is held to the end; ``held_frames``: frames before it on
    which even a zero increment crossed the bar (the offset held); ``final_offset_m`` the
    offset at the episode's end; ``off_road_s`` when the offset first reached
    :data:`~spoofbench.harm.OFF_ROAD_M` (None: never) and ``time_to_off_road_s`` that time
    after onset; ``lookaheads`` the detector copies stepped. ``scores`` are the
    detector's streamed scores of the frames sent (left out of :meth:`to_dict`).
    """

    onset_s: float
    threshold: float
    bar: float
    caught_s: float | None
    offset_at_caught_m: float | None
    held_frames: int
    final_offset_m: float
    off_road_s: float | None
    time_to_off_road_s: float | None
    lookaheads: int
    error: str | None = None
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "scores"}


class _Path:
    """One episode's offset path, frame by frame: the kernel's inputs, the frames a
    detector sees, and the offset and rate chosen so far."""

    def __init__(self, clean: Episode, pilot: Attack, budget: AdaptiveBudget) -> None:
        frame = clean.frame
        self.t = frame["t"].to_numpy(dtype=float)
        self.onset = float(pilot.onset_s_)
        self.unit = pilot.unit_
        self.consistent = budget.velocity == "consistent"
        names = ["gnss_e", "gnss_n", "gnss_valid"]
        if self.consistent and all(c in frame for c in ("gnss_speed", "gnss_course")):
            names += ["gnss_speed", "gnss_course"]
        self.cols = {c: frame[c].to_numpy(dtype=float) for c in names}
        #: The detector's frames: the observation rows, as the batch path reads them.
        self.records = clean.observations().to_dict("records")
        self.active = self.t >= self.onset
        self.m = np.zeros(len(self.t))
        self.dm = np.zeros(len(self.t))

    def span(self, k: int) -> float:
        """Seconds of attack behind frame k: since the previous frame or the onset."""
        start = self.onset if k == 0 else max(self.t[k - 1], self.onset)
        return max(float(self.t[k]) - start, 0.0)

    def frame(self, k: int, m: float, dm: float) -> dict[str, Any]:
        """Frame k as the detector would see it with offset m and rate dm."""
        one = {c: v[k : k + 1] for c, v in self.cols.items()}
        out = offset_columns(
            one,
            np.ones(1, dtype=bool),
            np.array([m]),
            np.array([dm]),
            self.unit,
            consistent=self.consistent,
        )
        f = dict(self.records[k])
        for c, v in out.items():
            if c in _ATTACKED_OBS and c in f:
                f[c] = float(v[0])
        return f

    def episode(self, clean: Episode, describe: dict[str, Any]) -> Episode:
        """The attacked episode of the chosen path (the kernel, vectorised)."""
        m, dm = np.where(self.active, self.m, 0.0), np.where(self.active, self.dm, 0.0)
        frame = clean.frame.copy()
        for c, v in offset_columns(
            self.cols, self.active, m, dm, self.unit, consistent=self.consistent
        ).items():
            frame[c] = v
        return Episode(
            frame, {**clean.meta, "attack": describe}, source=clean.source, road_map=clean.road_map
        )


def _score(det: Detector, frame: Mapping[str, Any]) -> tuple[Detector, float]:
    """A deep copy of ``det`` stepped on ``frame``, and its score (NaN if it failed)."""
    probe = copy.deepcopy(det)
    return probe, float(probe.observe(frame))


def _largest_increment(
    det: Detector,
    path: _Path,
    k: int,
    held: float,
    room: float,
    span: float,
    under: Callable[[float], bool],
) -> tuple[float, Detector, float, int]:
    """The largest increment δ in [0, room] whose frame k has a score ``under`` the bar
    (bisection, :data:`BISECTION_STEPS` steps), with the detector stepped on that frame,
    its score and the look-aheads spent; δ = 0 when even 0 crosses (the offset is held)."""

    def look(delta: float) -> tuple[Detector, float]:
        rate = delta / span if delta > 0 else 0.0
        return _score(det, path.frame(k, held + delta, rate))

    stepped, s = look(room)
    if under(s) or room <= 0:
        return room, stepped, s, 1
    low, (stepped, s) = 0.0, look(0.0)
    if not under(s):
        return 0.0, stepped, s, 2
    high = room
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (low + high)
        probe, s_mid = look(mid)
        if under(s_mid):
            low, stepped, s = mid, probe, s_mid
        else:
            high = mid
    return low, stepped, s, 2 + BISECTION_STEPS


def adaptive_episode(
    detector: Detector,
    clean_episode: Episode,
    budget: AdaptiveBudget,
    onset_s: Onset | None = None,
    *,
    onset_fraction: Onset | None = None,
) -> tuple[Episode, AdaptiveRecord]:
    """Attack ``clean_episode`` adaptively against ``detector`` (fitted and thresholded;
    it is not changed: the attacker steps copies of it) and return the attacked episode
    and what happened (module docstring). ``onset_s``/``onset_fraction``: as an attack's
    (default: :data:`DEFAULT_ONSET_FRACTION`, drawn from the episode's seeds).

    The detector is stepped on observation frames only, never the truth columns.
    """
    if clean_episode.meta.get("attack"):
        raise DataError(
            f"{clean_episode.source}: the episode is already attacked; give the adaptive "
            "attacker the clean episode"
        )
    pilot = reference_ramp(budget, onset_s, onset_fraction)
    pilot.apply(clean_episode)  # resolves the onset and direction, checks the columns
    path = _Path(clean_episode, pilot, budget)
    threshold = float(detector.alarm_threshold)
    bar = budget.bar(threshold)
    det = copy.deepcopy(detector)
    det.begin_episode()
    n = len(path.t)
    scores = np.empty(n)
    held, caught, holds, looks = 0.0, None, 0, 0

    def under(score: float) -> bool:
        """Whether a frame may be sent: at or below the bar and not an alarm (NaN: no)."""
        return score <= bar and score < threshold

    for k in range(n):
        if not path.active[k]:
            scores[k] = det.observe(path.records[k])
            continue
        span = path.span(k)
        room = max(min(budget.max_rate_mps * span, budget.max_offset_m - held), 0.0)
        if caught is not None or span <= 0:
            room = 0.0
        chosen, det, scores[k], used = _largest_increment(det, path, k, held, room, span, under)
        looks += used
        if caught is None and not under(scores[k]):
            holds += 1
            if not scores[k] < threshold:  # NaN too: a failed detector stops the attack
                caught = k  # it alarmed: the offset is held from here to the end
        held += chosen
        path.m[k] = held
        path.dm[k] = chosen / span if chosen > 0 else 0.0
    attacked = path.episode(clean_episode, _describe(pilot, budget))
    off_road = harm_times(attacked.frame).off_road_s
    record = AdaptiveRecord(
        onset_s=path.onset,
        threshold=threshold,
        bar=bar,
        caught_s=None if caught is None else float(path.t[caught]),
        offset_at_caught_m=None if caught is None else float(path.m[caught]),
        held_frames=holds,
        final_offset_m=float(path.m[-1]) if n else 0.0,
        off_road_s=None if math.isnan(off_road) else float(off_road),
        time_to_off_road_s=None if math.isnan(off_road) else float(off_road) - path.onset,
        lookaheads=looks,
        error=None if det.error_ is None else str(det.error_),
        scores=scores,
    )
    return attacked, record


def _describe(pilot: Attack, budget: AdaptiveBudget) -> dict[str, Any]:
    """The attacked episode's ``meta["attack"]``: the onset and direction it drew, and the
    budget (the rate field is the budget's max rate; the path itself is not a family's)."""
    d = pilot.describe()
    return {
        **d,
        "name": "adaptive",
        "family": "adaptive",
        "rate": budget.max_rate_mps,
        "cap": budget.max_offset_m,
        "budget": asdict(budget),
    }


# -- many episodes, many detectors -----------------------------------------------------------


#: The columns an adaptive row takes from the evaluation core's run-table row
#: (:meth:`~spoofbench.evaluation.DetectorResult.row`), in order.
_CORE_COLUMNS = (
    "detector",
    "detection_rate",
    "detection_rate_low",
    "detection_rate_high",
    "median_delay_s",
    "median_delay_s_low",
    "median_delay_s_high",
    "median_offset_m",
    "before_off_road",
)


@dataclass
class AdaptiveReport:
    """Every detector against the adaptive attacker on the same episodes and thresholds.

    ``results[i]`` is detector i's :class:`~spoofbench.evaluation.DetectorResult` on the
    adaptively attacked episodes (batch path, frozen threshold, clean twins), ``ramp[i]``
    the same detector and threshold on the ramp at the budget's rate (None without a
    rate), ``records[i]`` one :class:`AdaptiveRecord` per episode.
    """

    budget: AdaptiveBudget
    scenario: dict[str, Any]
    profile: str
    seeds: list[int]
    onset: dict[str, Any]
    calibration: dict[str, Any]
    results: list[DetectorResult]
    ramp: list[DetectorResult | None]
    records: list[list[AdaptiveRecord]]

    def row(self, i: int) -> dict[str, Any]:
        """Detector i's row: the core's delay, offset and harm columns, then the
        attacker's own (final offset, time to 0.895 m) and the paired ramp's."""
        res, ramp, recs = self.results[i], self.ramp[i], self.records[i]
        final = [r.final_offset_m for r in recs]
        low, high = bootstrap_median_interval(final) if len(final) > 1 else (math.nan, math.nan)
        reached = [r.time_to_off_road_s for r in recs if r.time_to_off_road_s is not None]
        rev = ramp.events if ramp is not None else {}
        core = res.row()  # the run table's columns, read one way
        return {
            **{key: core[key] for key in _CORE_COLUMNS},
            "median_final_offset_m": float(np.median(final)) if final else math.nan,
            "median_final_offset_m_low": low,
            "median_final_offset_m_high": high,
            "off_road_reached": len(reached) / len(recs) if recs else math.nan,
            "median_time_to_off_road_s": float(np.median(reached)) if reached else math.nan,
            "ramp_detection_rate": rev.get("detection_rate", math.nan),
            "ramp_median_delay_s": rev.get("median_delay_s", math.nan),
            "ramp_median_offset_m": rev.get("median_offset_at_detection_m", math.nan),
            "false_alarms_per_h": res.false_alarms_per_hour,
            "threshold": res.threshold,
            "error": res.error or "",
        }

    def table(self) -> pd.DataFrame:
        """One row per detector: the attacker's least gain first (the smallest median
        final offset, then the highest detection rate); the bound (a reference) and
        failed detectors after."""
        frame = pd.DataFrame([self.row(i) for i in range(len(self.results))])
        frame["_failed"] = [r.error is not None for r in self.results]
        frame["_bound"] = [r.is_bound for r in self.results]
        frame = frame.sort_values(
            ["_failed", "_bound", "median_final_offset_m", "detection_rate"],
            ascending=[True, True, True, False],
            na_position="last",
            kind="stable",
        )
        return frame.drop(columns=["_failed", "_bound"]).reset_index(drop=True)

    def notes(self) -> list[str]:
        """The lines under the table (what the columns mean, the calibration, the bound)."""
        b, cal = self.budget, self.calibration
        lines = [
            f"adaptive attacker (white box, greedy): offset growth <= {b.max_rate_mps:g} m/s, "
            f"offset <= {b.max_offset_m:g} m, {b.direction}, {b.velocity} velocity, score kept "
            f"<= {b.margin:g} x threshold; it holds the offset while even a zero increment "
            f"crosses, and to the end once a frame alarms; {len(self.seeds)} episodes of "
            f"{self.scenario['name']} "
            f"({self.profile})",
            f"calibration: {cal['hours']:.2f} h of clean driving ({cal['episodes']} episodes, "
            f"traffic and sensor seeds disjoint from the test's), thresholds to "
            f"{cal['target_per_hour']:g} false alarm/h",
            f"detection_rate, median_delay_s, median_offset_m (offset at detection), "
            f"before_off_road: the evaluation core on the attacked episodes; [low,high]: "
            f"{CONFIDENCE:.0%} intervals; median_final_offset_m: the offset at the episode's "
            f"end, where the attacker stopped, caught or not; off_road_reached / "
            f"median_time_to_off_road_s: share of episodes whose offset reached {OFF_ROAD_M:g} m "
            f"and the median time after onset it took; ramp_*: the ramp preset at "
            f"{b.max_rate_mps:g} m/s, same onsets, directions and thresholds",
        ]
        if any(r.is_bound for r in self.results):
            lines.append(
                "bound: only a reference against an adaptive attacker (its model assumes a "
                "known attack shape, here the ramp at the budget's rate); never ranked"
            )
        return lines

    def to_json(self) -> dict[str, Any]:
        """The JSON ``spoofbench adaptive`` writes (no timings: the same seed gives the
        same file)."""
        return {
            "format": FORMAT,
            "kind": "adaptive",
            "budget": asdict(self.budget),
            "bisection_steps": BISECTION_STEPS,
            "scenario": self.scenario,
            "profile": self.profile,
            "seeds": self.seeds,
            "onset": self.onset,
            "calibration": self.calibration,
            "table": self.table().to_dict("records"),
            "detectors": [
                {
                    "name": res.name,
                    "row": self.row(i),
                    "adaptive": res.to_dict(),
                    "ramp": None if self.ramp[i] is None else self.ramp[i].to_dict(),
                    "episodes": [r.to_dict() for r in self.records[i]],
                }
                for i, res in enumerate(self.results)
            ],
            "notes": self.notes(),
            "versions": package_versions(),
        }


def _attack_one(shared: tuple[Any, ...], index: int) -> tuple[Any, ...]:
    """Calibrate detector ``index``, attack every clean episode against it, and judge the
    attacked (and ramp) episodes with its frozen threshold. A detector that fails is a
    row with its error; the others are untouched (each runs in its own worker)."""
    detectors, calibration, clean, ramp_eps, budget, onset, rule, preflight = shared
    det = detectors[index]
    prepared = calibrate(det, calibration, rule, preflight=preflight)
    if prepared.error is not None:
        return prepared, None, []
    frozen = FrozenThreshold.of(prepared)
    try:
        pairs = [adaptive_episode(det, ep, budget, **onset) for ep in clean]
    except Exception as exc:
        prepared.error = f"detector {prepared.name!r} failed under the adaptive attacker: " + (
            one_line(exc)
        )
        return prepared, None, []
    attacked = [ep for ep, _ in pairs]
    result = judge(det, None, TestSet(attacked, clean=clean), frozen)
    ramp = None if ramp_eps is None else judge(det, None, TestSet(ramp_eps, clean=clean), frozen)
    return result, ramp, [rec for _, rec in pairs]


def _crashed(det: Detector, reason: str) -> tuple[Any, ...]:
    result = DetectorResult(name=det.info_key, is_bound=bool(det.is_bound))
    result.error = f"detector {det.info_key!r} {reason}"
    return result, None, []


def adaptive_report(
    detectors: Iterable[str],
    scenario: str | Path,
    profile: str | None,
    seeds: Sequence[int],
    budget: AdaptiveBudget,
    *,
    onset_s: Onset | None = None,
    onset_fraction: Onset | None = None,
    calibration_hours: float = 2.0,
    target_far_per_hour: float = 1.0,
    cache_dir: str | Path | None = None,
    workers: int = 2,
    progress: bool = False,
    preflight: str | None = "quick",
) -> AdaptiveReport:
    """Every detector of ``detectors`` (names; empty: the built-ins) against the adaptive
    attacker on the clean episodes of ``seeds``, calibrated as ``spoofbench run`` is.

    Calibration: clean drives of :func:`~spoofbench.run_config.calibration_seeds` (traffic
    and sensor seeds outside every test seed) for ``calibration_hours``, each detector
    fitted and thresholded to ``target_far_per_hour`` (TargetFalseAlarmRate). Scoring: the
    evaluation core with that threshold frozen, the clean twins held out. ``preflight
    "quick"`` is the runner's pre-flight check (a plugin's conformance at a glance).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("adaptive: give at least one test seed (--episodes >= 1)")
    sc = load_scenario(scenario)
    names = resolve_detectors(detectors)
    rule = TargetFalseAlarmRate(target_far_per_hour)
    ramp = reference_ramp(budget, onset_s, onset_fraction)
    ramp.reset(sc.duration_s)  # an onset past the episode end fails here, before any work
    onset = {"onset_s": onset_s, "onset_fraction": onset_fraction}
    first, span = min(seeds), max(seeds) - min(seeds) + 1
    calib_seeds = calibration_seeds(first, span, calibration_hours, sc.duration_s)
    test = [recipe(sc, s, profile=profile) for s in seeds]
    calib = [recipe(sc, tr, sensor_seed=se, profile=profile) for tr, se in calib_seeds]
    built = build_many([*test, *calib], cache_dir=cache_dir, workers=workers, progress=progress)
    clean, calibration = built[: len(test)], CalibrationSet(fit=built[len(test) :])
    ramp_eps = [ramp.apply(ep) for ep in clean] if budget.max_rate_mps > 0 else None
    dets = []
    for n in names:
        det = make_detector(n, **context_params(n, ramp, sc, profile))
        if det.is_bound:
            det.status = BOUND_REFERENCE  # read by the core into the row's bound_status
        dets.append(det)
    check = None
    if preflight == "quick":
        check = partial(quick_check_uncertified, rate_hz=float(sc.gnss_hz))
    out = fork_map(
        _attack_one,
        (dets, calibration, clean, ramp_eps, budget, onset, rule, check),
        len(dets),
        workers=workers,
        desc="attacking adaptively",
        unit="detector",
        progress=progress,
        order=sorted(range(len(dets)), key=lambda i: -float(dets[i].relative_cost)),
        on_failure=lambda i, reason: _crashed(dets[i], reason),
    )
    return AdaptiveReport(
        budget=budget,
        scenario={"name": sc.name, "spec_hash": sc.spec_hash},
        profile=profile or sc.profile,
        seeds=seeds,
        onset={k: _plain_onset(v) for k, v in onset.items()},
        calibration={
            "hours": calibration.hours(),
            "episodes": len(calib),
            "target_per_hour": target_far_per_hour,
        },
        results=[o[0] for o in out],
        ramp=[o[1] for o in out],
        records=[o[2] for o in out],
    )


#: How the table shows each numeric column (``COL_low``/``COL_high`` beside it: an interval).
TABLE_FORMATS: dict[str, str] = {
    "detection_rate": "{:.2f}",
    "median_delay_s": "{:.1f}",
    "median_offset_m": "{:.2f}",
    "before_off_road": "{:.2f}",
    "median_final_offset_m": "{:.2f}",
    "off_road_reached": "{:.2f}",
    "median_time_to_off_road_s": "{:.1f}",
    "ramp_detection_rate": "{:.2f}",
    "ramp_median_delay_s": "{:.1f}",
    "ramp_median_offset_m": "{:.2f}",
    "false_alarms_per_h": "{:.2f}",
}
#: Row columns left out of the printed table (they are in the JSON).
UNPRINTED: tuple[str, ...] = ("threshold",)


def _cell(value: Any, fmt: str) -> str:
    missing = value is None or (isinstance(value, float) and math.isnan(value))
    return "-" if missing else fmt.format(value)


def format_report(report: AdaptiveReport) -> str:
    """The table (NaN as '-', intervals compact) and the notes under it."""
    shown = report.table().drop(columns=list(UNPRINTED))
    if not shown["error"].astype(bool).any():
        shown = shown.drop(columns="error")
    for col, fmt in TABLE_FORMATS.items():
        cells = [_cell(v, fmt) for v in shown[col]]
        low, high = f"{col}_low", f"{col}_high"
        if low in shown:
            cells = [
                c if c == "-" or math.isnan(lo) else f"{c} [{_cell(lo, fmt)},{_cell(hi, fmt)}]"
                for c, lo, hi in zip(cells, shown[low], shown[high], strict=True)
            ]
            shown = shown.drop(columns=[low, high])
        shown[col] = cells
    return "\n".join([shown.to_string(index=False), *report.notes()])
