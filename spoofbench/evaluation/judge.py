"""Judging detectors: fit → threshold → score → metrics, each detector on its own.

:func:`judge` is the one path every caller takes (``spoofbench run``, ``eval av-gps``,
``ablate``, ``benchmarks/learned_results.py``): it fits a detector on the clean fit
tables, asks the threshold rule for its threshold (scoring the clean threshold data if
the rule needs scores), scores the test episodes, and measures them
(:func:`measure`). :func:`judge_all` judges many detectors, over forked workers or
stacked on one streaming environment; :func:`judge_scores` measures precomputed scores
(a recorded flag, a model scored outside a Detector).

Failure isolation (docs/evaluation.md, 'Failure isolation'): every detector gets its own
read-only view of every table; a detector that raises, returns NaN, non-numbers or the
wrong shape, modifies a table it was given, runs past its time limit or kills its
worker, gets a one-line error naming it and the step, NaN scores and no metrics — and
every other detector's numbers stay exactly what they are without it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, Protocol

import numpy as np
import pandas as pd
from tqdm import tqdm

from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, one_line
from spoofbench.evaluation.data import (
    CalibrationSet,
    TestSet,
    frame_period,
    scored_rows,
    stretches,
)
from spoofbench.evaluation.rules import (
    CleanScores,
    TargetFalseAlarmRate,
    Threshold,
    ThresholdRule,
)
from spoofbench.harm import LANE_COLUMNS, OFF_ROAD_M, harm_times
from spoofbench.parallel import fork_map
from spoofbench.scoring import (
    alarms_from_scores,
    clean_hours,
    event_rows,
    events_frame,
    false_alarms_per_hour,
    step_metrics,
    summarize_events,
    time_matched_auc,
    wilson_interval,
)

__all__ = [
    "AUC_BASES",
    "HARMS",
    "DetectorLike",
    "DetectorResult",
    "Measurement",
    "Preflight",
    "judge",
    "calibrate",
    "judge_all",
    "judge_grid",
    "judge_scores",
    "measure",
    "offset_norm",
    "score_stack",
]


class DetectorLike(Protocol):
    """What the core needs of a detector (:class:`spoofbench.detectors.Detector` has it)."""

    score_kind: str
    threshold: float | None
    error_: Any

    @property
    def info_key(self) -> str: ...

    @property
    def alarm_threshold(self) -> float: ...

    def fit(self, clean: Sequence[pd.DataFrame]) -> Any: ...

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray: ...


#: A pre-flight check run on each detector before fitting: a message refuses it.
Preflight = Callable[[Any], "str | None"]

#: What ``step["roc_auc"]`` and ``step["pr_auc"]`` compare (``DetectorResult.auc_basis``):
#: attacked frames against the same time steps of the clean twins, or, without twins,
#: every scored row of the test episodes (docs/scoring.md, 'Time-matched ROC-AUC and
#: PR-AUC').
AUC_BASES: tuple[str, ...] = ("time-matched", "per-row")

#: The harms an alarm is timed against (docs/scoring.md, 'Harm'): the key in
#: ``DetectorResult.harm`` and the :class:`~spoofbench.harm.HarmTimes` field.
HARMS: dict[str, str] = {"off_road": "off_road_s", "lane_exit": "lane_exit_s"}


@dataclass
class DetectorResult:
    """Everything measured about one detector: the one result type of every caller.

    ``step`` are :func:`~spoofbench.scoring.step_metrics` on the scored test rows,
    ``events`` the :func:`~spoofbench.scoring.summarize_events` summary and
    ``event_records`` one dict per attack event (rows are rows of the episode
    ``episode``), ``false_alarms_per_hour`` is counted on ``clean_hours`` of held-out
    clean data. ``auc_basis`` (:data:`AUC_BASES`) says what the step AUCs compare;
    ``harm`` holds, per harm of :data:`HARMS`, the share of events alarmed before it
    (``before_off_road`` with ``_low``/``_high`` Wilson bounds, …). ``scores`` holds the
    raw scores of every test episode, then of every held-out clean episode (NaN when the
    detector failed); it is left out of :meth:`to_dict`.
    """

    name: str
    description: str = ""
    score_kind: str = "statistic"
    is_bound: bool = False
    #: For a bound: ``"bound"``, or ``"reference: why"`` where its model is not exact.
    bound_status: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    threshold: float = math.nan
    threshold_rule: str = ""
    calibration: dict[str, Any] | None = None
    step: dict[str, float] = field(default_factory=dict)
    events: dict[str, Any] = field(default_factory=dict)
    event_records: list[dict[str, Any]] = field(default_factory=list)
    false_alarms_per_hour: float = math.nan
    clean_hours: float = math.nan
    auc_basis: str = ""
    harm: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    scores: list[np.ndarray] = field(default_factory=list, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready fields (everything but the raw scores)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "scores"}

    @property
    def label(self) -> str:
        """What the table adds to a bound's name: ``(bound)``, or ``(reference)`` where the
        bound's model cannot represent the run (docs/scoring.md, 'The bound')."""
        if not self.is_bound:
            return ""
        return " (bound)" if (self.bound_status or "bound") == "bound" else " (reference)"

    def row(self) -> dict[str, Any]:
        """The leaderboard row (``spoofbench run``'s table): the columns of
        docs/scoring.md, 'Run tables', and the ``_low``/``_high`` bounds the table shows
        beside detection rate and delay."""
        ev, harm = self.events, self.harm
        return {
            "detector": self.name + self.label,
            "detection_rate": ev.get("detection_rate", math.nan),
            "detection_rate_low": ev.get("detection_rate_low", math.nan),
            "detection_rate_high": ev.get("detection_rate_high", math.nan),
            "median_delay_s": ev.get("median_delay_s", math.nan),
            "median_delay_s_low": ev.get("median_delay_s_low", math.nan),
            "median_delay_s_high": ev.get("median_delay_s_high", math.nan),
            "median_offset_m": ev.get("median_offset_at_detection_m", math.nan),
            "before_off_road": harm.get("before_off_road", math.nan),
            "margin_s": harm.get("median_margin_off_road_s", math.nan),
            "before_lane_exit": harm.get("before_lane_exit", math.nan),
            "false_alarms_per_h": self.false_alarms_per_hour,
            "f1": self.step.get("f1", math.nan),
            "roc_auc": self.step.get("roc_auc", math.nan),
            "error": self.error or "",
        }


class _Failed(Exception):
    """A detector broke the contract at one step (the message names it and the step)."""


# -- the tables each detector is handed a view of -------------------------------------------


def _table(ep: Episode) -> pd.DataFrame:
    """``ep.observations()`` built as one block per dtype, its arrays made read-only: the
    shared original every detector gets a view of (same values, same dtypes), with the
    episode's road map in ``attrs["road_map"]`` (the handed copies keep it)."""
    frame = ep.frame  # its columns straight from the episode (no observations() copy)
    table = pd.DataFrame({c: frame[c].to_numpy() for c in ep.obs_columns}, index=frame.index)
    table.attrs["road_map"] = getattr(ep, "road_map", None)
    return _freeze(table)


def _blocks(table: pd.DataFrame) -> list[Any]:
    return list(table._mgr.blocks)  # pandas' block arrays: what a view shares


def _freeze(table: pd.DataFrame) -> pd.DataFrame:
    """Turn the write flag off on ``table``'s arrays, so that no view of it can write
    them (a pandas write to a view copies first; a numpy write raises). Where pandas'
    blocks cannot be reached, the table is marked and every detector gets a deep copy."""
    try:
        for block in _blocks(table):
            block.values.flags.writeable = False
    except Exception:  # another pandas layout: fall back to copies
        table.attrs["spoofbench_copies"] = True
    return table


def _hand(table: pd.DataFrame) -> pd.DataFrame:
    """What a detector is given: a new DataFrame on the same read-only arrays (a copy
    where they could not be frozen)."""
    return table.copy(deep=bool(table.attrs.get("spoofbench_copies")))


def _signature(table: pd.DataFrame) -> list[tuple[Any, ...]]:
    return [
        (
            b.mgr_locs.as_array.tobytes(),
            b.values.__array_interface__["data"][0],
            b.values.shape,
            b.values.strides,
        )
        for b in _blocks(table)
    ]


def _untouched(mine: pd.DataFrame, ref: pd.DataFrame) -> bool:
    """Whether the view ``mine`` still shows exactly ``ref``: in the usual case it still
    holds the same read-only memory (a cheap comparison); otherwise its values are
    compared (a column replaced by equal values is no change)."""
    try:
        if (
            mine.columns.equals(ref.columns)
            and mine.index.equals(ref.index)
            and _signature(mine) == _signature(ref)
        ):
            return True
    except Exception:
        pass
    return mine.equals(ref)


def _read_only_write(exc: BaseException) -> bool:
    """Whether ``exc`` is numpy refusing a write to a read-only (shared) array."""
    return isinstance(exc, ValueError) and "read-only" in str(exc)


def _modified(name: str, which: str) -> _Failed:
    """``which``: what follows "its input table", e.g. ``" in fit (table 1 of 4)"``."""
    return _Failed(
        f"detector {name!r} modified its input table{which}; a detector must not change "
        "its inputs (work on a copy)"
    )


class _Frames:
    """The observation tables of one evaluation, built once, read-only, and never handed
    out: each detector gets its own views, compared with these afterwards."""

    def __init__(self, calibration: CalibrationSet | None, tests: Sequence[TestSet]) -> None:
        if not tests:
            raise ConfigError("give at least one test set to judge on")
        self.calibration = calibration
        self.tests = tuple(tests)
        self.test = self.tests[0]

    def build(self, *, threshold: bool, scoring: bool) -> None:
        """Build the shared tables now, before any fork, so that the workers inherit them
        (each would otherwise build its own)."""
        for name, wanted in (("fit", True), ("threshold", threshold), ("scoring", scoring)):
            if wanted:
                getattr(self, name)  # a cached property: computed once, here

    @cached_property
    def fit(self) -> list[pd.DataFrame]:
        return [] if self.calibration is None else [_table(ep) for ep in self.calibration.fit]

    @cached_property
    def threshold(self) -> list[pd.DataFrame]:
        if self.calibration is None:
            return []
        if self.calibration.threshold is None:
            return self.fit
        return [_table(ep) for ep in self.calibration.threshold]

    @cached_property
    def scoring(self) -> list[pd.DataFrame]:
        """Every distinct episode of every test set once (the clean twins that several
        test sets share are scored once), in order of first appearance."""
        return [_table(ep) for ep in self.distinct]

    @cached_property
    def distinct(self) -> list[Episode]:
        seen: dict[int, Episode] = {}
        for test in self.tests:
            for ep in test.all_episodes:
                seen.setdefault(id(ep), ep)
        return list(seen.values())

    def scores_of(self, test: TestSet, scores: Sequence[np.ndarray]) -> list[np.ndarray]:
        """``scores`` (one per :attr:`distinct` episode) for the episodes of ``test``."""
        where = {id(ep): i for i, ep in enumerate(self.distinct)}
        # Copies: results never share an array (one caller's edit cannot reach another).
        return [scores[where[id(ep)]].copy() for ep in test.all_episodes]


def _fit(det: Any, name: str, tables: Sequence[pd.DataFrame]) -> None:
    given = [_hand(t) for t in tables]
    handed = list(given)
    try:
        det.fit(handed)
    except Exception as exc:
        if _read_only_write(exc):
            raise _modified(name, f" in fit (it is read-only: {exc})") from None
        raise _Failed(f"detector {name!r} failed to fit: {exc}") from None
    if len(handed) != len(given) or any(a is not b for a, b in zip(handed, given, strict=False)):
        raise _Failed(
            f"detector {name!r} modified the list of tables it was given in fit; "
            "a detector must not change its inputs"
        )
    for i, (mine, ref) in enumerate(zip(given, tables, strict=True)):
        if not _untouched(mine, ref):
            raise _modified(name, f" in fit (table {i + 1} of {len(tables)})")


def _checked(values: Any, who: str, n: int, step: str, error: Any = None) -> np.ndarray:
    """``values`` as one finite float per frame, or a :class:`_Failed` saying what is wrong
    (``who`` names the scorer: ``detector 'x'``)."""
    if error is not None:
        raise _Failed(f"{error} ({step})")
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError):
        raise _Failed(
            f"{who} returned a {type(values).__name__} instead of one score per frame ({step})"
        ) from None
    if raw.dtype.kind not in "biuf":  # strings are not coerced: "0.75" is not a score
        raise _Failed(
            f"{who} returned non-numeric scores ({type(values).__name__} of dtype "
            f"{raw.dtype}) for {n} frames ({step}); return numbers"
        )
    scores = raw.astype(float)
    if scores.ndim == 0:
        raise _Failed(f"{who} returned a scalar for {n} frames ({step})")
    if scores.ndim != 1:
        raise _Failed(
            f"{who} returned an array of shape {scores.shape} for {n} frames "
            f"({step}); return one score per frame"
        )
    if len(scores) != n:
        raise _Failed(f"{who} returned {len(scores)} scores for {n} frames ({step})")
    bad = np.flatnonzero(~np.isfinite(scores))
    if len(bad):
        raise _Failed(
            f"{who} returned a non-finite score ({scores[bad[0]]}) at frame {int(bad[0])} ({step})"
        )
    return scores


def _scoring_failed(name: str, exc: Exception, where: str, step: str) -> _Failed:
    if _read_only_write(exc):
        return _modified(name, f" in {where} ({step}; it is read-only: {exc})")
    return _Failed(f"detector {name!r} failed to score: {exc} ({step})")


def _score(det: Any, name: str, table: pd.DataFrame, step: str) -> np.ndarray:
    mine = _hand(table)
    try:
        values = det.score_batch(mine)
    except Exception as exc:
        raise _scoring_failed(name, exc, "score_batch", step) from None
    scores = _checked(values, f"detector {name!r}", len(table), step, getattr(det, "error_", None))
    if not _untouched(mine, table):
        raise _modified(name, f" in score_batch ({step})")
    return scores


def score_all(det: Any, name: str, tables: Sequence[pd.DataFrame], step: str) -> list[np.ndarray]:
    """:func:`_score` of every table; a detector with ``score_many(tables)`` (many
    episodes at once, e.g. stepped in lockstep: docs/evaluation.md, 'Scoring many
    episodes at once') is handed views of them all in one call, and checked table by
    table just the same."""
    many = getattr(det, "score_many", None)
    if many is None:
        return [_score(det, name, t, step) for t in tables]
    mine = [_hand(t) for t in tables]
    try:
        values = many(mine)
    except Exception as exc:
        raise _scoring_failed(name, exc, "score_many", step) from None
    if not isinstance(values, Sequence) or len(values) != len(tables):
        raise _Failed(
            f"detector {name!r}: score_many returned {type(values).__name__} for "
            f"{len(tables)} tables ({step}); return one score array per table"
        )
    error = getattr(det, "error_", None)
    out = [
        _checked(v, f"detector {name!r}", len(t), step, error)
        for v, t in zip(values, tables, strict=True)
    ]
    for i, (copy, table) in enumerate(zip(mine, tables, strict=True)):
        if not _untouched(copy, table):
            raise _modified(name, f" {i + 1} in score_many ({step})")
    return out


# -- thresholds ----------------------------------------------------------------------------


def clean_scores(
    episodes: Sequence[Episode], scores: Sequence[np.ndarray], scored: Any
) -> CleanScores:
    """Scores and times of the stretches of the scored rows (what a rule is given)."""
    values, times = [], []
    for ep, s in zip(episodes, scores, strict=True):
        t = ep.frame["t"].to_numpy()
        for sl in stretches(ep, scored_rows(ep, scored)):
            values.append(s[sl])
            times.append(t[sl])
    return CleanScores(tuple(values), tuple(times), frame_period(episodes, "calibration data"))


def _threshold(det: Any, name: str, rule: ThresholdRule, frames: _Frames) -> Threshold:
    leaf = rule.rule_for(det)
    clean = None
    if leaf.needs_scores:
        cal = frames.calibration
        if cal is None or not cal.threshold_episodes:
            raise ConfigError(
                f"threshold rule {leaf.describe()!r} needs clean calibration data; give "
                "calibration episodes"
            )
        scores = score_all(det, name, frames.threshold, "calibration")
        clean = clean_scores(cal.threshold_episodes, scores, cal.scored)
    try:
        found = leaf.find(clean)
    except Exception as exc:
        raise _Failed(
            f"detector {name!r}: threshold rule {leaf.describe()!r} failed: {exc}"
        ) from None
    if not isinstance(found, Threshold):
        found = Threshold(found, leaf.describe())
    value = found.value
    if value is not None and (
        isinstance(value, bool) or not isinstance(value, int | float | np.number) or np.isnan(value)
    ):
        raise _Failed(
            f"detector {name!r}: threshold rule {leaf.describe()!r} gave {value!r}; a "
            "rule must give a number or None"
        )
    return Threshold(None if value is None else float(value), found.rule, found.calibration)


# -- metrics ---------------------------------------------------------------------------


@dataclass
class Measurement:
    """The metrics of one detector's scores at one threshold (see :class:`DetectorResult`)."""

    step: dict[str, float]
    events: dict[str, Any]
    event_records: list[dict[str, Any]]
    false_alarms_per_hour: float
    clean_hours: float
    auc_basis: str = ""
    harm: dict[str, Any] = field(default_factory=dict)


def offset_norm(ep: Episode) -> np.ndarray:
    """The true offset's magnitude per row in metres (NaN where the episode has none)."""
    if "offset_e" not in ep.frame:
        return np.full(len(ep), np.nan)
    return np.hypot(ep.frame["offset_e"].to_numpy(), ep.frame["offset_n"].to_numpy())


def _none_if_nan(value: Any) -> Any:
    if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
        return None
    return value


def _compress(ep: Episode, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scored rows of ``ep`` as ``(row index, stretch id, first row of its stretch)``."""
    spans = stretches(ep, rows)
    lengths = np.array([sl.stop - sl.start for sl in spans], dtype=np.int64)
    index = np.concatenate([np.arange(sl.start, sl.stop) for sl in spans] or [np.zeros(0)])
    first = np.zeros(len(index), dtype=bool)
    first[np.cumsum(lengths) - lengths] = True
    return index.astype(np.int64), np.repeat(np.arange(len(spans)), lengths), first


def _records(
    i: int,
    ep: Episode,
    events: Sequence[dict[str, Any]],
    index: np.ndarray,
    first: np.ndarray,
    s: np.ndarray,
) -> list[dict[str, Any]]:
    """One dict per event of ``events`` (:func:`~spoofbench.scoring.event_rows`, rows of
    the compressed arrays) in episode rows."""
    seg = ep.frame["segment"].to_numpy()
    out = []
    for ev in events:
        k = int(ev["detection_row"]) if ev["detected"] else None
        start, stop = int(index[ev["onset_row"]]), int(index[ev["stop_row"] - 1]) + 1
        harm = _harm_fields(ep, start, stop, None if k is None else float(ev["detection_s"]))
        out.append(
            {
                "episode": i,
                "segment": int(seg[index[ev["onset_row"]]]),
                "onset_row": start,
                "stop_row": stop,
                "onset_s": float(ev["onset_s"]),
                # The attack starts inside the scored rows, not at a stretch's first row,
                # so its delay means something.
                "onset_observed": not bool(first[ev["onset_row"]]),
                "detected": k is not None,
                "detection_row": None if k is None else int(index[k]),
                "detection_s": None if k is None else float(ev["detection_s"]),
                "delay_steps": None if k is None else int(ev["delay_steps"]),
                "delay_s": None if k is None else float(ev["delay_s"]),
                "offset_at_detection_m": _none_if_nan(ev["offset_at_detection_m"]),
                "score_at_detection": None if k is None else float(s[k]),
                "alarms_before_onset": int(ev["alarms_before_onset"]),
                **harm,
            }
        )
    return out


def _harm_known(ep: Episode, harm: str) -> bool:
    """Whether ``ep`` has the truth a harm time is computed from (AV-GPS has neither)."""
    columns = ("offset_e", "offset_n") + (LANE_COLUMNS if harm == "lane_exit" else ())
    frame = ep.frame  # numpy's NaN test: pandas' notna().any() cost ~70 µs a column
    return all(c in frame and not np.isnan(frame[c].to_numpy(dtype=float)).all() for c in columns)


def _harm_fields(ep: Episode, start: int, stop: int, detection_s: float | None) -> dict[str, Any]:
    """Per harm of :data:`HARMS`: its first time within the event's rows (``off_road_s``;
    None when it does not happen) and whether the event was alarmed before it
    (``before_off_road``: detected, and strictly before the harm or with no harm during
    the event; None when the episode lacks the truth to tell), and the margin: how many
    seconds the alarm came before the harm (``margin_off_road_s``; None unless the event
    was alarmed before a harm that happened)."""
    times = harm_times(ep.frame.iloc[start:stop])
    out: dict[str, Any] = {}
    for harm, attr in HARMS.items():
        known = _harm_known(ep, harm)
        when = getattr(times, attr)
        out[f"{harm}_s"] = _none_if_nan(when) if known else None
        before = detection_s is not None and (math.isnan(when) or detection_s < when)
        out[f"before_{harm}"] = before if known else None
        timed = known and before and not math.isnan(when)
        out[f"margin_{harm}_s"] = float(when - detection_s) if timed else None
    return out


def _harm_summary(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Share of events alarmed before each harm, with its Wilson 95 % interval, over the
    events whose episode can tell (NaN when none can), and the median margin in seconds
    over the events alarmed before a harm that happened."""
    out: dict[str, Any] = {"off_road_m": OFF_ROAD_M}
    for harm in HARMS:
        known = [r[f"before_{harm}"] for r in records if r[f"before_{harm}"] is not None]
        k, n = sum(known), len(known)
        low, high = wilson_interval(k, n)
        out[f"before_{harm}"] = k / n if n else math.nan
        out[f"before_{harm}_low"], out[f"before_{harm}_high"] = low, high
        out[f"n_before_{harm}"], out[f"n_{harm}_known"] = k, n
        out[f"n_{harm}"] = sum(r[f"{harm}_s"] is not None for r in records)
        margins = [r[f"margin_{harm}_s"] for r in records if r.get(f"margin_{harm}_s") is not None]
        out[f"median_margin_{harm}_s"] = float(np.median(margins)) if margins else math.nan
    return out


def measure(scores: Sequence[np.ndarray], test: TestSet, threshold: float) -> Measurement:
    """Metrics of ``scores`` (one array per episode of ``test.all_episodes``) at
    ``threshold``: per step and per event on the scored rows of the test episodes, AUCs
    time-matched against the clean twins when there are twins, false alarms per hour on
    the held-out clean data, and the share alarmed before harm (docs/evaluation.md,
    'Metrics')."""
    episodes = test.all_episodes
    if len(scores) != len(episodes):
        raise ConfigError(f"measure: {len(scores)} score arrays for {len(episodes)} episodes")
    labels, values, alarms, rows, records, cluster = [], [], [], [], [], []
    for i, ep in enumerate(test.episodes):
        index, stretch_id, first = _compress(ep, scored_rows(ep, test.scored))
        if not len(index):
            continue
        s = np.asarray(scores[i], dtype=float)[index]
        a = alarms_from_scores(s, threshold)
        y = ep.labels[index]
        t = ep.frame["t"].to_numpy()[index]
        mine = event_rows(y, a, t, stretch_id, offset_norm(ep)[index])
        labels.append(y)
        values.append(s)
        alarms.append(a)
        rows += mine
        cluster.append(np.full(len(mine), i))
        records += _records(i, ep, mine, index, first, s)
    step: dict[str, float] = {}
    events: dict[str, Any] = {}
    if labels:
        step = step_metrics(np.concatenate(labels), np.concatenate(alarms), np.concatenate(values))
        # The bootstrap resamples episodes; one episode (an AV-GPS file) resamples events.
        episode_of = np.concatenate(cluster)
        by = episode_of if len(np.unique(episode_of)) > 1 else None
        # One table of every episode's events (one per episode, then concatenated, cost
        # ~2 ms an episode and detector).
        events = summarize_events(events_frame(rows), by)
    basis = "per-row"
    if test.clean and step:
        step.update(_time_matched(scores, test))
        basis = "time-matched"
    fa_alarms, fa_times = [], []
    for i, rows in test.false_alarm_rows():
        ep = episodes[i]
        t = ep.frame["t"].to_numpy()
        s = np.asarray(scores[i], dtype=float)
        for sl in stretches(ep, rows):
            fa_alarms.append(alarms_from_scores(s[sl], threshold))
            fa_times.append(t[sl])
    far, hours = math.nan, 0.0
    if fa_times:
        dt = frame_period(episodes, "test data")
        far = false_alarms_per_hour(fa_alarms, fa_times, dt=dt)
        hours = clean_hours(fa_times, dt)
    return Measurement(step, events, records, far, hours, basis, _harm_summary(records))


def _time_matched(scores: Sequence[np.ndarray], test: TestSet) -> dict[str, float]:
    """ROC-AUC and PR-AUC of each attacked episode's attacked scored rows against the same
    rows of its clean twin (:func:`~spoofbench.scoring.time_matched_auc`)."""
    n = len(test.episodes)
    labels, attacked, clean = [], [], []
    for i, (ep, twin) in enumerate(zip(test.episodes, test.clean, strict=True)):
        rows = scored_rows(ep, test.scored) & scored_rows(twin, test.scored)
        labels.append(ep.labels[rows])
        attacked.append(np.asarray(scores[i], dtype=float)[rows])
        clean.append(np.asarray(scores[n + i], dtype=float)[rows])
    return time_matched_auc(labels, attacked, clean)


# -- one detector ------------------------------------------------------------------------


def _params(det: Any) -> dict[str, Any]:
    """``det.get_params()`` as JSON-ready values (others as their repr)."""
    try:
        params = dict(det.get_params())
    except Exception as exc:  # a broken get_params is reported, not fatal
        return {"<error>": f"get_params failed: {exc}"}
    return {str(k): _plain(v) for k, v in params.items()}


def _plain(value: Any) -> Any:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return repr(value)


def _blank(det: Any, test: TestSet) -> DetectorResult:
    cls = type(det)
    return DetectorResult(
        name=det.info_key,
        description=getattr(cls, "description", ""),
        score_kind=getattr(det, "score_kind", "statistic"),
        is_bound=bool(getattr(det, "is_bound", False)),
        bound_status=str(getattr(det, "status", "bound"))
        if getattr(det, "is_bound", False)
        else None,
        params=_params(det),
        scores=[np.full(len(ep), np.nan) for ep in test.all_episodes],
    )


def _fill(result: DetectorResult, scores: list[np.ndarray], test: TestSet) -> DetectorResult:
    m = measure(scores, test, result.threshold)
    result.step, result.events, result.event_records = m.step, m.events, m.event_records
    result.false_alarms_per_hour, result.clean_hours = m.false_alarms_per_hour, m.clean_hours
    result.auc_basis, result.harm = m.auc_basis, m.harm
    result.scores = scores
    return result


def _prepare(
    det: Any, frames: _Frames, rule: ThresholdRule, preflight: Preflight | None
) -> DetectorResult:
    """Pre-flight, fit and threshold ``det``; a failure is written into the result."""
    result = _blank(det, frames.test)
    name = result.name
    try:
        if preflight is not None:
            try:
                refusal = preflight(det)
            except Exception as exc:
                refusal = f"the pre-flight check failed: {exc}"
            if refusal:
                # A check that names the detector itself is not named twice.
                refusal = str(refusal).removeprefix(f"detector {name!r} ")
                raise _Failed(f"detector {name!r} refused: {refusal}")
        if frames.calibration is not None:
            _fit(det, name, frames.fit)
        found = _threshold(det, name, rule, frames)
        det.threshold = found.value
        result.threshold = float(det.alarm_threshold)
        result.threshold_rule = found.rule
        result.calibration = found.calibration
    except _Failed as failure:
        result.error = str(failure)
    return result


def _per_test(prepared: DetectorResult, det: Any, frames: _Frames) -> list[DetectorResult]:
    """One copy of the prepared (fitted, thresholded) result per test set."""
    return [
        dataclasses.replace(
            prepared,
            params=dict(prepared.params),
            scores=[np.full(len(ep), np.nan) for ep in test.all_episodes],
        )
        for test in frames.tests
    ]


def _judge(
    det: Any, frames: _Frames, rule: ThresholdRule, preflight: Preflight | None
) -> list[DetectorResult]:
    """Fit and threshold ``det`` once, then score and measure it on every test set."""
    results = _per_test(_prepare(det, frames, rule, preflight), det, frames)
    if results[0].error is not None:
        return results
    try:
        scores = score_all(det, results[0].name, frames.scoring, "scoring")
    except _Failed as failure:
        for r in results:
            r.error = str(failure)
        return results
    return [
        _fill(r, frames.scores_of(test, scores), test)
        for r, test in zip(results, frames.tests, strict=True)
    ]


def judge(
    detector: DetectorLike,
    calibration: CalibrationSet | None,
    test: TestSet,
    rule: ThresholdRule | None = None,
    *,
    preflight: Preflight | None = None,
) -> DetectorResult:
    """Fit ``detector`` on the clean fit tables, set its threshold by ``rule`` (default:
    1 false alarm per hour on the clean threshold data), score ``test`` and measure it.

    ``detector`` is fitted and thresholded in place. It never raises for a detector's
    fault: the result's ``error`` says what went wrong and at which step.
    ``calibration=None`` skips fitting (for a rule that needs no scores).
    """
    frames = _Frames(calibration, [test])
    return _judge(detector, frames, rule or TargetFalseAlarmRate(), preflight)[0]


def calibrate(
    detector: DetectorLike,
    calibration: CalibrationSet | None,
    rule: ThresholdRule | None = None,
    *,
    preflight: Preflight | None = None,
) -> DetectorResult:
    """Only the first half of :func:`judge`: pre-flight, fit and threshold ``detector``
    in place, and return the result without metrics (``error`` set if it failed).

    For work that freezes thresholds before any test runs (a sweep): pass
    :meth:`FrozenThreshold.of` the result as the rule of later :func:`judge` calls, with
    ``calibration=None`` so that the detector is not fitted again.
    """
    frames = _Frames(calibration, [TestSet(())])
    return _prepare(detector, frames, rule or TargetFalseAlarmRate(), preflight)


def _judge_task(shared: tuple[Any, ...], index: int) -> list[DetectorResult]:
    detectors, frames, rule, preflight = shared
    return _judge(detectors[index], frames, rule, preflight)


#: The default per-detector time limit (docs/evaluation.md, 'Time limits'): this many
#: seconds per frame a detector is given (fit, calibration and test frames together),
#: and never less than :data:`MIN_TIMEOUT_S`. A real detector needs a few µs to a few
#: hundred µs per frame; the main job's slowest takes a few seconds in all.
TIMEOUT_S_PER_FRAME = 0.002
MIN_TIMEOUT_S = 60.0


def default_timeout(frames: int) -> float:
    """The limit ``timeout_s=None`` gives a detector that handles ``frames`` frames."""
    return max(MIN_TIMEOUT_S, TIMEOUT_S_PER_FRAME * frames)


def _frame_count(frames: _Frames, threshold: bool, stream: bool) -> int:
    cal = frames.calibration
    n = 0
    if cal is not None:
        n += sum(len(ep) for ep in cal.fit)
        if threshold:
            n += sum(len(ep) for ep in cal.threshold_episodes)
    return n + sum(len(ep) for ep in frames.distinct)


def _limit(timeout_s: float | None, frames: int) -> float:
    if timeout_s is None:
        return default_timeout(frames)
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float) or timeout_s <= 0:
        raise ConfigError(
            f"timeout_s must be a positive number of seconds (or None for the default), "
            f"got {timeout_s!r}"
        )
    return float(timeout_s)


def _stopped(det: Any, test: TestSet, reason: str) -> DetectorResult:
    """The row of a detector whose worker was stopped (``reason`` from fork_map)."""
    result = _blank(det, test)
    if reason.startswith("timed out"):
        result.error = (
            f"detector {result.name!r} {reason} (its limit for fit, calibration and scoring "
            "together; raise it with timeout_s / --detector-timeout)"
        )
    else:
        result.error = f"detector {result.name!r} crashed: {reason}"
    return result


def judge_all(
    detectors: Sequence[DetectorLike],
    calibration: CalibrationSet | None,
    test: TestSet,
    rule: ThresholdRule | None = None,
    **options: Any,
) -> list[DetectorResult]:
    """:func:`judge` every detector on its own, in order: :func:`judge_grid` on one test
    set (``options`` are its keywords)."""
    return judge_grid(detectors, calibration, [test], rule, **options)[0]


def judge_grid(
    detectors: Sequence[DetectorLike],
    calibration: CalibrationSet | None,
    tests: Sequence[TestSet],
    rule: ThresholdRule | None = None,
    *,
    workers: int = 1,
    stream: bool = False,
    preflight: Preflight | None = None,
    progress: bool = False,
    timeout_s: float | None = None,
) -> list[list[DetectorResult]]:
    """Fit and threshold every detector once, then judge it on every test set: the
    results are ``[test][detector]``. Test sets that share episodes (the clean twins of
    a rate sweep) have them scored once.

    Batch (default): over ``workers`` forked processes; each detector is judged alone on
    its own read-only views of the same frames, so the numbers do not depend on
    ``workers`` (with ``workers >= 2`` the detectors are fitted in the workers, not
    here). ``stream=True``: every detector is fitted and thresholded here, then all are
    stacked as wrappers on one truth-free :class:`~spoofbench.env.SpoofEnv` per episode
    and scored one frame per step.

    ``timeout_s`` limits each detector (pre-flight, fit, calibration and scoring
    together); None gives :func:`default_timeout` of the frames it handles. A detector
    past it is stopped and its row reads ``timed out after N s``; one whose worker dies
    (``os._exit``, a segfault) reads ``crashed: …``; every other row is as without it.
    What each path can stop: docs/evaluation.md, 'Time limits'.
    """
    rule = rule or TargetFalseAlarmRate()
    names = [d.info_key for d in detectors]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(
            f"detector name(s) {', '.join(map(repr, twice))} given twice; give each "
            "detector its own key="
        )
    frames = _Frames(calibration, tests)
    needs_scores = any(rule.rule_for(d).needs_scores for d in detectors)
    limit = _limit(timeout_s, _frame_count(frames, needs_scores, stream))
    frames.build(threshold=needs_scores, scoring=not stream)
    if stream:
        by_detector = _judge_stream(detectors, frames, rule, preflight, progress, limit)
    else:
        by_detector = fork_map(
            _judge_task,
            (detectors, frames, rule, preflight),
            len(detectors),
            workers=workers,
            desc="calibrating and scoring",
            unit="detector",
            progress=progress,
            # The costliest first, so that no worker starts the longest detector last.
            order=sorted(range(len(detectors)), key=lambda i: -_relative_cost(detectors[i])),
            timeout_s=limit,
            on_failure=lambda i, reason: [_stopped(detectors[i], t, reason) for t in frames.tests],
        )
    return [[per[k] for per in by_detector] for k in range(len(frames.tests))]


def _relative_cost(det: DetectorLike) -> float:
    cost = getattr(det, "relative_cost", 1.0)
    return float(cost) if isinstance(cost, int | float) else 1.0


# -- streaming ---------------------------------------------------------------------------


def blind_episode(episode: Episode) -> Episode:
    """``episode`` with nothing but its observations (labels 0, no truth columns, no
    metadata but the rate, and its static road map, which is no truth): what the
    streaming harness gives the env its detectors wrap, so that not even
    ``env.unwrapped.episode`` holds the truth."""
    frame = episode.observations().assign(label=0)
    return Episode(
        frame, {"rate_hz": episode.rate_hz}, source=episode.source, road_map=episode.road_map
    )


class _StackStop(BaseException):  # noqa: N818
    """A stacked detector broke off the stream (it raised, or ran past its limit)."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index


class _Clock:
    """Who in a wrapper stack is running now, and each detector's own time so far.

    ``current`` is a detector's index, -1 for the env, None outside a call. The
    ``SIGALRM`` handler stops the running detector once its own time passes its budget,
    so a stacked detector that hangs is stopped without losing the others.
    """

    def __init__(self, budgets: Sequence[float]) -> None:
        self.budgets = list(budgets)
        self.used = [0.0] * len(budgets)
        self.current: int | None = None
        self.since = time.perf_counter()
        #: The detectors still streaming (the alarm is set for them alone).
        self.active: set[int] = set(range(len(budgets)))

    def switch(self, to: int | None) -> None:
        now = time.perf_counter()
        if self.current is not None and self.current >= 0:
            self.used[self.current] += now - self.since
        self.current, self.since = to, now

    def left(self, i: int) -> float:
        extra = time.perf_counter() - self.since if self.current == i else 0.0
        return self.budgets[i] - self.used[i] - extra

    def arm(self) -> None:
        """Set the alarm to the soonest any detector can run out (each detector's own
        time is at most the time that passes)."""
        soonest = min((self.left(i) for i in self.active), default=math.inf)
        if math.isfinite(soonest):
            signal.setitimer(signal.ITIMER_REAL, max(soonest, 0.01))

    def ring(self, signum: int, frame: Any) -> None:
        i = self.current
        if i is not None and i >= 0 and self.left(i) <= 0:
            raise _StackStop(i, f"timed out after {self.budgets[i]:g} s")
        self.arm()


@functools.cache
def _probe_class() -> type:
    """The probe wrapper (made on first use: gymnasium is imported only for streaming)."""
    import gymnasium as gym

    class Probe(gym.Wrapper):
        """Sits on the env or on a stacked detector (``below``: its index, -1 for the
        env) and tells the clock who runs: ``below`` while the inner call runs, then
        ``above``, the detector that wraps this probe (-1: none, the top)."""

        def __init__(self, env: Any, clock: _Clock, below: int, above: int) -> None:
            super().__init__(env)
            self.clock, self.below, self.above = clock, below, above

        def reset(self, **kwargs: Any):
            self.clock.switch(self.below)
            out = self.env.reset(**kwargs)
            self.clock.switch(self.above)
            return out

        def step(self, action: Any):
            self.clock.switch(self.below)
            out = self.env.step(action)
            self.clock.switch(self.above)
            return out

    return Probe


def score_stack(
    episode: Episode,
    detectors: Sequence[Any],
    *,
    budgets: Sequence[float] | None = None,
    clock: _Clock | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Stream one episode through a stack of detector wrappers on a truth-free env.

    The env replays :func:`blind_episode` with ``truth_in_info=False``: a wrapper that
    reads ``info["truth"]`` finds none. Returns the scores per detector key, and the
    failure message of every detector that raised, returned a non-finite score or ran
    past its budget (``budgets``: seconds of its own time, None: unlimited). Its later
    scores are NaN; a detector that broke off the stream (raised in its own ``step``, or
    timed out) has the episode streamed again without it, so the others' scores are
    those of a stack without it.
    """
    live = list(range(len(detectors)))
    clock = clock or _Clock(
        [math.inf] * len(detectors) if budgets is None else [float(b) for b in budgets]
    )
    stopped: dict[str, str] = {}
    blind = blind_episode(episode)
    while True:
        before = list(clock.used)
        try:
            scores = _stream_once(blind, detectors, live, clock)
        except _StackStop as stop:
            det = detectors[stop.index]
            stopped[det.info_key] = f"detector {det.info_key!r} {stop}"
            live.remove(stop.index)
            # The others stream the episode again, and that pass is what they are charged.
            clock.used = [u if i == stop.index else before[i] for i, u in enumerate(clock.used)]
            continue
        break
    errors = {detectors[i].info_key: str(detectors[i].error_) for i in live}
    errors = {k: v for k, v in errors.items() if v != "None"}
    errors.update(stopped)
    for key in stopped:
        scores[key] = np.full(len(episode), np.nan)
    return scores, errors


def _stream_once(
    episode: Episode, detectors: Sequence[Any], live: Sequence[int], clock: _Clock
) -> dict[str, np.ndarray]:
    """One pass of ``episode`` through the detectors ``live`` (indices of ``detectors``
    and of ``clock``), stacked in that order on one env."""
    from spoofbench.env import SpoofEnv

    probe = _probe_class()
    env: Any = SpoofEnv(episode, truth_in_info=False)
    below = -1
    for i in live:
        env = detectors[i].wrap(probe(env, clock, below, i))
        below = i
    top = probe(env, clock, below, -1)
    clock.current, clock.active = None, set(live)
    scores: dict[str, list[float]] = {detectors[i].info_key: [] for i in live}
    scores: dict[str, list[float]] = {d.info_key: [] for d in detectors}
    with _alarm_clock(clock):
        try:
            _, info = top.reset()
            done = False
            while True:
                for key, value in info.get("spoof_score", {}).items():
                    if key in scores:
                        scores[key].append(value)
                if done:
                    break
                _, _, terminated, truncated, info = top.step(0)
                done = terminated or truncated
        except _StackStop:
            raise
        except Exception as exc:
            culprit = clock.current
            if culprit is None or culprit < 0:
                raise
            raise _StackStop(culprit, f"failed while streaming: {one_line(exc)}") from None
        finally:
            clock.switch(None)
    for i in live:
        if clock.used[i] > clock.budgets[i]:  # where no alarm could run
            raise _StackStop(i, f"timed out after {clock.budgets[i]:g} s")
    return {k: np.asarray(v, dtype=float) for k, v in scores.items()}


@contextmanager
def _alarm_clock(clock: _Clock) -> Iterator[None]:
    """Let ``clock`` ring while the block runs (main thread, POSIX; else it is checked
    after each episode)."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable or not any(math.isfinite(b) for b in clock.budgets):
        yield
        return
    previous = signal.signal(signal.SIGALRM, clock.ring)
    clock.arm()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _judge_stream(
    detectors: Sequence[Any],
    frames: _Frames,
    rule: ThresholdRule,
    preflight: Preflight | None,
    progress: bool,
    limit: float,
) -> list[list[DetectorResult]]:
    """Fit and threshold each detector here (each within its limit), then stream every
    test episode through the stack of those that are left; each detector's own streaming
    time counts against what is left of its limit. Results are ``[detector][test]``."""
    prepared, left = [], []
    for det in detectors:
        start = time.perf_counter()
        result = fork_map(
            lambda d, _: _prepare(d, frames, rule, preflight),
            det,
            1,
            workers=1,
            timeout_s=limit,
            on_failure=lambda _, reason, d=det: _stopped(d, frames.test, reason),
        )[0]
        prepared.append(result)
        left.append(limit - (time.perf_counter() - start))
    live = [i for i, r in enumerate(prepared) if r.error is None]
    streamed: dict[str, list[np.ndarray]] = {prepared[i].name: [] for i in live}
    for ep in tqdm(
        frames.distinct, desc="streaming", unit="episode", disable=not progress, leave=False
    ):
        on = [i for i in live if prepared[i].error is None]
        clock = _Clock([left[i] for i in on])
        scores, errors = score_stack(ep, [detectors[i] for i in on], clock=clock)
        for j, i in enumerate(on):
            left[i] -= clock.used[j]
        for i in on:
            r = prepared[i]
            try:
                streamed[r.name].append(
                    _checked(
                        scores[r.name],
                        f"detector {r.name!r}",
                        len(ep),
                        "scoring",
                        errors.get(r.name),
                    )
                )
            except _Failed as failure:
                r.error = str(failure)
    out = []
    for i, det in enumerate(detectors):
        r = prepared[i]
        if i in live and r.error is not None and "timed out after" in r.error:
            r.error = _stopped(det, frames.test, f"timed out after {limit:g} s").error
        results = _per_test(r, det, frames)
        if r.error is None:
            results = [
                _fill(res, frames.scores_of(test, streamed[r.name]), test)
                for res, test in zip(results, frames.tests, strict=True)
            ]
        out.append(results)
    return out


# -- precomputed scores -------------------------------------------------------------------


def judge_scores(
    name: str,
    scores: Sequence[Any],
    test: TestSet,
    threshold: float,
    **fields: Any,
) -> DetectorResult:
    """Measure precomputed ``scores`` (one array per episode of ``test.all_episodes``) at
    ``threshold``, with the same checks and metrics as :func:`judge`.

    ``fields`` fill the rest of the result (``score_kind``, ``threshold_rule``, …).
    """
    episodes = test.all_episodes
    result = DetectorResult(
        name=name,
        threshold=float(threshold),
        scores=[np.full(len(ep), np.nan) for ep in episodes],
        **fields,
    )
    if len(scores) != len(episodes):
        result.error = f"{name!r}: {len(scores)} score arrays for {len(episodes)} episodes"
        return result
    try:
        checked = [
            _checked(s, repr(name), len(ep), "scoring")
            for s, ep in zip(scores, episodes, strict=True)
        ]
    except _Failed as failure:
        result.error = str(failure)
        return result
    return _fill(result, checked, test)
