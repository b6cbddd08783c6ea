"""``oracle``: a detector told the true attack shape and noise, reported as a bound.

docs/scoring.md, 'The bound': the oracle gives the lower bound on delay at a given
false-alarm rate, the physical limit the other detectors' curves are drawn against. It
knows the attack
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
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np
import pandas as pd

from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import AVAIL0, ETA0, EvidenceDetector, finish_batch
from spoofbench.episode import segment_starts
from spoofbench.errors import ConfigError, DataError
from spoofbench.evidence import FEATURES, raw_residuals

if TYPE_CHECKING:  # the attacks (and the sensor models they use) load when an oracle is made
    from spoofbench.attacks import Attack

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
        from scipy.optimize import nnls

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
        from spoofbench.attacks import ATTACKS, attack_options

        try:
            cls = ATTACKS.get(family)
            options = {"period_s": period_s} if "period_s" in attack_options(cls)[0] else {}
            return cls(rate, onset_s=0.0, cap=cap, **options)
        except ConfigError as exc:
            raise ConfigError(f"oracle: option family/rate/period_s/cap: {exc}") from None

    def offset(self, tau: np.ndarray) -> np.ndarray:
        """The signed offset magnitude d(τ) the oracle expects, zero until τ > 0."""
        on = tau > 0
        return np.where(on, self._onset_offset(np.where(on, tau, 0.0)), 0.0)

    def _onset_offset(self, tau: np.ndarray) -> np.ndarray:
        """:meth:`offset` where every τ is > 0 (the batch path's case: time increases)."""
        m = np.asarray(self._attack.magnitude(tau), dtype=float)
        return m if self.cap is None else np.clip(m, -self.cap, self.cap)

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

    def _filter_rows(
        self, st: list[float], frames: Iterable[tuple[bool, float, int, float, float]]
    ) -> list[tuple[float, ...]]:
        """Advance the filter over frames ``(start, Δt, kind, r_e, r_n)`` (``start``
        restarts it, with Δt = 0) and return each frame's coefficients of the candidates'
        recursion, in :class:`Row` order. Streaming passes one frame, batch all of them."""
        noise = self.noise_
        tau, level, drift, white = noise.drift_tau_s, noise.level, noise.drift, noise.white
        y_e, y_n, a_e, a_n, b_e, b_n, paa, pab, pbb = st
        out = []
        for start, dt, kind, r_e, r_n in frames:
            if start:
                y_e, y_n, a_e, a_n, b_e, b_n, paa, pab, pbb = self._filter_start()
            phi = math.exp(-dt / tau)
            a_e += dt * b_e
            a_n += dt * b_n
            b_e *= phi
            b_n *= phi
            paa = paa + 2.0 * dt * pab + dt * dt * pbb + level * dt
            pab = phi * (pab + dt * pbb)
            pbb = phi * phi * pbb + drift * (1.0 - phi * phi)
            if kind == MEASURE:
                y_e += r_e
                y_n += r_n
                inv_f = 1.0 / (paa + white)
                ka, kb = paa * inv_f, pab * inv_f
                w_e, w_n = (y_e - a_e) * inv_f, (y_n - a_n) * inv_f
                a_e += paa * w_e
                a_n += paa * w_n
                b_e += pab * w_e
                b_n += pab * w_n
                paa, pab, pbb = paa - paa * ka, pab - pab * ka, pbb - pab * kb
                out.append((dt, phi, 1.0 - ka, kb, w_e, w_n, 0.5 * inv_f, 1.0))
                continue
            if kind == ANCHOR:
                a_e, a_n, paa, pab = y_e, y_n, white, 0.0
            out.append((dt, phi, float(kind == NO_FIX), 0.0, 0.0, 0.0, 0.0, 0.0))
        st[:] = y_e, y_n, a_e, a_n, b_e, b_n, paa, pab, pbb
        return out

    def _residual(self, ev: np.ndarray) -> np.ndarray:
        """The raw residual r (east, north) of evidence rows."""
        return ev[..., ETA0] @ self.unwhitener_.T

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

    @staticmethod
    def _kind(avail: bool, valid: bool) -> int:
        return MEASURE if avail else ANCHOR if valid else NO_FIX

    # -- streaming ------------------------------------------------------------------------------
    def reset_state(self) -> None:
        super().reset_state()
        self._cands = _Candidates()
        self._t_prev: float | None = None
        if hasattr(self, "noise_"):
            self._filter = self._filter_start()

    def update(self, frame: Mapping[str, float]) -> float:
        ev = self.evidence(frame)
        t = frame["t"]
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        kind = self._kind(ev[AVAIL0] > 0, frame["gnss_valid"] > 0)
        r_e, r_n = self._residual(ev).tolist()
        row = Row(*self._filter_rows(self._filter, [(False, dt, kind, r_e, r_n)])[0])
        cands = self._cands
        score = 0.0
        if len(cands):
            live = cands.live()
            off = self.offset(t - cands.t0[live])
            inc = (off - cands.off[live]) * row.measure
            cands.off[live] = off
            cross_n = None
            if self._unit is not None:
                cross = self._unit[0] * row.w_e + self._unit[1] * row.w_n
            elif self.direction is None:
                cross, cross_n = row.w_e, row.w_n
            else:
                dirs = cands.dirs(live)
                cross = dirs[0] * row.w_e + dirs[1] * row.w_n
            llr = self._advance(cands.sums(live), inc, row, cross, cross_n)
            score = max(0.0, float(llr.max()))
        cands.drop_before(t - self.window_s)
        cands.add(t, self._directions(np.array([frame["heading"]]))[0])
        self._t_prev = t
        return score

    def _advance(
        self, sums: _Sums, inc: np.ndarray, row: Row, cross: Any, cross_n: Any = None
    ) -> np.ndarray:
        """Advance candidates' sums by one frame and return their log-likelihood ratios.

        Per candidate, with e = D − μ_a (the signature's filter error), the signature's
        increment ΔD and the frame's coefficients ``row`` (scalars, or one entry per
        candidate; only Δt, φ, keep, K_b and 1/2F are read):

            ρ = e + ΔD − Δt·μ_b,   μ_b ← φ·μ_b + K_b·ρ,   e ← keep·ρ,
            P ← P + ρ·(u·ν/F),     H ← H + ρ²/(2F),       Λ = ±P − H

        (keep = 1 − K_a on a measured residual, 0 at an anchor, 1 without a fix; ν/F, 1/F
        and K_b are zero unless measured). ``cross`` is u·ν/F, so P = uᵀV and H = Q/2 of
        the module docstring; with the direction unknown, ``cross`` and ``cross_n`` are
        ν/F itself, V = (P, P_n) and Λ = ‖V‖ − H. Streaming and batch run this one
        function, so they differ only by the rounding of the evidence they read (~1e-15).
        """
        e, mub, p, p_n, half_q = sums
        rho = e + inc
        rho -= row.dt * mub
        mub *= row.phi
        mub += row.kb * rho
        np.multiply(row.keep, rho, out=e)
        p += rho * cross
        if cross_n is not None:
            p_n += rho * cross_n
        half_q += rho * rho * row.half_inv_f
        if cross_n is not None:
            return np.hypot(p, p_n) - half_q
        if self._unit is None:
            return np.abs(p) - half_q
        return p - half_q

    # -- batch ----------------------------------------------------------------------------------
    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """Streaming's recursion run along the lag: entry k of the lag-ℓ arrays holds the
        sums of the candidate onset created at row k, as seen at row k + ℓ, so one pass
        per lag replaces one pass per row (the same :meth:`_advance` as streaming, on
        arrays). The filter runs once over the table on plain floats; the offsets and
        direction products are computed for blocks of lags small enough to stay in cache.
        """
        self._require_fitted()
        self.begin_episode()
        r, avail, _, _ = raw_residuals(obs)
        # η exactly as the evidence computes it, then back to r (as streaming does).
        r = self._residual(_eta_columns(self.normalizer_.transform(r)))
        t = obs["t"].to_numpy(float)
        n = len(t)
        first = segment_starts(obs["segment"].to_numpy())
        valid = obs["gnss_valid"].to_numpy() > 0
        dt = np.zeros(n)
        dt[1:] = np.where(first[1:], 0.0, np.diff(t))
        kind = np.where(avail, MEASURE, np.where(valid, ANCHOR, NO_FIX))
        frames = zip(first.tolist(), dt.tolist(), kind.tolist(), *r.T.tolist(), strict=True)
        table = np.array(self._filter_rows(self._filter_start(), frames), dtype=float)
        rows = Row(*(np.ascontiguousarray(c) for c in table.reshape(n, len(Row._fields)).T))
        # Candidate k is live at row k + ℓ while in its segment and its onset is no older
        # than the window at row k + ℓ − 1 (streaming drops it after that row).
        max_lag = np.empty(n, dtype=int)
        bounds = np.r_[np.flatnonzero(first), n]
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            ts = t[lo:hi]
            last = np.minimum(np.searchsorted(ts, ts + self.window_s, side="left"), hi - lo - 1)
            max_lag[lo:hi] = last - np.arange(hi - lo)
        longest = int(max_lag.max(initial=0))
        # A candidate is dropped after lag max_lag (it may stay in the shrinking arrays):
        # H = +∞ from then on makes its Λ = −∞, so the running maximum ignores it. Sorted
        # by that lag, the candidates that die at each lag are one run.
        by_death = np.argsort(max_lag, kind="stable")
        deaths = np.searchsorted(max_lag[by_death], np.arange(longest + 2)).tolist()
        dir_e, dir_n = np.ascontiguousarray(self._directions(obs["heading"].to_numpy(float)).T)
        relative = self._unit is None and self.direction is not None
        best = np.zeros(n)
        sums = _Sums(*(np.zeros(n) for _ in _Sums._fields))
        # Rows padded past the table's end (the entries that read them are never live).
        t_pad = np.concatenate([t, np.full(longest + 1, t[-1] if n else 0.0)])
        meas_pad, we_pad, wn_pad = (
            np.concatenate([x, np.zeros(longest + 1)]) for x in (rows.measure, rows.w_e, rows.w_n)
        )
        uw = self._unit[0] * rows.w_e + self._unit[1] * rows.w_n if self._unit is not None else None
        # Row ℓ of these views is the padded column from row ℓ on: entry [ℓ, k] is row k + ℓ.
        t_at, meas_at, we_at, wn_at = (_shifted(x, n) for x in (t_pad, meas_pad, we_pad, wn_pad))
        # Where time increases inside segments every live τ is > 0 (the entries that are
        # not live do not matter), so the offset needs no test of τ.
        increasing = bool(np.all((np.diff(t) > 0) | first[1:]))
        offset = self._onset_offset if increasing else self.offset
        block = max(1, min(longest, _BLOCK_ELEMENTS // max(n, 1)))
        read = rows._replace(w_e=None, w_n=None, measure=None)  # what _advance reads
        off_prev = np.zeros(n)
        for lag0 in range(1, longest + 1, block):
            lags = range(lag0, min(lag0 + block, longest + 1))
            at = slice(lag0, lags.stop)
            off = offset(t_at[at] - t)
            inc = np.empty_like(off)
            np.subtract(off[0], off_prev, out=inc[0])
            np.subtract(off[1:], off[:-1], out=inc[1:])
            inc *= meas_at[at]
            off_prev = off[-1]
            if relative:
                cross = dir_e * we_at[at] + dir_n * wn_at[at]
            for j, lag in enumerate(lags):
                m = n - lag
                i = slice(lag, n)
                if deaths[lag] > deaths[lag - 1]:
                    dying = by_death[deaths[lag - 1] : deaths[lag]]
                    sums.half_q[dying[dying < m]] = np.inf
                if uw is not None:
                    c, c_n = uw[i], None
                elif relative:
                    c, c_n = cross[j, :m], None
                else:
                    c, c_n = rows.w_e[i], rows.w_n[i]
                row = Row(*(None if c is None else c[i] for c in read))
                llr = self._advance(_Sums(*(x[:m] for x in sums)), inc[j, :m], row, c, c_n)
                np.maximum(best[i], llr, out=best[i])
        return finish_batch(self, best)


def _shifted(x: np.ndarray, n: int) -> np.ndarray:
    """The view whose row ℓ is ``x[ℓ : ℓ + n]`` (no copy)."""
    return np.lib.stride_tricks.sliding_window_view(x, n)


def _eta_columns(eta0: np.ndarray) -> np.ndarray:
    """η⁽⁰⁾ in an evidence matrix (other features zero), the layout
    :meth:`Oracle._residual` reads, so r comes back with the very same operations."""
    ev = np.zeros((len(eta0), len(FEATURES)))
    ev[:, ETA0] = eta0
    return ev


#: Elements per block of lags whose offsets the batch path computes at once.
_BLOCK_ELEMENTS = 1 << 15


class Row(NamedTuple):
    """One frame's coefficients of the candidates' recursion (:meth:`Oracle._advance`):
    Δt, φ, keep, K_b, ν_e/F, ν_n/F, 1/(2F), and 1.0 where a residual was measured."""

    dt: Any
    phi: Any
    keep: Any
    kb: Any
    w_e: Any
    w_n: Any
    half_inv_f: Any
    measure: Any


class _Sums(NamedTuple):
    """A candidate set's recursion state: e, μ_b, P (or V_e), V_n, H (arrays)."""

    e: np.ndarray
    mub: np.ndarray
    p: np.ndarray
    p_n: np.ndarray
    half_q: np.ndarray


class _Candidates:
    """Streaming's candidate onsets, oldest first, in columns [lo, hi) of one growing
    buffer whose rows are the onset time, the direction (east, north), the last offset and
    the :class:`_Sums`."""

    T0, DIR, OFF, SUMS = 0, slice(1, 3), 3, slice(4, 4 + len(_Sums._fields))

    def __init__(self, capacity: int = 64) -> None:
        self.buf = np.empty((4 + len(_Sums._fields), capacity))
        self.lo = self.hi = 0

    def __len__(self) -> int:
        return self.hi - self.lo

    def live(self) -> slice:
        return slice(self.lo, self.hi)

    @property
    def t0(self) -> np.ndarray:
        return self.buf[self.T0]

    @property
    def off(self) -> np.ndarray:
        return self.buf[self.OFF]

    def dirs(self, live: slice) -> np.ndarray:
        return self.buf[self.DIR, live]

    def sums(self, live: slice) -> _Sums:
        return _Sums(*self.buf[self.SUMS, live])

    def drop_before(self, t_min: float) -> None:
        """Drop the candidates with onset at or before ``t_min`` (out of the window)."""
        self.lo += int(np.searchsorted(self.t0[self.lo : self.hi], t_min, side="right"))

    def add(self, t: float, direction: np.ndarray) -> None:
        """A new candidate onset at ``t`` with zero sums."""
        capacity = self.buf.shape[1]
        if self.hi == capacity:
            size = len(self)
            new = np.empty((len(self.buf), 2 * capacity if size > capacity // 2 else capacity))
            new[:, :size] = self.buf[:, self.live()]
            self.buf, self.lo, self.hi = new, 0, size
        column = self.buf[:, self.hi]
        column[:] = 0.0
        column[self.T0], column[self.DIR] = t, direction
        self.hi += 1
