"""What a detector is judged on: clean calibration data and test episodes, with the rows
that are scored.

Both hold :class:`~spoofbench.episode.Episode` objects (times, segments and the frame
rate come with them). ``scored`` selects the rows that count, per episode — every row by
default; the AV-GPS protocol scores only the endpoints of full windows
(:func:`spoofbench.datasets.avgps.endpoint_mask`). The detector still sees every row of
an episode (its score at a row may use the rows before it); only the scored rows enter
thresholds and metrics. See docs/evaluation.md, 'Calibration and test data'.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from spoofbench.episode import Episode
from spoofbench.errors import DataError
from spoofbench.scoring import clean_hours, stretch_slices

__all__ = [
    "CalibrationSet",
    "RowSelector",
    "TestSet",
    "check_twins",
    "frame_period",
    "scored_rows",
    "stretches",
]

#: Rows that count, per episode: ``scored(episode)`` is a boolean array of its length.
RowSelector = Callable[[Episode], np.ndarray]


def scored_rows(episode: Episode, scored: RowSelector | None) -> np.ndarray:
    """The boolean mask of ``episode``'s scored rows (every row when ``scored`` is None)."""
    if scored is None:
        return np.ones(len(episode), dtype=bool)
    mask = np.asarray(scored(episode), dtype=bool)
    if mask.shape != (len(episode),):
        raise DataError(
            f"{episode.source}: the scored-row selector gave shape {mask.shape} for "
            f"{len(episode)} rows; it must return one bool per row"
        )
    return mask


def stretches(episode: Episode, rows: np.ndarray) -> list[slice]:
    """The stretches of ``episode`` among ``rows`` (a boolean mask): maximal runs of
    consecutive rows inside one segment (:func:`spoofbench.scoring.stretch_slices`)."""
    return stretch_slices(rows, episode.frame["segment"].to_numpy())


def check_twins(episodes: Sequence[Episode], clean: Sequence[Episode]) -> None:
    """Raise a one-line :class:`DataError` unless ``clean[i]`` can be the twin of
    ``episodes[i]`` for every i: as many, each with the same number of rows and times."""
    fix = "pass the clean twins in the order of the attacked episodes (the same seeds)"
    if len(episodes) != len(clean):
        raise DataError(f"TestSet: {len(episodes)} episodes but {len(clean)} clean twins; {fix}")
    for i, (ep, twin) in enumerate(zip(episodes, clean, strict=True)):
        where = f"TestSet: clean[{i}] ({twin.source}) vs episodes[{i}] ({ep.source})"
        if len(ep) != len(twin):
            raise DataError(f"{where}: {len(twin)} rows vs {len(ep)}; {fix}")
        t, t_twin = ep.frame["t"].to_numpy(), twin.frame["t"].to_numpy()
        differ = np.flatnonzero(t != t_twin)
        if len(differ):
            r = int(differ[0])
            raise DataError(f"{where}: times differ at row {r} ({t_twin[r]:g} vs {t[r]:g}); {fix}")


def frame_period(episodes: Sequence[Episode], what: str) -> float:
    """The one frame period (1 / rate) of ``episodes``; mixed rates are an error."""
    rates = {ep.rate_hz for ep in episodes}
    if len(rates) > 1:
        shown = ", ".join(f"{r:g} Hz" for r in sorted(rates))
        raise DataError(
            f"{what}: episodes at different rates ({shown}); judge each rate on its own"
        )
    return 1.0 / rates.pop() if rates else 1.0


def _hours(
    selected: Sequence[tuple[Episode, np.ndarray]], episodes: Sequence[Episode], what: str
) -> float:
    """Clean hours of the stretches of each ``(episode, rows)`` at ``episodes``' rate."""
    times = [ep.frame["t"].to_numpy()[sl] for ep, rows in selected for sl in stretches(ep, rows)]
    return clean_hours(times, frame_period(episodes, what)) if times else 0.0


@dataclass(frozen=True)
class CalibrationSet:
    """Clean data: detectors are fitted on ``fit`` and thresholded on ``threshold``.

    ``threshold`` defaults to the fit episodes. ``scored`` selects the threshold data's
    scored rows (fit tables are always passed whole). Labels are never read.
    """

    fit: tuple[Episode, ...]
    threshold: tuple[Episode, ...] | None = None
    scored: RowSelector | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "fit", tuple(self.fit))
        if self.threshold is not None:
            object.__setattr__(self, "threshold", tuple(self.threshold))

    @property
    def threshold_episodes(self) -> tuple[Episode, ...]:
        return self.fit if self.threshold is None else self.threshold

    def hours(self) -> float:
        """Clean hours of the threshold data's scored rows (docs/evaluation.md)."""
        eps = self.threshold_episodes
        return _hours([(ep, scored_rows(ep, self.scored)) for ep in eps], eps, "calibration data")


@dataclass(frozen=True)
class TestSet:
    """Test episodes (metrics and events on their scored rows), and optionally their clean
    twins, for false alarms per hour and time-matched AUCs.

    ``clean[i]`` is the twin of ``episodes[i]`` (same traffic and sensor noise, no attack;
    same rows and times, checked here; with no ``episodes``, ``clean`` is just held-out
    clean data). Without ``clean``, false alarms per hour and the
    per-row AUCs are counted on ``episodes`` themselves (docs/evaluation.md, 'Metrics').
    """

    __test__ = False  # not a pytest class

    episodes: tuple[Episode, ...]
    clean: tuple[Episode, ...] = ()
    scored: RowSelector | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes", tuple(self.episodes))
        object.__setattr__(self, "clean", tuple(self.clean))
        if self.clean and self.episodes:  # clean data alone: false alarms per hour only
            check_twins(self.episodes, self.clean)

    @property
    def all_episodes(self) -> tuple[Episode, ...]:
        """Every episode a detector scores: the test episodes, then the clean ones."""
        return (*self.episodes, *self.clean)

    def false_alarm_rows(self) -> list[tuple[int, np.ndarray]]:
        """``(index into all_episodes, rows)`` of the data false alarms are counted on."""
        if self.clean:
            n = len(self.episodes)
            return [(n + i, scored_rows(ep, self.scored)) for i, ep in enumerate(self.clean)]
        return [
            (i, scored_rows(ep, self.scored) & (ep.labels == 0))
            for i, ep in enumerate(self.episodes)
        ]

    def clean_hours(self) -> float:
        """Clean hours behind the false alarms per hour (docs/evaluation.md)."""
        eps = self.all_episodes
        return _hours([(eps[i], rows) for i, rows in self.false_alarm_rows()], eps, "test data")
