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
of that reference, and every sensor's own error, are the 14 states x:

====  ========================================================================
e_p   p − p^r, east and north (m): grows with the reference's speed and heading errors
b_g   GNSS Gauss–Markov bias, east and north (m, before HDOP scaling)
σ     s − s^r (m/s): a random walk driven by the accelerometer's bias and noise
b_a   longitudinal accelerometer turn-on bias (m/s²)
ε     wheel scale-factor error (uniform in ± its maximum; Gaussian of equal variance)
e_ψ   ψ̂ − ψ (rad): its change is the known ψ̂ step minus the gyro's, plus gyro errors
b_to  gyro turn-on bias (rad/s);  g: gyro Gauss–Markov bias (rad/s)
β_c   compass bias (rad)
b_l   lateral accelerometer turn-on bias (m/s²)
η_β   β − β^m this frame (white: steering noise / 2)
η_g   gyro white noise this frame (white; the lateral accelerometer reads it too)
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

**The test.** A Kalman filter of this model (one joint update of the 7 measurements) turns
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

**The road directions** (``along-lane``, ``lane-following``: docs/attacks.md) follow the
lanes row by row. Where every lane of the scenario's map is straight and they all run one
way (``road_heading``, an oracle of the attack from the static map, told through
:meth:`Bound.params_for_context`), both are exactly m(τ)·u with u along that heading, and
their consistent Doppler ṁ(τ)·u: the bound models them so and stays a bound. On any other
road it models them as ``longitudinal`` (u from ψ̂ at the candidate's onset, fixed), which
misses the lane's turning and the car's heading relative to the lane, so it is a
reference there.

**How it is computed.** Episodes with the same times are stepped in lockstep (``score_many``;
``score_batch`` is one of them), a block of frames at a time (:class:`_Run`): what does not
depend on the filter's state is computed for the whole block, the per-frame loop holds only
the Kalman recursion and the candidates' signatures, and the candidates live in fixed slots.
Per frame the innovations are whitened (one Cholesky factor for the 7 measurements), and
every candidate's signature, whitened trace and Σρν/S go through one linear map in one
matrix product (:class:`_Run`). A frame's arithmetic does not depend on the block it is in,
so the scores are the same to the bit for any block size, and streaming (blocks of one
frame) equals batch. The plain frame-by-frame recursion (tests/bound_reference.py, a 7×7
inverse and products per candidate) gives the same scores to rounding (1e-9); where the
diffuse position meets its first fix the update takes Joseph's form, which keeps digits the
plain P − K S Kᵀ loses (an 80-bit evaluation agrees with the bound to ~1e-12, with the
plain recursion to ~1e-9).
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

#: The attack directions that follow the road (spoofbench.attacks.ROAD_DIRECTIONS, checked
#: equal in tests/test_lane_attacks.py; not imported, so loading the bound stays light).
ROAD_DIRECTIONS: tuple[str, ...] = ("along-lane", "lane-following")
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
EP, BG, SIG, BA, EPS, EPSI, BTO, GM, BC, BL, ETA_B, ETA_G = 0, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13
N_STATE = 14
#: The states a candidate's signature carries from frame to frame: all but the white η_β,
#: η_g (the last two), which F's columns never pass on (:class:`_Run`).
_CAND = 12
#: Measurements per frame (see :meth:`_Run._prepare`).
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
#: Frames × episodes of one block of the batch path (:meth:`_Run.feed`): bounds its memory
#: (a few kB a cell) while keeping numpy's per-call cost small against the work.
BLOCK_CELLS = 2048
#: Up to this many episodes, the compass recursion runs on Python floats (:meth:`_Run._compass`).
_FLOAT_LOOP_EPISODES = 8
#: F's entries (row, column) that vary by frame (the others: :class:`_Run`'s ``_mats``).
_F_VARY = (
    (EP, EP + 1, EP, EP + 1, SIG, EPSI, EPSI),
    (SIG, SIG, EPSI, EPSI, BA, BTO, GM),
)
#: G Q Gᵀ's non-zero entries (row, column).
_Q_AT = (
    (BG, BG + 1, EP, EP, EP + 1, EP + 1, EP, ETA_B, EP + 1, ETA_B, ETA_B, GM, GM, EPSI, EPSI)
    + (EPSI, ETA_G, ETA_G, SIG),
    (BG, BG + 1, EP, EP + 1, EP, EP + 1, ETA_B, EP, ETA_B, EP + 1, ETA_B, GM, EPSI, GM, EPSI)
    + (ETA_G, EPSI, ETA_G, SIG),
)
#: H's non-zero entries (measurement row, state column), in the order _prepare fills them.
_H_AT = (
    (0, 0, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 5, 5, 6, 6, 6, 6, 6),
    (EP, BG, EP + 1, BG + 1, SIG, EPSI, ETA_B, SIG, EPSI, ETA_B, SIG, EPS, EPSI, BC, SIG, BL)
    + (BTO, GM, ETA_G),
)
#: The same entries as flat indices into F (N_STATE²), Fᵀ, H (N_MEAS × N_STATE) and Hᵀ.
_F_FLAT = np.array(_F_VARY[0]) * N_STATE + np.array(_F_VARY[1])
_Q_FLAT = np.array(_Q_AT[0]) * (N_STATE + 1) + np.array(_Q_AT[1])
_H_FLAT = np.array(_H_AT[0]) * N_STATE + np.array(_H_AT[1])
_H_FLAT_T = np.array(_H_AT[1]) * N_MEAS + np.array(_H_AT[0])
#: Widths of the per-frame map's operands (:class:`_Run`): W's right operand [H F, 0, the
#: signal's rows, H P⁻, H x − z], a candidate's input [−μ, Σρν/S, d] and output [−μ',
#: Σρν/S, ρ̃/√2].
_IN = _CAND + 1 + 4
_LHS = _IN + N_STATE + 1
_OUT = _CAND + 1 + N_MEAS
_EYE_MEAS = np.eye(N_MEAS)
#: F's varying entries as flat indices into [Fᵀ 0; 0 1] (all are the candidates' states).
_F_FLAT_T = np.array(_F_VARY[1]) * (N_STATE + 1) + np.array(_F_VARY[0])
#: The map's entries (flat, in :class:`_Run`'s ``lin``) that F and the passed-on sum add:
#: F's diagonal on the candidates' states, the sum's own, then F's varying entries.
_LIN_AT = np.concatenate(
    [np.arange(_CAND + 1) * (_IN + 1), np.array(_F_VARY[0]) * _IN + np.array(_F_VARY[1])]
)
assert max(_F_VARY[0] + _F_VARY[1]) < _CAND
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


class _HeadingGains:
    """Gains of the onboard heading filter at frames 1..n, extended on demand.

    The filter's covariance does not depend on the data, so neither do its gains; the
    model is :func:`spoofbench.sensors.heading_model`, the one the sensors run. They are
    computed once per process for each profile and frame rate (:func:`heading_gains`):
    the recursion costs tens of µs a frame, more than the bound's own frame.
    """

    def __init__(self, profile: SensorProfile, dt: float) -> None:
        from spoofbench.sensors import heading_model

        self.f, self.q, self.r, self.p = heading_model(profile, dt)
        self.gains = np.empty((0, 2))

    def upto(self, n: int) -> np.ndarray:
        """The gains (≥ n, 2): row k − 1 is frame k's."""
        if n > len(self.gains):
            f, q, r, p = self.f, self.q, self.r, self.p
            more = np.empty((max(n - len(self.gains), len(self.gains), 1024), 2))
            for k in range(len(more)):
                p = f @ p @ f.T + q
                s = p[0, 0] + r
                gain = p[:, 0] / s
                i_kh = np.eye(2) - np.outer(gain, [1.0, 0.0])
                p = i_kh @ p @ i_kh.T + r * np.outer(gain, gain)
                more[k] = gain
            self.p = p
            self.gains = np.concatenate([self.gains, more])
        return self.gains


_GAINS: dict[tuple[Any, float], _HeadingGains] = {}


def heading_gains(profile: SensorProfile, dt: float, n: int) -> np.ndarray:
    """Gains (n, 2) of the onboard heading filter at frames 1..n (frame 0 starts it)."""
    key = (profile, dt)
    if key not in _GAINS:
        _GAINS[key] = _HeadingGains(profile, dt)
    return _GAINS[key].upto(n)[:n]


# -- the candidates' slots -------------------------------------------------------------------
# A candidate onset j > 0 with lowest set bit 2^L is kept for 2·FINE·2^L frames
# (:func:`keep_candidate`), and level L starts one every 2^(L+1) frames: FINE of a level are
# alive at once, so each level needs FINE slots, and j takes slot (j >> (L+1)) mod FINE of its
# level just as its predecessor there (j − 2·FINE·2^L) leaves. Slots are numbered in order of
# first use, so the first n in use are the first n numbers. Only the window ends a candidate
# before its slot's next one starts.
_LEVELS = 40  # onsets up to 2^40 frames (3,000 years at 10 Hz)


def _slot_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First onset, period and number (in order of first use) of every (level, place) slot."""
    level = np.repeat(np.arange(_LEVELS), FINE)
    place = np.tile(np.arange(FINE), _LEVELS)
    first = np.concatenate([[0], (1 << level) * (2 * place + 1)])
    period = np.concatenate([[np.iinfo(np.int64).max], 2 * FINE * (1 << level)])
    order = np.argsort(first, kind="stable")
    number = np.empty_like(order)
    number[order] = np.arange(len(order))
    return first[order], period[order], number


#: Per slot number: its first onset frame and its period (frames between its occupants);
#: per (level, place) index 1 + FINE·level + place (0: onset 0), its number.
_SLOT_FIRST, _SLOT_PERIOD, _SLOT_NUMBER = _slot_table()


def _slot_numbers(onset: np.ndarray) -> np.ndarray:
    """The slot number of candidate onsets (frame indices ≥ 0)."""
    low = onset & -onset  # lowest set bit, 0 for onset 0
    level = np.log2(np.maximum(low, 1)).astype(np.int64)
    index = np.where(onset == 0, 0, 1 + FINE * level + (onset >> (level + 1)) % FINE)
    return _SLOT_NUMBER[index]


_SLOT_BY_FRAME = _slot_numbers(np.arange(1 << 14))


def _slot_of(onset: np.ndarray) -> np.ndarray:
    """:func:`_slot_numbers`, looked up for the first frames (cheaper per call)."""
    if onset[-1] < len(_SLOT_BY_FRAME):
        return _SLOT_BY_FRAME[onset]
    return _slot_numbers(onset)


def _slots_in_use(frame: np.ndarray) -> np.ndarray:
    """How many slot numbers have had an occupant by ``frame`` (inclusive)."""
    return np.searchsorted(_SLOT_FIRST, frame, side="right")


class _Block:
    """Everything of K frames of E episodes that does not depend on the filter's state,
    computed for the block at once with the operations (and rounding) a frame-by-frame
    evaluation would use: transition F, noise Q, measurement rows H (zeroed where absent),
    z, what R adds to S, the absent mask, the state's heading increment, the position
    reference's anchoring shift, the new candidates' directions, and the attack's offset
    magnitude and rate at each candidate slot (set by :meth:`_Run._schedule`)."""

    __slots__ = (
        *("f", "q", "h", "z", "r_add", "absent", "dpsi", "shift", "shifted"),
        *("unit", "signal", "gap"),
    )


def _whiten(s: np.ndarray, w: np.ndarray, minus_w_t: np.ndarray, aug: np.ndarray) -> None:
    """``w`` ← W = L⁻¹ (E, 7, 7), L the Cholesky factor of the innovation covariances S
    (E, 7, 7), so that Wᵀ W = S⁻¹ and W ν has unit covariance; ``minus_w_t`` ← −Wᵀ.

    One LAPACK call, on ``aug`` (E, 14, 14) = [[·, I], [I, c I]]: the Cholesky factor of
    [[S, I], [I, c I]] has L⁻ᵀ below L (whatever c, as long as the whole is positive
    definite: c is huge). numpy's per-matrix inverse costs several times more. Where LAPACK
    refuses (an S not positive definite, e.g. NaN in one episode), the row reduction of
    [S | I] by L⁻¹, [Lᵀ | L⁻¹], episode by episode in effect (NaN stays in its episode).
    """
    aug[:, :N_MEAS, :N_MEAS] = s
    try:
        low = np.linalg.cholesky(aug)[:, N_MEAS:, :N_MEAS]
    except np.linalg.LinAlgError:
        pass
    else:
        w[...] = low.transpose(0, 2, 1)
        np.negative(low, out=minus_w_t)
        return
    n = s.shape[0]
    a = np.empty((N_MEAS, 2 * N_MEAS, n))
    a[:, :N_MEAS] = s.transpose(1, 2, 0)
    a[:, N_MEAS:] = _EYE_MEAS[:, :, None]
    for j in range(N_MEAS):  # row j of L⁻¹ is zero beyond column j
        row = a[j, j + 1 : N_MEAS + j + 1]
        row /= np.sqrt(a[j, j])
        if j < N_MEAS - 1:
            a[j + 1 :, j + 1 : N_MEAS + j + 1] -= row[: N_MEAS - 1 - j, None] * row[None, :]
    w[...] = a[:, N_MEAS:].transpose(2, 0, 1)
    np.negative(a[:, N_MEAS:].transpose(2, 1, 0), out=minus_w_t)


def _joseph(px: np.ndarray, w: np.ndarray, h: np.ndarray, w_hpx: np.ndarray, r: np.ndarray) -> None:
    """[P | x] ← [(I − K H) P (I − K H)ᵀ + K R Kᵀ | x + B ν̃], K = B W, from W's product
    ``w_hpx`` = [Bᵀ, −ν̃] (E, 7, 15) and the innovations' R (E, 7).

    P − B Bᵀ loses the digits of the diffuse prior (DIFFUSE_M², against metres² after
    the first fix: ~1e-10 of the filter's precision, and of the scores); Joseph's form keeps
    them. Used on the frames where a diffuse position meets its first fix."""
    b = w_hpx[:, :, :N_STATE].transpose(0, 2, 1)
    gain = b @ w  # K (E, 14, 7)
    a = np.eye(N_STATE) - gain @ h
    p = a @ px[:, :, :N_STATE] @ a.transpose(0, 2, 1)
    p += (gain * r[:, None, :]) @ gain.transpose(0, 2, 1)
    px[:, :, N_STATE] -= np.einsum("eim,em->ei", b, w_hpx[:, :, N_STATE])
    px[:, :, :N_STATE] = p


def _augmented(n: int) -> np.ndarray:
    """[[0, I], [I, c I]] (n, 14, 14) for :func:`_whiten`, c far above any 1/λ(S)."""
    aug = np.zeros((n, 2 * N_MEAS, 2 * N_MEAS))
    aug[:, :N_MEAS, N_MEAS:] = aug[:, N_MEAS:, :N_MEAS] = _EYE_MEAS
    aug[:, N_MEAS:, N_MEAS:] = 1e100 * _EYE_MEAS
    return aug


def _transposed(a: np.ndarray) -> np.ndarray:
    """``a`` with its last two axes swapped, in memory: numpy's matmul multiplies by a
    transposed view (as its second operand) several times more slowly."""
    return np.ascontiguousarray(np.swapaxes(a, -1, -2))


class _Run:
    """The filter and the candidates of E episodes in lockstep, fed a block of frames at a
    time (:meth:`feed`): a block's data-only quantities are vectorised (:class:`_Block`),
    the per-frame loop keeps only the filter's recursion, and the candidates live in fixed
    slots (no array grows or shrinks per frame). Each frame's arithmetic does not depend on
    how the frames were cut into blocks, so streaming (blocks of one frame) equals batch to
    the bit.

    Per frame, with W = L⁻¹ the whitener of the innovations (:func:`_whiten`), G = W H F
    and B = P⁻ Hᵀ Wᵀ (so the gain is B W and P = P⁻ − B Bᵀ), a candidate's whitened
    innovation trace ρ̃ = W ρ = W d − G μ, its next signature μ' = F μ + B ρ̃ and its
    Σρν/S + ρ̃·ν̃ (ν̃ = W ν) are one linear map of [−μ, Σρν/S, d]: every candidate of an
    episode goes through it in one matrix product, and Σρ²/S is Σ |ρ̃|². Building the map
    costs a few 7×14 products an episode. A signature's white states (η_β, η_g) never
    reach the next frame (F's columns for them are zero), so candidates carry the others.
    """

    def __init__(self, bound: Bound, n_episodes: int, record: bool = False) -> None:
        self.b = bound
        self.m = bound._model_for(bound._dt)
        self.n = n_episodes
        self.k = 0
        #: Per frame, each measurement's ν²/S (E, 7), NaN where absent, if recording.
        self.nis: list[np.ndarray] | None = [] if record else None
        #: Per frame, νᵀS⁻¹ν (E,) if recording: −½ its sum is the log-likelihood (+ const).
        self.quad: list[np.ndarray] = []
        self.last_t = math.nan
        n = self.n
        self.px = np.zeros((n, N_STATE, N_STATE + 1))  # [P | x]: one product moves both
        self.s_ref = np.zeros(n)
        self.p_ref = np.zeros((n, 2))
        self.anchored = np.zeros(n, dtype=bool)
        self.psi = np.zeros(n)
        self.b_hat = np.zeros(n)  # the onboard filter's bias estimate
        # Per slot: its occupant's onset time, and whether the window has ended it.
        self.slot_t0 = np.zeros(0)
        self.slot_over = np.zeros(0, dtype=bool)
        self.half_q = np.zeros((n, 0))  # ½ Σρ²/S of each slot's candidate
        # East, north, east, north of each slot's candidate's direction (d's four rows).
        self.units = np.zeros((n, 4, 0))
        # Per slot (a column), the map's input [−μ, Σρν/S, d] (the first _IN rows) and,
        # after the map, its output [−μ', Σρν/S, ρ̃/√2]: two buffers, used in turn.
        self.cand = (np.zeros((n, _OUT, 0)), np.zeros((n, _OUT, 0)))
        self._alive = np.zeros(0, dtype=bool)
        # The frame's matrices, their constant entries set (the others: _F_VARY, _H_AT).
        # F: the identity, but the GNSS bias and gyro Gauss–Markov decays and zero for the
        # white η_β, η_g; [Fᵀ 0; 0 1] moves [F P | F x] to [F P Fᵀ | F x]. Transposes are laid
        # out in memory (numpy multiplies by a transposed view more slowly).
        f = np.broadcast_to(np.eye(N_STATE), (n, N_STATE, N_STATE)).copy()
        f[:, BG, BG] = f[:, BG + 1, BG + 1] = self.m.phi_g
        f[:, GM, GM] = self.m.phi_gyro
        f[:, ETA_B, ETA_B] = f[:, ETA_G, ETA_G] = 0.0
        f_t = np.zeros((n, N_STATE + 1, N_STATE + 1))
        f_t[:, :N_STATE, :N_STATE] = f
        f_t[:, N_STATE, N_STATE] = 1.0
        h = np.zeros((n, N_MEAS, N_STATE))
        # W's operand [H F (the candidates' columns), 0, the signal's rows, H P, H x − z],
        # and the map's left factor: rows −B (the candidates' states), ν̃ᵀ and I/√2.
        lhs = np.zeros((n, N_MEAS, _LHS))
        lhs[:, :, _CAND + 1 : _IN] = np.eye(N_MEAS)[:, :4]
        rhs = np.zeros((n, _OUT, N_MEAS))
        rhs[:, _CAND + 1 :] = np.eye(N_MEAS) * math.sqrt(0.5)
        self._mats = (f, f_t, h, _transposed(h), lhs, rhs)
        # What the map adds to rhs @ (W's product): F on the candidates' states, and the
        # sum passed on (:data:`_LIN_AT`): the constant entries, then F's varying ones.
        self._lin_add = np.concatenate([np.diagonal(f[0])[:_CAND], [1.0]])

    @property
    def cov(self) -> np.ndarray:
        """The filter's covariance (E, N_STATE, N_STATE)."""
        return self.px[:, :, :N_STATE]

    @cov.setter
    def cov(self, value: np.ndarray) -> None:
        self.px[:, :, :N_STATE] = value

    def candidates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Onset frames (C,), Σρν/S (E, C) and Σρ²/S (E, C) of the candidates of the last
        frame fed (before its pruning)."""
        used = np.flatnonzero(self._alive)
        period, first = _SLOT_PERIOD[used], _SLOT_FIRST[used]
        last = self.k - 1
        onset = first + (last - first) // period * period
        return onset, self.cand[0][:, _CAND, used], 2.0 * self.half_q[:, used]

    # -- a block ----------------------------------------------------------------------------
    def feed(self, t: np.ndarray, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """Advance every episode by the frames ``cols`` (arrays (K, E)) at times ``t`` (K,);
        the scores (K, E). Blocks bound the memory (:data:`BLOCK_CELLS`)."""
        n_frames = len(t)
        scores = np.empty((n_frames, self.n))
        per = max(1, BLOCK_CELLS // self.n)
        for a in range(0, n_frames, per):
            b = min(a + per, n_frames)
            scores[a:b] = self._feed_block(t[a:b], {c: v[a:b] for c, v in cols.items()})
        return scores

    def _feed_block(self, t: np.ndarray, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        n_frames, n = len(t), self.n
        k0 = self.k
        blk = self._prepare(t, cols)
        new_slot, n_after, alive = self._schedule(t, blk)
        px, half_q, units = self.px, self.half_q, self.units
        slots = units.shape[2]  # every slot of the block (those not yet used stay zero)
        cand, spare = self.cand
        f, f_t, h, h_t, lhs, rhs = self._mats
        # Each frame sets only the entries that vary, through flat views (the fastest way
        # numpy sets scattered entries); the other operands are views of reused buffers.
        f_flat, f_t_flat, px_flat = f.reshape(n, -1), f_t.reshape(n, -1), px.reshape(n, -1)
        h_flat, h_t_flat = h.reshape(n, -1), h_t.reshape(n, -1)
        s_flat = np.empty((n, N_MEAS * N_MEAS))
        s_mat = s_flat.reshape(n, N_MEAS, N_MEAS)
        w, minus_w_t = np.empty((n, N_MEAS, N_MEAS)), np.empty((n, N_MEAS, N_MEAS))
        aug = _augmented(n)
        lin = np.empty((n, _OUT, _IN))
        lin_flat = lin.reshape(n, -1)
        lin_add = np.empty((n_frames, n, len(_LIN_AT)))
        lin_add[:, :, : _CAND + 1] = self._lin_add
        lin_add[:, :, _CAND + 1 :] = blk.f
        if k0 == 0:  # frame 0 has no F (its candidate has μ = 0)
            lin_add[0, :, _CAND + 1 :] = 0.0
        work = np.empty((n, N_STATE, N_STATE + 1))
        lam = np.empty((n_frames, n, slots))  # Σρν/S − ½ Σρ²/S after each frame
        lhs_hf, lhs_hpx = lhs[:, :, :_CAND], lhs[:, :, _IN:]
        lhs_hp, minus_nu = lhs_hpx[:, :, :N_STATE], lhs[:, :, -1]
        w_lhs = np.empty((n, N_MEAS, _LHS))
        w_signal, lin_in = w_lhs[:, :, _CAND + 1 : _IN], w_lhs[:, :, :_IN]
        w_hpx, minus_nu_w = w_lhs[:, :, _IN:], w_lhs[:, :, -1]
        b_t = w_hpx[:, :, :N_STATE]
        minus_b, nu_w_row = rhs[:, :_CAND, :N_MEAS], rhs[:, _CAND, :N_MEAS]
        f_cand, hp_cand_t = f[:, :, :_CAND], lhs_hp[:, :, :_CAND].transpose(0, 2, 1)
        signal_in = (
            cand[:, _CAND + 1 : _IN].reshape(n, -1),
            spare[:, _CAND + 1 : _IN].reshape(n, -1),
        )
        # d's rows at each frame: magnitude, magnitude, rate, rate of each slot (× units).
        signal = blk.signal[[0, 0, 1, 1]].transpose(1, 0, 2).reshape(n_frames, 1, -1)
        present = ~blk.absent[:, :, None, :4]  # (K, E, 1, 4)
        for i in range(n_frames):
            if k0 + i:  # frame 0 starts the filter (and its one candidate has μ = 0)
                f_flat[:, _F_FLAT] = f_t_flat[:, _F_FLAT_T] = blk.f[i]
                np.matmul(np.matmul(f, px, out=work), f_t, out=px)
                px_flat[:, _Q_FLAT] += blk.q[i]  # F P Fᵀ + G Q Gᵀ
                px[:, EPSI, -1] += blk.dpsi[i]
            slot = new_slot[i]
            cand[:, : _CAND + 1, slot] = 0.0
            half_q[:, slot] = 0.0
            units[:, :, slot] = blk.unit[i]
            if blk.shifted[i]:  # the position reference starts at the first fix
                px[:, EP : EP + 2, -1] -= blk.shift[i]
            # The map (class docstring).
            h_flat[:, _H_FLAT] = h_t_flat[:, _H_FLAT_T] = blk.h[i]
            np.matmul(h, f_cand, out=lhs_hf)
            np.matmul(h, px, out=lhs_hpx)  # [H P, H x]
            np.matmul(lhs_hp, h_t, out=s_mat)
            s_flat[:, :: N_MEAS + 1] += blk.r_add[i]  # + R on the diagonal
            minus_nu -= blk.z[i]
            _whiten(s_mat, w, minus_w_t, aug)
            np.matmul(w, lhs, out=w_lhs)  # [G, 0, W's signal columns, Bᵀ, −ν̃]
            if blk.gap[i]:  # an absent position or velocity row carries no signal
                w_signal *= present[i]
            np.matmul(hp_cand_t, minus_w_t, out=minus_b)  # −B's candidates' rows: −P Hᵀ Wᵀ
            np.negative(minus_nu_w, out=nu_w_row)
            np.matmul(rhs, lin_in, out=lin)
            lin_flat[:, _LIN_AT] += lin_add[i]
            if self.nis is not None:
                s_diag = s_flat[:, :: N_MEAS + 1]
                self.nis.append(np.where(blk.absent[i], np.nan, minus_nu**2 / s_diag))
                self.quad.append(np.einsum("em,em->e", minus_nu_w, minus_nu_w))
            if k0 + i == 0 or blk.shifted[i]:  # the diffuse position meets its first fix
                _joseph(px, w, h, w_hpx, blk.r_add[i])
            else:
                px -= np.matmul(b_t.transpose(0, 2, 1), w_hpx, out=work)  # P − B Bᵀ, x + B ν̃
            # Every candidate through the map: d is the magnitude·u on the position rows
            # and the rate·u on the velocity rows.
            np.multiply(units.reshape(n, -1), signal[i], out=signal_in[0])
            # Over the slots in use only: BLAS rounds alike for the same sizes, so the
            # arithmetic of a frame does not depend on the block's size.
            used = int(n_after[i])
            np.matmul(lin, cand[:, :_IN, :used], out=spare[:, :, :used])
            rho = spare[:, _CAND + 1 :, :used]
            half_q[:, :used] += np.einsum("emc,emc->ec", rho, rho)
            np.subtract(spare[:, _CAND, :used], half_q[:, :used], out=lam[i, :, :used])
            cand, spare = spare, cand
            signal_in = signal_in[::-1]
        self.cand = (cand, spare)
        self.k = k0 + n_frames
        self.last_t = float(t[-1])
        self._alive = alive[-1]
        glr = lam[:, :, : alive.shape[1]].max(axis=2, initial=0.0, where=alive[:, None, :])
        return np.maximum(0.0, glr)

    def _grow(self, slots: int) -> None:
        """Room for exactly ``slots`` candidate slots (new ones zero, and pruned): the
        frame loop runs over every slot."""
        more = slots - self.half_q.shape[1]
        if more <= 0:
            return

        def pad(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a, np.zeros((*a.shape[:-1], more))], axis=-1)

        self.cand = (pad(self.cand[0]), pad(self.cand[1]))
        self.half_q, self.units = pad(self.half_q), pad(self.units)
        self.slot_t0 = np.concatenate([self.slot_t0, np.zeros(more)])
        self.slot_over = np.concatenate([self.slot_over, np.ones(more, dtype=bool)])

    # -- the data-only quantities of a block --------------------------------------------------
    def _prepare(self, t: np.ndarray, cols: Mapping[str, np.ndarray]) -> _Block:
        """:class:`_Block` of frames ``t`` (K,); advances the references and the onboard
        filter's bias past them. Module docstring: the model; each expression is the one a
        frame-by-frame evaluation uses, so the values are the same to the bit."""
        m = self.m
        n_frames, n = cols["speed"].shape
        first = self.k == 0  # frame 0 starts the filter: no propagation, no compass
        speed, heading, gyro = cols["speed"], cols["heading"], cols["yaw_rate"]
        beta = np.arctan(0.5 * np.tan(cols["steering"]))
        dt = (t - np.concatenate([[self.last_t], t[:-1]]))[:, None]  # (K, 1)
        psi_prev = np.concatenate([(heading[0] if first else self.psi)[None], heading[:-1]])
        self.psi = heading[-1].copy()
        # Speed reference: the accelerometer integrated from the first wheel speed.
        lead = speed[0] if first else self.s_ref
        incs = dt * cols["accel_long"]
        s_ref = np.cumsum(np.concatenate([lead[None], incs[1:] if first else incs]), axis=0)
        if not first:
            s_ref = s_ref[1:]
        s_prev = np.concatenate([self.s_ref[None], s_ref[:-1]])
        self.s_ref = s_ref[-1].copy()
        # Position reference: integrated from speed and course, started at the first fix.
        ue_p, un_p = _unit(psi_prev + beta)
        u_prop, n_prop = (ue_p, un_p), (-un_p, ue_p)
        steps = (dt * s_prev)[..., None] * np.stack(u_prop, axis=-1)
        gnss = np.stack([cols["gnss_e"], cols["gnss_n"]], axis=-1)
        valid = (cols["gnss_valid"] > 0) & np.isfinite(cols["gnss_e"]) & np.isfinite(cols["gnss_n"])
        if first:
            self.cov = m.prior(speed[0])
            self.anchored = cols["gnss_valid"][0] > 0
            self.p_ref = np.where(self.anchored[:, None], gnss[0], 0.0)
        seen = np.logical_or.accumulate(np.concatenate([self.anchored[None], valid]), axis=0)
        newly = valid & ~seen[:-1]
        self.anchored = seen[-1]
        shifted = newly.any(axis=1)
        p_ref = np.empty((n_frames, n, 2))
        shift = np.zeros((n_frames, n, 2))
        a, cur = 0, self.p_ref
        if first:
            p_ref[0], a = cur, 1
        stops = np.flatnonzero(shifted).tolist() if shifted.any() else []
        for stop in [*stops, n_frames - 1]:
            if stop < a:
                continue
            p_ref[a : stop + 1] = np.cumsum(
                np.concatenate([cur[None], steps[a : stop + 1]]), axis=0
            )[1:]
            if shifted[stop]:
                shift[stop] = np.where(newly[stop][:, None], gnss[stop] - p_ref[stop], 0.0)
                p_ref[stop] = p_ref[stop] + shift[stop]
            a, cur = stop + 1, p_ref[stop]
        self.p_ref = p_ref[-1].copy()
        blk = _Block()
        blk.shift, blk.shifted = shift, shifted
        blk.dpsi = _wrap(heading - psi_prev) - dt * gyro
        compass = self._compass(heading, psi_prev, gyro)
        # F's entries that vary (:data:`_F_VARY`), and G Q Gᵀ's (:data:`_Q_AT`: the einsum
        # over G's six noise columns, written out term by term).
        blk.f = f = np.empty((n_frames, n, len(_F_VARY[0])))
        blk.q = q = np.empty((n_frames, n, len(_Q_AT[0])))
        drift = [(dt * s_prev) * n_prop[axis] for axis in (0, 1)]  # G's η_β column
        for axis in (0, 1):
            f[..., axis] = dt * u_prop[axis]
            f[..., 2 + axis] = -dt * s_prev * n_prop[axis]
            q[..., axis] = m.bg_drive2
            for other in (0, 1):
                q[..., 2 + 2 * axis + other] = (drift[axis] * m.beta2) * drift[other]
            q[..., 6 + 2 * axis] = q[..., 7 + 2 * axis] = drift[axis] * m.beta2
        f[..., 4], f[..., 5], f[..., 6] = -dt, dt, dt * m.phi_gyro
        q[..., 10] = m.beta2
        q[..., 11] = m.gm_drive2
        q[..., 12] = q[..., 13] = dt * m.gm_drive2
        q[..., 14] = (dt * m.gm_drive2) * dt + (dt * m.gyro2) * dt
        q[..., 15] = q[..., 16] = dt * m.gyro2
        q[..., 17] = m.gyro2
        q[..., 18] = (-dt * m.accel2) * -dt
        # The measurements: GNSS east, north; Doppler east, north; wheel; compass; lateral
        # accelerometer. H's entries (:data:`_H_AT`), z and R (NaN where absent).
        blk.h = h = np.zeros((n_frames, n, len(_H_AT[0])))
        z = np.zeros((n_frames, n, N_MEAS))
        r = np.full((n_frames, n, N_MEAS), np.nan)
        scale = cols["gnss_hdop"] / m.profile.hdop_mean
        for axis, col in enumerate(("gnss_e", "gnss_n")):
            h[..., 2 * axis] = 1.0
            h[..., 2 * axis + 1] = scale
            r[:, :, axis] = np.where(valid, (scale**2) * m.gnss_white2, np.nan)
            z[:, :, axis] = np.where(valid, cols[col] - p_ref[:, :, axis], 0.0)
        vel_ok = valid & np.isfinite(cols["gnss_speed"]) & np.isfinite(cols["gnss_course"])
        ue, un = _unit(heading + beta)
        ce, cn = _unit(cols["gnss_course"])
        for axis, (u_ax, n_ax, v_ax) in enumerate(((ue, -un, ce), (un, ue, cn))):
            row = 2 + axis
            h[..., 4 + 3 * axis] = u_ax
            h[..., 5 + 3 * axis] = -s_ref * n_ax
            h[..., 6 + 3 * axis] = s_ref * n_ax
            z[:, :, row] = np.where(vel_ok, cols["gnss_speed"] * v_ax - s_ref * u_ax, 0.0)
            r[:, :, row] = np.where(vel_ok, m.vel2, np.nan)
        h[..., 10], h[..., 11] = 1.0, s_ref
        z[:, :, 4], r[:, :, 4] = speed - s_ref, m.wheel2
        later = slice(1 if first else 0, None)  # frame 0's compass is the heading: nothing new
        h[later, :, 12], h[later, :, 13] = -1.0, 1.0
        z[later, :, 5], r[later, :, 5] = _wrap(compass[later] - heading[later]), m.compass2
        h[..., 14], h[..., 15] = gyro, 1.0
        h[..., 16] = h[..., 17] = h[..., 18] = -s_ref
        z[:, :, 6], r[:, :, 6] = cols["accel_lat"] - s_ref * gyro, m.accel2
        blk.absent = absent = ~np.isfinite(r)
        blk.gap = absent[:, :, :4].any(axis=(1, 2))  # a position or velocity row absent
        if absent.any():
            h *= ~absent[:, :, _H_AT[0]]
            z[absent] = 0.0
            r[absent] = 1.0
        blk.z, blk.r_add = z, r
        # The direction of the offset of a candidate starting at each frame.
        if self.b.direction_kind == "lateral":
            ue, un = -np.sin(heading), np.cos(heading)
        elif self.b.direction_kind == "longitudinal":
            ue, un = np.cos(heading), np.sin(heading)
        else:
            ue, un = (np.full((n_frames, n), c) for c in self.b.fixed_unit)
        blk.unit = np.stack([ue, un, ue, un], axis=-1)  # (K, E, 4): as d's rows
        return blk

    def _compass(self, heading: np.ndarray, psi_prev: np.ndarray, gyro: np.ndarray) -> np.ndarray:
        """The raw compass readings (K, E), recovered from the onboard filter's recursion
        (NaN at frame 0, which starts it). A recursion, so a loop over frames: on Python
        floats for a few episodes (numpy's per-call cost would dominate), else on arrays;
        both compute wrap_angle's π − ((π − a) mod 2π) with the same floor-mod."""
        n_frames, n = heading.shape
        start = 1 if self.k == 0 else 0
        gains = self.b.gain_table(self.k + n_frames)[self.k + start - 1 : self.k + n_frames - 1]
        out = np.full((n_frames, n), np.nan)
        dt, b_hat = self.m.dt, self.b_hat.copy()
        if n <= _FLOAT_LOOP_EPISODES:
            pi, tau = math.pi, math.tau
            k0s, k1s = gains[:, 0].tolist(), gains[:, 1].tolist()
            for e in range(n):
                b, found = float(b_hat[e]), []
                rows = zip(
                    psi_prev[start:, e].tolist(),
                    heading[start:, e].tolist(),
                    gyro[start:, e].tolist(),
                    k0s,
                    k1s,
                    strict=True,
                )
                for prev, psi, rate, k0, k1 in rows:
                    pred = prev + dt * (rate - b)
                    w = pi - (pi - (psi - pred)) % tau
                    innovation = (w + tau if w <= -pi else w) / k0
                    b = b + k1 * innovation
                    found.append(pred + innovation)
                out[start:, e], b_hat[e] = found, b
        else:
            for i in range(start, n_frames):
                k0, k1 = gains[i - start]
                pred = psi_prev[i] + dt * (gyro[i] - b_hat)
                innovation = _wrap(heading[i] - pred) / k0
                b_hat = b_hat + k1 * innovation
                out[i] = pred + innovation
        self.b_hat = b_hat
        return out

    # -- the candidates' schedule -------------------------------------------------------------
    def _schedule(self, t: np.ndarray, blk: _Block) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each frame of the block: the new candidate's slot, how many slots are in use
        and which of them are alive (K, S); sets ``blk.signal``, the attack's offset
        magnitude and rate (K, S) at each slot's candidate (zero where none is alive).

        A candidate is alive from its frame until a pruning drops it: the thinning of
        :func:`keep_candidate` (its slot's next occupant then starts) or the window, checked
        after each frame on the candidate's age in time then.
        """
        n_frames, k0 = len(t), self.k
        frames = k0 + np.arange(n_frames)
        new_slot = _slot_of(frames)
        n_after = _slots_in_use(frames)
        slots = int(n_after[-1])
        self._grow(slots)
        if n_frames == 1:  # one frame (streaming): the carried state says it all
            s = int(new_slot[0])
            self.slot_t0[s], self.slot_over[s] = t[0], False
            t0 = self.slot_t0[:slots]
            alive = ~self.slot_over[None, :slots]
        else:
            first, period = _SLOT_FIRST[:slots], _SLOT_PERIOD[:slots]
            # Each slot's occupant at each frame: the frame it started (−1: none yet).
            ahead = frames[:, None] - first
            started = np.where(ahead >= 0, first + ahead // period * period, -1)
            in_block = started >= k0
            t0 = np.where(in_block, t[np.maximum(started - k0, 0)], self.slot_t0[:slots])
            # Alive at frame i: started, and not pruned by the window after any frame of its
            # own before i (``prior``: the last frame of the block that pruned the slot's
            # candidate; ``earlier``: pruned in an earlier block).
            over = ~((t[:, None] + self.m.dt) - t0 <= self.b.window_s)
            last_over = np.maximum.accumulate(np.where(over, frames[:, None], -1), axis=0)
            prior = np.concatenate([np.full((1, slots), -1), last_over[:-1]])
            earlier = ~in_block & self.slot_over[:slots]
            alive = (started >= 0) & (prior < started) & ~earlier
            self.slot_t0[:slots] = t0[-1]
        # Pruned by the window after the frame (as one frame at a time: a NaN age prunes too).
        over = ~((t[-1] + self.m.dt) - t0.reshape(-1, slots)[-1] <= self.b.window_s)
        self.slot_over[:slots] = ~alive[-1] | over
        mag, rate = self.b.shape(np.where(alive, t[:, None] - t0, -1.0).ravel())
        blk.signal = np.stack([mag, rate]).reshape(2, n_frames, slots)
        return new_slot, n_after, alive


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
        road_heading: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        number_option("bound", "window_s", window_s)
        if road_heading is not None and not (
            isinstance(road_heading, int | float)
            and not isinstance(road_heading, bool)
            and -math.tau <= road_heading <= math.tau
        ):
            raise ConfigError(
                f"bound: option road_heading = {road_heading!r} must be a heading in radians "
                "(the one heading of a straight road's lanes) or None"
            )
        self.road_heading = None if road_heading is None else float(road_heading)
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
        """The sensor profile, whether each frame is one simulation step of truth, and on
        a straight road (every lane straight, one heading) that heading."""
        substeps = scenario.env_config.get("simulation_frequency", scenario.policy_hz)
        context = {
            "profile": profile or scenario.profile,
            "exact_kinematics": scenario.policy_hz == scenario.gnss_hz
            and substeps == scenario.policy_hz,
        }
        heading = straight_road_heading(scenario)
        if heading is not None:  # a straight road: the road directions are fixed ones
            context["road_heading"] = heading
        return context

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
        if self._profile_.lane_camera:
            return (
                "reference: the lane camera is not modelled (the bound reads GNSS, IMU and "
                "odometry), so a detector that uses it may do better"
            )
        if not self.exact_kinematics:
            return "reference: frames span more than one simulation step of truth"
        if attack.direction in ROAD_DIRECTIONS and self.road_heading is None:
            return (
                f"reference: the {attack.direction} offset follows the lanes row by row; "
                "off a straight road the bound models it as longitudinal at onset"
            )
        return "bound"

    @property
    def direction_kind(self) -> str:
        """The direction the model uses: the attack's, but a road direction is ``fixed``
        along a straight road's heading, else ``longitudinal`` (module docstring)."""
        direction = self._attack_.direction
        if direction in ROAD_DIRECTIONS:
            return "longitudinal" if self.road_heading is None else "fixed"
        return direction

    @property
    def fixed_unit(self) -> np.ndarray:
        if self._attack_.direction in ROAD_DIRECTIONS and self.road_heading is not None:
            return np.array([math.cos(self.road_heading), math.sin(self.road_heading)])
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

    def gain_table(self, n: int) -> np.ndarray:
        """The onboard heading filter's gains at frames 1..n (row k − 1: frame k)."""
        return heading_gains(self._profile_, self._dt, n)

    def _set_rate(self, dt: float) -> None:
        if self._dt is None or abs(dt - self._dt) > 1e-9 * dt:
            self._dt = dt

    # -- streaming -----------------------------------------------------------------------
    def reset_state(self) -> None:
        self._stream: _Run | None = None
        self._first: tuple[float, dict[str, np.ndarray]] | None = None

    def update(self, frame: Mapping[str, float]) -> float:
        t = float(frame["t"])
        cols = {c: np.array([[float(frame.get(c, math.nan))]]) for c in COLUMNS}
        if self._stream is None:
            if self._first is None:  # the frame rate is known from the second frame on
                self._first = (t, cols)
                return 0.0
            t0, first = self._first
            self._set_rate(t - t0)
            self._stream = _Run(self, 1)
            self._stream.feed(np.array([t0]), first)
        return float(self._stream.feed(np.array([t]), cols)[0, 0])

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
        self._set_rate(float(t[1] - t[0]))
        run = _Run(self, n_eps, record=record)
        scores = run.feed(t, cols)
        if record:
            keep = t - t[0] >= skip_s
            return [np.asarray(run.nis)[keep][:, e] for e in range(n_eps)]
        scores[0] = 0.0  # as streaming: the first frame of a segment cannot know the rate
        return scores


def straight_road_heading(scenario: Any) -> float | None:
    """The one heading of every lane of ``scenario``'s road map when they are all straight
    and run one way (there a road direction is a fixed direction), else None; None too for
    a scenario whose road cannot be exported as a map."""
    from spoofbench.world.roadmap_export import road_map

    try:
        lanes = road_map(scenario).lanes
    except ConfigError:
        return None
    headings = {float(lane.headings[0]) for lane in lanes}
    straight = all(len(lane.points) == 2 for lane in lanes)
    return headings.pop() if straight and len(headings) == 1 else None


def _column(table: pd.DataFrame, name: str) -> np.ndarray:
    """A column as floats; an absent optional one (:data:`OPTIONAL`) is all NaN."""
    if name in table:
        return table[name].to_numpy(dtype=float)
    return np.full(len(table), np.nan)


def _plain(params: Mapping[str, Any]) -> dict[str, Any]:
    """Attack parameters as JSON-ready values (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in params.items()}
