"""Innovation tests of a GNSS/odometry Kalman filter: ``nis``, ``nis-window``, ``ekf-gate``.

The filter is a filterpy :class:`~filterpy.kalman.KalmanFilter` with state
``[e, b_e, n, b_n]``: the position and the GNSS–odometry velocity discrepancy ``b``
(wheel scale-factor error, heading bias, slow GNSS drift), a constant-velocity model per
axis. The odometry displacement of each interval (speed and heading, the same interval
motion as the residual evidence) is the control input; the GNSS fix is the measurement.

    F = [[1, Δt], [0, 1]] per axis,   u = Δt·v^u (added to the position),
    Q = Q_discrete_white_noise(2, Δt, bias_psd/Δt) + odo_psd·Δt on the positions,
    R = gnss_sigma²·I.

``gnss_sigma`` and ``odo_psd`` are fitted on clean tables by the method of moments of the
raw residual r_t = w_t + v_t − v_{t−1} (w process noise, v white GNSS noise):
``Cov(r_t, r_{t−1}) = −R`` and ``Var(r_t) = q + 2R``. Given as parameters, they win.
The filter restarts at every segment from its first valid fix; invalid fixes are
predict-only.

Streaming runs filterpy. filterpy costs ~100 µs per step, too slow for hours of
calibration driving, so the batch path runs the same equations (same Joseph-form update)
on plain floats: F, Q, R, H and P₀ are identical per axis, so both axes share one 2×2
covariance and the filter is two scalar recursions. The conformance check holds the two
paths equal.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import pandas as pd
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import RESIDUAL_INPUTS, finish_batch
from spoofbench.episode import segment_starts
from spoofbench.errors import DataError, DetectorError
from spoofbench.evidence import _interval_motion, raw_residuals

#: Per-step false-alarm probability behind the default thresholds: 1 per hour at 10 Hz.
STEP_FAR = 1.0 / 36_000
#: Prior variance of the GNSS–odometry velocity discrepancy at a segment start, (m/s)².
BIAS0_VAR = 1.0
#: A tested fix: (NIS, |y|², tr S).
Innovation = tuple[float, float, float]


def fit_odometry_noise(clean: Sequence[pd.DataFrame]) -> tuple[float, float]:
    """``(gnss_sigma, odo_psd)`` from the residual's lag-0/lag-1 moments on clean tables."""
    g0 = g1 = 0.0
    n0 = n1 = 0
    dts = []
    for obs in clean:
        r, avail, _, _ = raw_residuals(obs)
        if avail.sum() < 2:
            continue
        r = np.where(avail[:, None], r - r[avail].mean(axis=0), 0.0)
        pair = avail[1:] & avail[:-1]
        g0 += float(np.sum(r[avail] ** 2)) / 2
        g1 += float(np.sum(r[1:][pair] * r[:-1][pair])) / 2
        n0 += int(avail.sum())
        n1 += int(pair.sum())
        dts.append(np.diff(obs["t"].to_numpy(float))[avail[1:]])
    if n1 < 10:
        raise DataError(
            "cannot fit the GNSS/odometry noise: fewer than 10 pairs of "
            "consecutive valid fixes in the clean tables; give longer episodes"
        )
    gamma0, gamma1 = g0 / n0, g1 / n1
    gnss_var = max(-gamma1, 1e-3 * gamma0)
    q_step = max(gamma0 - 2 * gnss_var, 1e-3 * gamma0)
    dt = float(np.median(np.concatenate(dts)))
    return math.sqrt(gnss_var), q_step / dt


class KalmanDetector(Detector):
    """Base of the innovation tests: runs the filter; a subclass turns each tested fix's
    innovation ``(nis, |y|², tr S)`` (or None when no fix was tested) into a score with
    :meth:`score`, and may refuse to fuse a fix with :meth:`accept` (a gate)."""

    uses: ClassVar[tuple[str, ...]] = RESIDUAL_INPUTS

    def __init__(
        self,
        env=None,
        *,
        gnss_sigma: float | None = None,
        odo_psd: float | None = None,
        bias_psd: float = 1e-5,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        owner = type(self).name or type(self).__name__
        fit = "fit on clean data"
        number_option(owner, "gnss_sigma", gnss_sigma, none_means=fit)
        number_option(owner, "odo_psd", odo_psd, none_means=fit)
        number_option(owner, "bias_psd", bias_psd)
        self.gnss_sigma = gnss_sigma
        self.odo_psd = odo_psd
        self.bias_psd = bias_psd
        if gnss_sigma is not None and odo_psd is not None:
            self.gnss_sigma_, self.odo_psd_ = float(gnss_sigma), float(odo_psd)

    def fit(self, clean: Sequence[pd.DataFrame]) -> KalmanDetector:
        sigma, psd = fit_odometry_noise(clean)
        self.gnss_sigma_ = float(sigma if self.gnss_sigma is None else self.gnss_sigma)
        self.odo_psd_ = float(psd if self.odo_psd is None else self.odo_psd)
        return self

    # -- what a subclass writes --------------------------------------------------------
    def accept(self, nis: float, yy: float, trs: float) -> bool:
        """Whether to fuse the fix just tested (innovation NIS, |y|² and tr S)."""
        return True

    def score(self, t: float, innovation: Innovation | None) -> float:
        raise NotImplementedError

    # -- the filter --------------------------------------------------------------------
    def _noise_levels(self) -> tuple[float, float]:
        if not hasattr(self, "gnss_sigma_"):
            raise DetectorError(
                f"detector {self.info_key!r} is not fitted; call "
                "fit(clean_observation_tables) or give gnss_sigma and odo_psd"
            )
        return self.gnss_sigma_**2, self.odo_psd_

    def _q_block(self, dt: float) -> np.ndarray:
        """Process noise of one axis ``[position, bias]`` over ``dt`` seconds."""
        return Q_discrete_white_noise(dim=2, dt=dt, var=self.bias_psd / dt) + np.array(
            [[self.odo_psd_ * dt, 0.0], [0.0, 0.0]]
        )

    def reset_state(self) -> None:
        self._kf: KalmanFilter | None = None
        self._prev: Mapping[str, float] | None = None
        self._dt: float | None = None

    def _start(self, e: float, n: float) -> KalmanFilter:
        var, _ = self._noise_levels()
        kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
        kf.x = np.array([[e], [0.0], [n], [0.0]])
        kf.P = np.diag([var, BIAS0_VAR, var, BIAS0_VAR])
        kf.B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
        kf.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        kf.R = var * np.eye(2)
        return kf

    def _set_interval(self, dt: float) -> None:
        """F and Q for an interval of ``dt`` seconds (cached while the rate is steady)."""
        if dt == self._dt:
            return
        self._dt = dt
        q = self._q_block(dt)
        kf = self._kf
        kf.F = np.array(
            [[1.0, dt, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt], [0.0, 0.0, 0.0, 1.0]]
        )
        kf.Q = np.zeros((4, 4))
        kf.Q[:2, :2] = kf.Q[2:, 2:] = q

    def filter_step(self, frame: Mapping[str, float]) -> Innovation | None:
        """Advance the filterpy filter by one frame; the innovation if a fix was tested."""
        valid = frame["gnss_valid"] > 0
        tested = None
        if self._kf is None:
            if valid:
                self._kf = self._start(frame["gnss_e"], frame["gnss_n"])
        else:
            prev = self._prev
            dt = frame["t"] - prev["t"]
            self._set_interval(dt)
            me, mn = _interval_motion(
                prev["speed"], frame["speed"], prev["heading"], frame["heading"], dt
            )
            kf = self._kf
            kf.predict(u=np.array([[me], [mn]]))
            if valid:
                kf.update(np.array([frame["gnss_e"], frame["gnss_n"]]))
                y = kf.y[:, 0]
                tested = (kf.mahalanobis**2, float(y @ y), float(np.trace(kf.S)))
                if not self.accept(*tested):
                    kf.x, kf.P = kf.x_prior.copy(), kf.P_prior.copy()
        self._prev = frame
        return tested

    def update(self, frame: Mapping[str, float]) -> float:
        return self.score(frame["t"], self.filter_step(frame))

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """The same filter on plain floats (both axes share one 2×2 covariance)."""
        var, _ = self._noise_levels()
        self.begin_episode()
        cols = {
            c: obs[c].to_numpy(float).tolist()
            for c in ("t", "gnss_e", "gnss_n", "speed", "heading")
        }
        t, ge, gn, spd, psi = (cols[c] for c in ("t", "gnss_e", "gnss_n", "speed", "heading"))
        valid = (obs["gnss_valid"].to_numpy() > 0).tolist()
        first = segment_starts(obs["segment"].to_numpy()).tolist()
        scores = np.empty(len(obs))
        started = False
        q_dt: float | None = None
        for i in range(len(obs)):
            if first[i]:
                self.reset_state()
                started = False
            tested = None
            if not started:
                if valid[i]:
                    started = True
                    xe, be, xn, bn = ge[i], 0.0, gn[i], 0.0
                    p00, p01, p11 = var, 0.0, BIAS0_VAR
            else:
                dt = t[i] - t[i - 1]
                if dt != q_dt:
                    q_dt = dt
                    (q00, q01), (_, q11) = self._q_block(dt).tolist()
                me, mn = _interval_motion(spd[i - 1], spd[i], psi[i - 1], psi[i], dt)
                xe, xn = xe + dt * be + me, xn + dt * bn + mn
                f00 = p00 + dt * p01
                f01 = p01 + dt * p11
                p00, p01, p11 = f00 + dt * f01 + q00, f01 + q01, p11 + q11
                if valid[i]:
                    ye, yn = ge[i] - xe, gn[i] - xn
                    s = p00 + var
                    si = 1.0 / s
                    yy = ye * ye + yn * yn
                    tested = (yy * si, yy, 2.0 * s)
                    if self.accept(*tested):
                        k0, k1 = p00 * si, p01 * si
                        xe, be = xe + k0 * ye, be + k1 * ye
                        xn, bn = xn + k0 * yn, bn + k1 * yn
                        a = 1.0 - k0
                        n00 = a * a * p00 + k0 * k0 * var
                        n01 = a * (p01 - k1 * p00) + k0 * k1 * var
                        n11 = (p11 - k1 * p01) - k1 * (p01 - k1 * p00) + k1 * k1 * var
                        p00, p01, p11 = n00, n01, n11
            scores[i] = self.score(t[i], tested)
        return finish_batch(self, scores)


class Nis(KalmanDetector):
    """Normalised innovation squared ``yᵀS⁻¹y`` of each fix, χ²₂ under H0 (0 untested)."""

    name: ClassVar[str] = "nis"
    description: ClassVar[str] = (
        "chi-square NIS of a GNSS/odometry Kalman filter (filterpy), per step"
    )
    score_kind = "statistic"
    default_threshold = float(chi2.isf(STEP_FAR, 2))

    def score(self, t: float, innovation: Innovation | None) -> float:
        return 0.0 if innovation is None else innovation[0]


class NisWindow(KalmanDetector):
    """Sum of the NIS of the last ``window`` tested fixes, χ² with 2·window dof under H0.

    Frames without a fix add nothing; at a segment start the sum covers fewer fixes.
    The default threshold follows ``window`` (the χ² quantile at one false alarm per
    hour at 10 Hz); the class attribute is the one for the default window.
    """

    name: ClassVar[str] = "nis-window"
    description: ClassVar[str] = "windowed NIS: sum over the last W fixes, chi-square 2W dof"
    score_kind = "statistic"
    default_threshold = float(chi2.isf(STEP_FAR, 2 * 10))

    def __init__(self, env=None, *, window: int = 10, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.window = number_option(
            "nis-window", "window", window, low=1, inclusive=True, integer=True
        )
        self.default_threshold = float(chi2.isf(STEP_FAR, 2 * window))

    def reset_state(self) -> None:
        super().reset_state()
        self._recent: deque[float] = deque(maxlen=self.window)

    def score(self, t: float, innovation: Innovation | None) -> float:
        if innovation is not None:
            self._recent.append(innovation[0])
        return float(sum(self._recent))


class EkfGate(KalmanDetector):
    """ArduPilot-like innovation gate held in time.

    The test ratio is ArduPilot's ``|y|² / (gate²·tr S)`` (> 1: the fix is outside the
    ``gate``-σ gate and is not fused, as the EKF rejects it). The score is in seconds:
    while the gate fails, the time since the last frame that passed it (frame times, so
    it is rate-agnostic; invalid frames extend a failure but never start one); while it
    passes, ``ratio − 1`` ∈ [−1, 0]. The alarm is therefore "gate failed for ≥ 1 s" at the
    default threshold 1.0, and the score stays informative below it for ROC curves and
    calibration.
    """

    name: ClassVar[str] = "ekf-gate"
    description: ClassVar[str] = (
        "ArduPilot-like 5-sigma innovation gate failed for >= 1 s (score in seconds)"
    )
    score_kind = "statistic"
    default_threshold = 1.0

    def __init__(self, env=None, *, gate: float = 5.0, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.gate = number_option("ekf-gate", "gate", gate)

    def reset_state(self) -> None:
        super().reset_state()
        self._ratio = 0.0
        self._last_pass = 0.0
        self._failing = False

    def accept(self, nis: float, yy: float, trs: float) -> bool:
        self._ratio = yy / (self.gate**2 * trs)
        return self._ratio <= 1.0

    def score(self, t: float, innovation: Innovation | None) -> float:
        if innovation is not None:
            self._failing = self._ratio > 1.0
        if not self._failing:
            self._last_pass = t
            return -1.0 if innovation is None else self._ratio - 1.0
        return t - self._last_pass
