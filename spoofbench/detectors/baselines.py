"""Reference detectors without a model: ``null``, ``random`` and the ``quality`` shortcut.

``null`` and ``random`` bracket chance: a real detector must beat both. ``quality`` is the
AV-GPS shortcut (docs/avgps-facts.md, 'The one-line quality rule'): on AV-GPS the
attacks are mostly loss of fix, so a rule on HDOP and satellite count scores
near-perfectly while knowing nothing about motion. It
reads quality columns, so it is the detector the quality-blind track defeats.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.episode import segment_slices


class Null(Detector):
    """Always 0: a probability that never reaches γ = 0.5, so it never alarms."""

    name: ClassVar[str] = "null"
    description: ClassVar[str] = "always 0, never alarms (the floor every detector must beat)"
    score_kind = "probability"
    uses: ClassVar[tuple[str, ...]] = ()

    def update(self, frame: Mapping[str, float]) -> float:
        return 0.0

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        self.begin_episode()
        return np.zeros(len(obs))


def _segment_rng(seed: int, segment: float) -> np.random.Generator:
    """The random stream of one segment: a function of (seed, segment id) only."""
    return np.random.default_rng([seed, int(segment) % 2**32])


class Random(Detector):
    """Uniform scores in [0, 1) from a seeded stream that restarts at every segment.

    A statistic, so calibration on clean data gives it exactly the target false-alarm
    rate: it is chance at matched FAR. The stream depends only on ``seed`` and the
    segment id, so an episode's scores never depend on what was scored before.
    """

    name: ClassVar[str] = "random"
    description: ClassVar[str] = "seeded uniform scores (chance level at matched FAR)"
    score_kind = "statistic"
    #: One alarm per 36 000 frames: one per hour at 10 Hz.
    default_threshold = 1.0 - 1.0 / 36_000
    uses: ClassVar[tuple[str, ...]] = ("segment",)

    def __init__(self, env=None, *, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.seed = number_option("random", "seed", seed, inclusive=True, integer=True)

    def reset_state(self) -> None:
        self._rng: np.random.Generator | None = None

    def update(self, frame: Mapping[str, float]) -> float:
        if self._rng is None:
            self._rng = _segment_rng(self.seed, frame["segment"])
        return float(self._rng.random())

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        self.begin_episode()
        scores = np.empty(len(obs))
        for seg, rows in segment_slices(obs["segment"].to_numpy()):
            scores[rows] = _segment_rng(self.seed, seg).random(rows.stop - rows.start)
        return scores


class Quality(Detector):
    """1 when the fix quality says "no real fix" (HDOP ≥ ``hdop_max`` or too few
    satellites), else 0 — a probability-like 0/1 score, alarm at γ = 0.5.

    The rule is memoryless on purpose: it is the AV-GPS one-liner (``GPS HDOP >= 99``
    scores F1 0.998 on AV-GPS D2), extended by the satellite count that AV-GPS attack
    rows also zero out. A spoofer that keeps quality nominal defeats it.
    """

    name: ClassVar[str] = "quality"
    description: ClassVar[str] = (
        "AV-GPS shortcut: HDOP >= hdop_max or satellites < min_sats (reads quality columns)"
    )
    score_kind = "probability"
    uses: ClassVar[tuple[str, ...]] = ("gnss_hdop", "gnss_sats")

    def __init__(
        self, env=None, *, hdop_max: float = 99.0, min_sats: int = 4, **kwargs: Any
    ) -> None:
        super().__init__(env, **kwargs)
        self.hdop_max = number_option("quality", "hdop_max", hdop_max)
        self.min_sats = number_option("quality", "min_sats", min_sats, inclusive=True, integer=True)

    def update(self, frame: Mapping[str, float]) -> float:
        return float(frame["gnss_hdop"] >= self.hdop_max or frame["gnss_sats"] < self.min_sats)

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        self.begin_episode()
        hdop = obs["gnss_hdop"].to_numpy(float)
        sats = obs["gnss_sats"].to_numpy(float)
        return ((hdop >= self.hdop_max) | (sats < self.min_sats)).astype(float)
