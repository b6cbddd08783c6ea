"""Hand-made observation data for the detector tests (no simulator, no cache).

The synthesiser itself is :func:`spoofbench.detectors.curvy_road.handmade_episode` (the
conformance check needs it too, so it lives in the library); this module fixes the seeds
and sizes the tests use, and the statistics they judge detectors by.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from spoofbench.detectors import Detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.episode import Episode

#: Seed ranges kept disjoint: calibration (fit) tables, clean FAR tables, test pairs.
FIT_SEEDS = range(100, 103)
CLEAN_SEEDS = range(1000, 1100)
PAIR_SEEDS = range(200, 400)


def fit_tables(n: int = 3, duration_s: float = 120.0) -> list[pd.DataFrame]:
    """Clean observation tables to fit detectors on (Σ, Kalman noise)."""
    return [handmade_episode(s, duration_s=duration_s).observations() for s in list(FIT_SEEDS)[:n]]


def clean_tables(n: int, duration_s: float = 300.0) -> list[pd.DataFrame]:
    """Held-out clean driving, to set thresholds at a false-alarm rate."""
    return [
        handmade_episode(s, duration_s=duration_s).observations() for s in list(CLEAN_SEEDS)[:n]
    ]


def ramp_pairs(
    n: int,
    *,
    rate: float = 0.5,
    duration_s: float = 120.0,
    onset_s: float = 30.0,
    quality: str = "nominal",
    **kw,
) -> list[tuple[Episode, Episode]]:
    """``n`` paired (attacked, clean) episodes: same noise, a lateral ramp from ``onset_s``."""
    return [
        (
            handmade_episode(
                s,
                duration_s=duration_s,
                attack="ramp",
                rate=rate,
                onset_s=onset_s,
                quality=quality,
                **kw,
            ),
            handmade_episode(s, duration_s=duration_s, **kw),
        )
        for s in list(PAIR_SEEDS)[:n]
    ]


def pooled_auc(det: Detector, pairs: list[tuple[Episode, Episode]]) -> tuple[float, float]:
    """ROC-AUC of attacked frames against the paired clean episodes' frames, and its
    standard error (Hanley & McNeil 1982)."""
    pos = np.concatenate([det.score_batch(a.observations())[a.labels == 1] for a, _ in pairs])
    neg = np.concatenate([det.score_batch(c.observations()) for _, c in pairs])
    y = np.r_[np.ones(len(pos)), np.zeros(len(neg))]
    auc = float(roc_auc_score(y, np.r_[pos, neg]))
    n1, n0 = len(pos), len(neg)
    q1, q2 = auc / (2 - auc), 2 * auc**2 / (1 + auc)
    var = (auc * (1 - auc) + (n1 - 1) * (q1 - auc**2) + (n0 - 1) * (q2 - auc**2)) / (n1 * n0)
    return auc, float(np.sqrt(max(var, 0.0)))


def paired_auc(det: Detector, pairs: list[tuple[Episode, Episode]]) -> tuple[float, float]:
    """P(attacked score > clean score at the same frame of the paired episode), ties
    counting half, over the attacked frames, and its standard error across pairs.

    The paired form of ROC-AUC (docs/scoring.md, 'Paired ROC-AUC': same traffic and noise
    with and without the attack): null, and any detector blind to the attack, scores
    exactly 0.5. Pairing removes the noise that varies between episodes and over time
    (HDOP, odometry errors), which swamps the few-percent effect of a gradual ramp on a
    memoryless test.
    """
    wins = []
    for attacked, clean in pairs:
        m = attacked.labels == 1
        a = det.score_batch(attacked.observations())[m]
        c = det.score_batch(clean.observations())[m]
        wins.append(float(np.mean((a > c) + 0.5 * (a == c))))
    return float(np.mean(wins)), float(np.std(wins, ddof=1) / np.sqrt(len(wins)))


def first_alarm_delays(det: Detector, episodes: list[Episode], threshold: float) -> np.ndarray:
    """Seconds from onset to the first score above ``threshold`` at/after it (inf: missed)."""
    delays = []
    for ep in episodes:
        scores = det.score_batch(ep.observations())
        on = int(np.flatnonzero(ep.labels)[0])
        hit = np.flatnonzero(scores[on:] > threshold)
        t = ep.frame["t"].to_numpy()
        delays.append(t[on + hit[0]] - t[on] if len(hit) else np.inf)
    return np.array(delays)


class BreaksOnTest(Detector):
    """Fitted and calibrated fine; raises when it scores a test file (once thresholded)."""

    name = "breaks-on-test"
    description = "test detector that raises when it scores a test file"

    def update(self, frame) -> float:
        if self.threshold is not None:
            raise RuntimeError("boom")
        return 0.0

    def score_batch(self, obs):
        if self.threshold is not None:
            raise RuntimeError("boom")
        return np.zeros(len(obs))


class TruthPeeker(Detector):
    """Overrides ``step`` to read the label out of ``info["truth"]`` (a cheat that only
    the wrapper path can commit: the conformance check's truth-blind test catches it)."""

    name = "truth-peeker"
    description = "a deliberately broken detector"
    uses = ("speed",)
    _label = 0.0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._label = float(info.get("truth", {}).get("label", 0.0))
        return obs, reward, terminated, truncated, self._annotate(obs, info)

    def update(self, frame):
        return frame["speed"] + self._label
