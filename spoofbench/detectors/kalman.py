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
covariance and the filter is two scalar recursions. The odometry motion is computed for
all frames at once in numpy and Q once per distinct interval; the loop does only the
recursion (~1 µs a frame), and each built-in turns the innovations into its statistic
with array code. The batch path is bit-identical to the per-frame loop it replaced, and
the conformance check holds it equal to filterpy.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import RESIDUAL_INPUTS, finish_batch
from spoofbench.episode import segment_starts
from spoofbench.errors import DataError, DetectorError
from spoofbench.evidence import _interval_motion, raw_residuals

if TYPE_CHECKING:  # filterpy (and the scipy it pulls in) loads only when streaming
    from filterpy.kalman import KalmanFilter

#: Per-step false-alarm probability behind the default thresholds: 1 per hour at 10 Hz.
STEP_FAR = 1.0 / 36_000
#: Prior variance of the GNSS–odometry velocity discrepancy at a segment start, (m/s)².
BIAS0_VAR = 1.0


def chi2_isf(p: float, dof: int) -> float:
    """The χ² quantile with ``dof`` degrees of freedom exceeded with probability ``p``
    (what ``scipy.stats.chi2.isf`` returns, bit for bit, from the lighter ``scipy.special``)."""
    from scipy.special import chdtri

    return float(chdtri(dof, p))


class _Chi2Threshold:
    """A class attribute computed on first read: :func:`chi2_isf` at :data:`STEP_FAR`, so
    importing the detectors does not load scipy."""

    def __init__(self, dof: int) -> None:
        self.dof = dof
        self.value: float | None = None

    def __get__(self, obj: object, owner: type | None = None) -> float:
        if self.value is None:
            self.value = chi2_isf(STEP_FAR, self.dof)
        return self.value


#: A tested fix: (NIS, |y|², tr S).
Innovation = tuple[float, float, float]


class Fixes(NamedTuple):
    """The batch filter's innovations, one entry per frame (zero where untested)."""

    tested: np.ndarray
    nis: np.ndarray
    yy: np.ndarray
    trs: np.ndarray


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
        from filterpy.common import Q_discrete_white_noise

        return Q_discrete_white_noise(dim=2, dt=dt, var=self.bias_psd / dt) + np.array(
            [[self.odo_psd_ * dt, 0.0], [0.0, 0.0]]
        )

    def reset_state(self) -> None:
        self._kf: KalmanFilter | None = None
        self._prev: Mapping[str, float] | None = None
        self._dt: float | None = None

    def _start(self, e: float, n: float) -> KalmanFilter:
        from filterpy.kalman import KalmanFilter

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
        """The same filter on plain floats (both axes share one 2×2 covariance).

        A built-in's statistic is then vectorised from the per-fix innovations
        (:meth:`_batch_scores`); a subclass with its own ``accept`` or ``score`` has them
        called frame by frame, in streaming's order.
        """
        self._noise_levels()
        self.begin_episode()
        t = obs["t"].to_numpy(float)
        first = segment_starts(obs["segment"].to_numpy())
        if self._vectorised():
            fixes = self._innovations(obs, gate_sq=self._gate_sq())
            scores = self._batch_scores(t, first, fixes)
        else:
            scores = np.empty(len(obs))
            t_list = t.tolist()

            def on_frame(i: int, tested: Innovation | None) -> bool:
                if first[i]:
                    self.reset_state()
                accept = tested is None or self.accept(*tested)
                scores[i] = self.score(t_list[i], tested)
                return accept

            self._innovations(obs, on_frame=on_frame)
        return finish_batch(self, scores)

    # -- the batch filter ----------------------------------------------------------------
    def _vectorised(self) -> bool:
        """Whether ``accept`` and ``score`` are a built-in pair with a vectorised statistic."""
        return (type(self).accept, type(self).score) in _VECTORISED

    def _gate_sq(self) -> float | None:
        """gate² of a built-in gate (None: every fix is fused)."""
        return None

    def _batch_scores(self, t: np.ndarray, first: np.ndarray, fixes: Fixes) -> np.ndarray:
        """The scores of a whole table from its per-frame innovations."""
        raise NotImplementedError

    def _q_floats(self, dt: float) -> tuple[float, float, float]:
        """``_q_block(dt)`` as (q00, q01, q11) on plain floats, with the very same
        operations as filterpy's ``Q_discrete_white_noise`` (bit-identical, and ~50× faster
        than building the matrix)."""
        var = self.bias_psd / dt
        return 0.25 * dt**4 * var + self.odo_psd_ * dt, 0.5 * dt**3 * var, dt**2 * var

    def _innovations(
        self,
        obs: pd.DataFrame,
        *,
        gate_sq: float | None = None,
        on_frame: Callable[[int, Innovation | None], bool] | None = None,
    ) -> Fixes:
        """Run the filter over a table: the innovation of every tested fix.

        Fixes are fused unless ``yy / (gate_sq · tr S) > 1`` (EkfGate's test), or, given
        ``on_frame(i, innovation)``, unless it returns False; it is called on every frame.
        The motion and process noise are precomputed in numpy, the recursion runs on plain
        floats: the operations of :meth:`filter_step` in the same order.
        """
        var, _ = self._noise_levels()
        n = len(obs)
        t = obs["t"].to_numpy(float)
        ge = obs["gnss_e"].to_numpy(float)
        gn = obs["gnss_n"].to_numpy(float)
        spd = obs["speed"].to_numpy(float)
        psi = obs["heading"].to_numpy(float)
        valid = obs["gnss_valid"].to_numpy() > 0
        first = segment_starts(obs["segment"].to_numpy())
        dt = np.zeros(n)
        me, mn = np.zeros(n), np.zeros(n)
        if n > 1:
            dt[1:] = np.diff(t)
            me[1:], mn[1:] = _interval_motion(spd[:-1], spd[1:], psi[:-1], psi[1:], dt[1:])
        tested = np.zeros(n, dtype=bool)
        nis, yy_out, trs_out = np.zeros(n), np.zeros(n), np.zeros(n)
        q_of: dict[float, tuple[float, float, float]] = {}
        started = False
        xe = be = xn = bn = p00 = p01 = p11 = 0.0
        rows = zip(
            first.tolist(),
            valid.tolist(),
            dt.tolist(),
            me.tolist(),
            mn.tolist(),
            ge.tolist(),
            gn.tolist(),
            strict=True,
        )
        for i, (start, ok, d, m_e, m_n, z_e, z_n) in enumerate(rows):
            if start:
                started = False
            if not started:
                if ok:
                    started = True
                    xe, be, xn, bn = z_e, 0.0, z_n, 0.0
                    p00, p01, p11 = var, 0.0, BIAS0_VAR
                if on_frame is not None:
                    on_frame(i, None)
                continue
            q = q_of.get(d)
            if q is None:
                q = q_of[d] = self._q_floats(d)
            xe, xn = xe + d * be + m_e, xn + d * bn + m_n
            f00 = p00 + d * p01
            f01 = p01 + d * p11
            p00, p01, p11 = f00 + d * f01 + q[0], f01 + q[1], p11 + q[2]
            if not ok:
                if on_frame is not None:
                    on_frame(i, None)
                continue
            ye, yn = z_e - xe, z_n - xn
            s = p00 + var
            si = 1.0 / s
            yy = ye * ye + yn * yn
            trs = 2.0 * s
            tested[i] = True
            nis[i], yy_out[i], trs_out[i] = yy * si, yy, trs
            if on_frame is not None:
                fuse = on_frame(i, (yy * si, yy, trs))
            else:
                fuse = gate_sq is None or yy / (gate_sq * trs) <= 1.0
            if fuse:
                k0, k1 = p00 * si, p01 * si
                xe, be = xe + k0 * ye, be + k1 * ye
                xn, bn = xn + k0 * yn, bn + k1 * yn
                a = 1.0 - k0
                n00 = a * a * p00 + k0 * k0 * var
                n01 = a * (p01 - k1 * p00) + k0 * k1 * var
                n11 = (p11 - k1 * p01) - k1 * (p01 - k1 * p00) + k1 * k1 * var
                p00, p01, p11 = n00, n01, n11
        return Fixes(tested, nis, yy_out, trs_out)


class Nis(KalmanDetector):
    """Normalised innovation squared ``yᵀS⁻¹y`` of each fix, χ²₂ under H0 (0 untested)."""

    name: ClassVar[str] = "nis"
    description: ClassVar[str] = (
        "chi-square NIS of a GNSS/odometry Kalman filter (filterpy), per step"
    )
    score_kind = "statistic"
    default_threshold = _Chi2Threshold(2)

    def score(self, t: float, innovation: Innovation | None) -> float:
        return 0.0 if innovation is None else innovation[0]

    def _batch_scores(self, t: np.ndarray, first: np.ndarray, fixes: Fixes) -> np.ndarray:
        return np.where(fixes.tested, fixes.nis, 0.0)


class NisWindow(KalmanDetector):
    """Sum of the NIS of the last ``window`` tested fixes, χ² with 2·window dof under H0.

    Frames without a fix add nothing; at a segment start the sum covers fewer fixes.
    The default threshold follows ``window`` (the χ² quantile at one false alarm per
    hour at 10 Hz); the class attribute is the one for the default window.
    """

    name: ClassVar[str] = "nis-window"
    description: ClassVar[str] = "windowed NIS: sum over the last W fixes, chi-square 2W dof"
    score_kind = "statistic"
    default_threshold = _Chi2Threshold(2 * 10)

    def __init__(self, env=None, *, window: int = 10, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.window = number_option(
            "nis-window", "window", window, low=1, inclusive=True, integer=True
        )
        self.default_threshold = chi2_isf(STEP_FAR, 2 * window)

    def reset_state(self) -> None:
        super().reset_state()
        self._recent: deque[float] = deque(maxlen=self.window)

    def score(self, t: float, innovation: Innovation | None) -> float:
        if innovation is not None:
            self._recent.append(innovation[0])
        return float(sum(self._recent))

    def _batch_scores(self, t: np.ndarray, first: np.ndarray, fixes: Fixes) -> np.ndarray:
        """Each fix's window sum, added oldest first as ``sum(deque)`` does (so
        bit-identical), then held over the frames without a fix (0 before the first)."""
        rows = np.flatnonzero(fixes.tested)
        values = fixes.nis[rows]
        # Position of each fix among its segment's fixes.
        seg_of_fix = np.cumsum(first)[rows]
        new_seg = np.ones(len(rows), dtype=bool)
        new_seg[1:] = seg_of_fix[1:] != seg_of_fix[:-1]
        index = np.arange(len(rows))
        position = index - np.maximum.accumulate(np.where(new_seg, index, 0))
        sums = np.zeros(len(rows))
        for back in range(min(self.window, len(rows)) - 1, -1, -1):
            inside = position >= back
            sums += np.where(inside, values[np.where(inside, index - back, 0)], 0.0)
        return _hold(first, fixes.tested, sums, 0.0)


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

    def _gate_sq(self) -> float | None:
        return self.gate**2

    def _batch_scores(self, t: np.ndarray, first: np.ndarray, fixes: Fixes) -> np.ndarray:
        """``score`` vectorised: the failing flag of the last tested fix is held (False
        from a segment start), and so is the time of the last passing frame."""
        tested = fixes.tested
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(tested, fixes.yy / (self._gate_sq() * fixes.trs), 0.0)
        failing = _hold(first, tested, ratio[tested] > 1.0, False)
        # A segment's first frame is never tested, so it always passes: the hold of the
        # last passing time never reaches back into the previous segment.
        last_pass = t[np.maximum.accumulate(np.where(failing, 0, np.arange(len(t))))]
        passing = np.where(tested, ratio - 1.0, -1.0)
        return np.where(failing, t - last_pass, passing)


def _hold(first: np.ndarray, at: np.ndarray, values: np.ndarray, before: Any) -> np.ndarray:
    """Per frame, the entry of ``values`` (one per True of ``at``) of the latest frame of
    its segment with ``at``, or ``before`` when there is none yet."""
    rank = np.cumsum(at)  # 1-based index into values of the latest ``at`` frame so far
    starts = np.flatnonzero(first)
    before_segment = (rank - at)[starts][np.cumsum(first) - 1]
    filled = np.empty(len(values) + 1, dtype=np.result_type(values, np.asarray(before)))
    filled[0] = before
    filled[1:] = values
    return filled[np.where(rank > before_segment, rank, 0)]


#: (accept, score) pairs whose statistic :meth:`KalmanDetector._batch_scores` vectorises.
_VECTORISED = {
    (KalmanDetector.accept, Nis.score),
    (KalmanDetector.accept, NisWindow.score),
    (EkfGate.accept, EkfGate.score),
}
