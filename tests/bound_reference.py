"""A frame-by-frame reference implementation of the bound (tests/test_bound.py).

The model of :mod:`spoofbench.detectors.bound`, written the plain way: each frame builds
its F, G Q Gᵀ (an einsum over G), H, z, R and the candidates' signals d, and the
candidates live in arrays that grow by one each frame and are pruned by
:func:`~spoofbench.detectors.bound.keep_candidate` and the window. The detector's batch
and streaming paths compute the same model in blocks and fixed slots, with whitened
innovations and one map for every candidate; they must give these scores to rounding
(tests/test_bound.py, ``assert_scores_match``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from spoofbench.detectors.bound import (
    BA,
    BC,
    BG,
    BL,
    BTO,
    COLUMNS,
    EP,
    EPS,
    EPSI,
    ETA_B,
    ETA_G,
    GM,
    N_MEAS,
    N_STATE,
    SIG,
    Bound,
    _column,
    _unit,
    _wrap,
    keep_candidate,
)


class ReferenceRun:
    """The bound's filter and candidates of E episodes in lockstep, one frame a call, each
    quantity computed where the model defines it (module docstring of the bound)."""

    def __init__(self, bound: Bound, n_episodes: int) -> None:
        self.b = bound
        self.m = bound._model_for(bound._dt)
        self.n = n_episodes
        self.k = 0
        #: Per frame, each measurement's ν²/S (E, 7), NaN where absent, if recording.
        self.nis: list[np.ndarray] | None = None
        #: Per frame, νᵀS⁻¹ν (E,) if recording: −½ its sum is the log-likelihood (+ const).
        self.quad: list[np.ndarray] = []

    # -- the model's matrices -----------------------------------------------------------
    def _transition(self, dt: float, s_prev: np.ndarray, u: tuple, n: tuple) -> np.ndarray:
        """F (E, 13, 13), frame k−1 → k; ``s_prev``, ``u`` and ``n`` are per episode."""
        m = self.m
        f = np.broadcast_to(np.eye(N_STATE), (self.n, N_STATE, N_STATE)).copy()
        for axis in (0, 1):
            f[:, EP + axis, SIG] = dt * u[axis]
            f[:, EP + axis, EPSI] = -dt * s_prev * n[axis]
            f[:, BG + axis, BG + axis] = m.phi_g
        f[:, SIG, BA] = -dt
        f[:, EPSI, BTO] = dt
        f[:, EPSI, GM] = dt * m.phi_gyro
        f[:, GM, GM] = m.phi_gyro
        f[:, ETA_B, ETA_B] = 0.0
        f[:, ETA_G, ETA_G] = 0.0
        return f

    def _noise(self, dt: float, s_prev: np.ndarray, n: tuple) -> np.ndarray:
        """G Q Gᵀ (E, 13, 13) of frame k's new noise."""
        m = self.m
        g = np.zeros((self.n, N_STATE, 6))
        # columns: GNSS bias drive e, n; gyro GM drive; η_β; η_g; accelerometer white
        g[:, BG, 0] = g[:, BG + 1, 1] = 1.0
        g[:, GM, 2] = 1.0
        g[:, EPSI, 2] = dt
        g[:, EP, 3] = dt * s_prev * n[0]
        g[:, EP + 1, 3] = dt * s_prev * n[1]
        g[:, ETA_B, 3] = 1.0
        g[:, EPSI, 4] = dt
        g[:, ETA_G, 4] = 1.0
        g[:, SIG, 5] = -dt
        var = np.array([m.bg_drive2, m.bg_drive2, m.gm_drive2, m.beta2, m.gyro2, m.accel2])
        return np.einsum("eia,a,eja->eij", g, var, g)

    # -- one frame ------------------------------------------------------------------------
    def start(self, cols: Mapping[str, np.ndarray]) -> None:
        self.x = np.zeros((self.n, N_STATE))
        wheel = cols["speed"]
        self.cov = self.m.prior(wheel)
        self.s_ref = wheel.copy()
        valid = cols["gnss_valid"] > 0
        self.p_ref = np.stack(
            [np.where(valid, cols["gnss_e"], 0.0), np.where(valid, cols["gnss_n"], 0.0)], axis=1
        )
        self.anchored = valid.copy()
        self.psi = cols["heading"].copy()
        self.b_hat = np.zeros(self.n)  # the onboard filter's bias estimate
        self.t0 = np.empty(0)
        self.frame0 = np.empty(0, dtype=np.int64)
        self.mu = np.zeros((self.n, 0, N_STATE))
        self.vsum = np.zeros((self.n, 0))
        self.qsum = np.zeros((self.n, 0))
        self.units = np.zeros((self.n, 0, 2))

    def step(self, cols: Mapping[str, np.ndarray], t: float, dt: float) -> np.ndarray:
        """Advance every episode by the frame ``cols`` (arrays of length E) at time ``t``."""
        beta_m = np.arctan(0.5 * np.tan(cols["steering"]))
        if self.k == 0:
            self.start(cols)
            compass = None
        else:
            psi_prev, s_prev = self.psi, self.s_ref
            u_prop = _unit(psi_prev + beta_m)
            n_prop = (-u_prop[1], u_prop[0])
            self.p_ref = self.p_ref + (dt * s_prev)[:, None] * np.stack(u_prop, axis=1)
            self.s_ref = s_prev + dt * cols["accel_long"]
            gyro, psi = cols["yaw_rate"], cols["heading"]
            f = self._transition(dt, s_prev, u_prop, n_prop)
            f_t = f.transpose(0, 2, 1)
            self.x = np.einsum("eij,ej->ei", f, self.x)
            self.x[:, EPSI] += _wrap(psi - psi_prev) - dt * gyro
            self.cov = f @ self.cov @ f_t + self._noise(dt, s_prev, n_prop)
            self.mu = self.mu @ f_t
            compass = self._compass(gyro, psi, psi_prev)
            self.psi = psi
        self._new_candidate(t)
        self._update(*self._measurements(cols, beta_m, compass))
        score = np.maximum(0.0, (self.vsum - 0.5 * self.qsum).max(axis=1, initial=0.0))
        self.scored = self.frame0.copy()
        self._prune(t)
        self.k += 1
        return score

    def _compass(self, gyro: np.ndarray, psi: np.ndarray, psi_prev: np.ndarray) -> np.ndarray:
        """The raw compass reading, recovered from the onboard filter's recursion."""
        k0, k1 = self.b.gain_table(self.k)[self.k - 1]
        pred = psi_prev + self.m.dt * (gyro - self.b_hat)
        innovation = _wrap(psi - pred) / k0
        self.b_hat = self.b_hat + k1 * innovation
        return pred + innovation

    def _new_candidate(self, t: float) -> None:
        psi = self.psi
        if self.b.direction_kind == "lateral":
            unit = np.stack([-np.sin(psi), np.cos(psi)], axis=1)
        elif self.b.direction_kind == "longitudinal":
            unit = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        else:
            unit = np.broadcast_to(self.b.fixed_unit, (self.n, 2))
        self.t0 = np.append(self.t0, t)
        self.frame0 = np.append(self.frame0, self.k)
        self.mu = np.concatenate([self.mu, np.zeros((self.n, 1, N_STATE))], axis=1)
        self.vsum = np.concatenate([self.vsum, np.zeros((self.n, 1))], axis=1)
        self.qsum = np.concatenate([self.qsum, np.zeros((self.n, 1))], axis=1)
        self.units = np.concatenate([self.units, unit[:, None, :]], axis=1)

    def _prune(self, t: float) -> None:
        keep = keep_candidate(self.frame0, self.k + 1) & (
            t + self.m.dt - self.t0 <= self.b.window_s
        )
        if not keep.all():
            self.t0, self.frame0 = self.t0[keep], self.frame0[keep]
            self.mu, self.units = self.mu[:, keep], self.units[:, keep]
            self.vsum, self.qsum = self.vsum[:, keep], self.qsum[:, keep]

    def _measurements(
        self, cols: Mapping[str, np.ndarray], beta_m: np.ndarray, compass: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """This frame's measurements z (E, 7), their rows of H (E, 7, 13), variances R
        (E, 7, NaN where absent) and the attack's signal D on them per candidate (E, C, 7):
        GNSS east, north; Doppler east, north; wheel; compass; lateral accelerometer."""
        m, n = self.m, self.n
        valid = (cols["gnss_valid"] > 0) & np.isfinite(cols["gnss_e"]) & np.isfinite(cols["gnss_n"])
        newly = valid & ~self.anchored
        if newly.any():  # the position reference starts at the first fix
            g = np.stack([cols["gnss_e"], cols["gnss_n"]], axis=1)
            shift = np.where(newly[:, None], g - self.p_ref, 0.0)
            self.p_ref = self.p_ref + shift
            self.x[:, EP : EP + 2] -= shift
            self.anchored |= newly
        z = np.zeros((n, N_MEAS))
        h = np.zeros((n, N_MEAS, N_STATE))
        r = np.full((n, N_MEAS), np.nan)
        s_ref = self.s_ref
        scale = cols["gnss_hdop"] / m.profile.hdop_mean
        for axis, col in enumerate(("gnss_e", "gnss_n")):
            h[:, axis, EP + axis] = 1.0
            h[:, axis, BG + axis] = scale
            r[:, axis] = np.where(valid, (scale**2) * m.gnss_white2, np.nan)
            z[:, axis] = np.where(valid, cols[col] - self.p_ref[:, axis], 0.0)
        vel_ok = valid & np.isfinite(cols["gnss_speed"]) & np.isfinite(cols["gnss_course"])
        ue, un = _unit(self.psi + beta_m)
        ce, cn = _unit(cols["gnss_course"])
        for axis, (u_ax, n_ax, v_ax) in enumerate(((ue, -un, ce), (un, ue, cn))):
            row = 2 + axis
            h[:, row, SIG] = u_ax
            h[:, row, EPSI] = -s_ref * n_ax
            h[:, row, ETA_B] = s_ref * n_ax
            z[:, row] = np.where(vel_ok, cols["gnss_speed"] * v_ax - s_ref * u_ax, 0.0)
            r[:, row] = np.where(vel_ok, m.vel2, np.nan)
        h[:, 4, SIG] = 1.0
        h[:, 4, EPS] = s_ref
        z[:, 4], r[:, 4] = cols["speed"] - s_ref, m.wheel2
        if compass is not None:  # frame 0's compass is the heading itself: nothing new
            h[:, 5, EPSI] = -1.0
            h[:, 5, BC] = 1.0
            z[:, 5], r[:, 5] = _wrap(compass - self.psi), m.compass2
        gyro = cols["yaw_rate"]
        h[:, 6, SIG] = gyro
        h[:, 6, BL] = 1.0
        h[:, 6, BTO] = h[:, 6, GM] = h[:, 6, ETA_G] = -s_ref
        z[:, 6], r[:, 6] = cols["accel_lat"] - s_ref * gyro, m.accel2
        mag, rate = self.b.shape(cols["t"][0] - self.t0)
        d = np.zeros((n, len(self.t0), N_MEAS))
        d[:, :, 0:2] = mag[None, :, None] * self.units
        d[:, :, 2:4] = rate[None, :, None] * self.units
        return z, h, r, d

    def _update(self, z: np.ndarray, h: np.ndarray, r: np.ndarray, d: np.ndarray) -> None:
        """One joint Kalman update, and the candidates' signatures through the same gain."""
        absent = ~np.isfinite(r)
        h = np.where(absent[:, :, None], 0.0, h)
        z = np.where(absent, 0.0, z)
        d = np.where(absent[:, None, :], 0.0, d)
        ph = self.cov @ h.transpose(0, 2, 1)  # (E, 13, 7)
        s = h @ ph
        idx = np.arange(N_MEAS)
        s[:, idx, idx] += np.where(absent, 1.0, r)
        s_inv = np.linalg.inv(s)
        gain = ph @ s_inv  # (E, 13, 7)
        nu = z - np.einsum("emi,ei->em", h, self.x)
        w = np.einsum("emn,en->em", s_inv, nu)
        if self.nis is not None:
            self.nis.append(np.where(absent, np.nan, nu**2 / s[:, idx, idx]))
            self.quad.append(np.einsum("em,em->e", nu, w))
        self.x += np.einsum("eim,em->ei", gain, nu)
        self.cov -= gain @ ph.transpose(0, 2, 1)
        self.cov = 0.5 * (self.cov + self.cov.transpose(0, 2, 1))
        rho = d - self.mu @ h.transpose(0, 2, 1)  # (E, C, 7)
        self.mu += rho @ gain.transpose(0, 2, 1)
        self.vsum += np.einsum("ecm,em->ec", rho, w)
        self.qsum += np.einsum("ecm,ecm->ec", rho @ s_inv, rho)


def reference_scores(bound: Bound, tables: Sequence[pd.DataFrame]) -> list[np.ndarray]:
    """Scores of ``tables`` (one segment each, the same times) stepped in lockstep."""
    t = tables[0]["t"].to_numpy(dtype=float)
    cols = {c: np.stack([_column(tb, c) for tb in tables], axis=1) for c in COLUMNS}
    bound._set_rate(float(t[1] - t[0]))
    run = ReferenceRun(bound, len(tables))
    scores = np.zeros((len(t), len(tables)))
    for k in range(len(t)):
        step_dt = bound._dt if k == 0 else float(t[k] - t[k - 1])
        scores[k] = run.step({c: v[k] for c, v in cols.items()}, float(t[k]), step_dt)
    scores[0] = 0.0
    return [scores[:, e] for e in range(len(tables))]
