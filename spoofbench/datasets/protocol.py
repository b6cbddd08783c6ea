"""The paper's AV-GPS evaluation protocol: its configuration and the whole evaluation.

The GPS-IDS paper scores causal windows of L = 10 rows inside a segment, each labelled by
its endpoint (its last row), at γ = 0.5. Every spoofbench detector is causal and
streaming — its score at a row uses only the rows up to it within the segment — so the
score of a window is the detector's score *at the window's endpoint row*, computed over
the segment up to there (a window model, such as a learned detector, looks at the last L
rows itself). The protocol therefore scores each test file once with
:meth:`~spoofbench.detectors.Detector.score_batch` and reads the scores on the rows of
:func:`~spoofbench.datasets.avgps.endpoint_mask`. The paper numbers window ``w`` by its
first row, so it ends at row ``w + L − 1`` (:func:`~spoofbench.datasets.tables.window_index`):
D3's onset windows 133 and 403 are rows 142 and 412.

Thresholds never see a test label. Probabilities alarm at γ; statistics get a threshold
on *clean calibration data* of another file (or other segments), to a target false-alarm
rate per hour (:class:`~spoofbench.evaluation.TargetFalseAlarmRate`) or, on request, at
the detector's own default (:class:`~spoofbench.evaluation.DetectorDefault`). ``fit`` (Σ,
noise levels) uses clean data of the same origin. Where the data come from is the
protocol:

- **(a)**, with D1: its segments are split at random by a seed into train / validation
  / test (paper 21/5/3, :func:`~spoofbench.datasets.selection.split_segments`).
  Detectors are fitted on the normal stretches of the training segments and thresholded
  on those of the validation segments; the test sets are D1's test segments, D2 and D3.
- **(b)**, without D1: for D3, fit and thresholds on D2's normal stretches (5/21, another
  day than D3's drive); for D2, on D3's normal stretches. D2's attack rows are cut from
  D3's drive, so every clean calibration row whose recorded clock stamp also occurs in
  the test file is dropped (:func:`~spoofbench.datasets.selection.clean_stretches`): D3's
  row 411 for the D2 test.

The protocol's parts, each in a module of its own:

- :mod:`spoofbench.datasets.selection` — data selection (the segment split, clean
  stretches, the calibration data of a test set);
- :mod:`spoofbench.datasets.tables` — one table: a test file's rows, every detector
  judged by the evaluation core (:mod:`spoofbench.evaluation`);
- this module — :class:`ProtocolConfig`, which data calibrate which test set
  (:func:`calibration_data`), the threshold rule objects (:func:`threshold_rule`), and
  whole evaluations (:func:`evaluate_sources`, :func:`evaluate_avgps`).

See ``docs/avgps.md`` ("Evaluation protocol") for every choice.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spoofbench.datasets.avgps import (
    PAPER_GAMMA,
    PAPER_WINDOW,
    SegmentRules,
    endpoint_mask,
    load_avgps,
)
from spoofbench.datasets.fetch import AVGPS_FILES, avgps_dir
from spoofbench.datasets.selection import (
    PAPER_SPLIT,
    CalibrationData,
    SegmentSplit,
    select_segments,
    split_segments,
    stretch_summary,
    stretches_or_fail,
)
from spoofbench.datasets.tables import (
    RECORDED_EKF,
    DatasetResult,
    DetectorSpec,
    TableRow,
    check_detectors,
    default_detectors,
    score_file,
)
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.evaluation import (
    ByScoreKind,
    DetectorDefault,
    FixedThreshold,
    Preflight,
    TargetFalseAlarmRate,
    ThresholdRule,
)
from spoofbench.provenance import package_versions

__all__ = [
    "CROSS_CALIBRATION",
    "DEFAULT_TARGET_FAR",
    "PAPER_SPLIT",
    "PROTOCOLS",
    "RECORDED_EKF",
    "TEST_SETS",
    "THRESHOLD_RULES",
    "TRACKS",
    "AvgpsEvaluation",
    "CalibrationData",
    "DatasetResult",
    "DetectorSpec",
    "ProtocolConfig",
    "SegmentSplit",
    "TableRow",
    "calibration_data",
    "check_detectors",
    "d1_available",
    "dataset_key",
    "default_detectors",
    "evaluate_avgps",
    "evaluate_dataset",
    "evaluate_sources",
    "load_sources",
    "needed_sources",
    "resolve_test_sets",
    "select_segments",
    "split_segments",
    "threshold_rule",
]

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


def dataset_key(dataset: int | str) -> str:
    """``1``/``2``/``3`` from 1, "3", "av-gps-3" or "D3"; anything else is an error."""
    text = str(dataset).strip().lower().removeprefix("av-gps-").removeprefix("d")
    if text not in ("1", "2", "3"):
        raise ConfigError(f"dataset {dataset!r}: give 1, 2 or 3 (AV-GPS Dataset 1, 2, 3)")
    return text


def d1_available(data_dir: str | Path | None = None, d1: str | Path | None = None) -> bool:
    """Whether protocol (a) can run: a D1 CSV was given or is in the data folder."""
    return d1 is not None or (avgps_dir(data_dir) / AVGPS_FILES["1"].name).is_file()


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
        clean, dropped = stretches_or_fail(sources[other], f"D{other}", window, stamps)
        part = stretch_summary(label, clean, window)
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
    fit, dropped_fit = stretches_or_fail(d1, "D1's training segments", window, stamps, split.train)
    thr, dropped_thr = stretches_or_fail(
        d1, "D1's validation segments", window, stamps, split.validation
    )
    summary = {
        "description": "D1 training (fit) / validation (thresholds) normal stretches",
        "fit": stretch_summary("D1 training segments", fit, window),
        "threshold": stretch_summary("D1 validation segments", thr, window),
        "dropped_duplicate_rows": dropped_fit + dropped_thr,
    }
    return CalibrationData(fit, thr, summary)


def threshold_rule(config: ProtocolConfig) -> ThresholdRule:
    """The protocol's threshold rule: probabilities at γ; statistics calibrated to the
    target on clean data (``thresholds="calibrated"``) or at their own default."""
    statistic: ThresholdRule = (
        TargetFalseAlarmRate(config.target_far_per_hour, warn=False)
        if config.thresholds == "calibrated"
        else DetectorDefault()
    )
    return ByScoreKind(probability=FixedThreshold(config.gamma, "gamma"), statistic=statistic)


def evaluate_dataset(
    test: Episode,
    detectors: Sequence[DetectorSpec],
    calibration: CalibrationData,
    config: ProtocolConfig,
    *,
    blind: bool = False,
    preflight: Preflight | None = None,
) -> list[TableRow]:
    """Score ``detectors`` on one test file (full track Episode) and one track, by the
    protocol's rule (:func:`spoofbench.datasets.tables.score_file`)."""
    return score_file(
        test,
        detectors,
        calibration,
        threshold_rule(config),
        window=config.window,
        gamma=config.gamma,
        blind=blind,
        preflight=preflight,
    )


# -- whole evaluations -----------------------------------------------------------------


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


def evaluate_sources(
    sources: Mapping[str, Episode],
    datasets: Sequence[int | str] | None = None,
    detectors: Sequence[DetectorSpec] | None = None,
    *,
    config: ProtocolConfig | None = None,
    tracks: Sequence[str] = TRACKS,
    preflight: Preflight | None = None,
) -> AvgpsEvaluation:
    """Evaluate on already-loaded full-track Episodes keyed ``"1"``, ``"2"``, ``"3"``.

    ``preflight(detector)`` runs on each detector before it is fitted; a message refuses
    it (its row shows the message; docs/evaluation.md, 'Pre-flight checks').
    """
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
            rows = evaluate_dataset(
                test, names, cal, config, blind=track == "blind", preflight=preflight
            )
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
    preflight: Preflight | None = None,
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
    return evaluate_sources(
        sources, keys, detectors, config=config, tracks=tracks, preflight=preflight
    )
