"""``bound``: the GLR of the true generative model over every channel, onset unknown.

docs/scoring.md, 'The bound', says what the bound is for and how to read it; this module
docstring is the derivation. The bound is told everything but the onset: the attack
(its family and every parameter, through the attack's own code) and the sensor profile
(every figure of :mod:`spoofbench.sensors`, not a refit). It reads only observation
frames, never ``info``.

**The state-space model.** A reference motion is built from the car's own sensors, which
no spoofer reaches: speed s^r integrated from the longitudinal accelerometer (started at
the first wheel speed), course c^r = ψ̂ + β^m (the onboard heading plus the slip angle of
the measured steering, β = atan(½ tan δ)), position p^r integrated from them. The errors
of that reference, and every sensor's own error, are the 13 states x:

====  ========================================================================
e_p   p − p^r, east and north (m): grows with the reference's speed and heading errors
b_g   GNSS Gauss–Markov bias, east and north (m, before HDOP scaling)
σ     s − s^r (m/s): a random walk driven by the accelerometer's bias and noise
b_a   longitudinal accelerometer turn-on bias (m/s²)
ε     wheel scale-factor error (uniform in ± its maximum; Gaussian of equal variance)
e_ψ   ψ̂ − ψ (rad): its change is the known ψ̂ step minus the gyro's, plus gyro errors
b_to  gyro turn-on bias (rad/s);  g: gyro Gauss–Markov bias (rad/s)
β_c   compass bias (rad)
η_β   β − β^m this frame (white: steering noise / 2)
η_g   gyro white noise this frame (white; the lateral accelerometer reads it too)
b_l   lateral accelerometer turn-on bias (m/s²)
====  ========================================================================

The kinematics are highway-env's own with one simulation step per frame: p_k = p_{k−1} +
Δt·s_{k−1}·u(ψ_{k−1} + β_k), s_k = s_{k−1} + Δt·a_k, ψ_k = ψ_{k−1} + Δt·ω_k. The
measurements, each linear in x to first order in the (sub-degree, sub-m/s) errors:

- GNSS position g − p^r = e_p + h·b_g + h·white, h = HDOP / hdop_mean (the reported HDOP);
- GNSS velocity (Doppler) v^g − s^r u(c^r) = σ u − s^r e_ψ n + s^r η_β n + white;
- wheel speed − s^r = σ + ε s^r + white (and quantisation, as its variance q²/12);
- compass − ψ̂ = −e_ψ + β_c + white: the raw compass is not a column, but the onboard
  heading filter (docs/sensors.md, 'Heading') is a known linear recursion of the gyro and
  the compass, so the compass is recovered exactly from the heading and gyro columns;
- lateral accelerometer − s^r·gyro = σ·gyro + b_l − s^r (b_to + g + η_g) + white.

**The test.** A Kalman filter of this model (scalar updates, one per measurement) turns
the frames into white innovations ν with variances S. An attack with onset t0 adds a
known signal D to the measurements: m(τ)·u to the GNSS position and, when its velocity is
consistent, ṁ(τ)·u to the Doppler velocity, τ = t − t0, with m the attack's own capped
magnitude and u its direction (for ``lateral``/``longitudinal``, from ψ̂ at t0). Its trace
in the innovations, ρ, follows from running the filter's gains on D (Willsky & Jones
1976), and the exact log-likelihood ratio of onset t0 is Λ(t0) = Σ ρν/S − ½ Σ ρ²/S. The
score is max(0, max over candidate onsets of Λ): a GLR over the onset, the Neyman–Pearson
test of the model once the onset is known. Candidate onsets are every frame for the last
``FINE`` frames, and older ones thinned geometrically (spacing ≤ 1/``FINE`` of their age)
up to ``window_s``.

**Where it is exact, and where it is a reference.** The model is the generator's, to
first order in small errors, under three conditions: one truth row and one simulation
step per frame (``exact_kinematics``); an attack that adds m(τ)·u (a family that only
gives ``magnitude``); nominal receiver quality. Otherwise the detector still runs, but
:attr:`Bound.status` names why it is only a *reference*, and run tables say so.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.errors import ConfigError, DataError

if TYPE_CHECKING:
    from spoofbench.attacks import Attack
    from spoofbench.sensors import SensorProfile

#: Columns the bound reads (every channel of a synthetic frame but the satellite count).
COLUMNS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "gnss_hdop",
    "gnss_speed",
    "gnss_course",
    "speed",
    "yaw_rate",
    "accel_long",
    "accel_lat",
    "steering",
    "heading",
)
#: Columns the bound reads where they exist (data without Doppler has no velocity fix).
OPTIONAL: tuple[str, ...] = ("gnss_speed", "gnss_course")
#: State indices (module docstring).
EP, BG, SIG, BA, EPS, EPSI, BTO, GM, BC, ETA_B, ETA_G, BL = 0, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13
N_STATE = 14
#: Measurements per frame (see :meth:`_Run._measurements`).
N_MEAS = 7
MEASUREMENTS: tuple[str, ...] = (
    "gnss_e",
    "gnss_n",
    "doppler_e",
    "doppler_n",
    "wheel",
    "compass",
    "accel_lat",
)
#: Prior standard deviation of the position error before the first fix (diffuse), m.
DIFFUSE_M = 1e3
#: Candidate onsets: every frame for the last FINE frames, then spacing ≤ age / FINE.
FINE = 8
#: Attack methods a family may override and still be modelled exactly (d = m(τ)·u).
_MODELLED_METHODS = frozenset({"__init__", "magnitude", "magnitude_rate"})


def _unit(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(angle), np.sin(angle)


def _wrap(a: np.ndarray) -> np.ndarray:
    from spoofbench.sensors import wrap_angle

    return np.asarray(wrap_angle(a), dtype=float)


def keep_candidate(onset_frame: np.ndarray, frame: int) -> np.ndarray:
    """Whether the candidate onset at ``onset_frame`` is kept at ``frame``: the schedule
    depends on frame indices only (batch and streaming prune alike) and only ever drops."""
    age = frame - onset_frame
    level = np.floor(np.log2(np.maximum(age, FINE) / FINE)).astype(np.int64)
    return onset_frame % (1 << level) == 0


class _Model:
    """The noise figures of one profile at one frame rate, as the filter uses them."""

    def __init__(self, profile: SensorProfile, dt: float) -> None:
        p = profile
        root_hz = math.sqrt(1.0 / dt)
        self.dt = dt
        self.profile = p
        self.phi_g = math.exp(-dt / p.gnss_bias_tau_s)
        self.phi_gyro = math.exp(-dt / p.gyro_bias_tau_s)
        self.gnss_white2 = p.gnss_white_m**2
        self.vel2 = p.gnss_vel_white_mps**2
        self.wheel2 = p.wheel_white_mps**2 + p.wheel_quant_mps**2 / 12.0
        self.compass2 = p.compass_white_rad**2
        self.accel2 = (p.accel_white_mps2_rthz * root_hz) ** 2  # per-frame white variance
        self.gyro2 = (p.gyro_white_rad_s_rthz * root_hz) ** 2
        self.beta2 = (0.5 * p.steering_white_rad) ** 2  # dβ/dδ ≈ ½ near straight
        self.bg_drive2 = p.gnss_bias_sigma_m**2 * (1.0 - self.phi_g**2)
        self.gm_drive2 = p.gyro_bias_sigma_rad_s**2 * (1.0 - self.phi_gyro**2)

    def prior(self, s0: np.ndarray) -> np.ndarray:
        """Initial covariance (E, 13, 13) given the first wheel speeds ``s0``."""
        p = self.profile
        n = len(s0)
        cov = np.zeros((n, N_STATE, N_STATE))
        var_eps = p.wheel_scale_max**2 / 3.0
        diag = {
            EP: DIFFUSE_M**2,
            EP + 1: DIFFUSE_M**2,
            BG: p.gnss_bias_sigma_m**2,
            BG + 1: p.gnss_bias_sigma_m**2,
            BA: p.accel_bias_mps2**2,
            EPS: var_eps,
            BTO: p.gyro_turn_on_rad_s**2,
            GM: p.gyro_bias_sigma_rad_s**2,
            BC: p.compass_bias_rad**2,
            ETA_B: self.beta2,
            ETA_G: self.gyro2,
            BL: p.accel_bias_mps2**2,
        }
        for i, v in diag.items():
            cov[:, i, i] = v
        # s^r_0 = wheel_0 = (1 + ε) s_0 + white, so σ_0 = −ε s_0 − white.
        cov[:, SIG, SIG] = var_eps * s0**2 + self.wheel2
        cov[:, SIG, EPS] = cov[:, EPS, SIG] = -var_eps * s0
        # ψ̂_0 is the first compass reading: e_ψ = β_c + compass white.
        cov[:, EPSI, EPSI] = p.compass_bias_rad**2 + self.compass2
        cov[:, EPSI, BC] = cov[:, BC, EPSI] = p.compass_bias_rad**2
        return cov


def heading_gains(profile: SensorProfile, dt: float, n: int) -> np.ndarray:
    """Gains (n, 2) of the onboard heading filter at frames 1..n (frame 0 starts it).

    The filter's covariance does not depend on the data, so neither do its gains; the
    model is :func:`spoofbench.sensors.heading_model`, the one the sensors run.
    """
    from spoofbench.sensors import heading_model

    f, q, r, p = heading_model(profile, dt)
    gains = np.empty((n, 2))
    for k in range(n):
        p = f @ p @ f.T + q
        s = p[0, 0] + r
        gain = p[:, 0] / s
        i_kh = np.eye(2) - np.outer(gain, [1.0, 0.0])
        p = i_kh @ p @ i_kh.T + r * np.outer(gain, gain)
        gains[k] = gain
    return gains


class _Run:
    """The filter and the candidates of E episodes stepped in lockstep, one frame a call."""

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
        self._prune(t)
        self.k += 1
        return score

    def _compass(self, gyro: np.ndarray, psi: np.ndarray, psi_prev: np.ndarray) -> np.ndarray:
        """The raw compass reading, recovered from the onboard filter's recursion."""
        k0, k1 = self.b.gains(self.k)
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


class Bound(Detector):
    """GLR over the onset of the true model of every channel, told the attack (a bound)."""

    name: ClassVar[str] = "bound"
    description: ClassVar[str] = (
        "GLR over the onset on the true sensor model of every channel, told the attack "
        "(a bound, never ranked)"
    )
    score_kind = "statistic"
    #: ≈ ln(36 000): Lorden's bound for one false alarm per hour at 10 Hz.
    default_threshold = 10.5
    is_bound = True
    relative_cost = 4.0
    uses = COLUMNS

    def __init__(
        self,
        env=None,
        *,
        attack: Mapping[str, Any] | None = None,
        profile: str = "automotive",
        exact_kinematics: bool = True,
        window_s: float = 120.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        number_option("bound", "window_s", window_s)
        self.attack = dict(attack) if attack is not None else {"family": "ramp", "rate": 0.2}
        self.profile = profile
        self.exact_kinematics = bool(exact_kinematics)
        self.window_s = window_s
        self._attack_ = self._shape_attack(self.attack)
        from spoofbench.sensors import get_profile

        try:
            self._profile_ = get_profile(profile)
        except (ConfigError, KeyError) as exc:
            raise ConfigError(f"bound: option profile: {exc}") from None
        self.status = self._status()
        self._dt: float | None = None
        self._gains = np.empty((0, 2))
        self._models: dict[float, _Model] = {}
        self.reset_state()

    # -- what the bound is told --------------------------------------------------------
    @classmethod
    def params_for_attack(cls, attack: Attack) -> dict[str, Any]:
        """The attack, every parameter but its onset (which the bound must not know)."""
        params = {k: v for k, v in attack.get_params().items() if not k.startswith("onset")}
        return {"attack": {"family": attack.family, **_plain(params)}}

    @classmethod
    def params_for_context(cls, scenario: Any, profile: str | None) -> dict[str, Any]:
        """The sensor profile, and whether each frame is one simulation step of truth."""
        substeps = scenario.env_config.get("simulation_frequency", scenario.policy_hz)
        return {
            "profile": profile or scenario.profile,
            "exact_kinematics": scenario.policy_hz == scenario.gnss_hz
            and substeps == scenario.policy_hz,
        }

    @staticmethod
    def _shape_attack(spec: Mapping[str, Any]) -> Attack:
        from spoofbench.attacks import make_attack

        options = {k: v for k, v in spec.items() if k != "family"}
        if "family" not in spec:
            raise ConfigError(
                "bound: option attack must name its family, e.g. {'family': 'ramp', 'rate': 0.2}"
            )
        try:
            attack = make_attack(str(spec["family"]), **{**options, "onset_s": 0.0})
        except ConfigError as exc:
            raise ConfigError(f"bound: option attack: {exc}") from None
        return attack.reset(1e12)

    def _status(self) -> str:
        """``"bound"``, or ``"reference: why"`` where the model is not the generator's."""
        attack = self._attack_
        rebuilt = _plain(attack.get_params())
        lost = sorted(
            k
            for k, v in self.attack.items()
            if k != "family" and not k.startswith("onset") and rebuilt.get(k, object()) != v
        )
        if lost:
            return (
                f"reference: attack parameter(s) {', '.join(lost)} did not reach the bound's "
                f"copy of {attack.family!r} unchanged"
            )
        overridden = sorted(
            name
            for klass in type(attack).__mro__
            if klass.__module__ != "spoofbench.attacks" and klass is not object
            for name in vars(klass)
            if callable(vars(klass)[name]) and name not in _MODELLED_METHODS
        )
        if overridden:
            return (
                f"reference: attack {attack.family!r} overrides {', '.join(overridden)}, so "
                "its offset may not be m(τ)·u"
            )
        if getattr(attack, "quality", "nominal") != "nominal":
            return f"reference: the {attack.quality} receiver quality is not modelled"
        if not self.exact_kinematics:
            return "reference: frames span more than one simulation step of truth"
        return "bound"

    @property
    def direction_kind(self) -> str:
        return self._attack_.direction

    @property
    def fixed_unit(self) -> np.ndarray:
        return np.asarray(self._attack_._fixed_unit(), dtype=float)

    def shape(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The attack's offset magnitude and the rate its Doppler carries, τ after onset."""
        attack = self._attack_
        active = tau >= 0
        if attack.duration_s is not None:
            active &= tau < attack.duration_s
        mag, rate = attack._shape(np.where(active, tau, 0.0))
        if not attack.consistent:
            rate = np.zeros_like(mag)
        return np.where(active, mag, 0.0), np.where(active, rate, 0.0)

    # -- the onboard heading gains, shared by every episode at this rate --------------------
    def _model_for(self, dt: float) -> _Model:
        if dt not in self._models:
            self._models[dt] = _Model(self._profile_, dt)
        return self._models[dt]

    def gains(self, k: int) -> np.ndarray:
        """The onboard heading filter's gain at frame k ≥ 1."""
        if k > len(self._gains):
            self._gains = heading_gains(self._profile_, self._dt, max(2 * k, 1024))
        return self._gains[k - 1]

    def _set_rate(self, dt: float) -> None:
        if self._dt is None or abs(dt - self._dt) > 1e-9 * dt:
            self._dt = dt
            self._gains = np.empty((0, 2))

    # -- streaming -----------------------------------------------------------------------
    def reset_state(self) -> None:
        self._stream = None
        self._first: tuple[float, dict[str, np.ndarray]] | None = None
        self._last_t = math.nan

    def update(self, frame: Mapping[str, float]) -> float:
        t = float(frame["t"])
        cols = {c: np.array([float(frame.get(c, math.nan))]) for c in COLUMNS}
        if self._stream is None:
            if self._first is None:  # the frame rate is known from the second frame on
                self._first, self._last_t = (t, cols), t
                return 0.0
            t0, first = self._first
            self._set_rate(t - t0)
            self._stream = _Run(self, 1)
            self._stream.step(first, t0, t - t0)
        dt, self._last_t = t - self._last_t, t
        return float(self._stream.step(cols, t, dt)[0])

    # -- batch -----------------------------------------------------------------------------
    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        return self.score_many([obs])[0]

    def score_many(self, tables: Sequence[pd.DataFrame]) -> list[np.ndarray]:
        """Scores of many tables, stepped in lockstep where their times agree."""
        out: list[np.ndarray | None] = [None] * len(tables)
        groups: dict[bytes, list[int]] = {}
        pieces = []
        for i, table in enumerate(tables):
            missing = [c for c in COLUMNS if c not in table and c not in OPTIONAL]
            if missing:
                raise DataError(
                    f"bound: column(s) {', '.join(missing)} missing; the bound reads every "
                    "channel of a synthetic episode"
                )
            seg = table["segment"].to_numpy()
            cut = np.flatnonzero(np.diff(seg) != 0) + 1
            for a, b in zip(np.r_[0, cut], np.r_[cut, len(table)], strict=True):
                t = table["t"].to_numpy(dtype=float)[a:b]
                key = t.tobytes()
                groups.setdefault(key, []).append(len(pieces))
                pieces.append((i, a, b))
        results: list[np.ndarray] = [np.empty(0)] * len(pieces)
        for members in groups.values():
            i0, a0, b0 = pieces[members[0]]
            t = tables[i0]["t"].to_numpy(dtype=float)[a0:b0]
            cols = {
                c: np.stack(
                    [_column(tables[i], c)[a:b] for i, a, b in (pieces[j] for j in members)],
                    axis=1,
                )
                for c in COLUMNS
            }
            scores = self._run_block(t, cols)
            for j, member in enumerate(members):
                results[member] = scores[:, j]
        for i in range(len(tables)):
            out[i] = (
                np.concatenate([results[j] for j, p in enumerate(pieces) if p[0] == i])
                if len(tables[i])
                else np.empty(0)
            )
        return out  # type: ignore[return-value]

    def consistency(self, tables: Sequence[pd.DataFrame], skip_s: float = 5.0) -> dict[str, float]:
        """Mean ν²/S of each measurement over clean ``tables`` (after ``skip_s``): about 1
        for every channel when the model is the generator's, the check that the bound's
        noise model is right (tests/test_bound.py)."""
        nis: list[np.ndarray] = []
        for table in tables:
            nis.extend(self._run_block(*self._block([table]), record=True, skip_s=skip_s))
        values = np.concatenate(nis, axis=0)
        return {name: float(np.nanmean(values[:, i])) for i, name in enumerate(MEASUREMENTS)}

    def _block(self, tables: Sequence[pd.DataFrame]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        t = tables[0]["t"].to_numpy(dtype=float)
        cols = {c: np.stack([_column(tb, c) for tb in tables], axis=1) for c in COLUMNS}
        return t, cols

    def _run_block(
        self,
        t: np.ndarray,
        cols: Mapping[str, np.ndarray],
        record: bool = False,
        skip_s: float = 0.0,
    ) -> Any:
        n_frames, n_eps = cols["t"].shape
        scores = np.zeros((n_frames, n_eps))
        if n_frames < 2:
            return scores
        dt = float(t[1] - t[0])
        self._set_rate(dt)
        run = _Run(self, n_eps)
        run.nis = [] if record else None
        for k in range(n_frames):
            step_dt = dt if k == 0 else float(t[k] - t[k - 1])
            scores[k] = run.step({c: v[k] for c, v in cols.items()}, float(t[k]), step_dt)
        if record:
            keep = t - t[0] >= skip_s
            return [np.asarray(run.nis)[keep][:, e] for e in range(n_eps)]
        scores[0] = 0.0  # as streaming: the first frame of a segment cannot know the rate
        return scores


def _column(table: pd.DataFrame, name: str) -> np.ndarray:
    """A column as floats; an absent optional one (:data:`OPTIONAL`) is all NaN."""
    if name in table:
        return table[name].to_numpy(dtype=float)
    return np.full(len(table), np.nan)


def _plain(params: Mapping[str, Any]) -> dict[str, Any]:
    """Attack parameters as JSON-ready values (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in params.items()}
