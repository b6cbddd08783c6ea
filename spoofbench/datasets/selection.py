"""Data selection for the AV-GPS protocol: which rows of which file fit, calibrate and test.

- :func:`split_segments` — protocol (a)'s seeded train / validation / test split of a
  file's segments (the paper's 21/5/3);
- :func:`select_segments` and :func:`file_rows` — some segments of a file, keeping the
  file rows they came from;
- :func:`runs` — maximal runs of True inside one segment (the stretches of
  :func:`spoofbench.scoring.stretch_slices`);
- :func:`clean_stretches` — the normal-only stretches of a file that detectors are fitted
  and thresholded on, without any row whose clock stamp occurs in the test file;
- :class:`CalibrationData` — the clean data of one test set, with the summary its table
  header prints.

Which data a protocol picks is :func:`spoofbench.datasets.protocol.calibration_data`; see
``docs/avgps.md`` ("Evaluation protocol"). This module knows no detector (the learned
training data use it too).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.datasets.avgps import PAPER_WINDOW, endpoint_mask
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.episode import Episode
from spoofbench.errors import DataError
from spoofbench.evaluation.data import CalibrationSet
from spoofbench.scoring import stretch_slices as runs

__all__ = [
    "PAPER_SPLIT",
    "CalibrationData",
    "SegmentSplit",
    "clean_stretches",
    "file_rows",
    "runs",
    "select_segments",
    "split_segments",
    "stretch_summary",
    "stretches_or_fail",
]

#: The paper's train / validation / test split of D1's segments.
PAPER_SPLIT: tuple[int, int, int] = (21, 5, 3)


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


def stretch_summary(label: str, episode: Episode, window: int) -> dict[str, Any]:
    """What a table header says about clean stretches: their file rows, endpoints, hours.

    Hours are clean hours of the endpoint rows, counted by the one rule of
    docs/evaluation.md ('Clean hours'), as the calibration counts them.
    """
    scored = functools.partial(endpoint_mask, window=window)
    return {
        "from": label,
        "source": episode.meta.get("source", episode.source),
        "stretches": [[s["start_row"], s["stop_row"]] for s in episode.meta["stretches"]],
        "rows": len(episode),
        "endpoints": int(scored(episode).sum()),
        "hours": CalibrationSet((episode,), scored=scored).hours(),
    }


def stretches_or_fail(
    episode: Episode,
    where: str,
    window: int,
    stamps: np.ndarray,
    segments: Collection[int] | None = None,
) -> tuple[Episode, int]:
    """:func:`clean_stretches` of ``episode`` with windows of ``window`` rows, or a one-line
    :class:`DataError` when none is left (``where`` names the data in it)."""
    found, dropped = clean_stretches(
        episode, min_rows=window, segments=segments, exclude_stamps=stamps
    )
    if found is None:
        raise DataError(
            f"{episode.source}: no normal stretch of >= {window} rows in {where} "
            "to fit and calibrate detectors on; use another protocol or file"
        )
    return found, dropped
