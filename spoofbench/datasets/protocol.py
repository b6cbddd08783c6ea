"""The paper's AV-GPS evaluation protocol: endpoints, data selection, thresholds, metrics.

The GPS-IDS paper scores causal windows of L = 10 rows inside a segment, each labelled by
its endpoint (its last row), at γ = 0.5. Every spoofbench detector is causal and
streaming — its score at a row uses only the rows up to it within the segment — so the
score of a window is the detector's score *at the window's endpoint row*, computed over
the segment up to there (a window model, such as a learned detector, looks at the last L
rows itself). The protocol therefore scores each test file once with
:meth:`~spoofbench.detectors.Detector.score_batch` and reads the scores on the rows of
:func:`~spoofbench.datasets.avgps.endpoint_mask`. The paper numbers window ``w`` by its
first row, so it ends at row ``w + L − 1`` (:func:`window_index`): D3's onset windows
133 and 403 are rows 142 and 412.

Thresholds never see a test label. Probabilities alarm at γ; statistics get a threshold
on *clean calibration data* of another file (or other segments), to a target false-alarm
rate per hour (:func:`~spoofbench.scoring.calibrate_threshold`) or, on request, at the
detector's own default. ``fit`` (Σ, noise levels) uses clean data of the same origin.
Where the data come from is the protocol:

- **(a)**, with D1: its segments are split at random by a seed into train / validation
  / test (paper 21/5/3, :func:`split_segments`). Detectors are fitted on the normal
  stretches of the training segments and thresholded on those of the validation
  segments; the test sets are D1's test segments, D2 and D3.
- **(b)**, without D1: for D3, fit and thresholds on D2's normal stretches (5/21, another
  day than D3's drive); for D2, on D3's normal stretches. D2's attack rows are cut from
  D3's drive, so every clean calibration row whose recorded clock stamp also occurs in
  the test file is dropped (:func:`clean_stretches`): D3's row 411 for the D2 test.

See ``docs/avgps.md`` ("Evaluation protocol") for every choice.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.datasets.audit import score_alarms
from spoofbench.datasets.avgps import (
    PAPER_GAMMA,
    PAPER_WINDOW,
    SegmentRules,
    endpoint_mask,
    load_avgps,
)
from spoofbench.datasets.fetch import AVGPS_FILES, avgps_dir
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.detectors import DETECTORS, Detector, builtin_detectors, make_detector
from spoofbench.episode import Episode, segment_slices, segment_starts
from spoofbench.errors import ConfigError, DataError
from spoofbench.provenance import package_versions
from spoofbench.scoring import (
    CalibrationWarning,
    alarms_from_scores,
    calibrate_threshold,
    false_alarms_per_hour,
    step_metrics,
)

#: The pseudo-detector that reads the recorded ``EKF Detector`` column (D3 only).
RECORDED_EKF = "ekf-recorded"
#: The paper's train / validation / test split of D1's segments.
PAPER_SPLIT: tuple[int, int, int] = (21, 5, 3)
#: Default target of the statistic thresholds: false alarms per hour of clean driving.
DEFAULT_TARGET_FAR = 1.0
PROTOCOLS: dict[str, str] = {
    "a": "fit on D1 training segments, thresholds on D1 validation segments; test on D1 "
    "test segments, D2 and D3",
    "b": "no D1: fit and thresholds on the other file's normal stretches; test on D2 and D3",
}
#: How statistic thresholds are set: on clean calibration data, or the detector's default.
THRESHOLD_RULES: tuple[str, ...] = ("calibrated", "default")
TRACKS: tuple[str, ...] = ("normal", "blind")
#: Test sets of each protocol, in table order.
TEST_SETS: dict[str, tuple[str, ...]] = {"a": ("1", "2", "3"), "b": ("2", "3")}
#: Protocol (b): the file whose normal stretches calibrate each test file.
CROSS_CALIBRATION: dict[str, str] = {"2": "3", "3": "2"}


@dataclass(frozen=True)
class ProtocolConfig:
    """Every choice of an evaluation that can change its numbers (recorded in outputs)."""

    protocol: str = "b"
    window: int = PAPER_WINDOW
    gamma: float = PAPER_GAMMA
    target_far_per_hour: float = DEFAULT_TARGET_FAR
    thresholds: str = "calibrated"
    seed: int = 0
    split: tuple[int, int, int] = PAPER_SPLIT

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ConfigError(f"protocol {self.protocol!r}: give 'a' (with D1) or 'b' (without D1)")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ConfigError(f"window={self.window!r}: give a whole number of rows >= 1")
        if not (isinstance(self.gamma, int | float) and 0 < self.gamma < 1):
            raise ConfigError(f"gamma={self.gamma!r}: give a probability threshold in (0, 1)")
        far = self.target_far_per_hour
        if not (isinstance(far, int | float) and math.isfinite(far) and far > 0):
            raise ConfigError(
                f"target_far_per_hour={far!r}: give a positive number of false alarms per hour"
            )
        if self.thresholds not in THRESHOLD_RULES:
            raise ConfigError(
                f"thresholds={self.thresholds!r}: give one of {', '.join(THRESHOLD_RULES)}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r}: give a whole number >= 0")
        if len(self.split) != 3 or any(
            isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in self.split
        ):
            raise ConfigError(
                f"split={self.split!r}: give three whole numbers >= 1 (train, validation, test)"
            )

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "split": list(self.split), "description": PROTOCOLS[self.protocol]}


def window_index(row: int, window: int = PAPER_WINDOW) -> int:
    """The paper's index of the window that ends at file row ``row`` (its first row)."""
    return int(row) - (window - 1)


def dataset_key(dataset: int | str) -> str:
    """``1``/``2``/``3`` from 1, "3", "av-gps-3" or "D3"; anything else is an error."""
    text = str(dataset).strip().lower().removeprefix("av-gps-").removeprefix("d")
    if text not in ("1", "2", "3"):
        raise ConfigError(f"dataset {dataset!r}: give 1, 2 or 3 (AV-GPS Dataset 1, 2, 3)")
    return text


def d1_available(data_dir: str | Path | None = None, d1: str | Path | None = None) -> bool:
    """Whether protocol (a) can run: a D1 CSV was given or is in the data folder."""
    return d1 is not None or (avgps_dir(data_dir) / AVGPS_FILES["1"].name).is_file()


#: A table row: a registered detector's name, or a configured (unfitted) Detector whose
#: ``info_key`` names the row (it is cloned, so the caller's object is never fitted).
DetectorSpec = str | Detector


def default_detectors() -> list[str]:
    """The AV-GPS table rows: the recorded EKF, then every built-in that is not a bound.

    Bounds (the oracle) are told a synthetic attack's shape; AV-GPS attacks have none.
    """
    return [RECORDED_EKF] + [n for n in builtin_detectors() if not DETECTORS.get(n).is_bound]


def row_name(spec: DetectorSpec) -> str:
    return spec if isinstance(spec, str) else spec.info_key


def check_detectors(specs: Sequence[DetectorSpec]) -> list[DetectorSpec]:
    """The rows to evaluate: ``specs`` with the recorded EKF first (it is always a row).

    Unknown names and bounds are a one-line :class:`ConfigError`.
    """
    out: list[DetectorSpec] = [RECORDED_EKF]
    for spec in specs:
        name = row_name(spec)
        if name in {row_name(s) for s in out}:
            continue
        cls = DETECTORS.get(spec) if isinstance(spec, str) else type(spec)
        if cls.is_bound:
            raise ConfigError(
                f"detector {name!r} is a bound told the synthetic attack's "
                "shape; AV-GPS attacks have no such description, so it is not "
                f"evaluated on AV-GPS (drop --detector {name})"
            )
        out.append(spec)
    return out


def _instantiate(spec: DetectorSpec) -> Detector:
    return make_detector(spec) if isinstance(spec, str) else spec.clone()


# -- data selection --------------------------------------------------------------------


@dataclass(frozen=True)
class SegmentSplit:
    """A seeded train / validation / test split of one file's segments (protocol (a))."""

    seed: int
    ratios: tuple[int, int, int]
    train: tuple[int, ...]
    validation: tuple[int, ...]
    test: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "ratios": list(self.ratios),
            "train": list(self.train),
            "validation": list(self.validation),
            "test": list(self.test),
        }


def split_segments(
    episode: Episode, seed: int = 0, ratios: tuple[int, int, int] = PAPER_SPLIT
) -> SegmentSplit:
    """Split the segments at random (``default_rng(seed)``) in the proportions ``ratios``.

    With 29 segments and the paper's 21/5/3 the counts are exact; otherwise validation
    and test get ``round(n·r/Σr)`` segments (at least one each) and training the rest.
    """
    ids = np.unique(episode.frame["segment"].to_numpy())
    n, total = len(ids), sum(ratios)
    n_val = max(1, int(math.floor(n * ratios[1] / total + 0.5)))
    n_test = max(1, int(math.floor(n * ratios[2] / total + 0.5)))
    if n - n_val - n_test < 1:
        raise DataError(
            f"{episode.source}: {n} segment(s) cannot be split {ratios[0]}/"
            f"{ratios[1]}/{ratios[2]} into train/validation/test; give a file "
            "with at least 3 segments"
        )
    order = np.random.default_rng(seed).permutation(ids)
    n_train = n - n_val - n_test
    parts = (order[:n_train], order[n_train : n_train + n_val], order[n_train + n_val :])
    train, val, test = (tuple(sorted(int(s) for s in p)) for p in parts)
    return SegmentSplit(seed, tuple(ratios), train, val, test)


def file_rows(episode: Episode) -> np.ndarray:
    """The 0-based data row of the source file each Episode row came from."""
    if "source_row" in episode.frame:
        return episode.frame["source_row"].to_numpy(dtype=np.int64)
    return np.arange(len(episode))


def select_segments(episode: Episode, segments: Collection[int]) -> Episode:
    """The rows of ``segments`` only, with their file rows in ``source_row``."""
    keep = episode.frame["segment"].isin(list(segments)).to_numpy()
    if not keep.any():
        raise DataError(f"{episode.source}: none of the segments {sorted(segments)} exist")
    frame = episode.frame.assign(source_row=file_rows(episode))[keep]
    meta = {**episode.meta, "selected_segments": sorted(int(s) for s in segments)}
    return Episode(frame.reset_index(drop=True), meta, source=episode.source)


def runs(keep: np.ndarray, segment: np.ndarray) -> list[slice]:
    """Maximal runs of True in ``keep`` that stay inside one segment."""
    keep = np.asarray(keep, dtype=bool)
    start = keep & (segment_starts(segment) | ~np.concatenate(([False], keep[:-1])))
    run_id = np.where(keep, np.cumsum(start), 0)
    return [sl for rid, sl in segment_slices(run_id) if rid]


def clean_stretches(
    episode: Episode,
    *,
    min_rows: int = PAPER_WINDOW,
    segments: Collection[int] | None = None,
    exclude_stamps: Collection[float] = (),
) -> tuple[Episode | None, int]:
    """The normal-only stretches of ``episode`` as one Episode, one segment per stretch.

    A stretch is a maximal run of label-0 rows inside one segment (of ``segments`` if
    given) whose recorded clock stamp (``clock_s``) is not in ``exclude_stamps``; runs
    shorter than ``min_rows`` (no full window) are dropped. Each stretch is its own
    segment, numbered 0, 1, … with ``t`` from 0, and keeps its file rows in
    ``source_row``. Returns the Episode (None when no stretch is left) and how many
    normal rows the stamp rule dropped.
    """
    frame = episode.frame
    normal = frame["label"].to_numpy() == 0
    if segments is not None:
        normal &= frame["segment"].isin(list(segments)).to_numpy()
    keep = normal.copy()
    if len(exclude_stamps) and "clock_s" in frame:
        keep &= ~frame["clock_s"].isin(list(exclude_stamps)).to_numpy()
    dropped = int((normal & ~keep).sum())
    rows = file_rows(episode)
    pieces, stretches = [], []
    for sl in runs(keep, frame["segment"].to_numpy()):
        if sl.stop - sl.start < min_rows:
            continue
        piece = frame.iloc[sl].assign(source_row=rows[sl], segment=len(pieces))
        piece["t"] = piece["t"] - piece["t"].iloc[0]
        stretches.append(
            {
                "segment": len(pieces),
                "source_segment": int(frame["segment"].iloc[sl.start]),
                "start_row": int(rows[sl.start]),
                "stop_row": int(rows[sl.stop - 1]) + 1,
            }
        )
        pieces.append(piece)
    if not pieces:
        return None, dropped
    meta = {**episode.meta, "stretches": stretches}
    return Episode(pd.concat(pieces, ignore_index=True), meta, source=episode.source), dropped


def endpoint_stretches(
    episode: Episode, values: np.ndarray, window: int
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per segment, ``values`` and ``t`` on the endpoint rows (the rows the test scores)."""
    spans = runs(endpoint_mask(episode, window), episode.frame["segment"].to_numpy())
    t = episode.frame["t"].to_numpy()
    return [values[sl] for sl in spans], [t[sl] for sl in spans]


@dataclass
class CalibrationData:
    """The clean data a test set's detectors are fitted and thresholded on (full track)."""

    fit: Episode
    threshold: Episode
    summary: dict[str, Any] = field(default_factory=dict)

    def episodes(self, blind: bool) -> tuple[Episode, Episode]:
        """``(fit, threshold)`` as the track shows them."""
        if not blind:
            return self.fit, self.threshold
        fit = blind_episode(self.fit)
        return fit, fit if self.threshold is self.fit else blind_episode(self.threshold)


def _stretch_summary(label: str, episode: Episode, window: int) -> dict[str, Any]:
    t = episode.frame["t"].to_numpy()
    times = endpoint_stretches(episode, t, window)[1]
    seconds = sum(float(tt[-1] - tt[0]) + 1.0 / episode.rate_hz for tt in times)
    return {
        "from": label,
        "source": episode.meta.get("source", episode.source),
        "stretches": [[s["start_row"], s["stop_row"]] for s in episode.meta["stretches"]],
        "rows": len(episode),
        "endpoints": sum(len(tt) for tt in times),
        "hours": seconds / 3600,
    }


def _stretches_or_fail(
    episode: Episode,
    where: str,
    window: int,
    stamps: np.ndarray,
    segments: Collection[int] | None = None,
) -> tuple[Episode, int]:
    found, dropped = clean_stretches(
        episode, min_rows=window, segments=segments, exclude_stamps=stamps
    )
    if found is None:
        raise DataError(
            f"{episode.source}: no normal stretch of >= {window} rows in {where} "
            "to fit and calibrate detectors on; use another protocol or file"
        )
    return found, dropped


def calibration_data(
    test_key: str,
    test: Episode,
    sources: Mapping[str, Episode],
    config: ProtocolConfig,
    split: SegmentSplit | None = None,
) -> CalibrationData:
    """Fit and threshold data for test set ``test_key`` (see the module docstring)."""
    window = config.window
    stamps = test.frame["clock_s"].to_numpy() if "clock_s" in test.frame else np.zeros(0)
    if config.protocol == "b":
        other = CROSS_CALIBRATION[test_key]
        label = f"D{other} normal stretches"
        clean, dropped = _stretches_or_fail(sources[other], f"D{other}", window, stamps)
        part = _stretch_summary(label, clean, window)
        summary = {
            "description": label,
            "fit": part,
            "threshold": part,
            "dropped_duplicate_rows": dropped,
        }
        return CalibrationData(clean, clean, summary)
    if split is None:
        raise ConfigError("protocol (a) needs the split of D1's segments; pass split=")
    d1 = sources["1"]
    fit, dropped_fit = _stretches_or_fail(d1, "D1's training segments", window, stamps, split.train)
    thr, dropped_thr = _stretches_or_fail(
        d1, "D1's validation segments", window, stamps, split.validation
    )
    summary = {
        "description": "D1 training (fit) / validation (thresholds) normal stretches",
        "fit": _stretch_summary("D1 training segments", fit, window),
        "threshold": _stretch_summary("D1 validation segments", thr, window),
        "dropped_duplicate_rows": dropped_fit + dropped_thr,
    }
    return CalibrationData(fit, thr, summary)


# -- scoring ---------------------------------------------------------------------------


@dataclass
class DetectorResult:
    """One table row: a detector's threshold, metrics on the endpoints, and its events."""

    detector: str
    kind: str
    available: bool = True
    threshold: float = math.nan
    threshold_rule: str = ""
    calibration: dict[str, Any] | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    test_false_alarms_per_hour: float = math.nan
    hidden_inputs: list[str] = field(default_factory=list)
    note: str = ""
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _fit_threshold(
    det: Detector, fit: Episode, threshold: Episode, config: ProtocolConfig
) -> tuple[str, dict[str, Any] | None]:
    """Fit ``det`` on clean data and set its threshold; returns the rule and calibration."""
    det.fit([fit.observations()])
    if det.score_kind == "probability":
        det.threshold = config.gamma
        return f"gamma = {config.gamma:g}", None
    if config.thresholds == "default":
        det.threshold = None
        return "detector default", None
    scores = det.score_batch(threshold.observations())
    if det.error_ is not None:
        raise DataError(f"{det.error_} (on the calibration data)")
    values, times = endpoint_stretches(threshold, scores, config.window)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)  # recorded as resolved=False
        cal = calibrate_threshold(
            values, times, config.target_far_per_hour, dt=1.0 / threshold.rate_hz
        )
    det.threshold = cal.threshold
    return f"{config.target_far_per_hour:g} FA/h on clean calibration data", asdict(cal)


def _events(
    labels: np.ndarray,
    alarms: np.ndarray,
    scores: np.ndarray,
    test: Episode,
    mask: np.ndarray,
    window: int,
) -> list[dict[str, Any]]:
    """Attack events on the endpoint rows, with paper window indices and the score.

    An onset is *observed* when the endpoint before it is normal and in the same
    segment: the attack starts inside the scored rows, so its delay means something.
    """
    rows = file_rows(test)[mask]
    t = test.frame["t"].to_numpy()[mask]
    seg = test.frame["segment"].to_numpy()[mask]
    found = score_alarms(labels, alarms, t, seg, rows)["events"]
    for ev in found:
        i = int(np.searchsorted(rows, ev["onset_row"]))
        ev["onset_observed"] = bool(
            i > 0 and seg[i - 1] == seg[i] and rows[i - 1] == rows[i] - 1 and labels[i - 1] == 0
        )
        ev["onset_window"] = window_index(ev["onset_row"], window)
        det = ev["detection_row"]
        ev["detection_window"] = None if det is None else window_index(det, window)
        ev["score_at_detection"] = (
            None if det is None else float(scores[int(np.searchsorted(rows, det))])
        )
    return found


def _measure(
    row: DetectorResult,
    labels: np.ndarray,
    scores: np.ndarray,
    threshold: float,
    test: Episode,
    mask: np.ndarray,
    window: int,
) -> DetectorResult:
    """Fill ``row`` from the scores of the whole test file at ``threshold``."""
    s = scores[mask]
    alarms = alarms_from_scores(s, threshold)
    y = labels[mask]
    row.threshold = float(threshold)
    row.metrics = step_metrics(y, alarms, s)
    row.events = _events(y, alarms, s, test, mask, window)
    t = test.frame["t"].to_numpy()[mask]
    normal = runs(y == 0, test.frame["segment"].to_numpy()[mask])
    if normal:
        row.test_false_alarms_per_hour = false_alarms_per_hour(
            [alarms[sl].astype(int) for sl in normal],
            [t[sl] for sl in normal],
            dt=1.0 / test.rate_hz,
        )
    return row


def evaluate_dataset(
    test: Episode,
    detectors: Sequence[DetectorSpec],
    calibration: CalibrationData,
    config: ProtocolConfig,
    *,
    blind: bool = False,
) -> list[DetectorResult]:
    """Score ``detectors`` on one test file (full track Episode) and one track.

    The detectors are fitted and thresholded on ``calibration`` (shown the same track),
    then scored over each segment of ``test``; metrics and events use the endpoint
    rows only. The recorded EKF row reads ``ekf_flag`` of the full track.
    """
    shown = blind_episode(test) if blind else test
    mask = endpoint_mask(shown, config.window)
    labels = test.labels.astype(np.int64)
    fit, threshold = calibration.episodes(blind)
    hidden = set(shown.meta.get("hidden_columns", []))
    obs = shown.observations()
    results = []
    for spec in check_detectors(detectors):
        name = row_name(spec)
        if isinstance(spec, str) and spec == RECORDED_EKF:
            row = DetectorResult(name, "recorded", threshold_rule="flag (0/1)")
            if "ekf_flag" not in test.frame:
                row.available = False
                row.note = "n/a: no EKF Detector column in this file"
            else:
                row.note = "recorded by the autopilot (full track; a recording, not a model)"
                flag = test.frame["ekf_flag"].to_numpy(dtype=float)
                _measure(row, labels, flag, config.gamma, test, mask, config.window)
            results.append(row)
            continue
        det = _instantiate(spec)
        row = DetectorResult(
            name, det.score_kind, hidden_inputs=sorted(c for c in det.uses if c in hidden)
        )
        if row.hidden_inputs:
            row.note = "reads hidden column(s) " + ", ".join(row.hidden_inputs)
        try:
            row.threshold_rule, row.calibration = _fit_threshold(det, fit, threshold, config)
        except Exception as exc:  # one broken detector must not sink the table
            row.error = f"detector {name!r} failed to fit or calibrate: {exc}"
            results.append(row)
            continue
        scores = det.score_batch(obs)
        if det.error_ is not None:
            row.error = str(det.error_)
        else:
            _measure(row, labels, scores, det.alarm_threshold, shown, mask, config.window)
        results.append(row)
    return results


# -- whole evaluations -----------------------------------------------------------------


@dataclass
class DatasetResult:
    """All rows of one test set on one track, with what they were measured on."""

    dataset: str
    track: str
    info: dict[str, Any]
    calibration: dict[str, Any]
    detectors: list[DetectorResult]

    def onsets(self) -> list[dict[str, Any]]:
        """The onset table: every observed onset of every detector, in row order."""
        out = []
        for row in self.detectors:
            for ev in row.events:
                if ev["onset_observed"]:
                    out.append(
                        {
                            "detector": row.detector,
                            **{
                                k: ev[k]
                                for k in (
                                    "onset_window",
                                    "onset_row",
                                    "detected",
                                    "detection_window",
                                    "detection_row",
                                    "delay_steps",
                                    "delay_s",
                                    "score_at_detection",
                                )
                            },
                        }
                    )
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "dataset": self.dataset,
            "track": self.track,
            "info": self.info,
            "calibration": self.calibration,
            "detectors": [d.to_dict() for d in self.detectors],
            "onsets": self.onsets(),
        }


@dataclass
class AvgpsEvaluation:
    """One ``spoofbench eval av-gps``: the configuration, sources and every table."""

    config: ProtocolConfig
    tracks: tuple[str, ...]
    sources: dict[str, dict[str, Any]]
    split: SegmentSplit | None
    results: list[DatasetResult]

    def to_dict(self) -> dict[str, Any]:
        return {
            "benchmark": "av-gps",
            "protocol": self.config.to_dict(),
            "tracks": list(self.tracks),
            "sources": self.sources,
            "split": None if self.split is None else self.split.to_dict(),
            "results": [r.to_dict() for r in self.results],
            "packages": package_versions(),
        }


def _source_info(episode: Episode) -> dict[str, Any]:
    meta = episode.meta
    return {
        "source": meta.get("source"),
        "blob": meta.get("blob"),
        "rows": len(episode),
        "segments": len(meta.get("segments", [])),
        "segment_rules": meta.get("segment_rules"),
    }


def _test_info(key: str, test: Episode, window: int) -> dict[str, Any]:
    mask = endpoint_mask(test, window)
    y = test.labels[mask]
    info = {
        "label": f"D{key}",
        "source": test.meta.get("source"),
        "rows": len(test),
        "endpoints": int(mask.sum()),
        "normal_endpoints": int((y == 0).sum()),
        "attack_endpoints": int(y.sum()),
    }
    if "selected_segments" in test.meta:
        info["label"] = "D1 test segments"
        info["segments"] = test.meta["selected_segments"]
    return info


def load_sources(
    keys: Collection[str],
    *,
    data_dir: str | Path | None = None,
    d1: str | Path | None = None,
    segment_rules: SegmentRules | None = None,
) -> dict[str, Episode]:
    """Load the full-track Episodes of ``keys`` (``d1`` overrides D1's file, unchecked)."""
    out = {}
    for key in sorted(keys):
        source = Path(d1) if key == "1" and d1 is not None else key
        out[key] = load_avgps(source, data_dir, segment_rules=segment_rules)
    return out


def needed_sources(datasets: Sequence[str], protocol: str) -> set[str]:
    """Files an evaluation reads: its test sets and their calibration files."""
    keys = set(datasets)
    if protocol == "a":
        return keys | {"1"}
    return keys | {CROSS_CALIBRATION[k] for k in keys}


def resolve_test_sets(datasets: Sequence[int | str] | None, protocol: str) -> list[str]:
    """Normalised test-set keys in table order; D1 is a test set only in protocol (a)."""
    keys = TEST_SETS[protocol] if not datasets else [dataset_key(d) for d in datasets]
    if protocol == "b" and "1" in keys:
        raise ConfigError(
            "dataset 1 is a test set only in protocol (a), which trains on D1's "
            "other segments; give --protocol a or --dataset 2/3"
        )
    return [k for k in TEST_SETS[protocol] if k in keys]


def evaluate_sources(
    sources: Mapping[str, Episode],
    datasets: Sequence[int | str] | None = None,
    detectors: Sequence[DetectorSpec] | None = None,
    *,
    config: ProtocolConfig | None = None,
    tracks: Sequence[str] = TRACKS,
) -> AvgpsEvaluation:
    """Evaluate on already-loaded full-track Episodes keyed ``"1"``, ``"2"``, ``"3"``."""
    config = config or ProtocolConfig()
    bad = [t for t in tracks if t not in TRACKS]
    if bad or not tracks:
        raise ConfigError(f"tracks {list(tracks)!r}: give one or both of {', '.join(TRACKS)}")
    keys = resolve_test_sets(datasets, config.protocol)
    missing = sorted(needed_sources(keys, config.protocol) - set(sources))
    if missing:
        raise ConfigError(
            f"protocol ({config.protocol}) needs AV-GPS dataset(s) "
            f"{', '.join(missing)}; load them too"
        )
    names = check_detectors(default_detectors() if detectors is None else detectors)
    split = (
        split_segments(sources["1"], config.seed, config.split) if config.protocol == "a" else None
    )
    results = []
    for key in keys:
        test = select_segments(sources["1"], split.test) if key == "1" else sources[key]
        cal = calibration_data(key, test, sources, config, split)
        for track in tracks:
            rows = evaluate_dataset(test, names, cal, config, blind=track == "blind")
            results.append(
                DatasetResult(key, track, _test_info(key, test, config.window), cal.summary, rows)
            )
    info = {k: _source_info(ep) for k, ep in sorted(sources.items())}
    return AvgpsEvaluation(config, tuple(tracks), info, split, results)


def evaluate_avgps(
    datasets: Sequence[int | str] | None = None,
    detectors: Sequence[DetectorSpec] | None = None,
    *,
    config: ProtocolConfig | None = None,
    tracks: Sequence[str] = TRACKS,
    data_dir: str | Path | None = None,
    d1: str | Path | None = None,
    segment_rules: SegmentRules | None = None,
) -> AvgpsEvaluation:
    """Load what the protocol needs from the data folder and evaluate (see the module doc).

    A missing file is the loader's one-line error, which says to run
    ``spoofbench data fetch av-gps``.
    """
    config = config or ProtocolConfig()
    keys = resolve_test_sets(datasets, config.protocol)
    sources = load_sources(
        needed_sources(keys, config.protocol), data_dir=data_dir, d1=d1, segment_rules=segment_rules
    )
    return evaluate_sources(sources, keys, detectors, config=config, tracks=tracks)
