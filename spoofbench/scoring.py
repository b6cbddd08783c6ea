"""Scoring: per-step metrics, per-event delays, false alarms per hour, calibration.

This module is the reference for every scoring convention in spoofbench. It takes plain
arrays (labels, alarms, scores, times, segment ids), so it works the same on synthetic and
real episodes and never needs the simulator.

Inputs
    ``labels`` and ``alarms`` are 1-D arrays of 0/1 (or bool); ``scores``, ``t`` and
    ``offset_norm`` are 1-D floats, one value per frame. Lengths must match, scores must be
    finite, ``t`` must increase strictly within a segment. ``segment`` (optional) marks
    continuous stretches as in :class:`spoofbench.episode.Episode`; nothing crosses a
    segment boundary. Violations raise a one-line :class:`~spoofbench.errors.DataError`
    naming the argument and the first bad row.

Alarm rule
    A frame alarms when ``score >= threshold`` (:func:`alarms_from_scores`, the only place
    the comparison is made).

Per-step metrics (:func:`step_metrics`)
    Positive = attacked frame (label 1), predicted positive = alarm. FAR is the
    false-positive rate on normal frames, FP / (FP + TN); FNR = FN / (FN + TP).
    Undefined ratios are NaN, never a silent 0, and never an exception:

    - no positives: recall, FNR, ROC-AUC and PR-AUC are NaN;
    - no negatives: FAR is NaN;
    - no alarms: precision is NaN (0/0). F1 is computed as 2TP / (2TP + FP + FN), which
      equals the harmonic mean of precision and recall wherever both are defined, and is 0
      for a detector that never alarms on attacked frames; it is NaN only when
      TP + FP + FN = 0;
    - ROC-AUC and PR-AUC (scikit-learn ``roc_auc_score`` and ``average_precision_score``,
      :func:`ranking_metrics`) need both classes: NaN when the labels are all 0 or all 1,
      or no scores are given.

Time-matched ROC-AUC and PR-AUC (:func:`time_matched_auc`)
    Per-row AUCs over attacked episodes compare late (attacked) frames with early (normal)
    ones, so any score that grows with time looks good. With clean twins (same traffic and
    sensor noise, no attack) the positives are the attacked frames of each attacked
    episode and the negatives the *same time steps* of its twin: a score that depends on
    time alone gets 0.5. See docs/scoring.md, 'Time-matched ROC-AUC and PR-AUC'.

Attack events (:func:`attack_events`, :func:`event_metrics`, :func:`summarize_events`)
    An event is a maximal run of label 1 inside one segment; a run that spans a segment
    boundary is two events. The event is detected at the first alarmed frame at or after
    its onset *while it is active*: alarms after the event ends do not count. An alarm that
    was raised before onset and is still on at onset is therefore a detection at onset
    (delay 0); its rising edge before onset is also counted in ``alarms_before_onset``,
    so the false alarm stays visible. Delay = detection − onset, in frames and in seconds
    of ``t``. ``alarms_before_onset`` counts alarm onsets (rising edges) on the normal
    frames between the previous event of the same segment (or the segment start) and this
    onset, so per-event counts add up without double counting.

Stretches and clean hours (:func:`stretch_slices`, :func:`clean_hours`)
    A *stretch* is a maximal run of consecutive scored rows inside one segment. The one
    way spoofbench counts hours of clean driving — for calibration and for false alarms
    per hour on held-out data alike — is: a stretch lasts ``t[-1] - t[0] + dt`` seconds
    (each frame stands for the interval up to the next frame, the last one for one sample
    interval ``dt``, so stretches add up), and clean hours are the sum over stretches.
    Callers pass ``dt`` = the nominal frame period (``1 / Episode.rate_hz``); without it,
    the median step of ``t``. See docs/evaluation.md, 'Clean hours'.

Alarm onsets and false alarms per hour (:func:`alarm_onsets`, :func:`false_alarms_per_hour`)
    An alarm onset is a rising edge of the alarm sequence; an alarm already on at the first
    frame of a stretch counts as one. Clean data are passed as a list of arrays, one per
    stretch (:func:`stretch_slices`). False alarms per hour = total onsets / clean hours.

Intervals (:func:`wilson_interval`, :func:`bootstrap_median_interval`)
    Rates come with a Wilson score interval (95 % by default): it stays inside [0, 1] and
    is honest at 0 of n and n of n, where the normal approximation collapses to a point.
    Medians (delay, offset at detection) come with a percentile bootstrap interval that
    resamples *episodes* (``cluster``), 2000 times from a fixed seed, so one run gives the
    same interval bit for bit. :func:`summarize_events` reports both as ``*_low`` and
    ``*_high`` fields.

Calibration (:func:`calibrate_threshold`)
    Thresholds are fitted on clean data only (the function takes no labels). The onset
    count is not monotone in the threshold (lowering it can merge two alarms into one),
    so the rule is: the threshold is the smallest value θ such that *every* threshold
    ≥ θ gives at most ``target_per_hour × hours`` onsets on the calibration data. It is
    found exactly, from the scores themselves, in O(n log n): θ is the next float above
    the highest score level whose count exceeds the budget (so frames at that level do
    not alarm), or the lowest clean score when no level does. If that budget is below one
    alarm the target cannot be resolved (the threshold only says "no alarm on these
    data"): ``Calibration.resolved`` is False and a :class:`CalibrationWarning` is issued.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from spoofbench.episode import segment_slices, segment_starts
from spoofbench.errors import ConfigError, DataError

__all__ = [
    "STEP_METRICS",
    "EVENT_COLUMNS",
    "AttackEvent",
    "Calibration",
    "CalibrationWarning",
    "alarm_onsets",
    "alarms_from_scores",
    "attack_events",
    "bootstrap_median_interval",
    "calibrate_threshold",
    "clean_hours",
    "event_metrics",
    "event_rows",
    "events_frame",
    "false_alarms_per_hour",
    "ranking_metrics",
    "resolves",
    "step_metrics",
    "stretch_slices",
    "summarize_events",
    "time_matched_auc",
    "wilson_interval",
]

#: Keys of :func:`step_metrics`'s result, in order.
STEP_METRICS: tuple[str, ...] = (
    "n",
    "tp",
    "fp",
    "tn",
    "fn",
    "accuracy",
    "precision",
    "recall",
    "f1",
    "far",
    "fnr",
    "roc_auc",
    "pr_auc",
)
#: Columns of :func:`event_metrics`'s table, in order.
EVENT_COLUMNS: tuple[str, ...] = (
    "segment",
    "onset_row",
    "stop_row",
    "onset_s",
    "detected",
    "detection_row",
    "detection_s",
    "delay_steps",
    "delay_s",
    "offset_at_detection_m",
    "alarms_before_onset",
)
_SECONDS_PER_HOUR = 3600.0
#: Confidence level of every interval spoofbench reports.
CONFIDENCE = 0.95
#: Bootstrap resamples and seed: fixed, so that a run's intervals are bit-reproducible.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


class CalibrationWarning(UserWarning):
    """The calibration data are too short to resolve the target false-alarm rate."""


# -- input validation ------------------------------------------------------------------


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _vector(x: ArrayLike, name: str, n: int | None = None) -> np.ndarray:
    """A 1-D numeric array of length ``n`` (if given), non-empty."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{name}: not a numeric array; pass one number per frame") from None
    if a.ndim != 1:
        raise DataError(f"{name}: expected a 1-D array (one value per frame), got shape {a.shape}")
    if n is None and len(a) == 0:
        raise DataError(f"{name}: empty array; pass at least one frame")
    if n is not None and len(a) != n:
        raise DataError(
            f"{name}: length {len(a)} differs from the other inputs' length {n}; "
            "pass one value per frame"
        )
    return a


def _binary(x: ArrayLike, name: str, n: int | None = None) -> np.ndarray:
    a = _vector(x, name, n)
    bad = (a != 0) & (a != 1)
    if bad.any():
        row = _first_bad(bad)
        raise DataError(f"{name}, row {row}: value {a[row]:g} is not 0 or 1; pass a binary array")
    return a.astype(bool)


def _finite(x: ArrayLike, name: str, n: int | None = None) -> np.ndarray:
    a = _vector(x, name, n)
    bad = ~np.isfinite(a)
    if bad.any():
        row = _first_bad(bad)
        raise DataError(
            f"{name}, row {row}: non-finite value {a[row]:g}; scores and times must be finite"
        )
    return a


def _segment_ids(segment: ArrayLike | None, n: int, name: str = "segment") -> np.ndarray:
    if segment is None:
        return np.zeros(n, dtype=np.int64)
    return _finite(segment, name, n)


def _times(t: ArrayLike, n: int, segment: np.ndarray, name: str = "t") -> np.ndarray:
    a = _finite(t, name, n)
    bad = np.zeros(n, dtype=bool)
    bad[1:] = (np.diff(a) <= 0) & ~segment_starts(segment)[1:]
    if bad.any():
        row = _first_bad(bad)
        raise DataError(
            f"{name}, row {row}: time does not increase within its segment; "
            "sort by time or mark a new segment"
        )
    return a


def _stretches(x: Any, name: str) -> list[Any]:
    """A list of per-stretch arrays; a single 1-D array is one stretch."""
    if isinstance(x, np.ndarray | pd.Series):
        return [x]
    items = list(x)
    if not items:
        raise DataError(f"{name}: no episodes given; pass a list of per-episode arrays")
    return items


def _paired(values: Any, times: Any, vname: str, tname: str) -> list[tuple[Any, Any]]:
    values, times = _stretches(values, vname), _stretches(times, tname)
    if len(values) != len(times):
        raise DataError(
            f"{vname} has {len(values)} episodes but {tname} has {len(times)}; "
            "pass one time array per episode"
        )
    return list(zip(values, times, strict=True))


def _duration_s(t: np.ndarray, dt: float | None, name: str) -> float:
    """Seconds of driving a stretch represents: ``t[-1] - t[0] + dt`` (see 'Stretches and
    clean hours' in the module docstring; the only place the rule is written)."""
    if dt is None:
        if len(t) < 2:
            raise DataError(
                f"{name}: a single frame has no duration; pass dt= (the sample interval in seconds)"
            )
        dt = float(np.median(np.diff(t)))
    return float(t[-1] - t[0]) + dt


def _check_dt(dt: float | None) -> None:
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt={dt!r}: the sample interval must be a positive number of seconds")


# -- per step ------------------------------------------------------------------------------


def _ratio(num: int, den: int) -> float:
    return num / den if den else math.nan


def alarms_from_scores(scores: ArrayLike, threshold: float) -> np.ndarray:
    """Alarm where ``score >= threshold`` — the one comparison used everywhere."""
    if not isinstance(threshold, int | float | np.number) or math.isnan(threshold):
        raise ConfigError(f"threshold={threshold!r}: pass a number (e.g. Calibration.threshold)")
    return _finite(scores, "scores") >= threshold


def step_metrics(
    labels: ArrayLike, alarms: ArrayLike, scores: ArrayLike | None = None
) -> dict[str, float]:
    """Per-frame confusion counts and rates; keys :data:`STEP_METRICS`.

    Undefined ratios are NaN (see the module docstring). ``scores`` (any monotone
    statistic, higher = more suspicious) feed ROC-AUC and PR-AUC; without them both are NaN.
    """
    y = _binary(labels, "labels")
    a = _binary(alarms, "alarms", len(y))
    s = None if scores is None else _finite(scores, "scores", len(y))
    tp = int(np.sum(y & a))
    fp = int(np.sum(~y & a))
    fn = int(np.sum(y & ~a))
    tn = int(np.sum(~y & ~a))
    roc, pr = (math.nan, math.nan) if s is None else _ranking(y, s)
    return {
        "n": len(y),
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
        "accuracy": (tp + tn) / len(y),
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, tp + fn),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "far": _ratio(fp, fp + tn),
        "fnr": _ratio(fn, fn + tp),
        "roc_auc": roc,
        "pr_auc": pr,
    }


def _counts_at_thresholds(y: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True and false positives at every distinct score, highest first: scikit-learn's
    ``confusion_matrix_at_thresholds`` for unit weights (its counts are integer sums,
    exact in float64 whatever the order of tied scores)."""
    order = np.argsort(-s, kind="stable")
    ranked, hits = s[order], y[order].astype(np.float64)
    ends = np.concatenate([np.flatnonzero(np.diff(ranked)), [len(ranked) - 1]])
    tps = np.cumsum(hits, dtype=np.float64)[ends]
    return tps, 1 + ends.astype(np.float64) - tps


def _ranking(y: np.ndarray, s: np.ndarray) -> tuple[float, float]:
    """ROC-AUC and PR-AUC of checked arrays; NaN unless both classes are present.

    scikit-learn's ``roc_auc_score`` and ``average_precision_score``, the same operations
    in the same order (``tests/test_scoring.py`` holds them equal to scikit-learn's bit
    for bit): written out here because importing ``sklearn.metrics`` costs ~0.8 s, most
    of the main job's start-up.
    """
    if not 0 < int(y.sum()) < len(y):
        return math.nan, math.nan
    tps, fps = _counts_at_thresholds(y, s)
    # ROC: the corner points only (roc_curve's drop_intermediate), from (0, 0).
    if len(fps) > 2:
        corner = np.logical_or(np.diff(fps, 2), np.diff(tps, 2))
        keep = np.flatnonzero(np.concatenate([[True], corner, [True]]))
        roc_tps, roc_fps = tps[keep], fps[keep]
    else:
        roc_tps, roc_fps = tps, fps
    fpr = np.concatenate([[0.0], roc_fps]) / roc_fps[-1]
    tpr = np.concatenate([[0.0], roc_tps]) / roc_tps[-1]
    roc = float(np.add.reduce(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2.0))  # trapezoid
    # Average precision: the step integral of precision over recall.
    ps = tps + fps
    precision = np.concatenate([np.where(ps != 0, tps / ps, 0.0)[::-1], [1.0]])
    recall = np.concatenate([(tps / tps[-1])[::-1], [0.0]])
    pr = float(max(0.0, -np.sum(np.diff(recall) * precision[:-1])))
    return roc, pr


def ranking_metrics(labels: ArrayLike, scores: ArrayLike) -> dict[str, float]:
    """``roc_auc`` and ``pr_auc`` of ``scores`` against ``labels`` (NaN without both
    classes): the one place the AUCs are computed."""
    y = _binary(labels, "labels")
    roc, pr = _ranking(y, _finite(scores, "scores", len(y)))
    return {"roc_auc": roc, "pr_auc": pr}


def time_matched_auc(
    labels_list: Sequence[ArrayLike],
    attacked_list: Sequence[ArrayLike],
    clean_list: Sequence[ArrayLike],
) -> dict[str, float]:
    """ROC-AUC and PR-AUC of attacked frames against the same frames of the clean twins.

    One item per pair: the attacked episode's labels and scores, and its twin's scores on
    the same rows (the caller checks that the rows are the same time steps). Positives
    are the attacked scores where the label is 1, negatives the twin's scores on those
    rows, so a score that depends on time alone gets 0.5. NaN without attacked frames.
    """
    pos, neg = [], []
    n = len(labels_list)
    if len(attacked_list) != n or len(clean_list) != n:
        raise DataError(
            f"time_matched_auc: {n} label arrays, {len(attacked_list)} attacked and "
            f"{len(clean_list)} clean score arrays; pass one of each per pair"
        )
    for i, (labels, attacked, clean) in enumerate(
        zip(labels_list, attacked_list, clean_list, strict=True)
    ):
        y = _binary(labels, f"labels_list[{i}]", len(np.asarray(labels)))
        pos.append(_finite(attacked, f"attacked_list[{i}]", len(y))[y])
        neg.append(_finite(clean, f"clean_list[{i}]", len(y))[y])
    k = sum(len(p) for p in pos)
    if not k:
        return {"roc_auc": math.nan, "pr_auc": math.nan}
    scores = np.concatenate([*pos, *neg])
    return ranking_metrics(np.r_[np.ones(k), np.zeros(k)], scores)


# -- intervals -----------------------------------------------------------------------------


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of the rate ``k / n`` (NaN, NaN when ``n`` is 0).

    Unlike the normal approximation it is not a point at 0 of n or n of n ("0.00" from
    20 episodes still allows a rate up to 0.16).
    """
    if not (0 <= k <= n):
        raise DataError(f"wilson_interval: k={k} must lie in 0..n={n}")
    if n == 0:
        return math.nan, math.nan
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def _expanded_median(sorted_values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per row of ``counts`` (copies of each sorted value), the median of the expanded
    sample, NaN where it is empty: equal to ``np.median`` of the repeated values."""
    cum = np.cumsum(counts, axis=1)
    total = cum[:, -1]
    lo_rank, hi_rank = (total - 1) // 2, total // 2
    lo = (cum <= lo_rank[:, None]).sum(axis=1)
    hi = (cum <= hi_rank[:, None]).sum(axis=1)
    last = len(sorted_values) - 1
    med = 0.5 * (sorted_values[np.minimum(lo, last)] + sorted_values[np.minimum(hi, last)])
    return np.where(total > 0, med, np.nan)


def bootstrap_median_interval(
    values: ArrayLike,
    cluster: ArrayLike | None = None,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the median of ``values``, resampling clusters.

    ``values`` has one entry per event, NaN where the event has no value (missed): the
    median of a resample is over its non-NaN values, as the reported median is. The
    *clusters* (``cluster``: an id per event, e.g. the episode; default: each event its
    own) are drawn with replacement ``resamples`` times from ``seed``, so events of one
    episode stay together and the interval is the same bit for bit on every run.
    Resamples without a value are left out; NaN, NaN with fewer than two known values (one
    value would give a zero-width interval that looks like precision).
    """
    v = _vector(values, "values")
    ids = np.arange(len(v)) if cluster is None else _vector(cluster, "cluster", len(v))
    known = ~np.isnan(v)
    if known.sum() < 2:
        return math.nan, math.nan
    _, group = np.unique(ids, return_inverse=True)
    n_groups = int(group.max()) + 1
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_groups, size=(resamples, n_groups))
    rows = np.repeat(np.arange(resamples), n_groups)
    times_drawn = np.bincount(
        rows * n_groups + draws.ravel(), minlength=resamples * n_groups
    ).reshape(resamples, n_groups)
    order = np.argsort(v[known], kind="stable")
    counts = times_drawn[:, group[known][order]]
    medians = _expanded_median(v[known][order], counts)
    medians = medians[~np.isnan(medians)]
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(medians, [tail, 100 - tail])
    return float(low), float(high)


# -- stretches and clean hours ----------------------------------------------------------


def stretch_slices(keep: ArrayLike, segment: ArrayLike) -> list[slice]:
    """Maximal runs of True in ``keep`` that stay inside one segment (the stretches)."""
    keep = np.asarray(keep, dtype=bool)
    start = keep & (segment_starts(np.asarray(segment)) | ~np.concatenate(([False], keep[:-1])))
    run_id = np.where(keep, np.cumsum(start), 0)
    return [sl for rid, sl in segment_slices(run_id) if rid]


def clean_hours(t_list: Sequence[ArrayLike] | np.ndarray, dt: float | None = None) -> float:
    """Hours of clean driving that stretches stand for: Σ (``t[-1] - t[0] + dt``) / 3600.

    One item of ``t_list`` per stretch; ``dt`` as in :func:`false_alarms_per_hour`.
    """
    _check_dt(dt)
    seconds = 0.0
    for i, t in enumerate(_stretches(t_list, "t_list")):
        a = _vector(t, f"t_list[{i}]")
        seconds += _duration_s(
            _times(a, len(a), np.zeros(len(a)), f"t_list[{i}]"), dt, f"t_list[{i}]"
        )
    return seconds / _SECONDS_PER_HOUR


# -- alarm onsets and false alarms per hour ---------------------------------------------


def alarm_onsets(alarms: ArrayLike, segment: ArrayLike | None = None) -> np.ndarray:
    """Boolean mask of rising edges; an alarm on at a segment's first frame is an onset."""
    a = _binary(alarms, "alarms")
    seg = _segment_ids(segment, len(a))
    onset = a.copy()
    onset[1:] &= ~a[:-1] | segment_starts(seg)[1:]
    return onset


def false_alarms_per_hour(
    alarms_list: Sequence[ArrayLike] | np.ndarray,
    t_list: Sequence[ArrayLike] | np.ndarray,
    dt: float | None = None,
) -> float:
    """Alarm onsets per hour of clean driving, pooled over stretches.

    Each list item is one continuous stretch (its alarms and its times); ``dt`` is the
    sample interval, by default the median step of each stretch's ``t``.
    """
    _check_dt(dt)
    onsets = 0
    seconds = 0.0
    for i, (alarms, t) in enumerate(_paired(alarms_list, t_list, "alarms_list", "t_list")):
        a = _binary(alarms, f"alarms_list[{i}]")
        times = _times(t, len(a), np.zeros(len(a)), f"t_list[{i}]")
        onsets += int(alarm_onsets(a).sum())
        seconds += _duration_s(times, dt, f"t_list[{i}]")
    return onsets / (seconds / _SECONDS_PER_HOUR)


# -- attack events -------------------------------------------------------------------------


@dataclass(frozen=True)
class AttackEvent:
    """One contiguous run of label 1 within a segment (rows ``start:stop``)."""

    segment: int
    start: int
    stop: int
    #: First row of the normal stretch before the event (previous event's stop in the same
    #: segment, or the segment's first row); the window for ``alarms_before_onset``.
    normal_start: int
    onset_s: float = math.nan


def attack_events(
    labels: ArrayLike, t: ArrayLike | None = None, segment: ArrayLike | None = None
) -> list[AttackEvent]:
    """The attack events of one episode, in row order."""
    y = _binary(labels, "labels")
    seg = _segment_ids(segment, len(y))
    times = None if t is None else _times(t, len(y), seg)
    events = []
    for seg_id, rows in segment_slices(seg):
        lab = np.concatenate(([False], y[rows], [False])).astype(np.int8)
        edges = np.diff(lab)
        normal_start = rows.start
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            start, stop = rows.start + int(a), rows.start + int(b)
            onset_s = math.nan if times is None else float(times[start])
            events.append(AttackEvent(int(seg_id), start, stop, normal_start, onset_s))
            normal_start = stop
    return events


#: The dtype of each :data:`EVENT_COLUMNS` column (nullable integers where a missed event
#: has no value).
_EVENT_DTYPES: dict[str, str] = {
    "segment": "int64",
    "onset_row": "int64",
    "stop_row": "int64",
    "onset_s": "float64",
    "detected": "bool",
    "detection_row": "Int64",
    "detection_s": "float64",
    "delay_steps": "Int64",
    "delay_s": "float64",
    "offset_at_detection_m": "float64",
    "alarms_before_onset": "int64",
}


def event_metrics(
    labels: ArrayLike,
    alarms: ArrayLike,
    t: ArrayLike,
    segment: ArrayLike | None = None,
    offset_norm: ArrayLike | None = None,
) -> pd.DataFrame:
    """One row per attack event, columns :data:`EVENT_COLUMNS`.

    ``offset_norm`` is the true offset magnitude per frame in metres (NaN where unknown);
    without it ``offset_at_detection_m`` is NaN. Missed events have ``detected`` False and
    missing (``<NA>``/NaN) detection fields.
    """
    return events_frame(event_rows(labels, alarms, t, segment, offset_norm))


def event_rows(
    labels: ArrayLike,
    alarms: ArrayLike,
    t: ArrayLike,
    segment: ArrayLike | None = None,
    offset_norm: ArrayLike | None = None,
) -> list[dict[str, Any]]:
    """:func:`event_metrics`'s rows as dicts (None/NaN where it has ``<NA>``/NaN): what a
    caller pooling many episodes collects before building one table (:func:`events_frame`)."""
    y = _binary(labels, "labels")
    a = _binary(alarms, "alarms", len(y))
    seg = _segment_ids(segment, len(y))
    times = _times(t, len(y), seg)
    offset = (
        np.full(len(y), math.nan)
        if offset_norm is None
        else _vector(offset_norm, "offset_norm", len(y))
    )
    if (offset < 0).any():
        row = _first_bad(offset < 0)
        raise DataError(
            f"offset_norm, row {row}: negative magnitude {offset[row]:g}; pass "
            "the norm of the offset in metres"
        )
    onsets = alarm_onsets(a, seg)
    rows = []
    for ev in attack_events(y, times, seg):
        hits = np.flatnonzero(a[ev.start : ev.stop])
        det = ev.start + int(hits[0]) if len(hits) else None
        rows.append(
            {
                "segment": ev.segment,
                "onset_row": ev.start,
                "stop_row": ev.stop,
                "onset_s": ev.onset_s,
                "detected": det is not None,
                "detection_row": det,
                "detection_s": math.nan if det is None else float(times[det]),
                "delay_steps": None if det is None else det - ev.start,
                "delay_s": math.nan if det is None else float(times[det] - times[ev.start]),
                "offset_at_detection_m": math.nan if det is None else float(offset[det]),
                "alarms_before_onset": int(onsets[ev.normal_start : ev.start].sum()),
            }
        )
    return rows


def events_frame(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """The events table (columns :data:`EVENT_COLUMNS`, their dtypes) of :func:`event_rows`'
    rows, of one episode or many pooled."""
    # Columns built in their dtypes at once: DataFrame(rows).astype(...) cost ~1.5 ms per
    # call, paid per episode and detector in every run.
    return pd.DataFrame(
        {
            name: pd.array([r[name] for r in rows], dtype=dtype)
            for name, dtype in _EVENT_DTYPES.items()
        },
        columns=list(EVENT_COLUMNS),
    )


def _median(values: pd.Series) -> float:
    values = values.dropna().astype(float)
    return float(values.median()) if len(values) else math.nan


def summarize_events(events: pd.DataFrame, cluster: ArrayLike | None = None) -> dict[str, float]:
    """Detection rate, missed events, median delay and offset over an events table, each
    with its 95 % interval (``*_low``, ``*_high``).

    Concatenate several episodes' :func:`event_metrics` tables to pool them, and pass
    ``cluster`` (the episode of each row) so that the bootstrap resamples episodes.
    Medians are over detected events (offsets: those with a known offset); NaN when there
    are none. The detection rate's interval is Wilson's (:func:`wilson_interval`), the
    medians' a bootstrap (:func:`bootstrap_median_interval`).
    """
    missing = [c for c in EVENT_COLUMNS if c not in events]
    if missing:
        raise DataError(
            f"events table lacks column(s) {', '.join(missing)}; pass the output of event_metrics"
        )
    hit = events["detected"].to_numpy(dtype=bool)
    detected = events[hit]
    n = len(events)
    rate_low, rate_high = wilson_interval(len(detected), n)
    delay = np.where(hit, events["delay_s"].to_numpy(dtype=float), np.nan)
    offset = np.where(hit, events["offset_at_detection_m"].to_numpy(dtype=float), np.nan)
    delay_low, delay_high = bootstrap_median_interval(delay, cluster) if n else (math.nan, math.nan)
    offset_low, offset_high = (
        bootstrap_median_interval(offset, cluster) if n else (math.nan, math.nan)
    )
    return {
        "n_events": n,
        "n_detected": len(detected),
        "n_missed": n - len(detected),
        "detection_rate": len(detected) / n if n else math.nan,
        "detection_rate_low": rate_low,
        "detection_rate_high": rate_high,
        "median_delay_s": _median(detected["delay_s"]),
        "median_delay_s_low": delay_low,
        "median_delay_s_high": delay_high,
        "median_delay_steps": _median(detected["delay_steps"]),
        "median_offset_at_detection_m": _median(detected["offset_at_detection_m"]),
        "median_offset_at_detection_m_low": offset_low,
        "median_offset_at_detection_m_high": offset_high,
        "alarms_before_onset": int(events["alarms_before_onset"].sum()),
    }


# -- calibration ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """A threshold fixed on clean data, with the evidence behind it."""

    threshold: float
    target_per_hour: float
    #: False-alarm onsets per hour the threshold gives on the calibration data (≤ target).
    achieved_per_hour: float
    hours: float
    n_episodes: int
    n_false_alarms: int
    #: False when target × hours < 1: too little clean data to resolve the target.
    resolved: bool


def _onset_counts(scores: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct score levels (descending) and the onset count with each as threshold.

    Lowering the threshold admits frames in descending score order; a frame admitted next
    to k ∈ {0, 1, 2} already-alarmed neighbours (same stretch) changes the number of alarm
    runs by 1 − k. A cumulative sum over that order gives every count at once.
    """
    order = np.argsort(-scores, kind="stable")
    rank = np.empty(len(scores), dtype=np.int64)
    rank[order] = np.arange(len(scores))
    joined = ~first[1:] & (rank[1:] > rank[:-1])  # frame i+1 admitted after frame i
    delta = np.ones(len(scores), dtype=np.int64)
    delta[1:] -= joined
    delta[:-1] -= ~first[1:] & (rank[:-1] > rank[1:])
    counts = np.cumsum(delta[order])
    ranked = scores[order]
    group_end = np.flatnonzero(np.append(ranked[1:] != ranked[:-1], True))
    return ranked[group_end], counts[group_end]


def resolves(target_per_hour: float, hours: float) -> bool:
    """Whether ``hours`` of clean data can resolve ``target_per_hour``: the budget
    ``target × hours`` allows at least one alarm. Below that the threshold is set from zero
    observed alarms and only says "no alarm on these data"."""
    return target_per_hour * hours >= 1.0


def calibrate_threshold(
    clean_scores: Sequence[ArrayLike] | np.ndarray,
    clean_t: Sequence[ArrayLike] | np.ndarray,
    target_per_hour: float = 1.0,
    dt: float | None = None,
) -> Calibration:
    """Smallest threshold whose false alarms per hour on clean data stay ≤ the target.

    ``clean_scores`` and ``clean_t`` hold one array per clean stretch; ``dt`` is as in
    :func:`false_alarms_per_hour`. No labels: calibration sees clean data only.
    """
    if not (
        isinstance(target_per_hour, int | float)
        and math.isfinite(target_per_hour)
        and target_per_hour > 0
    ):
        raise ConfigError(
            f"target_per_hour={target_per_hour!r}: pass a positive number of "
            "false alarms per hour (default 1)"
        )
    _check_dt(dt)
    scores, firsts, seconds = [], [], 0.0
    pairs = _paired(clean_scores, clean_t, "clean_scores", "clean_t")
    for i, (s, t) in enumerate(pairs):
        s = _finite(s, f"clean_scores[{i}]")
        times = _times(t, len(s), np.zeros(len(s)), f"clean_t[{i}]")
        seconds += _duration_s(times, dt, f"clean_t[{i}]")
        first = np.zeros(len(s), dtype=bool)
        first[0] = True
        scores.append(s)
        firsts.append(first)
    hours = seconds / _SECONDS_PER_HOUR
    budget = target_per_hour * hours
    resolved = resolves(target_per_hour, hours)
    levels, counts = _onset_counts(np.concatenate(scores), np.concatenate(firsts))
    over = np.flatnonzero(counts > budget * (1 + 1e-12))  # slack for rounding in hours
    if len(over):
        j = int(over[0])
        threshold = float(np.nextafter(levels[j], np.inf))
        n_false = int(counts[j - 1]) if j else 0
    else:
        threshold, n_false = float(levels[-1]), int(counts[-1])
    if not resolved:
        warnings.warn(
            f"{hours:.3g} h of clean data cannot resolve {target_per_hour:g} false "
            f"alarms per hour (need ≥ {1 / target_per_hour:.3g} h); the threshold "
            "only guarantees no alarm on the calibration data",
            CalibrationWarning,
            stacklevel=2,
        )
    return Calibration(
        threshold=threshold,
        target_per_hour=float(target_per_hour),
        achieved_per_hour=n_false / hours,
        hours=hours,
        n_episodes=len(pairs),
        n_false_alarms=n_false,
        resolved=resolved,
    )
