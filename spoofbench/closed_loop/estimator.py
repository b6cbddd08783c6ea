"""The fused position estimate a closed-loop ego steers by: GNSS + odometry/IMU (+ lane camera).

A car does not know where it is; it estimates it. :class:`FusedEstimator` is a textbook
filterpy :class:`~filterpy.kalman.ExtendedKalmanFilter` on the state ``[e, n, ψ]``
(docs/closed-loop.md, 'The estimator'):

- **predict** once per sensor frame with the frame's odometry, which the sensors average
  over the interval that ends at the frame: wheel ``speed`` v, gyro ``yaw_rate`` ω and the
  kinematic bicycle's slip β = atan(½ tan δ) of the measured ``steering`` δ. The car moves
  v·dt along the course ψ + β + ω·dt/2 and turns by ω·dt.
- **update** with what the frame reports: the GNSS fix ``gnss_e``/``gnss_n`` when
  ``gnss_valid`` (noise scaled by HDOP over its mean, as the receiver's is); the onboard
  AHRS ``heading`` (gyro + compass, which a GNSS spoofer cannot move); and, for a profile
  with a lane camera, ``cam_lateral`` (the car's offset from its lane's centre) and
  ``cam_heading`` (its heading against the lane) against the road map, while
  ``cam_conf`` ≥ :data:`CAMERA_MIN_CONF` (not while the camera sees no lane or the car
  crosses a marking): the models are the map's signed lateral of the estimated position
  in the lane nearest to it, h(x) = n_lane · (x − foot) with Jacobian (−sin θ, cos θ, 0),
  and ψ − θ with Jacobian (0, 0, 1), θ the lane's direction there.

Every noise figure comes from the episode's :class:`~spoofbench.sensors.SensorProfile`
(:func:`noise_model`), the one source the sensors draw from. The estimator sees only an
observation frame and the static map, never truth.

``fallback`` (the mitigation after an alarm): the GNSS update is skipped, so the estimate
is dead reckoning, held to the lane by the camera where there is one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from spoofbench.errors import ConfigError, DataError
from spoofbench.roadmap import RoadMap
from spoofbench.sensors import SensorProfile, get_profile, heading_model, wrap_angle

#: Lane-camera readings below this confidence are not fused: the camera sees no lane (0)
#: or the car is crossing a marking (the profile's ``cam_conf_crossing``, 0.3), when the
#: lane it measures against may not be the one the map matches.
CAMERA_MIN_CONF = 0.5
#: Cross-track process noise floor [m/√s]: what the kinematic motion model leaves out
#: (tyre slip beyond the bicycle's, road camber), so the filter never becomes certain.
CROSS_TRACK_RTS = 0.01
#: Distance [m] from the kept lane's ends within which the camera may see another road's
#: lane (see :class:`_KeptLane`).
JUNCTION_M = 10.0
#: Iterations of the heading filter's Riccati recursion to reach its steady state.
_RICCATI_STEPS = 2000


@dataclass(frozen=True)
class NoiseModel:
    """The estimator's noise figures, all derived from one sensor profile.

    ``gnss_var_m2``: per-axis variance of a fix at mean HDOP (bias and white noise, which
    the filter treats as white); ``heading_var_rad2``: the AHRS heading error (its filter's
    steady-state error plus the compass bias); ``speed_white_mps`` / ``speed_scale``: the
    wheel speed's white noise (with quantisation) and the 1σ of its scale-factor error;
    ``yaw_rate_var``: the gyro's per-frame rate error (white over the interval, turn-on
    bias and bias instability); ``slip_var_rad2``: the slip angle's error from the steering
    noise; ``camera_var_m2`` / ``camera_heading_var_rad2``: the lane camera's lateral and
    relative-heading errors (None: no camera).
    """

    gnss_var_m2: float
    hdop_mean: float
    heading_var_rad2: float
    speed_white_mps: float
    speed_scale: float
    yaw_rate_var: float
    slip_var_rad2: float
    camera_var_m2: float | None
    camera_heading_var_rad2: float | None


@functools.lru_cache(maxsize=64)
def _steady_heading_var(profile: SensorProfile, dt: float) -> float:
    """Steady-state variance of the onboard heading filter's heading (its P[0, 0]);
    memoised per (profile, dt): the recursion costs ~20 ms, 5 % of a drive."""
    f, q, r, p = heading_model(profile, dt)
    h = np.array([[1.0, 0.0]])
    for _ in range(_RICCATI_STEPS):
        p = f @ p @ f.T + q
        k = p @ h.T / (p[0, 0] + r)
        p = (np.eye(2) - k @ h) @ p
    return float(p[0, 0])


def camera_sigmas(profile: SensorProfile) -> tuple[float, float] | None:
    """The lane camera's lateral [m] and relative-heading [rad] 1σ of ``profile`` (white
    noise and bias together); None for a profile without a camera."""
    if not getattr(profile, "lane_camera", False):
        return None
    return (
        math.hypot(profile.cam_lateral_white_m, profile.cam_lateral_bias_sigma_m),
        math.hypot(profile.cam_heading_white_rad, profile.cam_heading_bias_sigma_rad),
    )


def noise_model(profile: str | SensorProfile, gnss_hz: float) -> NoiseModel:
    """The :class:`NoiseModel` of a sensor profile at a frame rate of ``gnss_hz``."""
    p = get_profile(profile)
    dt = 1.0 / gnss_hz
    cam = camera_sigmas(p)
    return NoiseModel(
        gnss_var_m2=max(p.gnss_bias_sigma_m**2 + p.gnss_white_m**2, 1e-8),
        hdop_mean=p.hdop_mean,
        heading_var_rad2=_steady_heading_var(p, dt) + p.compass_bias_rad**2,
        speed_white_mps=math.sqrt(p.wheel_white_mps**2 + p.wheel_quant_mps**2 / 12),
        speed_scale=p.wheel_scale_max / math.sqrt(3),  # uniform in ±max
        yaw_rate_var=p.gyro_white_rad_s_rthz**2 * gnss_hz
        + p.gyro_turn_on_rad_s**2
        + p.gyro_bias_sigma_rad_s**2,
        slip_var_rad2=(0.5 * p.steering_white_rad) ** 2,
        camera_var_m2=None if cam is None else max(cam[0], 1e-4) ** 2,
        camera_heading_var_rad2=None if cam is None else max(cam[1], 1e-6) ** 2,
    )


@dataclass(frozen=True)
class Estimate:
    """The estimate after one frame: position [m], heading [rad], the 1σ of the
    position across the estimated heading [m], and whether GNSS and camera were fused."""

    e: float
    n: float
    heading: float
    cross_sigma_m: float
    used_gnss: bool
    used_camera: bool


#: One scalar measurement: its Jacobian row (∂h/∂[e, n, ψ]), value, prediction, variance.
Measurement = tuple[tuple[float, float, float], float, float, float]


class _FilterpyEKF:
    """The reference: filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter`, one
    ``predict`` and one batch ``update`` (diagonal R) per frame."""

    def __init__(self, x: list[float], p: list[list[float]]) -> None:
        kf = _filter_class()(dim_x=3, dim_z=1)
        kf.x = np.array(x, dtype=float)[:, None]
        kf.P = np.array(p, dtype=float)
        self.kf = kf

    @property
    def x(self) -> list[float]:
        return [float(v) for v in self.kf.x[:, 0]]

    @property
    def p(self) -> list[list[float]]:
        return self.kf.P.tolist()

    def predict(self, u: tuple[float, float, float], a: float, b: float, q: Q3) -> None:
        kf = self.kf
        kf.F = np.array([[1.0, 0.0, a], [0.0, 1.0, b], [0.0, 0.0, 1.0]])
        kf.Q = np.array(q)
        kf.predict(u=u)

    def update(self, rows: list[Measurement]) -> None:
        h = np.array([row[0] for row in rows])
        hx = np.array([[row[2]] for row in rows])
        self.kf.update(
            np.array([[row[1]] for row in rows]),
            lambda _x: h,
            lambda _x: hx,
            R=np.diag([row[3] for row in rows]),
        )

    def set_heading(self, psi: float) -> None:
        self.kf.x[2, 0] = psi


class _FloatEKF:
    """The same filter on Python floats (what a closed-loop drive runs: filterpy's numpy
    calls on 3×3 matrices cost more than the sensors): ``P = F P Fᵀ + Q`` written out for
    F = [[1, 0, a], [0, 1, b], [0, 0, 1]], and the batch update as sequential scalar
    updates, which is the same update for a diagonal R when each residual is taken at the
    updated state through the frame's linearisation (``hx + H·(x − x_prior)``).
    tests/test_closed_loop.py holds it equal to :class:`_FilterpyEKF` to 1e-9."""

    def __init__(self, x: list[float], p: list[list[float]]) -> None:
        self.x = list(map(float, x))
        self.p = [list(map(float, row)) for row in p]

    def predict(self, u: tuple[float, float, float], a: float, b: float, q: Q3) -> None:
        x, p = self.x, self.p
        self.x = [x[0] + u[0], x[1] + u[1], x[2] + u[2]]
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = p
        r00, r01, r02 = p00 + a * p02, p01 + a * p12, p02 + a * p22  # row 0 of F·P
        r11, r12 = p11 + b * p12, p12 + b * p22  # row 1 of F·P (its first entry: r01)
        n00 = r00 + a * r02 + q[0][0]
        n01 = r01 + b * r02 + q[0][1]
        n11 = r11 + b * r12 + q[1][1]
        n02, n12, n22 = r02 + q[0][2], r12 + q[1][2], p22 + q[2][2]
        self.p = [[n00, n01, n02], [n01, n11, n12], [n02, n12, n22]]

    def update(self, rows: list[Measurement]) -> None:
        x0 = self.x
        x, p = list(x0), self.p
        for (h0, h1, h2), z, hx, r in rows:
            v0 = p[0][0] * h0 + p[0][1] * h1 + p[0][2] * h2  # P·hᵀ
            v1 = p[1][0] * h0 + p[1][1] * h1 + p[1][2] * h2
            v2 = p[2][0] * h0 + p[2][1] * h1 + p[2][2] * h2
            s = h0 * v0 + h1 * v1 + h2 * v2 + r
            y = z - (hx + h0 * (x[0] - x0[0]) + h1 * (x[1] - x0[1]) + h2 * (x[2] - x0[2]))
            k0, k1, k2 = v0 / s, v1 / s, v2 / s
            x = [x[0] + k0 * y, x[1] + k1 * y, x[2] + k2 * y]
            p00, p01, p02 = p[0][0] - k0 * v0, p[0][1] - k0 * v1, p[0][2] - k0 * v2
            p11, p12, p22 = p[1][1] - k1 * v1, p[1][2] - k1 * v2, p[2][2] - k2 * v2
            p = [[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]]
        self.x, self.p = x, p

    def set_heading(self, psi: float) -> None:
        self.x[2] = psi


#: A symmetric 3×3 matrix as nested sequences.
Q3 = list[list[float]]
#: The filters :class:`FusedEstimator` runs: the float one, or filterpy's own.
BACKENDS = ("float", "filterpy")


class FusedEstimator:
    """GNSS + odometry/IMU (+ lane camera) EKF on ``[e, n, ψ]`` (module doc).

    ``road`` is the episode's static road map (needed only to fuse a lane camera) and
    ``lane_id`` the lane the car keeps (:meth:`set_lane`; None: the map's lane nearest to
    the estimate, which a metre-level fix can get wrong by a whole lane at the start);
    ``backend`` ``"float"`` (default) or ``"filterpy"``, the same filter (:data:`BACKENDS`).
    Call :meth:`reset` with the first frame, then :meth:`update` with each later one.
    """

    def __init__(
        self,
        profile: str | SensorProfile,
        gnss_hz: float,
        road: RoadMap | None = None,
        lane_id: str | None = None,
        *,
        backend: str = "float",
    ) -> None:
        if backend not in BACKENDS:
            raise ConfigError(
                f"unknown estimator backend {backend!r}; known: {', '.join(BACKENDS)}"
            )
        self.profile = get_profile(profile)
        self.dt = 1.0 / gnss_hz
        self.noise = noise_model(self.profile, gnss_hz)
        self.road = road
        self.backend = backend
        self._kf: _FloatEKF | _FilterpyEKF | None = None
        self._lanes: dict[str, _KeptLane] = {}
        self.set_lane(lane_id)

    @property
    def has_camera(self) -> bool:
        """Whether this profile's lane camera is fused (it needs a map as well)."""
        return self.noise.camera_var_m2 is not None and self.road is not None

    def set_lane(self, lane_id: str | None) -> None:
        """Measure the camera against lane ``lane_id`` of the map from now on (the lane the
        car keeps, as its lane-keeping system knows it; None: the nearest lane)."""
        road = self.road
        self._kept: _KeptLane | None = None
        if road is not None and lane_id is not None:
            if lane_id not in self._lanes:
                self._lanes[lane_id] = _KeptLane(road, lane_id)
            self._kept = self._lanes[lane_id]

    def reset(self, frame: Mapping[str, float]) -> Estimate:
        """Start at the first frame: its fix (which must be there) and its AHRS heading."""
        e, n = float(frame["gnss_e"]), float(frame["gnss_n"])
        if not (math.isfinite(e) and math.isfinite(n)):
            raise DataError(
                f"closed loop: the frame at t = {float(frame['t']):g} s has no GNSS position "
                "to start the estimate from; start the drive where the receiver has a fix "
                "(another sensor seed)"
            )
        nm = self.noise
        var = nm.gnss_var_m2 * self._hdop_scale(frame)
        p0 = [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, nm.heading_var_rad2]]
        cls = _FloatEKF if self.backend == "float" else _FilterpyEKF
        self._kf = cls([e, n, float(frame["heading"])], p0)
        self._markings = 0  # lane markings crossed to the left (right: negative)
        self._last_cam = math.nan
        return self._estimate(True, False)

    def update(self, frame: Mapping[str, float], *, fallback: bool = False) -> Estimate:
        """Predict over the frame's interval with its odometry, then fuse its measurements
        (no GNSS when ``fallback``)."""
        kf = self._kf
        if kf is None:
            raise RuntimeError("call FusedEstimator.reset(first_frame) before update()")
        nm, dt = self.noise, self.dt
        v, w = float(frame["speed"]), float(frame["yaw_rate"])
        beta = math.atan(0.5 * math.tan(float(frame["steering"])))
        course = kf.x[2] + beta + 0.5 * w * dt
        c, s = math.cos(course), math.sin(course)
        step = v * dt
        along = (nm.speed_white_mps**2 + (nm.speed_scale * v) ** 2) * dt * dt
        cross = step * step * nm.slip_var_rad2 + CROSS_TRACK_RTS**2 * dt
        mixed = (along - cross) * c * s
        q = [
            [along * c * c + cross * s * s, mixed, 0.0],
            [mixed, along * s * s + cross * c * c, 0.0],
            [0.0, 0.0, nm.yaw_rate_var * dt * dt],
        ]
        kf.predict((step * c, step * s, w * dt), -step * s, step * c, q)
        e, n, psi = kf.x
        rows: list[Measurement] = []
        use_gnss = not fallback and float(frame["gnss_valid"]) > 0
        if use_gnss:
            var = nm.gnss_var_m2 * self._hdop_scale(frame)
            rows.append(((1.0, 0.0, 0.0), float(frame["gnss_e"]), e, var))
            rows.append(((0.0, 1.0, 0.0), float(frame["gnss_n"]), n, var))
        # The AHRS heading, unwrapped to lie within π of the prediction (plain residual).
        heading = psi + wrap_angle(float(frame["heading"]) - psi)
        rows.append(((0.0, 0.0, 1.0), heading, psi, nm.heading_var_rad2))
        used_camera = False
        if self.has_camera:
            used_camera = self._camera(frame, e, n, psi, rows)
        kf.update(rows)
        kf.set_heading(wrap_angle(float(kf.x[2])))
        return self._estimate(use_gnss, used_camera)

    def _camera(
        self, frame: Mapping[str, float], e: float, n: float, psi: float, rows: list[Measurement]
    ) -> bool:
        """Add the lane camera's measurements to ``rows``; whether it was fused.

        The camera measures against the lane the car is in. Across the road that is the
        kept lane: when the car crosses a marking its reading jumps by a lane width (from
        +w/2 to −w/2 going left), so each jump of more than half a lane between two
        readings counts a marking crossed and the reading is carried back to the kept
        lane, ``cam_lateral + markings · w``; a neighbour lane of the same road is never
        matched, which a metre-level fix would otherwise do. Along the route, where the
        map's nearest lane belongs to another road (a junction, a roundabout's entry),
        that lane is the camera's.
        """
        lateral = float(frame.get("cam_lateral", math.nan))
        if not math.isfinite(lateral):
            return False
        seen_width = float(frame.get("cam_width", math.nan))
        last, self._last_cam = self._last_cam, lateral
        if (
            math.isfinite(last)
            and math.isfinite(seen_width)
            and abs(lateral - last) > 0.5 * seen_width
        ):
            self._markings += 1 if lateral < last else -1
        if float(frame.get("cam_conf", 0.0)) < CAMERA_MIN_CONF:
            return False
        kept = self._kept
        if kept is None:
            match = self.road.project(e, n)
            on_map, theta, width = (float(v.reshape(-1)[0]) for v in _fields(match))
        else:
            on_map, theta, width = kept.project(e, n)
        if not math.isfinite(on_map):
            return False
        if self._markings and kept is not None and kept.on_kept:
            lateral += self._markings * (seen_width if math.isfinite(seen_width) else width)
        normal = (-math.sin(theta), math.cos(theta), 0.0)
        rows.append((normal, lateral, on_map, self.noise.camera_var_m2))
        relative = float(frame.get("cam_heading", math.nan))
        if math.isfinite(relative):  # ψ − θ: the heading against the map's lane
            predicted = wrap_angle(psi - theta)
            z = predicted + wrap_angle(relative - predicted)
            rows.append(((0.0, 0.0, 1.0), z, predicted, self.noise.camera_heading_var_rad2))
        return True

    @property
    def state(self) -> tuple[list[float], list[list[float]]]:
        """The filter's state ``[e, n, ψ]`` and covariance, as lists."""
        return list(self._kf.x), [list(row) for row in self._kf.p]

    def _hdop_scale(self, frame: Mapping[str, float]) -> float:
        hdop = float(frame.get("gnss_hdop", self.noise.hdop_mean))
        if not math.isfinite(hdop) or hdop <= 0:
            return 1.0
        return (hdop / self.noise.hdop_mean) ** 2

    def _estimate(self, used_gnss: bool, used_camera: bool) -> Estimate:
        (e, n, psi), p = self._kf.x, self._kf.p
        sn, cs = math.sin(psi), math.cos(psi)  # the cross-track normal (−sin ψ, cos ψ)
        cross_var = sn * sn * p[0][0] - 2 * sn * cs * p[0][1] + cs * cs * p[1][1]
        return Estimate(e, n, psi, math.sqrt(max(cross_var, 0.0)), used_gnss, used_camera)


def _fields(match: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return match.lateral, match.heading, match.width


class _KeptLane:
    """The camera's lane in the map, for a car that keeps lane ``lane_id``.

    Across the road it is the kept lane (a neighbour lane of the same road is never
    matched). Within :data:`JUNCTION_M` of the kept lane's ends, where lanes of other
    roads meet it, the map's nearest lane is the camera's when it belongs to another road
    (a junction, a roundabout entry). A straight lane (two points) is projected in closed
    form on floats: :meth:`RoadMap.project` of one point costs ~0.1 ms.
    """

    def __init__(self, road: RoadMap, lane_id: str) -> None:
        self.road = road
        lane = road.lanes[road.lane_index(lane_id)]
        self.lane = lane
        self.own_road = lane_id.split(":")[0]
        self.others = any(other.split(":")[0] != self.own_road for other in road.lane_ids)
        self.single = RoadMap(f"{road.name} {lane_id}", (lane,))
        (e0, n0), (e1, n1) = lane.points[0], lane.points[-1]
        heading = float(lane.headings[0])
        chord = math.atan2(n1 - n0, e1 - e0)
        self.straight = len(lane.points) == 2 and abs(wrap_angle(heading - chord)) < 1e-12
        self._line = (float(e0), float(n0), math.cos(heading), math.sin(heading), heading)
        self.on_kept = True

    def project(self, e: float, n: float) -> tuple[float, float, float]:
        """(lateral, heading, width) of the camera's lane at (e, n); ``on_kept`` says
        whether that is the kept lane."""
        if self.straight:
            e0, n0, c, s, heading = self._line
            along = (e - e0) * c + (n - n0) * s
            lateral, width = (n - n0) * c - (e - e0) * s, self.lane.width
        else:
            match = self.single.project(e, n)
            along = float(match.s.reshape(-1)[0])
            lateral, heading, width = (float(v.reshape(-1)[0]) for v in _fields(match))
        self.on_kept = True
        if self.others and (along < JUNCTION_M or along > self.lane.length - JUNCTION_M):
            near = self.road.project(e, n)
            index = int(near.lane.reshape(-1)[0])
            if index >= 0 and self.road.lane_ids[index].split(":")[0] != self.own_road:
                self.on_kept = False
                return tuple(float(v.reshape(-1)[0]) for v in _fields(near))
        return lateral, heading, width


_FILTER: list[type] = []


def _filter_class() -> type:
    """filterpy's EKF with the motion model as its ``predict_x`` (``u`` = the frame's
    displacement east, north and heading change); filterpy, which loads scipy, is
    imported on first use."""
    if not _FILTER:
        from filterpy.kalman import ExtendedKalmanFilter

        class MotionEKF(ExtendedKalmanFilter):
            def predict_x(self, u: tuple[float, float, float]) -> None:
                de, dn, dpsi = u
                x = self.x
                self.x = np.array([[x[0, 0] + de], [x[1, 0] + dn], [x[2, 0] + dpsi]])

        _FILTER.append(MotionEKF)
    return _FILTER[0]
