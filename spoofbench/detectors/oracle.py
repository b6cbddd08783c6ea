"""``oracle``: a detector told the true attack shape and noise, reported as a bound.

DESIGN §6: the oracle gives the lower bound on delay at a given false-alarm rate, the
physical limit the other detectors' curves are drawn against. It knows the attack
family, rate, direction (or that the direction is unknown), meander period and cap, and a
noise model of the residual fitted on clean data; it does *not* know the onset. It reads
only observation frames and its constructor parameters, never ``info``.

**Why the position domain.** The displacement residual r_t = Δp^g_t − Δt·v^u_t of
:mod:`spoofbench.evidence` is a *difference* of GNSS errors (white GNSS noise makes it
MA(1), lag-one correlation ≈ −½) plus onboard dead-reckoning errors (wheel scale factor,
heading bias) that give it a per-episode mean. A gradual attack adds only d(t) − d(t−Δt)
per frame (5 cm for a 0.5 m/s ramp at 10 Hz) against ~0.4 m of per-frame noise, so a
test that treats r as white noise is weak. Sums of r telescope: the accumulated residual

    y_k = Σ_{j ≤ k} r_j = (GNSS error now − GNSS error at the anchor) − dead-reckoning error

lives in the position domain, where white GNSS noise stays white and a ramp's offset grows
linearly. The oracle models y (per axis, east and north alike) as a *local linear trend*:

    y_k = a_k + w_k,                      w ~ N(0, σ_w²)        GNSS white noise
    a_k = a_{k−1} + Δt·b_{k−1} + ξ_k,     ξ ~ N(0, q·Δt)        GNSS bias, odometry noise
    b_k = φ·b_{k−1} + ζ_k,  φ = e^{−Δt/τ_b},  b stationary N(0, σ_b²)   dead-reckoning drift

The level a is anchored (diffuse) at the first fix of every segment and after every gap
in the residual, so nothing crosses a gap it cannot see across. The drift velocity b is
what a wheel scale error or a heading bias looks like; because b is estimated from the
frames *before* a candidate onset, a ramp that starts later stands out against it.

**Fit (clean data only).** :meth:`Oracle.fit` estimates (σ_w², q, σ_b², τ_b) from the
empirical structure function of the accumulated residual on the clean tables,
D̂(L) = E[(y_{k+L} − y_k)²] over lags L within gap-free runs (pooled over axes), by
weighted non-negative least squares against the model's

    D(L) = 2σ_w² + q·LΔt + σ_b²Δt²·(L + 2 Σ_{m<L} (L − m) φ^m),

on a grid of τ_b. No labels, no truth.

**Test.** A Kalman filter for this model (one set of gains, shared by the two axes) turns y
into white innovations ν_k with variance F_k. An offset d(τ)·u from onset t0 adds
D_k = Σ_{avail j ≤ k} [d(t_j − t0) − d(t_{j−1} − t0)] to y_k; its trace in the innovations
is ρ_k·u, with ρ given by running the same filter on D (Willsky & Jones 1976):

    μ⁻_k = A_k μ_{k−1},   ρ_k = D_k − μ⁻_{a,k},   μ_k = μ⁻_k + K_k ρ_k.

The exact Gaussian log-likelihood ratio of the innovations for onset t0 and direction u is

    Λ(t0) = uᵀV − ½ Q,    V = Σ_k ρ_k ν_k / F_k,   Q = Σ_k ρ_k² / F_k.

The score is the GLR over the onset, ``max(0, max_{t0} Λ(t0))``, with a candidate onset at
every frame time inside the last ``window_s`` seconds (window-limited GLR). ``direction``
is a fixed (east, north) vector; ``"lateral"``/``"longitudinal"`` (relative to the
observed heading at the candidate onset, sign unknown: |uᵀV| − ½Q); or None, unknown,
where Λ is maximised over unit u too: ‖V‖ − ½Q.

**Why it is a bound.** Given the onset, this Λ is the Neyman–Pearson statistic of the
fitted noise model, so no test of the same frames does better against that model; not
knowing the onset costs only the GLR's maximisation over a window. Every competitor must
also learn the attack's shape, rate and direction; the oracle is handed them. Thresholds
are calibrated on clean data like every other statistic's, so model error (HDOP-scaled
noise, a Gauss–Markov bias modelled as a random walk) moves the threshold, not the FAR.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pandas as pd
from scipy.optimize import nnls

from spoofbench.attacks import ATTACKS, Attack, attack_options
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import AVAIL0, ETA0, EvidenceDetector, finish_batch
from spoofbench.episode import segment_starts
from spoofbench.errors import ConfigError, DataError
from spoofbench.evidence import raw_residuals

#: Directions relative to the observed heading at the candidate onset (sign unknown).
RELATIVE_DIRECTIONS: tuple[str, ...] = ("lateral", "longitudinal")
#: Frame kinds of the filter: a residual to measure, a fix that re-anchors the level
#: (first fix of a segment or after a gap), no fix at all.
MEASURE, ANCHOR, NO_FIX = 0, 1, 2
#: Correlation times of the drift velocity b the fit tries, in seconds.
DRIFT_TAUS_S = np.geomspace(1.0, 1e4, 33)
#: The structure function is sampled at about this many log-spaced lags.
N_LAGS = 24


@dataclass(frozen=True)
class TrendNoise:
    """The fitted local-linear-trend noise model of the accumulated residual (per axis).

    ``white`` is σ_w² (m²), ``level`` q (m²/s), ``drift`` σ_b² ((m/s)²) and ``drift_tau_s``
    τ_b (s); ``dt`` is the frame interval the fit saw.
    """

    white: float
    level: float
    drift: float
    drift_tau_s: float
    dt: float

    @staticmethod
    def _basis(lags: np.ndarray, dt: float, tau_s: float) -> np.ndarray:
        """Columns of D(L) for (σ_w², q, σ_b²) at these lags (frames)."""
        phi = math.exp(-dt / tau_s)
        drift = np.array(
            [
                lag + 2.0 * np.sum((lag - np.arange(1, lag)) * phi ** np.arange(1, lag))
                for lag in lags
            ]
        )
        return np.column_stack([np.full(len(lags), 2.0), lags * dt, drift * dt * dt])

    def structure(self, lags: np.ndarray) -> np.ndarray:
        """The model's E[(y_{k+L} − y_k)²] per axis at lags L (frames)."""
        basis = self._basis(np.asarray(lags), self.dt, self.drift_tau_s)
        return basis @ np.array([self.white, self.level, self.drift])

    @classmethod
    def fit(cls, clean: Sequence[pd.DataFrame], max_lag_s: float) -> TrendNoise:
        """Weighted NNLS of the model's structure function to the clean tables' one."""
        runs, steps = [], [np.zeros(0)]
        for obs in clean:
            r, avail, _, _ = raw_residuals(obs)
            steps.append(np.diff(obs["t"].to_numpy(float))[avail[1:]])
            edges = np.flatnonzero(np.diff(np.r_[0, avail.astype(np.int8), 0]))
            for lo, hi in zip(edges[::2], edges[1::2], strict=True):
                runs.append(np.vstack([np.zeros(2), np.cumsum(r[lo:hi], axis=0)]))
        intervals = np.concatenate(steps)
        dt = float(np.median(intervals)) if len(intervals) else 0.0
        longest = max((len(y) for y in runs), default=0)
        max_lag = min(longest // 2, int(round(max_lag_s / dt)) if dt > 0 else 0)
        if max_lag < 4:
            raise DataError(
                "oracle: cannot fit the residual noise model: the clean tables "
                f"have no gap-free run of 8 or more residuals (longest {longest} "
                "frames); give longer clean episodes"
            )
        lags = np.unique(np.round(np.geomspace(1, max_lag, N_LAGS)).astype(int))
        emp = np.array(
            [
                np.mean(
                    np.concatenate(
                        [((y[lag:] - y[:-lag]) ** 2).ravel() for y in runs if len(y) > lag]
                    )
                )
                for lag in lags
            ]
        )
        if not np.all(emp > 0):
            raise DataError(
                "oracle: the clean tables' accumulated residual does not vary; "
                "give clean episodes with real sensor noise"
            )
        best: tuple[float, np.ndarray, float] | None = None
        for tau in DRIFT_TAUS_S:
            basis = cls._basis(lags, dt, float(tau)) / emp[:, None]
            coef, resid = nnls(basis, np.ones(len(lags)))
            if best is None or resid < best[0]:
                best = (resid, coef, float(tau))
        _, (white, level, drift), tau = best
        # The filter divides by σ_w²: keep it a sliver above zero even for a perfect fit.
        white = max(float(white), 1e-6 * emp[0])
        return cls(white, float(level), float(drift), tau, dt)


class Oracle(EvidenceDetector):
    """GLR over the onset of the known attack signature in the accumulated residual."""

    name: ClassVar[str] = "oracle"
    description: ClassVar[str] = (
        "GLR/CUSUM told the true attack shape and noise, onset unknown (a bound, never ranked)"
    )
    score_kind = "statistic"
    #: ≈ ln(36 000): Lorden's bound for one false alarm per hour at 10 Hz.
    default_threshold = 10.5
    is_bound = True

    def __init__(
        self,
        env=None,
        *,
        family: str = "ramp",
        rate: float = 0.2,
        direction: str | Sequence[float] | None = "lateral",
        period_s: float = 30.0,
        cap: float | None = None,
        window_s: float = 60.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        number_option("oracle", "window_s", window_s)
        self.family = family
        self.rate = rate
        self.period_s = period_s
        self.cap = cap
        self.window_s = window_s
        self._attack = self._attack_shape(family, rate, period_s, cap)
        if direction is None or (isinstance(direction, str) and direction in RELATIVE_DIRECTIONS):
            self.direction = direction
            self._unit: np.ndarray | None = None
        else:
            self.direction = self._vector(direction)
            self._unit = np.array(self.direction) / math.hypot(*self.direction)

    @classmethod
    def params_for_attack(cls, attack: Attack) -> dict[str, Any]:
        """What the oracle is told about ``attack``: its family, rate, direction, meander
        period and cap (not its onset, nor how long it lasts)."""
        direction: Any = attack.direction
        if direction not in RELATIVE_DIRECTIONS:
            direction = attack._fixed_unit()  # bearing/random: fixed in (east, north)
        params = {
            "family": attack.family,
            "rate": attack.rate,
            "direction": direction,
            "cap": attack.cap,
        }
        if hasattr(attack, "period_s"):
            params["period_s"] = attack.period_s
        return params

    @staticmethod
    def _attack_shape(family: str, rate: float, period_s: float, cap: float | None) -> Attack:
        """The attack family's own shape (spoofbench.attacks), onset at τ = 0."""
        try:
            cls = ATTACKS.get(family)
            options = {"period_s": period_s} if "period_s" in attack_options(cls)[0] else {}
            return cls(rate, onset_s=0.0, cap=cap, **options)
        except ConfigError as exc:
            raise ConfigError(f"oracle: option family/rate/period_s/cap: {exc}") from None

    def offset(self, tau: np.ndarray) -> np.ndarray:
        """The signed offset magnitude d(τ) the oracle expects, zero until τ > 0."""
        on = tau > 0
        m = np.asarray(self._attack.magnitude(np.where(on, tau, 0.0)), dtype=float)
        if self.cap is not None:
            m = np.clip(m, -self.cap, self.cap)
        return np.where(on, m, 0.0)

    @staticmethod
    def _vector(direction: Any) -> tuple[float, float]:
        try:
            u = np.asarray(direction, dtype=float).reshape(2)
        except (TypeError, ValueError):
            u = np.full(2, np.nan)
        if isinstance(direction, str) or not np.all(np.isfinite(u)) or not u.any():
            raise ConfigError(
                f"oracle: option direction must be None, "
                f"{' or '.join(map(repr, RELATIVE_DIRECTIONS))}, or a non-zero "
                f"(east, north) vector, got {direction!r}"
            )
        return float(u[0]), float(u[1])

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, clean: Sequence[pd.DataFrame]) -> Oracle:
        super().fit(clean)
        self.noise_ = TrendNoise.fit(clean, max_lag_s=self.window_s)
        # η = W r; the oracle works on r itself (isotropic model, east/north alike).
        self.unwhitener_ = np.linalg.inv(self.normalizer_.whitener_)
        return self

    # -- the Kalman filter of the noise model (one frame; streaming and batch share it) -------
    def _filter_start(self) -> list[float]:
        """Filter state [y_e, y_n, a_e, a_n, b_e, b_n, P_aa, P_ab, P_bb] before any fix."""
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.noise_.drift]

    def _filter_step(
        self, st: list[float], dt: float, kind: int, r_e: float, r_n: float
    ) -> tuple[float, float, float, float, float, float]:
        """Advance the filter by one frame (``dt`` = 0 on a segment's first frame).

        Returns ``(φ, K_a, K_b, ν_e/F, ν_n/F, 1/F)``; the gains and 1/F are zero unless a
        residual was measured.
        """
        y_e, y_n, a_e, a_n, b_e, b_n, paa, pab, pbb = st
        noise = self.noise_
        phi = math.exp(-dt / noise.drift_tau_s)
        a_e += dt * b_e
        a_n += dt * b_n
        b_e *= phi
        b_n *= phi
        paa = paa + 2.0 * dt * pab + dt * dt * pbb + noise.level * dt
        pab = phi * (pab + dt * pbb)
        pbb = phi * phi * pbb + noise.drift * (1.0 - phi * phi)
        ka = kb = w_e = w_n = inv_f = 0.0
        if kind == MEASURE:
            y_e += r_e
            y_n += r_n
            inv_f = 1.0 / (paa + noise.white)
            ka, kb = paa * inv_f, pab * inv_f
            w_e, w_n = (y_e - a_e) * inv_f, (y_n - a_n) * inv_f
            a_e += paa * w_e
            a_n += paa * w_n
            b_e += pab * w_e
            b_n += pab * w_n
            paa, pab, pbb = paa - paa * ka, pab - pab * ka, pbb - pab * kb
        elif kind == ANCHOR:
            a_e, a_n, paa, pab = y_e, y_n, noise.white, 0.0
        st[:] = y_e, y_n, a_e, a_n, b_e, b_n, paa, pab, pbb
        return phi, ka, kb, w_e, w_n, inv_f

    def _residual(self, ev: np.ndarray) -> np.ndarray:
        """The raw residual r (east, north) of evidence rows."""
        return ev[..., ETA0] @ self.unwhitener_.T

    # -- streaming ------------------------------------------------------------------------------
    _BUFFERS: ClassVar[tuple[str, ...]] = ("_t0", "_dirs", "_off", "_d", "_mua", "_mub", "_v", "_q")

    def reset_state(self) -> None:
        super().reset_state()
        # Candidate onsets live in rows [lo, hi) of preallocated buffers, oldest first.
        self._capacity = 64
        for attr in self._BUFFERS:
            setattr(
                self,
                attr,
                np.empty((self._capacity, 2) if attr in ("_dirs", "_v") else self._capacity),
            )
        self._lo = self._hi = 0
        self._t_prev: float | None = None
        if hasattr(self, "noise_"):
            self._filter = self._filter_start()

    def _add_candidate(self, t: float, direction: np.ndarray) -> None:
        if self._hi == self._capacity:
            live = slice(self._lo, self._hi)
            size = self._hi - self._lo
            if size > self._capacity // 2:
                self._capacity *= 2
            for attr in self._BUFFERS:
                old = getattr(self, attr)
                new = np.empty((self._capacity, *old.shape[1:]))
                new[:size] = old[live]
                setattr(self, attr, new)
            self._lo, self._hi = 0, size
        i = self._hi
        self._t0[i], self._dirs[i] = t, direction
        self._off[i] = self._d[i] = self._mua[i] = self._mub[i] = self._q[i] = 0.0
        self._v[i] = 0.0
        self._hi += 1

    def _directions(self, heading: np.ndarray) -> np.ndarray:
        """Unit signature direction of onsets at these headings; zeros when unknown."""
        n = len(heading)
        if self._unit is not None:
            return np.broadcast_to(self._unit, (n, 2))
        if self.direction == "lateral":
            return np.column_stack([-np.sin(heading), np.cos(heading)])
        if self.direction == "longitudinal":
            return np.column_stack([np.cos(heading), np.sin(heading)])
        return np.zeros((n, 2))

    def _llr(self, dirs: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Log-likelihood ratio of each candidate from its sums V and Q."""
        if self._unit is None and self.direction is None:
            return np.hypot(v[:, 0], v[:, 1]) - 0.5 * q
        proj = dirs[:, 0] * v[:, 0] + dirs[:, 1] * v[:, 1]
        if self._unit is None:
            proj = np.abs(proj)
        return proj - 0.5 * q

    @staticmethod
    def _kind(avail: bool, valid: bool) -> int:
        return MEASURE if avail else ANCHOR if valid else NO_FIX

    def update(self, frame: Mapping[str, float]) -> float:
        ev = self.evidence(frame)
        t = frame["t"]
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        kind = self._kind(ev[AVAIL0] > 0, frame["gnss_valid"] > 0)
        r_e, r_n = self._residual(ev).tolist()
        phi, ka, kb, w_e, w_n, inv_f = self._filter_step(self._filter, dt, kind, r_e, r_n)
        score = 0.0
        if self._hi > self._lo:
            live = slice(self._lo, self._hi)
            off = self.offset(t - self._t0[live])
            d, mua, mub = self._d[live], self._mua[live], self._mub[live]
            if kind == MEASURE:
                d += off - self._off[live]
            self._off[live] = off
            mua += dt * mub
            mub *= phi
            rho = d - mua
            if kind == MEASURE:
                mua += ka * rho
                mub += kb * rho
                self._v[live, 0] += rho * w_e
                self._v[live, 1] += rho * w_n
                self._q[live] += rho * rho * inv_f
            elif kind == ANCHOR:
                mua[:] = d
            score = max(0.0, float(self._llr(self._dirs[live], self._v[live], self._q[live]).max()))
        self._lo += int(
            np.searchsorted(self._t0[self._lo : self._hi], t - self.window_s, side="right")
        )
        self._add_candidate(t, self._directions(np.array([frame["heading"]]))[0])
        self._t_prev = t
        return score

    # -- batch ----------------------------------------------------------------------------------
    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """Streaming's recursion run along the lag: entry k of the lag-ℓ arrays holds the
        sums of the candidate onset created at row k, as seen at row k + ℓ, so one pass
        per lag replaces one pass per row (same operations in the same order as
        streaming)."""
        ev = self.batch_evidence(obs)
        t = obs["t"].to_numpy(float)
        n = len(t)
        first = segment_starts(obs["segment"].to_numpy())
        avail = ev[:, AVAIL0] > 0
        valid = obs["gnss_valid"].to_numpy() > 0
        r = self._residual(ev).tolist()
        rows = np.empty((n, 7))  # dt, φ, K_a, K_b, ν_e/F, ν_n/F, 1/F
        st = self._filter_start()
        for i in range(n):
            if first[i]:
                st = self._filter_start()
            dt = 0.0 if first[i] else t[i] - t[i - 1]
            rows[i, 0] = dt
            rows[i, 1:] = self._filter_step(st, dt, self._kind(avail[i], valid[i]), *r[i])
        dt_r, phi_r, ka_r, kb_r = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
        w_r, invf_r = rows[:, 4:6], rows[:, 6]
        measure = avail.astype(float)
        anchor = ~avail & valid
        # Candidate k is live at row k + ℓ while in its segment and its onset is no older
        # than the window at row k + ℓ − 1 (streaming drops it after that row).
        max_lag = np.empty(n, dtype=int)
        bounds = np.r_[np.flatnonzero(first), n]
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            ts = t[lo:hi]
            last = np.minimum(np.searchsorted(ts, ts + self.window_s, side="left"), hi - lo - 1)
            max_lag[lo:hi] = last - np.arange(hi - lo)
        dirs = self._directions(obs["heading"].to_numpy(float))
        best = np.zeros(n)
        off, d, mua, mub, q = (np.zeros(n) for _ in range(5))
        v = np.zeros((n, 2))
        # The same operations, in the same order, as streaming's update (adding an exact
        # zero where streaming skips a step); arrays shrink to the n − ℓ live entries.
        for lag in range(1, int(max_lag.max(initial=0)) + 1):
            m = n - lag
            i = slice(lag, n)
            off_new = self.offset(t[i] - t[:m])
            d = d[:m] + (off_new - off[:m]) * measure[i]
            off = off_new
            mub = mub[:m]
            mua = mua[:m] + dt_r[i] * mub
            mub = mub * phi_r[i]
            rho = d - mua
            mua = np.where(anchor[i], d, mua + ka_r[i] * rho)
            mub = mub + kb_r[i] * rho
            v = v[:m] + rho[:, None] * w_r[i]
            q = q[:m] + rho * rho * invf_r[i]
            np.maximum(best[i], self._llr(dirs[:m], v, q), out=best[i], where=max_lag[:m] >= lag)
        return finish_batch(self, best)
