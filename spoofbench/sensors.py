"""Sensor emulation: a truth trajectory seen through GNSS, IMU, wheel and steering sensors.

A :class:`SensorSuite` turns the truth rows of one GNSS interval into one observation
frame (the models and every figure: docs/sensors.md, 'Sensors'):

- **GNSS** position = truth + a per-axis first-order Gauss–Markov bias + white noise, both
  scaled by HDOP relative to its mean; HDOP is a slowly varying log-normal process and the
  satellite count follows it (fewer satellites, higher HDOP). Optional outages (Poisson
  starts, exponential lengths) report no fix: ``gnss_valid = 0``, NaN position and
  velocity, HDOP 99.99, few satellites. GNSS velocity is the true velocity vector plus
  white noise, reported as ``gnss_speed`` and ``gnss_course`` (same angle convention as
  ``heading``), as a receiver computes them from Doppler. The true velocity points along
  the course ψ + β, β = atan(½ tan δ) the kinematic bicycle's slip at the frame's
  steering δ, as highway-env moves the car: along the heading alone, every lane change
  would show a lateral velocity v·sin β that the positions do not have.
- **IMU**: gyro = true yaw rate + turn-on bias + Gauss–Markov bias instability + white
  noise; accelerometers = truth + turn-on bias + white noise (gravity and tilt are not
  modelled). Both are averaged over the GNSS interval, as a real IMU integrates, so the
  white noise of a density N has standard deviation N·√gnss_hz.
- **Wheel speed**: mean true speed over the interval times a per-episode scale factor,
  plus white noise, quantised. **Steering**: truth plus small white noise.
- **Lane camera** (profiles with ``lane_camera = 1``): the lateral offset in the lane,
  the heading relative to the lane, the lane width and a confidence, from the truth of
  the car in its lane plus noise, dropouts and low confidence around lane crossings
  (:class:`_LaneCamera`; its own random stream). A profile without one has no camera
  columns, and nothing is drawn.
- **Truth** rides along: the true position, heading and speed, and the true car's lane
  (``lane_lateral``, ``lane_width``, ``lane_heading``; NaN for a trajectory without them),
  all copied from the frame's last truth row.
- **Onboard heading**: a filterpy :class:`~filterpy.kalman.KalmanFilter` on
  ``[ψ, gyro bias]`` integrates the gyro and is corrected by a magnetometer (compass)
  heading (filterpy gives the gains, which do not depend on the data; the state
  recursion is replayed on floats, bit for bit, see :class:`_HeadingFilter`). The
  compass is independent of GNSS on purpose: a heading from a GNSS/INS fusion would
  follow the spoofer's fake course, and the motion reference that residual detectors
  compare GNSS against would then be spoofed too. A real car's AHRS (gyro +
  magnetometer) is not moved by a GNSS spoofer, so neither is this one.

Reproducibility: every noise stream has its own child of ``SeedSequence(seed)``, so
changing one profile parameter rescales its stream without reshuffling the others. The
truth-independent noise is drawn in fixed blocks of :data:`BLOCK` frames; streaming
(:meth:`SensorSuite.step`, one frame at a time, as the live environment and the closed
loop do) and batch (:meth:`SensorSuite.run`, vectorised, behind :func:`emulate`) consume
the same blocks and run one elementwise kernel (:func:`_measure`, :func:`_camera_columns`),
so they agree to the bit: batch on arrays (:class:`ArrayOps`), streaming on the frame's
Python floats (:class:`FloatOps`: the same IEEE arithmetic, numpy's own transcendental
functions), which costs a few µs a frame instead of the ~90 µs of 1-frame arrays.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.episode import (
    CAMERA_COLUMNS,
    OBS_COLUMNS,
    OPTIONAL_OBS_COLUMNS,
    TRUTH_COLUMNS,
    Episode,
    frame_scalars,
)
from spoofbench.errors import ConfigError, DataError

DEG = math.pi / 180.0
#: Standard gravity, for accelerometer figures quoted in µg.
G0 = 9.80665
#: Frames of truth-independent noise drawn at a time (streaming and batch alike).
BLOCK = 1024
#: HDOP and satellite count a receiver reports while it has no fix.
NO_FIX_HDOP = 99.99

#: Trajectory columns the sensors read (``crashed`` is not a measurement).
TRUTH_INPUTS: tuple[str, ...] = (
    "t",
    "true_e",
    "true_n",
    "true_heading",
    "true_speed",
    "yaw_rate",
    "accel_long",
    "accel_lat",
    "steering",
)
#: Trajectory columns of the true car's lane, copied to the frame as truth when present
#: (NaN otherwise: a trajectory made by hand may have no lanes); see :mod:`spoofbench.harm`.
LANE_INPUTS: tuple[str, ...] = ("lane_lateral", "lane_width", "lane_heading")
#: Frame columns in the order :meth:`SensorSuite.step` returns them: every observation and
#: truth column of the Episode schema, the lane camera's included (a profile without a
#: camera leaves those out: :func:`frame_columns`).
FRAME_COLUMNS: tuple[str, ...] = (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS, *TRUTH_COLUMNS)


def frame_columns(profile: SensorProfile) -> tuple[str, ...]:
    """The columns a profile's frames have: :data:`FRAME_COLUMNS`, less the camera's
    where the profile has no camera (an episode carries only the sensors the car has)."""
    if profile.lane_camera:
        return FRAME_COLUMNS
    return tuple(c for c in FRAME_COLUMNS if c not in CAMERA_COLUMNS)


def observation_columns(profile: str | SensorProfile) -> tuple[str, ...]:
    """The observation columns of a synthetic episode under ``profile``."""
    columns = frame_columns(get_profile(profile))
    return tuple(c for c in columns if c in (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS))


#: One independent random stream per noise source; append new ones at the end.
STREAMS: tuple[str, ...] = (
    "gnss_bias",
    "gnss_white",
    "hdop",
    "outage",
    "gnss_vel",
    "gyro_white",
    "gyro_bias",
    "gyro_turn_on",
    "accel_white",
    "accel_bias",
    "wheel_white",
    "wheel_scale",
    "steering_white",
    "compass_white",
    "compass_bias",
    "camera",
)


def wrap_angle(angle: Any) -> Any:
    """Wrap radians to (−π, π]: a float for a float (fast path for the filter), else an array.

    Both branches compute ``π − ((π − a) mod 2π)`` with the same floor-mod, so they agree.
    """
    if isinstance(angle, float):
        w = math.pi - (math.pi - angle) % math.tau
        return w + math.tau if w <= -math.pi else w
    w = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2 * np.pi)
    return np.where(w <= -np.pi, w + 2 * np.pi, w)


class ArrayOps:
    """The operations of the shared elementwise kernels on arrays of ``n`` frames: numpy's.

    The kernels (:func:`_measure`, :func:`_camera_columns`, the attacks' ``vector_columns``)
    are written once against an ``ops`` object, so batch (these) and streaming
    (:class:`FloatOps`) run the same source. Arithmetic (+ − × ÷, comparisons) is written
    inline: numpy float64 arrays and Python floats are both IEEE doubles, so it gives the
    same bits either way.
    """

    where = staticmethod(np.where)
    isfinite = staticmethod(np.isfinite)
    rint = staticmethod(np.rint)
    tan = staticmethod(np.tan)
    arctan = staticmethod(np.arctan)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    hypot = staticmethod(np.hypot)
    arctan2 = staticmethod(np.arctan2)

    @staticmethod
    def zeros(like: np.ndarray) -> np.ndarray:
        """Zeros, one per frame of ``like`` (``zeros_int``: as int64)."""
        return np.zeros(len(like))

    @staticmethod
    def zeros_int(like: np.ndarray) -> np.ndarray:
        return np.zeros(len(like), dtype=np.int64)

    @staticmethod
    def any(mask: np.ndarray) -> bool:
        """Whether any frame is selected (a kernel may skip work no frame uses)."""
        return bool(mask.any())

    @staticmethod
    def all(mask: np.ndarray) -> bool:
        return bool(mask.all())

    @staticmethod
    def to_int(mask: np.ndarray) -> np.ndarray:
        return mask.astype(np.int64)


#: The array operations (stateless: one for every batch kernel).
ARRAY_OPS = ArrayOps()


def _float_ufunc(ufunc: np.ufunc) -> Any:
    """``ufunc`` on Python floats, through 1-element arrays: the loop (and the SIMD code,
    which may differ from :mod:`math` by an ulp) that the batch path runs."""
    if ufunc.nin == 1:

        def one(x: float) -> float:
            return ufunc(np.array((x,))).item()

        return staticmethod(one)

    def two(x: float, y: float) -> float:
        return ufunc(np.array((x,)), np.array((y,))).item()

    return staticmethod(two)


class FloatOps:
    """:class:`ArrayOps` for one frame as Python floats: the streaming fast path.

    Selection and tests are plain Python; the transcendental functions stay numpy's
    (:func:`_float_ufunc`), so one frame gives the bits of the same frame in a batch.
    Stateless, like :class:`ArrayOps` (:data:`FLOAT_OPS`).
    """

    isfinite = staticmethod(math.isfinite)
    tan = _float_ufunc(np.tan)
    arctan = _float_ufunc(np.arctan)
    cos = _float_ufunc(np.cos)
    sin = _float_ufunc(np.sin)
    hypot = _float_ufunc(np.hypot)
    arctan2 = _float_ufunc(np.arctan2)

    @staticmethod
    def where(condition: bool, a: Any, b: Any) -> Any:
        return a if condition else b

    @staticmethod
    def rint(x: float) -> float:
        """numpy's rint: half to even (as :func:`round`), keeping the sign of a zero."""
        if not math.isfinite(x):
            return x
        r = float(round(x))
        return r if r else math.copysign(0.0, x)

    @staticmethod
    def zeros(like: float) -> float:
        return 0.0

    @staticmethod
    def zeros_int(like: float) -> int:
        return 0

    @staticmethod
    def any(mask: bool) -> bool:
        return bool(mask)

    @staticmethod
    def all(mask: bool) -> bool:
        return bool(mask)

    @staticmethod
    def to_int(mask: bool) -> int:
        return int(mask)


#: The float operations (stateless: one for every streamed frame).
FLOAT_OPS = FloatOps()


@dataclass(frozen=True)
class SensorProfile:
    """Noise figures of one sensor grade, in SI units (the unit ends each name).

    ``…_rthz`` are white-noise densities per √Hz; ``…_tau_s`` Gauss–Markov correlation
    times; ``…_sigma_…`` stationary standard deviations; ``wheel_scale_max`` is the
    largest per-episode relative scale-factor error (drawn uniformly in ±max).
    """

    name: str
    gnss_bias_sigma_m: float
    gnss_bias_tau_s: float
    gnss_white_m: float
    gnss_vel_white_mps: float
    hdop_mean: float
    hdop_log_sigma: float
    hdop_tau_s: float
    sats_mean: float
    sats_min: int
    sats_max: int
    outage_rate_per_h: float
    outage_mean_s: float
    outage_sats: int
    gyro_white_rad_s_rthz: float
    gyro_bias_sigma_rad_s: float
    gyro_bias_tau_s: float
    gyro_turn_on_rad_s: float
    accel_white_mps2_rthz: float
    accel_bias_mps2: float
    wheel_scale_max: float
    wheel_white_mps: float
    wheel_quant_mps: float
    steering_white_rad: float
    compass_white_rad: float
    compass_bias_rad: float
    # The lane camera (docs/sensors.md, 'Lane camera'); the defaults are "no camera".
    lane_camera: int = 0  # 1: the profile has a lane camera (a number, like every figure)
    cam_lateral_white_m: float = 0.0
    cam_lateral_bias_sigma_m: float = 0.0
    cam_heading_white_rad: float = 0.0
    cam_heading_bias_sigma_rad: float = 0.0
    cam_bias_tau_s: float = 60.0
    cam_width_white_m: float = 0.0
    cam_dropout_rate_per_h: float = 0.0
    cam_dropout_mean_s: float = 1.0
    cam_crossing_s: float = 0.0
    cam_conf_seen: float = 0.9
    cam_conf_crossing: float = 0.3

    def __post_init__(self) -> None:
        if isinstance(self.lane_camera, bool) or self.lane_camera not in (0, 1):
            raise ConfigError(
                f"sensor profile {self.name!r}: lane_camera must be 0 (none) or 1, "
                f"got {self.lane_camera!r}"
            )
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or value < 0
            ):
                raise ConfigError(
                    f"sensor profile {self.name!r}: {f.name} = {value!r} must "
                    "be a finite number >= 0"
                )
        for name in ("gnss_bias_tau_s", "hdop_tau_s", "gyro_bias_tau_s", "hdop_mean"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"sensor profile {self.name!r}: {name} must be > 0")
        if self.sats_min > self.sats_max:
            raise ConfigError(
                f"sensor profile {self.name!r}: sats_min {self.sats_min} > "
                f"sats_max {self.sats_max}; swap them"
            )
        if self.wheel_scale_max >= 1:
            raise ConfigError(
                f"sensor profile {self.name!r}: wheel_scale_max is a fraction "
                f"(0.01 = 1 %), got {self.wheel_scale_max}"
            )
        if not self.lane_camera:  # the figures of an absent camera are never used
            return
        for name in ("cam_bias_tau_s", "cam_dropout_mean_s"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"sensor profile {self.name!r}: {name} must be > 0")
        for name in ("cam_conf_seen", "cam_conf_crossing"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError(
                    f"sensor profile {self.name!r}: {name} = {getattr(self, name)!r} must "
                    "be in (0, 1] (0 means no lane seen)"
                )

    def replace(self, **changes: Any) -> SensorProfile:
        """A copy with some figures changed (validated like the original)."""
        return dataclasses.replace(self, **changes)


_CONSUMER = SensorProfile(
    name="consumer",
    gnss_bias_sigma_m=2.5,
    gnss_bias_tau_s=120.0,
    gnss_white_m=0.5,
    gnss_vel_white_mps=0.1,
    hdop_mean=1.5,
    hdop_log_sigma=0.12,
    hdop_tau_s=180.0,
    sats_mean=7.0,
    sats_min=5,
    sats_max=10,
    outage_rate_per_h=1.0,
    outage_mean_s=5.0,
    outage_sats=2,
    gyro_white_rad_s_rthz=0.015 * DEG,
    gyro_bias_sigma_rad_s=30.0 * DEG / 3600,
    gyro_bias_tau_s=300.0,
    gyro_turn_on_rad_s=0.2 * DEG,
    accel_white_mps2_rthz=400e-6 * G0,
    accel_bias_mps2=0.05,
    wheel_scale_max=0.03,
    wheel_white_mps=0.1,
    wheel_quant_mps=0.1,
    steering_white_rad=0.005,
    compass_white_rad=3.0 * DEG,
    compass_bias_rad=0.5 * DEG,
)
_AUTOMOTIVE = SensorProfile(
    name="automotive",
    gnss_bias_sigma_m=1.5,
    gnss_bias_tau_s=200.0,
    gnss_white_m=0.3,
    gnss_vel_white_mps=0.05,
    hdop_mean=1.3,
    hdop_log_sigma=0.1,
    hdop_tau_s=240.0,
    sats_mean=8.0,
    sats_min=5,
    sats_max=10,
    outage_rate_per_h=0.5,
    outage_mean_s=3.0,
    outage_sats=3,
    gyro_white_rad_s_rthz=0.005 * DEG,
    gyro_bias_sigma_rad_s=10.0 * DEG / 3600,
    gyro_bias_tau_s=300.0,
    gyro_turn_on_rad_s=0.05 * DEG,
    accel_white_mps2_rthz=200e-6 * G0,
    accel_bias_mps2=0.02,
    wheel_scale_max=0.01,
    wheel_white_mps=0.05,
    wheel_quant_mps=0.01,
    steering_white_rad=0.002,
    compass_white_rad=1.5 * DEG,
    compass_bias_rad=0.3 * DEG,
)
_RTK = SensorProfile(
    name="rtk",
    gnss_bias_sigma_m=0.01,
    gnss_bias_tau_s=60.0,
    gnss_white_m=0.01,
    gnss_vel_white_mps=0.02,
    hdop_mean=0.9,
    hdop_log_sigma=0.08,
    hdop_tau_s=240.0,
    sats_mean=14.0,
    sats_min=10,
    sats_max=20,
    outage_rate_per_h=0.0,
    outage_mean_s=3.0,
    outage_sats=3,
    gyro_white_rad_s_rthz=0.005 * DEG,
    gyro_bias_sigma_rad_s=5.0 * DEG / 3600,
    gyro_bias_tau_s=300.0,
    gyro_turn_on_rad_s=0.02 * DEG,
    accel_white_mps2_rthz=100e-6 * G0,
    accel_bias_mps2=0.01,
    wheel_scale_max=0.005,
    wheel_white_mps=0.02,
    wheel_quant_mps=0.01,
    steering_white_rad=0.001,
    compass_white_rad=1.0 * DEG,
    compass_bias_rad=0.2 * DEG,
)
_AV_GPS_ROVER = SensorProfile(
    name="av-gps-rover",
    gnss_bias_sigma_m=2.0,
    gnss_bias_tau_s=100.0,
    gnss_white_m=0.5,
    gnss_vel_white_mps=0.1,
    hdop_mean=1.8,
    hdop_log_sigma=0.2,
    hdop_tau_s=120.0,
    sats_mean=8.0,
    sats_min=5,
    sats_max=10,
    outage_rate_per_h=0.0,
    outage_mean_s=5.0,
    outage_sats=2,
    gyro_white_rad_s_rthz=0.015 * DEG,
    gyro_bias_sigma_rad_s=30.0 * DEG / 3600,
    gyro_bias_tau_s=300.0,
    gyro_turn_on_rad_s=0.2 * DEG,
    accel_white_mps2_rthz=400e-6 * G0,
    accel_bias_mps2=0.05,
    wheel_scale_max=0.03,
    wheel_white_mps=0.05,
    wheel_quant_mps=0.01,
    steering_white_rad=0.005,
    compass_white_rad=3.0 * DEG,
    compass_bias_rad=0.5 * DEG,
)

#: The default profile with a lane camera: automotive GNSS, IMU and odometry, plus a
#: lane-keeping camera (figures and sources: docs/sensors.md, 'Lane camera').
_AUTOMOTIVE_LANE = _AUTOMOTIVE.replace(
    name="automotive-lane",
    lane_camera=1,
    cam_lateral_white_m=0.08,
    cam_lateral_bias_sigma_m=0.06,
    cam_heading_white_rad=0.2 * DEG,
    cam_heading_bias_sigma_rad=0.1 * DEG,
    cam_bias_tau_s=60.0,
    cam_width_white_m=0.05,
    cam_dropout_rate_per_h=6.0,
    cam_dropout_mean_s=2.0,
    cam_crossing_s=1.0,
    cam_conf_seen=0.9,
    cam_conf_crossing=0.3,
)

#: The built-in sensor grades, by name.
PROFILES: dict[str, SensorProfile] = {
    p.name: p for p in (_CONSUMER, _AUTOMOTIVE, _RTK, _AV_GPS_ROVER, _AUTOMOTIVE_LANE)
}


def get_profile(name: str | SensorProfile) -> SensorProfile:
    """The profile called ``name`` (a :class:`SensorProfile` is returned as is)."""
    if isinstance(name, SensorProfile):
        return name
    try:
        return PROFILES[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown sensor profile {name!r}; known: {', '.join(PROFILES)}"
        ) from None


def _gauss_markov(w: np.ndarray, sigma: float, phi: float, prev: np.ndarray | None) -> np.ndarray:
    """First-order Gauss–Markov samples driven by standard normals ``w`` (axis 0 = time).

    Stationary from the first sample (``prev is None``), else continuing from ``prev``.
    The recursion is scipy's ``lfilter([1], [1, −φ], x, zi=φ·prev)`` operation for
    operation (its direct form II transposed: ``y = z + x``, ``z = 0·x − (−φ)·y``), so the
    bits are scipy's (tests/test_sensors.py holds them equal) without importing
    scipy.signal, which takes about a second to load.
    """
    x = sigma * math.sqrt(1.0 - phi * phi) * w
    if prev is None:
        x[0] = sigma * w[0]
        zi = np.zeros(w.shape[1:])
    else:
        zi = phi * prev
    a1 = -phi
    columns = x.reshape(len(x), -1).T
    out = np.empty_like(columns)
    for j, (column, z) in enumerate(zip(columns.tolist(), zi.reshape(-1).tolist(), strict=True)):
        ys = []
        for v in column:
            y = z + v
            z = v * 0.0 - y * a1
            ys.append(y)
        out[j] = ys
    return out.T.reshape(x.shape)


def _outage_mask(
    u: np.ndarray, length: np.ndarray, p_start: float, carry: int
) -> tuple[np.ndarray, int]:
    """Frames without a fix in one block, and the outage frames left for the next block."""
    n = len(u)
    mask = np.zeros(n, dtype=bool)
    end = min(carry, n)
    mask[:end] = True
    carry -= end
    for k in np.flatnonzero(u < p_start):
        if k < end:
            continue
        end = int(k + length[k])
        mask[k:end] = True
        carry = max(0, end - n)
    return mask, carry


class _NoiseBank:
    """The truth-independent noise of one episode, drawn per block and served in order."""

    def __init__(self, profile: SensorProfile, gnss_hz: float, seed: int) -> None:
        self.p = profile
        self.dt = 1.0 / gnss_hz
        self.rng = {
            name: np.random.default_rng(child)
            for name, child in zip(
                STREAMS, np.random.SeedSequence(seed).spawn(len(STREAMS)), strict=True
            )
        }
        p, rng = profile, self.rng
        self.gyro_turn_on = p.gyro_turn_on_rad_s * rng["gyro_turn_on"].standard_normal()
        self.accel_bias = p.accel_bias_mps2 * rng["accel_bias"].standard_normal(2)
        self.wheel_scale = 1.0 + p.wheel_scale_max * rng["wheel_scale"].uniform(-1.0, 1.0)
        self.compass_bias = p.compass_bias_rad * rng["compass_bias"].standard_normal()
        self._state: dict[str, Any] = {
            "gnss_bias": None,
            "hdop": None,
            "gyro_bias": None,
            "outage": 0,
        }
        self._block: dict[str, np.ndarray] = {}
        self._lists: dict[str, list[Any]] | None = None  # the block as Python scalars
        self._pos = 0

    def _phi(self, tau_s: float) -> float:
        return math.exp(-self.dt / tau_s)

    def _draw_block(self) -> dict[str, np.ndarray]:
        p, rng, st, n = self.p, self.rng, self._state, BLOCK
        root_hz = math.sqrt(1.0 / self.dt)
        bias = _gauss_markov(
            rng["gnss_bias"].standard_normal((n, 2)),
            p.gnss_bias_sigma_m,
            self._phi(p.gnss_bias_tau_s),
            st["gnss_bias"],
        )
        white = p.gnss_white_m * rng["gnss_white"].standard_normal((n, 2))
        log_h = _gauss_markov(
            rng["hdop"].standard_normal(n), p.hdop_log_sigma, self._phi(p.hdop_tau_s), st["hdop"]
        )
        gyro_gm = _gauss_markov(
            rng["gyro_bias"].standard_normal(n),
            p.gyro_bias_sigma_rad_s,
            self._phi(p.gyro_bias_tau_s),
            st["gyro_bias"],
        )
        st["gnss_bias"], st["hdop"], st["gyro_bias"] = bias[-1], log_h[-1], gyro_gm[-1]
        u = rng["outage"].random(n)
        frames = np.maximum(
            1.0, np.ceil(rng["outage"].standard_exponential(n) * (p.outage_mean_s / self.dt))
        )
        p_start = -math.expm1(-p.outage_rate_per_h * self.dt / 3600.0)
        outage, st["outage"] = _outage_mask(u, frames, p_start, st["outage"])

        hdop = p.hdop_mean * np.exp(log_h - 0.5 * p.hdop_log_sigma**2)
        err = (hdop / p.hdop_mean)[:, None] * (bias + white)
        sats = np.clip(np.rint(p.sats_mean * (p.hdop_mean / hdop) ** 2), p.sats_min, p.sats_max)
        vel = p.gnss_vel_white_mps * rng["gnss_vel"].standard_normal((n, 2))
        accel = self.accel_bias + (p.accel_white_mps2_rthz * root_hz) * rng[
            "accel_white"
        ].standard_normal((n, 2))
        return {
            "valid": (~outage).astype(np.int64),
            "err_e": err[:, 0],
            "err_n": err[:, 1],
            "hdop": np.where(outage, NO_FIX_HDOP, np.maximum(np.round(hdop, 2), 0.01)),
            "sats": np.where(outage, p.outage_sats, sats).astype(np.int64),
            "vel_e": vel[:, 0],
            "vel_n": vel[:, 1],
            "gyro": self.gyro_turn_on
            + gyro_gm
            + (p.gyro_white_rad_s_rthz * root_hz) * rng["gyro_white"].standard_normal(n),
            "accel_long": accel[:, 0],
            "accel_lat": accel[:, 1],
            "wheel": p.wheel_white_mps * rng["wheel_white"].standard_normal(n),
            "steering": p.steering_white_rad * rng["steering_white"].standard_normal(n),
            "compass": self.compass_bias
            + p.compass_white_rad * rng["compass_white"].standard_normal(n),
        }

    def take(self, n: int) -> dict[str, np.ndarray]:
        """The next ``n`` frames of every noise quantity."""
        return _take(self, n)

    def take_one(self) -> dict[str, Any]:
        """The next frame of every noise quantity as Python scalars (the streaming fast
        path: the same draws as :meth:`take`, read from the block once converted)."""
        return _take_one(self)


def _take(bank: _NoiseBank | _LaneCamera, n: int) -> dict[str, np.ndarray]:
    """The next ``n`` frames of a block-drawn noise source (``_draw_block``, ``_block``,
    ``_pos``, ``_lists``), drawing a new block of :data:`BLOCK` frames when one runs out."""
    parts: list[dict[str, np.ndarray]] = []
    while n > 0:
        if not bank._block or bank._pos == BLOCK:
            bank._block, bank._pos, bank._lists = bank._draw_block(), 0, None
        k = min(n, BLOCK - bank._pos)
        parts.append({key: v[bank._pos : bank._pos + k] for key, v in bank._block.items()})
        bank._pos += k
        n -= k
    if len(parts) == 1:
        return parts[0]
    return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}


def _take_one(bank: _NoiseBank | _LaneCamera) -> dict[str, Any]:
    """:func:`_take` of one frame, as Python scalars (``tolist`` keeps every bit)."""
    if not bank._block or bank._pos == BLOCK:
        bank._block, bank._pos, bank._lists = bank._draw_block(), 0, None
    if bank._lists is None:
        bank._lists = {key: v.tolist() for key, v in bank._block.items()}
    pos = bank._pos
    bank._pos = pos + 1
    return {key: v[pos] for key, v in bank._lists.items()}


class _LaneCamera:
    """The lane camera of one episode (docs/sensors.md, 'Lane camera').

    It sees the lane, not the world position, so it reads only the truth of the car in
    its lane (``lane_lateral``, ``lane_width``, ``lane_heading``, ``true_heading``) and
    no attack can reach it. Its noise comes from its own stream (``camera``, a child of
    the sensor seed like every other), drawn in blocks of :data:`BLOCK` frames, so a
    profile with a camera leaves every other column as the same profile without one
    makes it, and streaming and batch consume the same draws. The crossing detector keeps
    the last truth row and the time of the last crossing across frames; everything else
    is elementwise, so one frame at a time gives the bits of all at once.
    """

    def __init__(self, profile: SensorProfile, gnss_hz: float, rng: np.random.Generator) -> None:
        self.p = profile
        self.dt = 1.0 / gnss_hz
        self.rng = rng
        self._bias: np.ndarray | None = None
        self._dropout = 0
        self._block: dict[str, np.ndarray] = {}
        self._lists: dict[str, list[Any]] | None = None
        self._pos = 0
        self._prev_lateral = math.nan
        self._last_crossing = -math.inf

    def _draw_block(self) -> dict[str, np.ndarray]:
        p, rng, n = self.p, self.rng, BLOCK
        bias = _gauss_markov(
            rng.standard_normal((n, 2)), 1.0, math.exp(-self.dt / p.cam_bias_tau_s), self._bias
        )
        self._bias = bias[-1]
        white = rng.standard_normal((n, 3))
        u = rng.random(n)
        frames = np.maximum(
            1.0, np.ceil(rng.standard_exponential(n) * (p.cam_dropout_mean_s / self.dt))
        )
        p_start = -math.expm1(-p.cam_dropout_rate_per_h * self.dt / 3600.0)
        dropout, self._dropout = _outage_mask(u, frames, p_start, self._dropout)
        return {
            "lateral": p.cam_lateral_bias_sigma_m * bias[:, 0]
            + p.cam_lateral_white_m * white[:, 0],
            "heading": p.cam_heading_bias_sigma_rad * bias[:, 1]
            + p.cam_heading_white_rad * white[:, 1],
            "width": p.cam_width_white_m * white[:, 2],
            "kept": ~dropout,  # no dropout: the camera sees the lane if it is there
        }

    def measure(self, rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The camera columns of ``(frames, rows)`` truth blocks (advances its state)."""
        lateral_rows, width_rows = rows["lane_lateral"], rows["lane_width"]
        # A crossing: the lateral jumps by more than half a lane between two truth rows,
        # as highway-env's lane of the car changes (the lateral goes from ±w/2 to ∓w/2).
        sequence = np.concatenate(([self._prev_lateral], lateral_rows.ravel()))
        jump = np.abs(np.diff(sequence)) > 0.5 * width_rows.ravel()
        crossed = jump.reshape(lateral_rows.shape).any(axis=1)
        self._prev_lateral = float(lateral_rows[-1, -1])
        t = rows["t"][:, -1]
        times = np.where(crossed, t, -np.inf)
        last = np.maximum.accumulate(np.concatenate(([self._last_crossing], times)))[1:]
        self._last_crossing = float(last[-1])
        recent = (t - last) < self.p.cam_crossing_s
        last_row = {c: rows[c][:, -1] for c in ("lane_lateral", "lane_width", "lane_heading")}
        last_row["true_heading"] = rows["true_heading"][:, -1]
        return _camera_columns(last_row, recent, _take(self, len(t)), self.p, ARRAY_OPS)

    def measure_one(
        self, lateral_rows: Sequence[float], width_rows: Sequence[float], last: Mapping[str, float]
    ) -> dict[str, float]:
        """:meth:`measure` of one frame as Python floats: the lateral and lane width of each
        truth row of the interval, and the truth at the frame instant (``last``)."""
        prev, crossed = self._prev_lateral, False
        for lateral, width in zip(lateral_rows, width_rows, strict=True):
            crossed |= abs(lateral - prev) > 0.5 * width  # as measure's abs(diff) > w/2
            prev = lateral
        self._prev_lateral = prev
        t = last["t"]
        if crossed:
            self._last_crossing = max(self._last_crossing, t)
        recent = (t - self._last_crossing) < self.p.cam_crossing_s
        return _camera_columns(last, recent, _take_one(self), self.p, FLOAT_OPS)


def _camera_columns(
    last: Mapping[str, Any],
    recent: Any,
    noise: Mapping[str, Any],
    p: SensorProfile,
    ops: ArrayOps | FloatOps,
) -> dict[str, Any]:
    """The lane camera's elementwise kernel (batch and streaming run this one source):
    ``last`` the lane truth and ``true_heading`` at the frame instants, ``recent`` whether
    a lane crossing is under ``cam_crossing_s`` old."""
    lateral, width, lane_heading = last["lane_lateral"], last["lane_width"], last["lane_heading"]
    relative = wrap_angle(wrap_angle(last["true_heading"]) - lane_heading)
    seen = ops.isfinite(lateral) & ops.isfinite(width) & ops.isfinite(lane_heading) & noise["kept"]
    return {
        "cam_lateral": ops.where(seen, lateral + noise["lateral"], math.nan),
        "cam_heading": ops.where(seen, wrap_angle(relative + noise["heading"]), math.nan),
        "cam_width": ops.where(seen, width + noise["width"], math.nan),
        "cam_conf": ops.where(seen, ops.where(recent, p.cam_conf_crossing, p.cam_conf_seen), 0.0),
    }


def _check_lane_truth(
    profile: SensorProfile,
    truth_rows: pd.DataFrame | Sequence[Mapping[str, Any]],
    where: str,
    *,
    whole: bool,
) -> None:
    """A lane camera needs the truth of the car's lane: a one-line error where there is
    none (the lane columns absent, or, for a ``whole`` trajectory, NaN on every row; one
    streamed interval may not know its lane for a moment)."""
    if not profile.lane_camera:
        return
    if isinstance(truth_rows, pd.DataFrame):
        lanes = all(c in truth_rows for c in LANE_INPUTS) and (
            not whole or bool(np.isfinite(truth_rows["lane_lateral"].to_numpy(dtype=float)).any())
        )
    else:
        lanes = bool(truth_rows) and all(c in truth_rows[0] for c in LANE_INPUTS)
    if not lanes:
        raise ConfigError(
            f"sensor profile {profile.name!r} has a lane camera, but {where} has no lanes "
            f"(no lane truth: {', '.join(LANE_INPUTS)}); use a scenario with lanes or a "
            f"profile without a camera (e.g. {profile.name.removesuffix('-lane')!r})"
        )


def heading_model(
    profile: SensorProfile, dt: float
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """F, Q, R and P₀ of the onboard heading filter on ``[ψ, gyro bias]`` (gyro as its input,
    the compass its measurement): one source for :class:`_HeadingFilter` and for anyone who
    replays its gains (the bound recovers the compass from them)."""
    p = profile
    f = np.array([[1.0, -dt], [0.0, 1.0]])
    q_bias = 2.0 * p.gyro_bias_sigma_rad_s**2 / p.gyro_bias_tau_s * dt
    q = np.diag([p.gyro_white_rad_s_rthz**2 * dt, q_bias])
    r = max(p.compass_white_rad, 1e-6) ** 2
    p0 = np.diag([r, p.gyro_turn_on_rad_s**2 + p.gyro_bias_sigma_rad_s**2 + 1e-12])
    return f, q, r, p0


class _Gains:
    """The gains of the heading filter, step by step, as filterpy computes them.

    The covariance and gain of a linear Kalman filter do not depend on the data, so the
    covariance recursion runs once per ``(profile, dt)`` and its gain after every update
    is kept (extended on demand); every episode then replays only the state recursion
    (:class:`_HeadingFilter`). The recursion is filterpy's
    :class:`~filterpy.kalman.KalmanFilter` ``predict``/``update`` covariance lines,
    operation for operation (``tests/test_sensors.py`` holds the gains equal to a filterpy
    filter's bit for bit): importing filterpy pulls in scipy.stats, about a second of every
    run's start-up, for four 2×2 products a step.
    """

    def __init__(self, profile: SensorProfile, dt: float) -> None:
        f, q, r, p0 = heading_model(profile, dt)
        self.f, self.q, self.r = f, q, np.array([[r]])
        self.h = np.array([[1.0, 0.0]])
        self.eye = np.eye(2)
        self.p = p0
        self.k0: list[float] = []
        self.k1: list[float] = []
        self._lock = threading.Lock()  # suites in several threads share one table

    def upto(self, n: int) -> tuple[list[float], list[float]]:
        """The gain ``(K_ψ, K_bias)`` of the first ``n`` updates (at least)."""
        if len(self.k0) >= n:
            return self.k0, self.k1
        with self._lock:
            f, q, r, h, eye = self.f, self.q, self.r, self.h, self.eye
            p = self.p
            while len(self.k0) < n:
                p = 1.0 * np.dot(np.dot(f, p), f.T) + q  # predict (filterpy's alpha² = 1)
                pht = np.dot(p, h.T)  # update
                k = np.dot(pht, np.reciprocal(np.dot(h, pht) + r))
                i_kh = eye - np.dot(k, h)
                p = np.dot(np.dot(i_kh, p), i_kh.T) + np.dot(np.dot(k, r), k.T)
                self.k1.append(float(k[1, 0]))
                self.k0.append(float(k[0, 0]))  # last: k0's length says k1 is there
            self.p = p
            return self.k0, self.k1


#: Gain tables by ``(profile, dt)``, shared by every suite of this process.
_GAINS: dict[tuple[SensorProfile, float], _Gains] = {}


def _gains(profile: SensorProfile, dt: float) -> _Gains:
    key = (profile, dt)
    if key not in _GAINS:
        _GAINS[key] = _Gains(profile, dt)
    return _GAINS[key]


class _HeadingFilter:
    """Gyro + compass heading: a Kalman filter on ``[ψ, gyro bias]`` (:func:`heading_model`).

    It is filterpy's :class:`~filterpy.kalman.KalmanFilter` bit for bit: the gains come
    from filterpy (:class:`_Gains`) and the state recursion repeats, on Python floats and in
    the same order, the arithmetic of filterpy's ``predict`` (``x = F·x + B·u``) and
    ``update`` (``x = x + K·(z − H·x)``); tests/test_sensors.py holds it equal to a plain
    filterpy filter. The innovation is wrapped by handing the update the compass reading
    unwrapped to lie within π of the prediction; the state heading is wrapped after every
    update.
    """

    def __init__(self, profile: SensorProfile, dt: float) -> None:
        self.profile, self.dt = profile, dt
        self._gains = _gains(profile, dt)
        self._x = (0.0, 0.0)
        self._updates = 0

    def run(self, gyro: Sequence[float], compass: Sequence[float], *, start: bool) -> np.ndarray:
        """Headings of consecutive frames; ``start``: the first frame starts the filter."""
        n = len(compass)
        out = np.empty(n)
        if n == 0:
            return out
        tau, pi = math.tau, math.pi
        dt = self.dt
        f01 = -dt  # F = [[1, −dt], [0, 1]], B = [dt, 0]ᵀ, H = [1, 0] (heading_model)
        first = 0
        if start:
            w = pi - (pi - compass[0]) % tau  # wrap_angle's float path, inlined
            x0, x1 = (w + tau if w <= -pi else w), 0.0
            out[0] = x0
            first, self._updates = 1, 0
        else:
            x0, x1 = self._x
        k0s, k1s = self._gains.upto(self._updates + n - first)
        j = self._updates
        for k in range(first, n):
            u = gyro[k]
            # predict, as filterpy: dot(F, x) + dot(B, u)
            x0, x1 = (1.0 * x0 + f01 * x1) + dt * u, (0.0 * x0 + 1.0 * x1) + 0.0 * u
            w = pi - (pi - (compass[k] - x0)) % tau
            z = x0 + (w + tau if w <= -pi else w)
            # update, as filterpy: y = z − dot(H, x); x = x + dot(K, y)
            y = z - (1.0 * x0 + 0.0 * x1)
            x0, x1 = x0 + k0s[j] * y, x1 + k1s[j] * y
            j += 1
            w = pi - (pi - x0) % tau
            x0 = w + tau if w <= -pi else w
            out[k] = x0
        self._x, self._updates = (x0, x1), j
        return out


def _interval_mean(x: np.ndarray) -> np.ndarray:
    """Row means of ``(frames, rows)``, summed left to right so 1 frame == many frames."""
    acc = x[:, 0].copy()
    for j in range(1, x.shape[1]):
        acc += x[:, j]
    return acc / x.shape[1]


def _measure(
    last: Mapping[str, Any],
    mean: Mapping[str, Any],
    noise: Mapping[str, Any],
    profile: SensorProfile,
    wheel_scale: float,
    ops: ArrayOps | FloatOps,
) -> dict[str, Any]:
    """Every frame column except ``heading`` from the truth and the noise of the frames.

    ``last``: the truth inputs (and lane columns) at each frame instant; ``mean``: the
    interval means of ``true_speed``, ``yaw_rate``, ``accel_long`` and ``accel_lat``
    (:func:`_interval_mean`). Arrays with :class:`ArrayOps` (batch) or floats with
    :class:`FloatOps` (one streamed frame): the same elementwise operations either way, so
    one frame at a time gives the bits of all at once. Also returns the raw ``compass``
    reading the heading filter needs.
    """
    psi = wrap_angle(last["true_heading"])
    v = last["true_speed"]
    valid = noise["valid"] > 0
    # Doppler sees the velocity vector, which the kinematic bicycle points along the
    # course ψ + β (slip β = atan(½ tan δ)), not along the heading ψ.
    course = psi + ops.arctan(0.5 * ops.tan(last["steering"]))
    ve = v * ops.cos(course) + noise["vel_e"]
    vn = v * ops.sin(course) + noise["vel_n"]
    wheel = wheel_scale * mean["true_speed"] + noise["wheel"]
    if profile.wheel_quant_mps > 0:
        wheel = ops.rint(wheel / profile.wheel_quant_mps) * profile.wheel_quant_mps
    zero, nan = ops.zeros(v), math.nan
    return {
        "t": last["t"],
        "segment": ops.zeros_int(v),
        "gnss_e": ops.where(valid, last["true_e"] + noise["err_e"], nan),
        "gnss_n": ops.where(valid, last["true_n"] + noise["err_n"], nan),
        "gnss_valid": noise["valid"],
        "gnss_hdop": noise["hdop"],
        "gnss_sats": noise["sats"],
        "speed": wheel,
        "yaw_rate": mean["yaw_rate"] + noise["gyro"],
        "accel_long": mean["accel_long"] + noise["accel_long"],
        "accel_lat": mean["accel_lat"] + noise["accel_lat"],
        "steering": last["steering"] + noise["steering"],
        "gnss_speed": ops.where(valid, ops.hypot(ve, vn), nan),
        "gnss_course": ops.where(valid, wrap_angle(ops.arctan2(vn, ve)), nan),
        "true_e": last["true_e"],
        "true_n": last["true_n"],
        "true_heading": psi,
        "true_speed": v,
        "label": ops.zeros_int(v),
        "offset_e": zero,
        "offset_n": zero,
        "lane_lateral": last["lane_lateral"],
        "lane_width": last["lane_width"],
        "lane_heading": last["lane_heading"],
        "compass": psi + noise["compass"],
    }


#: The truth inputs averaged over a GNSS interval (as a real IMU and odometer integrate).
MEAN_INPUTS: tuple[str, ...] = ("true_speed", "yaw_rate", "accel_long", "accel_lat")
_TRUTH_INDEX = {c: j for j, c in enumerate(TRUTH_INPUTS)}


def _columns_of(
    truth_rows: pd.DataFrame | Sequence[Mapping[str, Any]], where: str
) -> dict[str, np.ndarray]:
    """Truth inputs (and the lane columns, NaN when absent) as float arrays from a
    DataFrame or a sequence of row dicts."""
    table = isinstance(truth_rows, pd.DataFrame)
    present = truth_rows.columns if table else (truth_rows[0] if truth_rows else TRUTH_INPUTS)
    missing = [c for c in TRUTH_INPUTS if c not in present]
    if missing:
        raise DataError(
            f"{where}: truth column(s) {', '.join(missing)} missing; a "
            f"trajectory needs {', '.join(TRUTH_INPUTS)}"
        )
    cols = {
        c: truth_rows[c].to_numpy(dtype=float)
        if table
        else np.array([row[c] for row in truth_rows], dtype=float)
        for c in TRUTH_INPUTS
    }
    for c, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            raise DataError(
                f"{where}: column {c!r}, row {int(bad[0])}: non-finite truth "
                "value; regenerate the trajectory"
            )
    n = len(cols["t"])
    for c in LANE_INPUTS:
        if c not in present:
            cols[c] = np.full(n, np.nan)
        elif table:
            cols[c] = truth_rows[c].to_numpy(dtype=float)
        else:
            cols[c] = np.array([row[c] for row in truth_rows], dtype=float)
    return cols


class SensorSuite:
    """Streams sensor frames from truth, one GNSS interval per :meth:`step`.

    Parameters
    ----------
    profile:
        A :class:`SensorProfile` or the name of one in :data:`PROFILES`.
    gnss_hz, policy_hz:
        Frame rate and trajectory rate; ``policy_hz`` must be a multiple of ``gnss_hz``.
    seed:
        The sensor seed; every noise stream is spawned from ``SeedSequence(seed)``.
    """

    def __init__(
        self, profile: str | SensorProfile, gnss_hz: float, policy_hz: float, seed: int
    ) -> None:
        self.profile = get_profile(profile)
        for name, hz in (("gnss_hz", gnss_hz), ("policy_hz", policy_hz)):
            if (
                isinstance(hz, bool)
                or not isinstance(hz, int | float)
                or not math.isfinite(hz)
                or hz <= 0
            ):
                raise ConfigError(f"{name} must be a positive number of Hz, got {hz!r}")
        ratio = policy_hz / gnss_hz
        if policy_hz % gnss_hz != 0 or round(ratio) < 1:
            raise ConfigError(
                f"policy_hz ({policy_hz:g}) must be a multiple of gnss_hz "
                f"({gnss_hz:g}); change one of them in the scenario spec"
            )
        self.gnss_hz, self.policy_hz = gnss_hz, policy_hz
        self.ratio = round(ratio)
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: fresh noise streams from the seed, a fresh heading filter."""
        self._noise = _NoiseBank(self.profile, self.gnss_hz, self.seed)
        self._heading = _HeadingFilter(self.profile, 1.0 / self.gnss_hz)
        self._columns = frame_columns(self.profile)
        self._camera = (
            _LaneCamera(self.profile, self.gnss_hz, self._noise.rng["camera"])
            if self.profile.lane_camera
            else None
        )
        self.frames_done = 0

    @property
    def rows_needed(self) -> int:
        """Trajectory rows the next :meth:`step` takes: 1 for the first frame, else the ratio."""
        return 1 if self.frames_done == 0 else self.ratio

    def _frames(self, rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Measure ``(frames, rows_needed)`` truth blocks; advances the streams and filter."""
        n = len(rows["t"])
        last = {c: rows[c][:, -1] for c in (*TRUTH_INPUTS, *LANE_INPUTS)}
        mean = {c: _interval_mean(rows[c]) for c in MEAN_INPUTS}
        cols = _measure(
            last, mean, self._noise.take(n), self.profile, self._noise.wheel_scale, ARRAY_OPS
        )
        gyro, compass = cols["yaw_rate"].tolist(), cols.pop("compass").tolist()
        cols["heading"] = self._heading.run(gyro, compass, start=self.frames_done == 0)
        if self._camera is not None:  # no camera: no camera columns, no draw from its stream
            cols.update(self._camera.measure(rows))
        self.frames_done += n
        return {c: cols[c] for c in self._columns}

    def _frame_one(self, truth_rows: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
        """:meth:`step`'s fast path: one frame as Python floats, through the same kernels
        (:class:`FloatOps`), the same noise draws and the same filter as :meth:`_frames`.

        None, with nothing advanced, where the rows are not plain finite numbers of the
        right count (:meth:`step` then checks them and says what is wrong, or takes them
        as its array path does, e.g. a lane value of None).
        """
        n = len(truth_rows)
        if n != self.rows_needed:
            return None
        first = truth_rows[0]
        present = [c in first for c in LANE_INPUTS]  # as _columns_of: NaN where absent
        if self._camera is not None and not all(present):
            return None
        try:
            values = [[float(row[c]) for c in TRUTH_INPUTS] for row in truth_rows]
            lanes = [c for c, has in zip(LANE_INPUTS, present, strict=True) if has]
            lane_values = [
                [float(row[c]) if c in lanes else math.nan for c in LANE_INPUTS]
                for row in truth_rows
            ]
        except (KeyError, TypeError, ValueError):
            return None
        isfinite = math.isfinite
        if not all(isfinite(v) for row in values for v in row):
            return None
        last = dict(zip(TRUTH_INPUTS, values[-1], strict=True))
        last.update(zip(LANE_INPUTS, lane_values[-1], strict=True))
        mean = {}
        for c in MEAN_INPUTS:  # _interval_mean: summed left to right, then divided
            j = _TRUTH_INDEX[c]
            acc = values[0][j]
            for row in values[1:]:
                acc += row[j]
            mean[c] = acc / n
        noise = self._noise
        cols = _measure(last, mean, noise.take_one(), self.profile, noise.wheel_scale, FLOAT_OPS)
        start = self.frames_done == 0
        compass = cols.pop("compass")
        cols["heading"] = float(self._heading.run((cols["yaw_rate"],), (compass,), start=start)[0])
        if self._camera is not None:
            cols.update(
                self._camera.measure_one(
                    [row[0] for row in lane_values], [row[1] for row in lane_values], last
                )
            )
        self.frames_done += 1
        return {c: cols[c] for c in self._columns}

    def step(self, truth_rows: pd.DataFrame | Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """One frame from the truth rows of one GNSS interval (last row = frame instant)."""
        records = (
            truth_rows.to_dict("records") if isinstance(truth_rows, pd.DataFrame) else truth_rows
        )
        frame = self._frame_one(records)
        if frame is not None:
            return frame
        cols = _columns_of(truth_rows, "SensorSuite.step")
        _check_lane_truth(
            self.profile, truth_rows, "the truth rows given to SensorSuite.step", whole=False
        )
        need = self.rows_needed
        if len(cols["t"]) != need:
            what = (
                "the first frame takes the first trajectory row"
                if need == 1
                else f"policy_hz/gnss_hz = {need}"
            )
            raise DataError(
                f"SensorSuite.step: got {len(cols['t'])} truth rows, expected {need} ({what})"
            )
        out = self._frames({c: v[None, :] for c, v in cols.items()})
        return frame_scalars(out)

    def run(self, trajectory: pd.DataFrame) -> pd.DataFrame:
        """Reset, then the frames of a whole trajectory: the batch twin of :meth:`step`.

        Rows after the last complete GNSS interval are dropped.
        """
        return pd.DataFrame(self._run_columns(trajectory))

    def _run_columns(
        self, trajectory: pd.DataFrame, where: str = "the trajectory"
    ) -> dict[str, np.ndarray]:
        """:meth:`run` as named column arrays (what :func:`emulate` makes an episode of)."""
        _check_lane_truth(self.profile, trajectory, where, whole=True)
        cols = _columns_of(trajectory, "trajectory")
        t = cols["t"]
        if len(t) == 0:
            raise DataError("trajectory: no rows; simulate at least one step")
        if abs(t[0]) > 1e-9:
            raise DataError(
                f"trajectory: column 't', row 0: starts at {t[0]:g} s, not 0; "
                "synthetic trajectories start at t = 0"
            )
        steps = np.diff(t)
        bad = np.flatnonzero(np.abs(steps - 1.0 / self.policy_hz) > 1e-6)
        if len(bad):
            raise DataError(
                f"trajectory: column 't', row {int(bad[0]) + 1}: step "
                f"{steps[bad[0]]:g} s does not match policy_hz = "
                f"{self.policy_hz:g}; use the scenario the trajectory came from"
            )
        if self.frames_done:  # a suite that has made no frame is already as reset() leaves it
            self.reset()
        k, r = (len(t) - 1) // self.ratio, self.ratio
        parts = [self._frames({c: v[:1, None] for c, v in cols.items()})]
        if k:
            parts.append(self._frames({c: v[1 : 1 + k * r].reshape(k, r) for c, v in cols.items()}))
        return {c: np.concatenate([part[c] for part in parts]) for c in self._columns}


def emulate(
    trajectory: pd.DataFrame,
    scenario: Any,
    profile: str | SensorProfile | None = None,
    seed: int = 0,
    *,
    traffic_seed: int | None = None,
) -> Episode:
    """The clean episode of a trajectory: exactly :meth:`SensorSuite.step` over it.

    ``scenario`` needs ``name, duration_s, policy_hz, gnss_hz, profile``; ``profile=None``
    uses the scenario's. ``seed`` is the sensor seed; ``traffic_seed`` (default: ``seed``)
    is recorded as the episode's traffic seed.
    """
    prof = get_profile(scenario.profile if profile is None else profile)
    suite = SensorSuite(prof, scenario.gnss_hz, scenario.policy_hz, seed)
    columns = suite._run_columns(trajectory, f"scenario {scenario.name!r}")
    meta = {
        "scenario": scenario.name,
        "seed": int(seed if traffic_seed is None else traffic_seed),
        "sensor_seed": int(seed),
        "profile": prof.name,
        "rate_hz": float(scenario.gnss_hz),
        "duration_s": float(scenario.duration_s),
        "attack": None,
    }
    return Episode.from_columns(columns, meta, source=f"{scenario.name} (sensor seed {seed})")
