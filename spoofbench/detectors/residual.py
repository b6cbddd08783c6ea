"""Residual detectors: ``residual`` (‖η_t‖) and ``cusum`` (a CUSUM on η), and their base.

Both read the shared GNSS–motion evidence of :mod:`spoofbench.evidence` (η whitened with
Σ fitted on clean data), so no residual math lives here. Their batch paths vectorise the
evidence with :func:`~spoofbench.evidence.compute_evidence` and run the same per-frame
recursion as streaming, so they agree with streaming (the conformance check holds it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.episode import segment_starts
from spoofbench.errors import DetectorError
from spoofbench.evidence import FEATURES, EvidenceStream, ResidualNormalizer, compute_evidence

#: Observation columns the GNSS–motion residual is computed from.
RESIDUAL_INPUTS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "speed",
    "heading",
)
ETA0 = slice(FEATURES.index("eta0_e"), FEATURES.index("eta0_n") + 1)
ETA0_NORM = FEATURES.index("eta0_norm")
AVAIL0 = FEATURES.index("avail0")


def finish_batch(det: Detector, scores: np.ndarray) -> np.ndarray:
    """Apply streaming's failure rule to a vectorised batch: NaN from the first bad step."""
    bad = np.flatnonzero(~np.isfinite(scores))
    if len(bad):
        i = int(bad[0])
        det.error_ = DetectorError(
            f"detector {det.info_key!r} failed at step {i}: returned "
            f"a non-finite score ({scores[i]})"
        )
        if det.strict:
            raise det.error_
        scores[i:] = math.nan
    return scores


class EvidenceDetector(Detector):
    """Base of detectors on the whitened residual η: ``fit`` learns Σ on clean tables."""

    uses: ClassVar[tuple[str, ...]] = RESIDUAL_INPUTS

    def fit(self, clean: Sequence[pd.DataFrame]) -> EvidenceDetector:
        self.normalizer_ = ResidualNormalizer().fit(clean)
        self._stream = EvidenceStream(self.normalizer_)
        return self

    def _require_fitted(self) -> None:
        if not hasattr(self, "normalizer_"):
            raise DetectorError(
                f"detector {self.info_key!r} is not fitted; call "
                "fit(clean_observation_tables) first"
            )

    def reset_state(self) -> None:
        if hasattr(self, "_stream"):
            self._stream.reset()

    def evidence(self, frame: Mapping[str, float]) -> np.ndarray:
        """This frame's evidence row (:data:`spoofbench.evidence.FEATURES` order)."""
        self._require_fitted()
        return self._stream.update(frame)

    def batch_evidence(self, obs: pd.DataFrame) -> np.ndarray:
        """The evidence matrix of a whole table, and a fresh episode for this detector."""
        self._require_fitted()
        self.begin_episode()
        return compute_evidence(obs, self.normalizer_)


class Residual(EvidenceDetector):
    """The residual norm ‖η_t‖ of each frame: a memoryless 0th-order test."""

    name: ClassVar[str] = "residual"
    description: ClassVar[str] = "norm of the whitened GNSS-motion residual, ||eta_t||"
    score_kind = "statistic"
    #: ‖η‖² ~ χ²₂ under H0: P(‖η‖ ≥ 4.58) = 1/36 000, one false alarm per hour at 10 Hz.
    default_threshold = 4.58

    def update(self, frame: Mapping[str, float]) -> float:
        return float(self.evidence(frame)[ETA0_NORM])

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        return finish_batch(self, self.batch_evidence(obs)[:, ETA0_NORM].copy())


def mcusum_step(
    s_e: float, s_n: float, eta_e: float, eta_n: float, k: float
) -> tuple[float, float]:
    """Crosier's multivariate CUSUM: add η, then shrink the sum's norm by k (floor 0)."""
    c_e, c_n = s_e + eta_e, s_n + eta_n
    norm = math.hypot(c_e, c_n)
    if norm <= k:
        return 0.0, 0.0
    shrink = 1.0 - k / norm
    return c_e * shrink, c_n * shrink


class Cusum(EvidenceDetector):
    """One-sided multivariate CUSUM (Crosier 1988) of the whitened residual η.

    ``S_t = (S_{t−1} + η_t)·max(0, 1 − k/‖S_{t−1} + η_t‖)``, score ``‖S_t‖``. It
    accumulates a persistent bias of η in any direction — a ramp's constant residual
    (docs/attacks.md, 'Families') — while the drift ``k`` (in σ per step) drains noise;
    it is tuned for a bias of about 2k σ per step. Frames without a residual leave S
    unchanged; S restarts
    at every segment. A constant odometry bias (wheel scale error, heading bias) is a
    residual bias too: above k (≈1 % scale error at 25 m/s with 0.2 m GNSS white noise)
    the statistic drifts up on clean driving, which the calibrated threshold absorbs.
    """

    name: ClassVar[str] = "cusum"
    description: ClassVar[str] = "multivariate CUSUM of the whitened residual (drift k)"
    score_kind = "statistic"
    #: ≈ one false alarm per hour on hand-made driving with wheel scale errors within ±1 %.
    default_threshold = 6.0

    def __init__(self, env=None, *, k: float = 0.1, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.k = number_option("cusum", "k", k, inclusive=True)

    def reset_state(self) -> None:
        super().reset_state()
        self._s = (0.0, 0.0)

    def update(self, frame: Mapping[str, float]) -> float:
        ev = self.evidence(frame)
        if ev[AVAIL0] > 0:
            self._s = mcusum_step(*self._s, float(ev[ETA0][0]), float(ev[ETA0][1]), self.k)
        return math.hypot(*self._s)

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        ev = self.batch_evidence(obs)
        first = segment_starts(obs["segment"].to_numpy())
        eta = ev[:, ETA0].tolist()
        avail = (ev[:, AVAIL0] > 0).tolist()
        scores = np.empty(len(obs))
        s = (0.0, 0.0)
        for i, (start, ok, (e, n)) in enumerate(zip(first.tolist(), avail, eta, strict=True)):
            if start:
                s = (0.0, 0.0)
            if ok:
                s = mcusum_step(*s, e, n, self.k)
            scores[i] = math.hypot(*s)
        return finish_batch(self, scores)
