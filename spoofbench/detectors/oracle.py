"""``oracle``: a detector told the true attack shape and noise, reported as a bound.

DESIGN §6: the oracle gives the lower bound on delay at a given false-alarm rate, the
physical limit the other detectors' curves are drawn against. It knows the attack
family, rate, direction (or that the direction is unknown), meander period and cap, and
it uses the residual covariance Σ fitted on clean data; it does *not* know the onset. It
reads only observation frames and its constructor parameters, never ``info``.

An attack offset d(τ) (τ = time since onset) moves every GNSS fix, so the displacement
residual of the interval (t_{j−1}, t_j] gains the mean
``Δd_j = d(t_j − t0) − d(t_{j−1} − t0)``: constant for a ramp, growing linearly for a
drift, an oscillation for a meander, one spike for a step (DESIGN §4). d(τ) is the
family's own ``magnitude`` from :mod:`spoofbench.attacks` (so plugin families work too),
clipped at ``cap``. With the whitener W = (Σ + εI)^{-1/2} and the unit direction u, the
whitened mean is ``m_j = Δd_j W u`` and the Gaussian log-likelihood ratio of the
whitened residuals for a candidate onset t0 is

    Λ(t0) = Σ_j [ m_jᵀ η_j − ½ ‖m_j‖² ] = (W u)ᵀ V − ½ ‖W u‖² Q,
    V = Σ_j Δd_j η_j,   Q = Σ_j Δd_j².

The score is the GLR over the onset, ``max(0, max_{t0} Λ(t0))``, with a candidate onset
at every frame time inside the last ``window_s`` seconds (a window-limited GLR; for a
ramp it equals Page's CUSUM while the attack is younger than the window). ``direction``
is a fixed (east, north) vector; ``"lateral"``/``"longitudinal"`` (relative to the
observed heading at the candidate onset, sign unknown: |(W u)ᵀ V|); or None, unknown,
where Λ is maximised over u too: ``c ‖V‖ − ½ c² Q`` with ``c = √det W``.

The model treats η as white; it is not quite (differenced white GNSS noise makes it
MA(1)), which only makes Λ conservative under H0. Thresholds are calibrated anyway.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from spoofbench.attacks import ATTACKS, Attack, attack_options
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import AVAIL0, ETA0, EvidenceDetector, finish_batch
from spoofbench.episode import segment_starts
from spoofbench.errors import ConfigError

#: Directions relative to the observed heading at the candidate onset (sign unknown).
RELATIVE_DIRECTIONS: tuple[str, ...] = ("lateral", "longitudinal")


class Oracle(EvidenceDetector):
    """GLR over the onset of the known attack signature in the whitened residual."""

    name: ClassVar[str] = "oracle"
    description: ClassVar[str] = ("GLR/CUSUM told the true attack shape and noise, onset "
                                  "unknown (a bound, never ranked)")
    score_kind = "statistic"
    #: ≈ ln(36 000): Lorden's bound for one false alarm per hour at 10 Hz.
    default_threshold = 10.5
    is_bound = True

    def __init__(self, env=None, *, family: str = "ramp", rate: float = 0.2,
                 direction: str | Sequence[float] | None = "lateral", period_s: float = 30.0,
                 cap: float | None = None, window_s: float = 60.0, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        number_option("oracle", "window_s", window_s)
        self.family = family
        self.rate = rate
        self.period_s = period_s
        self.cap = cap
        self.window_s = window_s
        self._attack = self._attack_shape(family, rate, period_s, cap)
        if direction is None or (isinstance(direction, str)
                                 and direction in RELATIVE_DIRECTIONS):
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
        params = {"family": attack.family, "rate": attack.rate, "direction": direction,
                  "cap": attack.cap}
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
            raise ConfigError(f"oracle: option direction must be None, "
                              f"{' or '.join(map(repr, RELATIVE_DIRECTIONS))}, or a non-zero "
                              f"(east, north) vector, got {direction!r}")
        return float(u[0]), float(u[1])

    def fit(self, clean: Sequence[pd.DataFrame]) -> Oracle:
        super().fit(clean)
        w = self.normalizer_.whitener_
        self.gain_ = math.sqrt(abs(np.linalg.det(w)))
        return self

    def reset_state(self) -> None:
        super().reset_state()
        # Candidate onsets live in rows [lo, hi) of preallocated buffers, oldest first.
        self._capacity = 64
        self._t0 = np.empty(self._capacity)
        self._dirs = np.empty((self._capacity, 2))
        self._v = np.empty((self._capacity, 2))
        self._q = np.empty(self._capacity)
        self._lo = self._hi = 0
        self._t_prev: float | None = None

    def _add_candidate(self, t: float, direction: np.ndarray) -> None:
        if self._hi == self._capacity:
            live = slice(self._lo, self._hi)
            size = self._hi - self._lo
            if size > self._capacity // 2:
                self._capacity *= 2
            for attr in ("_t0", "_dirs", "_v", "_q"):
                old = getattr(self, attr)
                new = np.empty((self._capacity, *old.shape[1:]))
                new[:size] = old[live]
                setattr(self, attr, new)
            self._lo, self._hi = 0, size
        i = self._hi
        self._t0[i], self._dirs[i], self._v[i], self._q[i] = t, direction, 0.0, 0.0
        self._hi += 1

    def _directions(self, heading: np.ndarray) -> np.ndarray:
        """Whitened signature direction (not unit) of onsets at these headings; zeros when
        the direction is unknown."""
        n = len(heading)
        if self._unit is not None:
            u = np.broadcast_to(self._unit, (n, 2))
        elif self.direction == "lateral":
            u = np.column_stack([-np.sin(heading), np.cos(heading)])
        elif self.direction == "longitudinal":
            u = np.column_stack([np.cos(heading), np.sin(heading)])
        else:
            return np.zeros((n, 2))
        return u @ self.normalizer_.whitener_.T

    def _steps(self, t: float | np.ndarray, t_prev: float | np.ndarray, t0: np.ndarray
               ) -> np.ndarray:
        """Signature s of the interval (t_prev, t] for candidate onsets t0."""
        return self.offset(t - t0) - self.offset(t_prev - t0)

    def _llr(self, dirs: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Log-likelihood ratio of each candidate from its sums V = Σ s η and Q = Σ s²."""
        if self._unit is None and self.direction is None:
            return self.gain_ * np.hypot(v[:, 0], v[:, 1]) - 0.5 * self.gain_ ** 2 * q
        proj = np.einsum("ij,ij->i", dirs, v)
        if self._unit is None:
            proj = np.abs(proj)
        return proj - 0.5 * np.einsum("ij,ij->i", dirs, dirs) * q

    def update(self, frame: Mapping[str, float]) -> float:
        ev = self.evidence(frame)
        t = frame["t"]
        score = 0.0
        live = slice(self._lo, self._hi)
        if self._t_prev is not None and self._hi > self._lo:
            s = self._steps(t, self._t_prev, self._t0[live])
            v, q = self._v[live], self._q[live]
            if ev[AVAIL0] > 0:
                v += s[:, None] * ev[ETA0][None, :]
                q += s * s
            score = max(0.0, float(self._llr(self._dirs[live], v, q).max()))
        self._lo += int(np.searchsorted(self._t0[live], t - self.window_s, side="right"))
        self._add_candidate(t, self._directions(np.array([frame["heading"]]))[0])
        self._t_prev = t
        return score

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """Streaming's recursion run along the lag: column ℓ holds, for every row i, the
        sums of the candidate onset created ``ℓ`` rows earlier, so one pass per lag
        replaces one pass per row (same additions in the same order as streaming)."""
        ev = self.batch_evidence(obs)
        t = obs["t"].to_numpy(float)
        n = len(t)
        first = segment_starts(obs["segment"].to_numpy())
        start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
        avail = ev[:, AVAIL0] > 0
        eta = ev[:, ETA0]
        dirs = self._directions(obs["heading"].to_numpy(float))
        best = np.zeros(n)
        v = np.zeros((n, 2))
        q = np.zeros(n)
        for lag in range(1, n):
            i, before, k = slice(lag, n), slice(lag - 1, n - 1), slice(0, n - lag)
            live = (np.arange(n - lag) >= start[i]) & (t[before] - t[k] < self.window_s)
            if not live.any():
                break
            s = self._steps(t[i], t[before], t[k])
            v_prev = np.zeros((n - lag, 2)) if lag == 1 else v[before]
            q_prev = np.zeros(n - lag) if lag == 1 else q[before]
            ok = avail[i]
            v_new = np.where(ok[:, None], v_prev + s[:, None] * eta[i], v_prev)
            q_new = np.where(ok, q_prev + s * s, q_prev)
            v[i], q[i] = v_new, q_new
            llr = self._llr(dirs[k], v_new, q_new)
            best[i] = np.where(live, np.maximum(best[i], llr), best[i])
        return finish_batch(self, best)
