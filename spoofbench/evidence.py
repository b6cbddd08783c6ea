"""GNSS–motion residual evidence (paper Eqs. 2–8), shared by every residual detector.

The residual compares the displacement between consecutive GNSS fixes with the
displacement the onboard motion sensors imply over the same interval:

    r_t = Δp^g_t − Δt · v^u_t,      v^u_t = s_t [cos ψ_t, sin ψ_t]

in the east/north frame of the fixes (speed and heading averaged over the interval, which
removes the first-order error of a turning car). ``η_t = (Σ + εI)^{-1/2} r_t`` whitens
it with Σ estimated on normal reference data, and ``η^(1) = Δη``, ``η^(2) = Δ²η`` are its
within-segment differences. Wherever a quantity needs a frame that is missing (the first
frame of a segment, an invalid fix) it is zero and flagged unavailable: nothing crosses a
segment boundary.

There is one batch implementation (:func:`compute_evidence`, vectorised over an episode)
and one streaming implementation (:class:`EvidenceStream`, one frame at a time for the
gym wrappers); the tests hold them equal.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.episode import segment_starts
from spoofbench.errors import DataError

#: Names of the per-frame evidence features, in the order of :func:`compute_evidence`'s
#: matrix. ``acc_norm`` is the absolute-consistency cue (docs/avgps-facts.md, 'The
#: absolute-consistency cue'): the norm of a leaky per-segment sum of η, which keeps a
#: frozen or jumped fix visible after the jump.
FEATURES: tuple[str, ...] = (
    "eta0_e",
    "eta0_n",
    "eta0_norm",
    "eta1_e",
    "eta1_n",
    "eta1_norm",
    "eta2_e",
    "eta2_n",
    "eta2_norm",
    "r_norm",
    "gnss_disp",
    "motion_disp",
    "acc_norm",
    "avail0",
    "avail1",
    "avail2",
)


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _interval_motion(speed0, speed1, head0, head1, dt):
    """Onboard displacement over one interval (mean speed along the mean heading)."""
    s = 0.5 * (speed0 + speed1)
    psi = head0 + 0.5 * _wrap(head1 - head0)
    return dt * s * np.cos(psi), dt * s * np.sin(psi)


def raw_residuals(obs: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(r, available, gnss_disp, motion_disp)``; r is ``(n, 2)``, zero if unavailable."""
    t = obs["t"].to_numpy(float)
    e, n = obs["gnss_e"].to_numpy(float), obs["gnss_n"].to_numpy(float)
    valid = obs["gnss_valid"].to_numpy() > 0
    spd, psi = obs["speed"].to_numpy(float), obs["heading"].to_numpy(float)
    first = segment_starts(obs["segment"].to_numpy())
    avail = np.zeros(len(obs), dtype=bool)
    avail[1:] = ~first[1:] & valid[1:] & valid[:-1]
    r = np.zeros((len(obs), 2))
    gd = np.zeros(len(obs))
    md = np.zeros(len(obs))
    if len(obs) > 1:
        de, dn = np.diff(e), np.diff(n)
        me, mn = _interval_motion(spd[:-1], spd[1:], psi[:-1], psi[1:], np.diff(t))
        ok = avail[1:]
        r[1:, 0] = np.where(ok, de - me, 0.0)
        r[1:, 1] = np.where(ok, dn - mn, 0.0)
        gd[1:] = np.where(ok, np.hypot(de, dn), 0.0)
        md[1:] = np.where(ok, np.hypot(me, mn), 0.0)
    return r, avail, gd, md


def doppler_residuals(obs: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The GNSS position against the GNSS's own Doppler velocity, frame to frame:
    r_k = (g_k − g_{k−1}) − Δt·(v_k + v_{k−1})/2 per axis, v = gnss_speed·(cos, sin)(gnss_course)
    (the ``doppler`` detector's residual and the learned detectors' Doppler cue).

    ``(r, available, fix)`` of a table: r is ``(n, 2)`` (zero where unavailable),
    ``available`` marks frames with a residual against the previous frame, ``fix`` frames
    with a valid fix and a finite Doppler velocity (a run's anchor is a fix that is not
    available)."""
    n = len(obs)
    if not all(c in obs for c in ("gnss_speed", "gnss_course")):
        return np.zeros((n, 2)), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    t = obs["t"].to_numpy(float)
    e, north = obs["gnss_e"].to_numpy(float), obs["gnss_n"].to_numpy(float)
    s, c = obs["gnss_speed"].to_numpy(float), obs["gnss_course"].to_numpy(float)
    with np.errstate(invalid="ignore"):
        fix = (obs["gnss_valid"].to_numpy() > 0) & np.isfinite(e + north + s + c)
    first = segment_starts(obs["segment"].to_numpy())
    avail = np.zeros(n, dtype=bool)
    avail[1:] = ~first[1:] & fix[1:] & fix[:-1]
    r = np.zeros((n, 2))
    if n > 1:
        ve, vn = s * np.cos(c), s * np.sin(c)
        dt = np.diff(t)
        ok = avail[1:]
        with np.errstate(invalid="ignore"):
            r[1:, 0] = np.where(ok, (e[1:] - e[:-1]) - dt * (ve[1:] + ve[:-1]) / 2, 0.0)
            r[1:, 1] = np.where(ok, (north[1:] - north[:-1]) - dt * (vn[1:] + vn[:-1]) / 2, 0.0)
    return r, avail, fix


#: Time constant (s) of the leaky sum of the Doppler residual (the learned Doppler cue):
#: a truthful-velocity spoofer's ramp at c m/s adds c·Δt per frame, which the sum holds
#: at about c·τ against the fix's white noise.
DOPPLER_TAU_S = 10.0
#: The Doppler cue's columns: the leaky sum (east, north) and its norm.
DOPPLER_FEATURES: tuple[str, ...] = ("dop_acc_e", "dop_acc_n", "dop_acc_norm")


def doppler_features(obs: pd.DataFrame) -> np.ndarray:
    """``(n, 3)``: the leaky per-segment sum of :func:`doppler_residuals` (time constant
    :data:`DOPPLER_TAU_S`, restarted at each segment) and its norm; 0 where the data
    have no Doppler velocity (AV-GPS)."""
    r, _, _ = doppler_residuals(obs)
    t = obs["t"].to_numpy(float)
    first = segment_starts(obs["segment"].to_numpy())
    decay = np.ones(len(obs))
    decay[1:] = np.exp(-np.diff(t) / DOPPLER_TAU_S)
    acc = np.zeros((len(obs), 2))
    run = np.zeros(2)
    for i in range(len(obs)):
        run = r[i] if first[i] else decay[i] * run + r[i]
        acc[i] = run
    return np.column_stack([acc, np.hypot(acc[:, 0], acc[:, 1])])


#: One frame's fix for the Doppler residual: ``(t, e, n, v_e, v_n)``.
DopplerFix = tuple[float, float, float, float, float]


def doppler_fix(frame: Mapping[str, Any]) -> DopplerFix | None:
    """``(t, e, n, v_e, v_n)`` of a frame with a valid fix and a finite Doppler velocity,
    else ``None`` (the streaming form of :func:`doppler_residuals`' ``fix``)."""
    speed, course = frame.get("gnss_speed"), frame.get("gnss_course")
    if speed is None or course is None or not frame["gnss_valid"] > 0:
        return None
    if not math.isfinite(frame["gnss_e"] + frame["gnss_n"] + speed + course):
        return None
    return (
        float(frame["t"]),
        float(frame["gnss_e"]),
        float(frame["gnss_n"]),
        float(speed * np.cos(course)),
        float(speed * np.sin(course)),
    )


def doppler_residual(prev: DopplerFix, now: DopplerFix) -> np.ndarray:
    """One frame's :func:`doppler_residuals` row from two consecutive fixes."""
    dt = now[0] - prev[0]
    return np.array(
        [
            (now[1] - prev[1]) - dt * (now[3] + prev[3]) / 2,
            (now[2] - prev[2]) - dt * (now[4] + prev[4]) / 2,
        ]
    )


class DopplerStream:
    """Streaming twin of :func:`doppler_features`: one frame in, the same row out."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[object, float, DopplerFix | None] | None = None  # segment, t, fix
        self._acc = np.zeros(2)

    def update(self, frame: Mapping[str, Any]) -> np.ndarray:
        t, segment, now = float(frame["t"]), frame["segment"], doppler_fix(frame)
        prev = self._prev
        if prev is None or segment != prev[0]:
            acc = np.zeros(2)
        else:
            _, t0, fix0 = prev
            r = doppler_residual(fix0, now) if now is not None and fix0 is not None else 0.0
            acc = np.exp(-(t - t0) / DOPPLER_TAU_S) * self._acc + r
        self._prev, self._acc = (segment, t, now), acc
        return np.array([acc[0], acc[1], np.hypot(acc[0], acc[1])])


@dataclass
class ResidualNormalizer:
    """Estimates Σ on normal reference data and whitens residuals with (Σ + εI)^{-1/2}.

    scikit-learn style: :meth:`fit` learns ``sigma_`` and ``whitener_``; nothing else
    is learned, so a fitted normalizer can be stored in a checkpoint as two matrices.
    """

    eps: float = 1e-6
    sigma_: np.ndarray | None = field(default=None, repr=False)
    whitener_: np.ndarray | None = field(default=None, repr=False)

    def fit(self, frames: Iterable[pd.DataFrame]) -> ResidualNormalizer:
        """Fit on clean observation tables (never on attacked or labelled rows)."""
        chunks = []
        for obs in frames:
            r, avail, _, _ = raw_residuals(obs)
            chunks.append(r[avail])
        data = np.concatenate(chunks) if chunks else np.zeros((0, 2))
        if len(data) < 3:
            raise DataError(
                "cannot estimate the residual covariance Σ: fewer than 3 "
                "usable frames of normal reference data; give longer episodes"
            )
        return self.set_sigma(np.cov(data, rowvar=False))

    def set_sigma(self, sigma: np.ndarray) -> ResidualNormalizer:
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != (2, 2) or not np.isfinite(sigma).all():
            # eigh would return NaNs (or raise LinAlgError) and every score would be NaN
            raise DataError(
                f"residual covariance Σ must be a finite 2×2 matrix, got "
                f"{' '.join(np.array2string(sigma, precision=3).split())}; the normal "
                "reference data hold positions or times too large for float64 (give "
                "metres in a local east/north frame and seconds)"
            )
        w, v = np.linalg.eigh(sigma + self.eps * np.eye(2))
        if np.any(w <= 0):
            raise DataError("residual covariance Σ is not positive definite")
        self.sigma_ = sigma
        self.whitener_ = (v / np.sqrt(w)) @ v.T
        return self

    def transform(self, r: np.ndarray) -> np.ndarray:
        if self.whitener_ is None:
            raise DataError("ResidualNormalizer is not fitted; call fit() on clean episodes")
        return r @ self.whitener_.T


def _overflow(rows: np.ndarray) -> DataError:
    """The one-line error for evidence that float64 cannot hold (never a silent inf)."""
    shown = ", ".join(str(int(r)) for r in rows[:5])
    more = f" (+{len(rows) - 5} more)" if len(rows) > 5 else ""
    return DataError(
        f"evidence overflows float64 at row {shown}{more}: columns gnss_e/gnss_n or t hold "
        "values too large to difference (e.g. 1e300); give positions in metres in a "
        "local east/north frame and times in seconds"
    )


def compute_evidence(
    obs: pd.DataFrame, normalizer: ResidualNormalizer, leak: float = 0.95
) -> np.ndarray:
    """The ``(n, len(FEATURES))`` evidence matrix of one observation table (batch path).

    Finite on every valid episode of physical size; positions or times so large that
    their differences overflow raise :class:`DataError` instead of scoring an inf."""
    r, a0, gd, md = raw_residuals(obs)
    eta0 = normalizer.transform(r)
    first = segment_starts(obs["segment"].to_numpy())
    a1 = np.zeros_like(a0)
    a1[1:] = a0[1:] & a0[:-1] & ~first[1:]
    eta1 = np.zeros_like(eta0)
    eta1[1:] = np.where(a1[1:, None], eta0[1:] - eta0[:-1], 0.0)
    a2 = np.zeros_like(a0)
    a2[1:] = a1[1:] & a1[:-1] & ~first[1:]
    eta2 = np.zeros_like(eta0)
    eta2[1:] = np.where(a2[1:, None], eta1[1:] - eta1[:-1], 0.0)
    acc = np.zeros_like(eta0)
    run = np.zeros(2)
    for i in range(len(obs)):
        run = eta0[i] if first[i] else leak * run + eta0[i]
        acc[i] = run
    norm = np.linalg.norm
    matrix = np.column_stack(
        [
            eta0,
            norm(eta0, axis=1),
            eta1,
            norm(eta1, axis=1),
            eta2,
            norm(eta2, axis=1),
            norm(r, axis=1),
            gd,
            md,
            norm(acc, axis=1),
            a0,
            a1,
            a2,
        ]
    )
    # An inf is an overflow of finite inputs (NaN inputs stay NaN: the detectors trap those
    # per frame, as streaming does).
    bad = np.flatnonzero(np.isinf(matrix).any(axis=1))
    if len(bad):
        raise _overflow(bad)
    return matrix


class EvidenceStream:
    """Streaming twin of :func:`compute_evidence`: feed frames, get the same rows."""

    def __init__(self, normalizer: ResidualNormalizer, leak: float = 0.95) -> None:
        if normalizer.whitener_ is None:
            raise DataError("ResidualNormalizer is not fitted; call fit() on clean episodes")
        self.normalizer = normalizer
        self.leak = leak
        self.reset()

    def reset(self) -> None:
        self._row = 0  # frames since reset, for the overflow error
        self._prev: Mapping[str, float] | None = None
        self._eta0 = np.zeros(2)
        self._eta1 = np.zeros(2)
        self._a0 = self._a1 = False
        self._acc = np.zeros(2)

    def update(self, frame: Mapping[str, float]) -> np.ndarray:
        prev = self._prev
        new_segment = prev is None or frame["segment"] != prev["segment"]
        valid = frame["gnss_valid"] > 0
        a0 = (not new_segment) and valid and prev["gnss_valid"] > 0
        r = np.zeros(2)
        gd = md = 0.0
        if a0:
            de, dn = frame["gnss_e"] - prev["gnss_e"], frame["gnss_n"] - prev["gnss_n"]
            me, mn = _interval_motion(
                prev["speed"],
                frame["speed"],
                prev["heading"],
                frame["heading"],
                frame["t"] - prev["t"],
            )
            r = np.array([de - me, dn - mn])
            gd, md = float(np.hypot(de, dn)), float(np.hypot(me, mn))
        eta0 = self.normalizer.transform(r[None, :])[0]
        a1 = a0 and self._a0 and not new_segment
        eta1 = eta0 - self._eta0 if a1 else np.zeros(2)
        a2 = a1 and self._a1 and not new_segment
        eta2 = eta1 - self._eta1 if a2 else np.zeros(2)
        self._acc = eta0 if new_segment else self.leak * self._acc + eta0
        self._prev, self._eta0, self._eta1, self._a0, self._a1 = dict(frame), eta0, eta1, a0, a1
        norm = np.linalg.norm
        row = np.array(
            [
                *eta0,
                norm(eta0),
                *eta1,
                norm(eta1),
                *eta2,
                norm(eta2),
                norm(r),
                gd,
                md,
                norm(self._acc),
                float(a0),
                float(a1),
                float(a2),
            ]
        )
        if np.isinf(row).any():  # the batch path's error, at this frame
            raise _overflow(np.array([self._row]))
        self._row += 1
        return row
