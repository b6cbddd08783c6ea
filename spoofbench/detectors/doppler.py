"""``doppler``: does the GNSS position move the way the GNSS's own Doppler velocity says?

Why: a spoofer that moves only the position (``velocity = "truthful"``, docs/attacks.md,
'Threat model') leaves the receiver's Doppler velocity on the true track, and the two
GNSS channels then disagree by exactly the offset's growth, whatever the car's own motion
sensors say. A signal-level spoofer moves code and carrier together (``"consistent"``, the
default), and this check is blind to it by construction: that is the point of shipping
it, so the naive spoofer is a track of its own and the default one is not mistaken for it.

Per axis (east, north), the residual of frame k against frame k−1 is

    r_k = (g_k − g_{k−1}) − Δt·(v_k + v_{k−1})/2,    v = gnss_speed·(cos, sin)(gnss_course),

and its running sum y_k over a gap-free run of fixes (anchored at 0 on the run's first
fix) is the change of the GNSS position error since the anchor, plus the offset's change
d(t) − d(anchor) against truthful Doppler (~0 against consistent Doppler). Nothing crosses
a missing fix, a missing Doppler or a segment boundary.

**Noise model** (per axis, both alike), fitted in :meth:`Doppler.fit` on clean tables only:
a white part (the fix's white noise, σ_w²) on a slowly varying level (the GNSS
Gauss–Markov bias, and the integrated Doppler noise, as a random walk of ``q`` m²/s over
the window's time scale),

    y_k = a_k + w_k,  w ~ N(0, σ_w²);    a_k = a_{k−1} + ξ_k,  ξ ~ N(0, q·Δt),

fitted by weighted non-negative least squares of its structure function
E[(y_{k+L} − y_k)²] = 2σ_w² + q·LΔt to the clean tables' one, for lags up to the window.

**Test.** A scalar Kalman filter for this model (the same gains on both axes; a run starts
with the level a = 0 ± σ_w, the anchor's own white noise) turns y into innovations ν_k
with variance F_k. An offset growing at an unknown constant velocity c ∈ R² from an unknown
onset t₀ adds c·(t − t₀) to y, whose trace in the innovations is c·ρ_k, with ρ from the
same filter run on the unit ramp (Willsky & Jones 1976): ρ_k = (t_k − t₀) − μ_{k−1},
μ_k = μ_{k−1} + K_k ρ_k. Maximised over c, the log-likelihood ratio is

    Λ(t₀) = (V_e² + V_n²) / (2Q),   V = Σ ρ_k ν_k / F_k  (per axis),   Q = Σ ρ_k² / F_k,

and the score is the window-limited GLR ``max(0, max Λ(t₀))`` over candidate onsets at
every fix of the run within the last ``window_s`` seconds. It is causal (past and present
frames of the segment only), reads no truth, and its threshold is calibrated on clean
data like every statistic's. The batch path runs the filter once, then every candidate
onset at once, one lag at a time; streaming keeps the live candidates in arrays. The two
agree to rounding (the conformance check holds them equal).

Data without ``gnss_speed``/``gnss_course`` (AV-GPS has no Doppler speed) have no
residual: the score is 0 there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import finish_batch
from spoofbench.errors import DataError, DetectorError
from spoofbench.evidence import doppler_fix, doppler_residual, doppler_residuals

#: Observation columns the position-vs-Doppler residual is computed from.
DOPPLER_INPUTS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "gnss_speed",
    "gnss_course",
)
#: The structure function is sampled at about this many log-spaced lags.
N_LAGS = 24
#: Candidate onsets the batch path's lag loop takes at a time: its dozen arrays then stay
#: in a core's cache (about 1 MB), which is worth more than numpy's per-call cost.
LAG_CHUNK = 8192
#: Up to this many runs, the filter runs on Python floats, run by run (:func:`_filter_runs`).
_FEW_RUNS = 8


class DopplerNoise(NamedTuple):
    """The fitted noise of the accumulated residual y (per axis): σ_w² (m²) and q (m²/s)."""

    white: float
    level: float


def _runs(avail: np.ndarray) -> list[tuple[int, int]]:
    """``(anchor, end)`` of every run: the anchor frame, then available frames to ``end``."""
    edges = np.flatnonzero(np.diff(np.r_[0, avail.astype(np.int8), 0]))
    return [(int(lo) - 1, int(hi)) for lo, hi in zip(edges[::2], edges[1::2], strict=True)]


def fit_doppler_noise(clean: Sequence[pd.DataFrame], window_s: float) -> DopplerNoise | None:
    """The noise model of y fitted on clean tables (None when none has a Doppler run)."""
    from scipy.optimize import nnls

    runs, steps = [], [np.zeros(0)]
    for obs in clean:
        r, avail, _ = doppler_residuals(obs)
        steps.append(np.diff(obs["t"].to_numpy(float))[avail[1:]])
        for anchor, end in _runs(avail):
            runs.append(np.vstack([np.zeros(2), np.cumsum(r[anchor + 1 : end], axis=0)]))
    intervals = np.concatenate(steps)
    if not len(intervals):
        return None
    dt = float(np.median(intervals))
    longest = max(len(y) for y in runs)
    max_lag = min(longest // 2, int(round(window_s / dt)))
    if max_lag < 4:
        raise DataError(
            "doppler: cannot fit the noise model: the clean tables have no gap-free run of "
            f"8 or more fixes with Doppler (longest {longest}); give longer clean episodes"
        )
    lags = np.unique(np.round(np.geomspace(1, max_lag, N_LAGS)).astype(int))
    emp = np.array(
        [
            np.mean(np.concatenate([((y[k:] - y[:-k]) ** 2).ravel() for y in runs if len(y) > k]))
            for k in lags
        ]
    )
    if not np.all(emp > 0):
        raise DataError(
            "doppler: the clean tables' position-vs-Doppler residual does not vary; give "
            "clean episodes with real sensor noise"
        )
    basis = np.column_stack([np.full(len(lags), 2.0), lags * dt]) / emp[:, None]
    (white, level), _ = nnls(basis, np.ones(len(lags)))
    # The filter divides by σ_w²: keep it a sliver above zero even for a perfect fit.
    return DopplerNoise(max(float(white), 1e-6 * float(emp[0])), float(level))


class Doppler(Detector):
    """Window-limited GLR of a ramp in GNSS position minus integrated GNSS Doppler velocity.

    Catches a spoofer whose Doppler stays truthful; blind, by construction, to one whose
    Doppler follows its fake track (see the module docstring for the model and the test).
    """

    name: ClassVar[str] = "doppler"
    description: ClassVar[str] = (
        "GLR of a ramp in GNSS position minus integrated GNSS Doppler (naive spoofer)"
    )
    score_kind = "statistic"
    #: ≈ ln(36 000) plus the price of the onset search: a prior, the run calibrates it.
    default_threshold = 12.0
    uses: ClassVar[tuple[str, ...]] = DOPPLER_INPUTS

    def __init__(
        self,
        env=None,
        *,
        window_s: float = 60.0,
        white_m: float | None = None,
        level_psd: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        fit = "fit on clean data"
        number_option("doppler", "window_s", window_s)
        number_option("doppler", "white_m", white_m, none_means=fit)
        number_option("doppler", "level_psd", level_psd, low=0.0, inclusive=True, none_means=fit)
        self.window_s = window_s
        self.white_m = white_m
        self.level_psd = level_psd
        if white_m is not None and level_psd is not None:
            self.noise_: DopplerNoise | None = DopplerNoise(float(white_m) ** 2, float(level_psd))

    def fit(self, clean: Sequence[pd.DataFrame]) -> Doppler:
        fitted = fit_doppler_noise(clean, float(self.window_s))
        if fitted is None:
            self.noise_ = (
                None
                if self.white_m is None or self.level_psd is None
                else DopplerNoise(float(self.white_m) ** 2, float(self.level_psd))
            )
            return self
        white = fitted.white if self.white_m is None else float(self.white_m) ** 2
        level = fitted.level if self.level_psd is None else float(self.level_psd)
        self.noise_ = DopplerNoise(white, level)
        return self

    def _noise(self) -> DopplerNoise:
        """The noise model, or a one-line error when there is none to score with."""
        if not hasattr(self, "noise_"):
            raise DetectorError(
                f"detector {self.info_key!r} is not fitted; call "
                "fit(clean_observation_tables) or give white_m and level_psd"
            )
        if self.noise_ is None:
            raise DetectorError(
                f"detector {self.info_key!r} was fitted on clean tables without GNSS Doppler "
                "(gnss_speed, gnss_course) and cannot score frames that have it; fit it on "
                "clean data with Doppler, or give white_m and level_psd"
            )
        return self.noise_

    # -- streaming -----------------------------------------------------------------------
    def reset_state(self) -> None:
        self._prev: tuple[float, float, float, float, float] | None = None  # t, e, n, ve, vn
        self._clear_candidates()

    def _clear_candidates(self) -> None:
        self._y = np.zeros(2)
        self._a = np.zeros(2)
        self._p: float | None = None
        self._t0 = np.zeros(0)
        self._mu = np.zeros(0)
        self._v = np.zeros((0, 2))
        self._q = np.zeros(0)

    def update(self, frame: Mapping[str, float]) -> float:
        now = doppler_fix(frame)
        if now is None:
            self._prev = None
            return 0.0
        t = now[0]
        prev, self._prev = self._prev, now
        if prev is None:  # a run's anchor: y = 0, the level a = 0 ± σ_w (set at its first use)
            self._clear_candidates()
            self._t0, self._mu = np.array([t]), np.zeros(1)
            self._v, self._q = np.zeros((1, 2)), np.zeros(1)
            return 0.0
        noise = self._noise()
        dt = t - prev[0]
        r = doppler_residual(prev, now)
        self._y = self._y + r
        prior = (noise.white if self._p is None else self._p) + noise.level * dt
        f = prior + noise.white
        k = prior / f
        nu = self._y - self._a
        self._a = self._a + k * nu
        self._p = (1.0 - k) * prior
        keep = t - self._t0 <= self.window_s
        t0, mu, v, q = self._t0[keep], self._mu[keep], self._v[keep], self._q[keep]
        rho = (t - t0) - mu
        mu = mu + k * rho
        v = v + (rho / f)[:, None] * nu[None, :]
        q = q + rho * rho / f
        score = float(np.max(glr(v, q), initial=0.0))
        self._t0, self._mu = np.append(t0, t), np.append(mu, 0.0)
        self._v, self._q = np.vstack([v, np.zeros((1, 2))]), np.append(q, 0.0)
        return score

    # -- batch ---------------------------------------------------------------------------
    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """The filter over the whole table, then every candidate onset at once, lag by lag."""
        return self.score_many([obs])[0]

    def score_many(self, tables: Sequence[pd.DataFrame]) -> list[np.ndarray]:
        """:meth:`score_batch` of many tables, their filters and lag loops run once over all
        of them (runs never span two tables, so the candidates of one never see another's
        frames; every value is the one the table alone gives)."""
        self.begin_episode()
        scores = self._lags(*self._innovations(tables))
        bounds = np.cumsum([0, *(len(obs) for obs in tables)])
        return [
            finish_batch(self, scores[lo:hi].copy())
            for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
        ]

    def _innovations(self, tables: Sequence[pd.DataFrame]) -> tuple[np.ndarray, ...]:
        """Times, run of each frame (-1: none), the filter's innovations, gains and
        innovation variances of the tables laid end to end (a table's first frame is never
        available, so no run crosses into the next table)."""
        parts = [doppler_residuals(obs) for obs in tables]
        t = np.concatenate([obs["t"].to_numpy(float) for obs in tables] or [np.zeros(0)])
        r = np.concatenate([part[0] for part in parts] or [np.zeros((0, 2))])
        avail = np.concatenate([part[1] for part in parts] or [np.zeros(0, dtype=bool)])
        n = len(t)
        run = np.full(n, -1)
        nu_e, nu_n = np.zeros(n), np.zeros(n)
        gain, f_var = np.zeros(n), np.ones(n)
        if not avail.any():  # no Doppler run: nothing to score (and nothing to fit on)
            return t, run, nu_e, nu_n, gain, f_var
        noise = self._noise()
        runs = _runs(avail)
        for index, (anchor, end) in enumerate(runs):
            run[anchor:end] = index
        _filter_runs(t, r, runs, noise, (nu_e, nu_n, gain, f_var))
        return t, run, nu_e, nu_n, gain, f_var

    def _lags(
        self,
        t: np.ndarray,
        run: np.ndarray,
        nu_e: np.ndarray,
        nu_n: np.ndarray,
        gain: np.ndarray,
        f_var: np.ndarray,
    ) -> np.ndarray:
        """Every candidate onset's GLR, lag by lag (slices, no gathers, into reused
        buffers), a chunk of candidates at a time (:data:`LAG_CHUNK`). A candidate lives
        from its frame while its run goes on and its onset is within the window
        (streaming's rule, :func:`_lifetimes`)."""
        n = len(t)
        scores = np.zeros(n)
        life = _lifetimes(t, run, float(self.window_s))
        nu = np.stack([nu_e, nu_n])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for lo in range(0, n, LAG_CHUNK):
                hi = min(lo + LAG_CHUNK, n)
                _lag_chunk(lo, hi, life, t, nu, gain, f_var, scores)
        return scores


def _lag_chunk(
    lo: int,
    hi: int,
    life: np.ndarray,
    t: np.ndarray,
    nu: np.ndarray,
    gain: np.ndarray,
    f_var: np.ndarray,
    scores: np.ndarray,
) -> None:
    """The candidates at frames lo..hi−1, lag by lag, their maxima folded into ``scores``
    (``nu``: the innovations, east and north as rows).

    A candidate is alive for lags 1..``life``; when it dies its μ is set to NaN, which every
    later sum and Λ of it inherits, and ``fmax`` passes over NaN (as it does a 0/0 where
    Q = 0 and V = 0, which glr would score 0; the scores are never below 0). So the loop
    needs no mask, and each live value is computed with streaming's operations in its
    order: the scores are those of the plain loop to the bit."""
    size = hi - lo
    lives = life[lo:hi]
    order = np.argsort(lives, kind="stable")
    # Candidates dying before lag L: order[:ends[L]] (those with life < L).
    ends = np.searchsorted(lives[order], np.arange(int(lives.max(initial=0)) + 2))
    mu = np.zeros(size)
    mu[order[: ends[1]]] = np.nan  # never alive (no run, or a run's last frame)
    v, q = np.zeros((2, size)), np.zeros(size)  # V_e, V_n as rows: one call for both axes
    rho, w, tmp, lam, tmp2 = (
        np.empty(size),
        np.empty(size),
        np.empty(size),
        np.empty(size),
        np.empty((2, size)),
    )
    for lag in range(1, len(ends) - 1):
        if ends[lag] > ends[lag - 1] and lag > 1:
            mu[order[ends[lag - 1] : ends[lag]]] = np.nan  # alive to lag − 1 only
        m = min(size, len(t) - lag - lo)  # candidates lo..lo+m−1, scored at k = j + lag
        if m <= 0:
            break
        k = slice(lo + lag, lo + lag + m)
        r, ww, x, a, mu_, g, f = rho[:m], w[:m], tmp[:m], lam[:m], mu[:m], gain[k], f_var[k]
        v_, x2 = v[:, :m], tmp2[:, :m]
        np.subtract(t[k], t[lo : lo + m], out=r)
        np.subtract(r, mu_, out=r)  # ρ = (t_k − t_j) − μ
        np.multiply(g, r, out=x)
        np.add(mu_, x, out=mu_)  # μ + Kρ
        np.divide(r, f, out=ww)  # w = ρ / F
        np.multiply(ww, nu[:, k], out=x2)
        np.add(v_, x2, out=v_)  # V + wν, both axes
        np.multiply(r, r, out=x)
        np.divide(x, f, out=x)
        np.add(q[:m], x, out=q[:m])  # Q + ρ²/F
        np.multiply(v_, v_, out=x2)
        np.add(x2[0], x2[1], out=a)
        np.multiply(q[:m], 2, out=x)
        np.divide(a, x, out=a)  # Λ = (V_e² + V_n²) / (2Q)
        np.fmax(scores[k], a, out=scores[k])


def _filter_runs(
    t: np.ndarray,
    r: np.ndarray,
    runs: Sequence[tuple[int, int]],
    noise: DopplerNoise,
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """The scalar Kalman filter over every run, writing each frame's innovations, gain and
    innovation variance into ``out`` (ν_e, ν_n, K, F): for many runs, all at once, step by
    step (the runs side by side, longest first). The operations are streaming's, on
    float64 lanes or Python floats alike."""
    nu_e, nu_n, gain, f_var = out
    if len(runs) <= _FEW_RUNS:  # a few long runs: Python floats beat numpy's per-call cost
        for anchor, end in runs:
            y = np.cumsum(r[anchor + 1 : end], axis=0).tolist()
            dts = np.diff(t[anchor:end]).tolist()
            a_e = a_n = 0.0
            p = noise.white
            for i, ((y_e, y_n), dt) in enumerate(zip(y, dts, strict=True), start=anchor + 1):
                prior = p + noise.level * dt
                f = prior + noise.white
                k = prior / f
                e, north = y_e - a_e, y_n - a_n
                a_e, a_n = a_e + k * e, a_n + k * north
                p = (1.0 - k) * prior
                nu_e[i], nu_n[i], gain[i], f_var[i] = e, north, k, f
        return
    order = sorted(range(len(runs)), key=lambda i: runs[i][0] - runs[i][1])
    lengths = np.array([runs[i][1] - runs[i][0] - 1 for i in order])  # frames after anchors
    first = np.array([runs[i][0] + 1 for i in order])
    longest = int(lengths[0]) if len(lengths) else 0
    # Step i of every run still going (a prefix, longest first): its frame's index.
    steps = [first[: int(np.searchsorted(-lengths, -i, side="left"))] + i for i in range(longest)]
    y = np.zeros((len(runs), 2))
    a = np.zeros((len(runs), 2))
    p = np.full(len(runs), noise.white)
    for i, frames in enumerate(steps):
        c = len(frames)
        if i == 0:
            y[:c] = r[frames]
        else:
            y[:c] = y[:c] + r[frames]  # the run's cumulative residual
        dt = t[frames] - t[frames - 1]
        prior = p[:c] + noise.level * dt
        f = prior + noise.white
        k = prior / f
        e = y[:c] - a[:c]
        a[:c] = a[:c] + k[:, None] * e
        p[:c] = (1.0 - k) * prior
        nu_e[frames], nu_n[frames], gain[frames], f_var[frames] = e[:, 0], e[:, 1], k, f


def _lifetimes(t: np.ndarray, run: np.ndarray, window_s: float) -> np.ndarray:
    """For each frame, the last lag at which a candidate onset there is alive: its run goes
    on and ``t_k − t_j <= window_s`` (0: none). Once that fails it stays failed (streaming
    drops the candidate), so where times do not grow within a run the first failure ends
    it; where they do, the end is found by bisection on the same expression."""
    n = len(t)
    life = np.zeros(n, dtype=np.int64)
    edges = np.flatnonzero(np.diff(np.r_[-1, run, -1]) != 0)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if run[lo] < 0 or hi - lo < 2:
            continue
        tr = t[lo:hi]
        j = np.arange(hi - lo)
        if np.all(tr[1:] > tr[:-1]):
            # fl(t_k − t_j) grows with t_k: the last k with t_k − t_j <= w, by bisection.
            low, high = j.copy(), np.full(len(j), hi - lo - 1)
            while True:
                more = low < high
                if not more.any():
                    break
                mid = (low + high + 1) // 2
                ok = tr[mid] - tr <= window_s
                low = np.where(more & ok, mid, low)
                high = np.where(more & ~ok, mid - 1, high)
            life[lo:hi] = low - j
        else:  # not strictly growing: the first failure, lag by lag
            last = j.copy()
            going = np.ones(len(j), dtype=bool)
            for lag in range(1, hi - lo):
                k = j[:-lag] + lag
                going[:-lag] &= tr[k] - tr[:-lag] <= window_s
                going[-lag:] = False
                if not going.any():
                    break
                last[going] = j[going] + lag
            life[lo:hi] = last - j
    return life


def glr(v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Λ = ‖V‖² / (2Q) of each candidate onset (0 where Q = 0: no evidence yet)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(q > 0, (v[:, 0] ** 2 + v[:, 1] ** 2) / (2 * q), 0.0)
