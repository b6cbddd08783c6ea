"""Detectors that know the road: ``lane`` (lane camera + road map) and ``map-match`` (map only).

Why: a lateral ramp of 0.2 m/s is noise against dead reckoning's drift, but not against
the lane. A lane-keeping camera measures the car's offset from its lane centre, which no
GNSS spoofer can touch; the road map turns the GNSS fix into the same quantity. LD³
(Shen et al., "Lateral-Direction Localization Attack in High-Level Autonomous Driving:
Domain-Specific Defense Opportunity via Lane Detection", IROS 2023) compares the two and
catches FusionRipper on real traces. docs/lanes.md has the statistics, the
figures and the sources.

**The residual series.** Each detector turns its frames into one or more scalar series
y (NaN where a frame has no measurement):

- ``lane``: y = (map lateral of the fix) − ``cam_lateral``. The map matches the fix to
  its nearest lane, the camera reports the offset in the car's own lane, so y jumps by
  a lane width whenever one of them changes lane (a lane change of the car, or the GNSS
  bias carrying the fix across a line, at different instants). y is therefore
  *unwrapped*: each new value is the smoothed previous ones (:data:`UNWRAP_TAU_S`) plus
  the difference wrapped into (−w/2, w/2] (w the map's lane width). That difference is
  the white noise and the GNSS error's change since (a few tenths of a metre), so the
  wrap does not eat a real change; an absolute wrap of y itself would, since the
  automotive GNSS bias (1.5 m) often exceeds half a lane. Frames without a lane seen
  (``cam_conf`` = 0) or without a fix hold the state.
- ``lane``, second series (the velocity channel, when the data have GNSS Doppler):
  z = ``gnss_speed``·sin(``gnss_course`` − ψ_map) − ``speed``·sin(``cam_heading`` + β),
  ψ_map the map's lane heading at the fix and β = atan(½ tan ``steering``) the slip (the
  velocity points along heading + slip). The first term is the Doppler's velocity across
  the lane, the second the camera's (heading in the lane) with the wheels: a consistent
  spoofer (docs/attacks.md, 'Threat model') moves the Doppler along its fake track, so
  its lateral ramp of rate r *steps* z by r at onset, and z has no slowly wandering GNSS
  bias to hide it (white ≈ 0.1 m/s: 0.05 m/s Doppler, 0.2° camera heading at 25 m/s). A
  truthful spoofer leaves it at 0; a ramp along the lane moves the Doppler along it, not
  across.
- ``map-match``: two series, the fix's displacement since the previous fix minus the
  odometry's (wheel speed along the heading, trapezoid-integrated), split into the
  along-road and lateral-to-road components of the map's lane direction there. A
  heading bias shows on the lateral one and a wheel-speed scale error on the along one,
  each as a drift proportional to the distance driven, which the model below learns per
  segment; a spoofed fix that moves across the road or along it faster than the wheels
  adds a ramp.

**The test** (both): per series, a Kalman filter of a level (random walk, ``q`` m²/s),
a drift per unit of the regressor (metres driven for ``map-match``, seconds for
``lane``; prior variance fitted, then constant within a segment) and white measurement
noise σ_w², and the window-limited GLR of a ramp c·(t − t₀) added at an unknown onset t₀
with an unknown rate c per series (Willsky & Jones 1976, as in ``doppler``): the ramp's
trace in the innovations is c·ρ_k, ρ_k = (t_k − t₀) − (H F μ_{k−1}), μ the filter's
response to the unit ramp, and Λ(t₀) = Σ_series V²/(2Q), V = Σ ρν/F, Q = Σ ρ²/F. The
score is max Λ over the onsets of the last ``window_s`` seconds. Its reaction to a change
of the residual, not its level, is what lets it ignore the GNSS bias: the bias is a
level to the filter, a ramp is not. ``lane``'s velocity series is tested for a step
(signature 1 instead of t − t₀) in the same Λ, at the same onset: the joint GLR of
"position ramp and velocity step of unknown sizes from t₀", one threshold for both.

**Calibration** (:meth:`fit`, clean tables only): σ_w², q and the drift's prior variance
come from the structure function E[(y_{k+L} − y_k)²] = 2σ_w² + q·τ + r·τ² of the clean
series (τ = L·Δt up to the window), fitted by non-negative least squares; the harness
then sets the threshold at the target false-alarm rate (``score_kind = "statistic"``).

Both are causal (past and present frames of their own segment), read no truth, and
score batch and streaming with the same per-frame arithmetic (the batch path projects
all fixes onto the map at once).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.options import number_option
from spoofbench.detectors.residual import finish_batch
from spoofbench.errors import ConfigError, DataError, DetectorError
from spoofbench.roadmap import RoadMap

#: Observation columns ``lane`` reads.
LANE_INPUTS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "cam_lateral",
    "cam_conf",
)
#: What ``lane``'s velocity channel adds: the GNSS Doppler velocity, the camera's heading
#: in the lane, and the wheels and steering (the car's own speed and its slip angle).
LANE_VELOCITY_INPUTS: tuple[str, ...] = (
    "gnss_speed",
    "gnss_course",
    "cam_heading",
    "speed",
    "steering",
)
#: Observation columns ``map-match`` reads.
MAP_MATCH_INPUTS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "speed",
    "heading",
)
#: Lags (frames) of the structure function: about this many, log-spaced up to the window.
N_LAGS = 24
#: Time constant (s) of the smoothed residual each new one is unwrapped against: against
#: the last raw value, two white-noise draws (0.3 m each, automotive) can differ by half a
#: lane when the residual sits near ±w/2 and the wrap then slips by a lane; the smoothed
#: value is off by about 0.2 m, so a slip needs a 5σ draw.
UNWRAP_TAU_S = 1.0
#: Where to find lanes, for the one-line errors.
LANE_FIX = "use sensor profile 'automotive-lane' (e.g. scenario envs/highway-lane.toml)"
MAP_FIX = "run it on a synthetic scenario's episodes (e.g. envs/highway-lane.toml)"


class SeriesNoise(NamedTuple):
    """The fitted model of one residual series: white σ_w² (m²), level q (m²/s) and the
    drift's prior variance (m² per unit of the regressor, squared)."""

    white: float
    level: float
    drift: float


def _wrap(x: float, width: float) -> float:
    """``x`` wrapped into (−width/2, width/2]."""
    return x - width * math.ceil(x / width - 0.5)


def _fix(frame: Mapping[str, float]) -> tuple[float, float] | None:
    e, n = frame["gnss_e"], frame["gnss_n"]
    if frame["gnss_valid"] > 0 and math.isfinite(e) and math.isfinite(n):
        return e, n
    return None


class RampGLR:
    """The window-limited GLR of a ramp in C residual series (see the module doc).

    :meth:`step` takes one frame: its time, the C measurements (all NaN: none this
    frame) and the C regressor increments since the previous frame, and returns the
    score. The filters run on Python floats, the candidate onsets in numpy arrays.
    A series flagged in ``steps`` is tested for a step at the onset instead of a ramp
    (its signature is 1 instead of t − t₀): ``lane``'s velocity residual, where a
    position ramp shows as a step of its rate.
    """

    def __init__(
        self, noise: Sequence[SeriesNoise], window_s: float, steps: Sequence[bool] = ()
    ) -> None:
        self.noise = tuple(noise)
        self.window_s = float(window_s)
        self.steps = tuple(bool(x) for x in steps) or (False,) * len(self.noise)
        if len(self.steps) != len(self.noise):
            raise DetectorError(
                f"RampGLR: {len(self.steps)} step flags for {len(self.noise)} series; "
                "give one per series"
            )
        self.reset()

    def reset(self) -> None:
        c = len(self.noise)
        self.started = False
        self.t = math.nan
        self.x = [[0.0, 0.0] for _ in range(c)]  # level, drift
        self.p = [[0.0, 0.0, 0.0] for _ in range(c)]  # P_aa, P_ab, P_bb
        self.t0 = np.empty(0)
        self.mu_a = np.empty((c, 0))
        self.mu_b = np.empty((c, 0))
        self.v = np.empty((c, 0))
        self.q = np.empty((c, 0))

    def step(self, t: float, ys: Sequence[float], us: Sequence[float]) -> float:
        measured = all(math.isfinite(y) for y in ys)
        if self.started:
            dt = t - self.t
            for i, u in enumerate(us):  # predict: level += drift·u, plus the random walk
                x, p = self.x[i], self.p[i]
                x[0] += u * x[1]
                paa, pab, pbb = p
                p[0] = paa + 2.0 * u * pab + u * u * pbb + self.noise[i].level * dt
                p[1] = pab + u * pbb
                self.mu_a[i] += u * self.mu_b[i]
            self.t = t
            if measured:
                self._update(t, ys)
        elif measured:  # a run starts: the level is the first value, within its noise
            self.started, self.t = True, t
            for i, (y, nz) in enumerate(zip(ys, self.noise, strict=True)):
                self.x[i] = [float(y), 0.0]
                self.p[i] = [nz.white, 0.0, nz.drift]
        if measured:
            self._add_candidate(t)
        return self._score(t)

    def _update(self, t: float, ys: Sequence[float]) -> None:
        ramp = t - self.t0
        for i, y in enumerate(ys):
            x, p, nz = self.x[i], self.p[i], self.noise[i]
            shape = 1.0 if self.steps[i] else ramp
            paa, pab, pbb = p
            f = paa + nz.white
            ka, kb = paa / f, pab / f
            nu = y - x[0]
            x[0] += ka * nu
            x[1] += kb * nu
            p[0], p[1], p[2] = paa - ka * paa, pab - ka * pab, pbb - kb * pab
            rho = shape - self.mu_a[i]
            self.v[i] += rho * (nu / f)
            self.q[i] += rho * rho / f
            self.mu_a[i] += ka * rho
            self.mu_b[i] += kb * rho

    def _add_candidate(self, t: float) -> None:
        keep = self.t0 >= t - self.window_s
        c = len(self.noise)
        zeros = np.zeros((c, 1))
        self.t0 = np.append(self.t0[keep], t)
        self.mu_a = np.hstack((self.mu_a[:, keep], zeros))
        self.mu_b = np.hstack((self.mu_b[:, keep], zeros))
        self.v = np.hstack((self.v[:, keep], zeros))
        self.q = np.hstack((self.q[:, keep], zeros))

    def _score(self, t: float) -> float:
        live = self.t0 >= t - self.window_s
        if not live.any():
            return 0.0
        q = self.q[:, live]
        v = self.v[:, live]
        glr = np.divide(v * v, 2.0 * q, out=np.zeros_like(q), where=q > 0).sum(axis=0)
        return float(max(0.0, glr.max()))


def fit_series_noise(
    series: Sequence[tuple[np.ndarray, np.ndarray]], window_s: float, what: str
) -> SeriesNoise:
    """The noise model of one residual series from clean ``(t, y)`` pairs (one per
    segment; y NaN where unmeasured): the structure function's NNLS fit (module doc)."""
    from scipy.optimize import nnls

    steps = [np.diff(t) for t, _ in series if len(t) > 1]
    if not steps:
        raise DataError(f"{what}: cannot fit the noise model: no clean segment has two frames")
    dt = float(np.median(np.concatenate(steps)))
    longest = max(len(y) for _, y in series)
    max_lag = min(longest // 2, int(round(window_s / dt)))
    if max_lag < 4:
        raise DataError(
            f"{what}: cannot fit the noise model: the clean segments are too short "
            f"(longest {longest} frames); give longer clean episodes"
        )
    lags = np.unique(np.round(np.geomspace(1, max_lag, N_LAGS)).astype(int))
    emp = []
    for k in lags:
        diffs = [y[k:] - y[:-k] for _, y in series if len(y) > k]
        d = np.concatenate(diffs) if diffs else np.zeros(0)
        d = d[np.isfinite(d)]
        emp.append(float(np.mean(d * d)) if len(d) else math.nan)
    emp_a = np.array(emp)
    if not (np.isfinite(emp_a).all() and (emp_a > 0).all()):
        raise DataError(
            f"{what}: the clean residual does not vary or is never measured at some lag; "
            "give clean episodes with real sensor noise and measurements"
        )
    tau = lags * dt
    basis = np.column_stack([np.full(len(lags), 2.0), tau, tau * tau]) / emp_a[:, None]
    (white, level, drift), _ = nnls(basis, np.ones(len(lags)))
    # The filter divides by σ_w²: keep it a sliver above zero even for a perfect fit.
    return SeriesNoise(max(float(white), 1e-6 * float(emp_a[0])), float(level), float(drift))


class _RoadDetector(Detector):
    """What ``lane`` and ``map-match`` share: the map, the GLR, fit and the batch loop."""

    score_kind = "statistic"
    needs_road_map = True
    #: ≈ ln(36 000) plus the price of the onset search: a prior, the run calibrates it.
    default_threshold = 15.0
    relative_cost = 3.0
    #: Series names (one GLR channel each); a subclass may narrow it per instance in fit.
    series: tuple[str, ...] = ()
    #: The series tested for a step instead of a ramp (:class:`RampGLR`).
    step_series: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, env=None, *, window_s: float = 20.0, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        number_option(self.name or type(self).__name__, "window_s", window_s)
        self.window_s = window_s

    # -- what a subclass writes -----------------------------------------------------------
    def _check_table(self, obs: pd.DataFrame) -> None:
        """One line when the table lacks what the detector reads."""

    def _start(self) -> None:
        """Forget the per-segment preprocessing state."""

    def _inputs(
        self, frame: Mapping[str, float], match: tuple[float, float, float] | None
    ) -> tuple[list[float], list[float]]:
        """This frame's measurements and regressor increments; ``match`` is the fix's
        (lateral, heading, width) on the map, None without a fix."""
        raise NotImplementedError

    # -- the map --------------------------------------------------------------------------
    def _map(self) -> RoadMap:
        return self.require_road_map(self._map_fix)

    _map_fix: ClassVar[str] = MAP_FIX

    def _match_one(self, frame: Mapping[str, float]) -> tuple[float, float, float] | None:
        fix = _fix(frame)
        if fix is None:
            return None
        _, _, lateral, heading, width = self._map().project_one(fix[0], fix[1])
        return lateral, heading, width  # project's bits, without its per-call array work

    def _match_all(self, obs: pd.DataFrame) -> list[tuple[float, float, float] | None]:
        """Every row's :meth:`_match_one`, in one projection (the batch path)."""
        e = obs["gnss_e"].to_numpy(dtype=float)
        n = obs["gnss_n"].to_numpy(dtype=float)
        ok = (obs["gnss_valid"].to_numpy(dtype=float) > 0) & np.isfinite(e) & np.isfinite(n)
        m = self._map().project(np.where(ok, e, np.nan), np.where(ok, n, np.nan))
        rows = zip(
            ok.tolist(), m.lateral.tolist(), m.heading.tolist(), m.width.tolist(), strict=True
        )
        return [(lat, head, w) if good else None for good, lat, head, w in rows]

    # -- fitting --------------------------------------------------------------------------
    def fit(self, clean: Sequence[pd.DataFrame]) -> _RoadDetector:
        per_series: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in self.series]
        for obs in clean:
            self.road_map = obs.attrs.get("road_map")
            self._check_table(obs)
            matches = self._match_all(obs)
            seg = obs["segment"].to_numpy()
            t_all = obs["t"].to_numpy(dtype=float)
            frames = obs.to_dict("records")
            for lo, hi in _segment_bounds(seg):
                self._start()
                ys = np.array([self._inputs(frames[i], matches[i])[0] for i in range(lo, hi)])
                for c in range(len(self.series)):
                    per_series[c].append((t_all[lo:hi], ys[:, c] if len(ys) else ys))
        self.road_map = None
        self.noise_ = tuple(
            fit_series_noise(s, float(self.window_s), f"{self.info_key} ({name})")
            for s, name in zip(per_series, self.series, strict=True)
        )
        self._glr = self._make_glr()
        return self

    def _make_glr(self) -> RampGLR:
        steps = [name in self.step_series for name in self.series]
        return RampGLR(self.noise_, float(self.window_s), steps)

    def _require_fitted(self) -> RampGLR:
        if not hasattr(self, "_glr"):
            raise DetectorError(
                f"detector {self.info_key!r} is not fitted; call "
                "fit(clean_observation_tables) first"
            )
        return self._glr

    # -- scoring --------------------------------------------------------------------------
    def reset_state(self) -> None:
        if hasattr(self, "_glr"):
            self._glr.reset()
        self._start()

    def begin_episode(self) -> None:
        super().begin_episode()
        self._checked = False

    def update(self, frame: Mapping[str, float]) -> float:
        glr = self._require_fitted()
        if not getattr(self, "_checked", False):
            self._check_frame(frame)
            self._checked = True
        ys, us = self._inputs(frame, self._match_one(frame))
        return glr.step(frame["t"], ys, us)

    def _check_frame(self, frame: Mapping[str, float]) -> None:
        self._map()
        self._check_table(pd.DataFrame([dict(frame)]))

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        self.road_map = obs.attrs.get("road_map")
        self.begin_episode()
        glr = self._require_fitted()
        self._check_table(obs)
        matches = self._match_all(obs)
        scores = np.empty(len(obs))
        seg = obs["segment"].to_numpy()
        frames = obs.to_dict("records")
        for lo, hi in _segment_bounds(seg):
            self.reset_state()
            for i in range(lo, hi):
                ys, us = self._inputs(frames[i], matches[i])
                scores[i] = glr.step(frames[i]["t"], ys, us)
        return finish_batch(self, scores)


def _segment_bounds(segment: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of each run of equal segment ids."""
    if not len(segment):
        return []
    edges = np.flatnonzero(segment[1:] != segment[:-1]) + 1
    bounds = np.concatenate(([0], edges, [len(segment)]))
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


class LaneConsistency(_RoadDetector):
    """LD³-style lane consistency: the map lateral offset of the GNSS fix against the lane
    camera's (a ramp), and the GNSS Doppler's velocity across the map's lane against the
    camera's heading in the lane (a step), in one GLR at a common onset.

    Needs the lane camera (profile ``automotive-lane``) and the road map; without GNSS
    Doppler columns (or with ``velocity=False``) only the position channel runs. See
    the module doc for the lane-change unwrapping, dropouts and the test.
    """

    name: ClassVar[str] = "lane"
    description: ClassVar[str] = (
        "LD3-style: map lateral of the GNSS fix vs the lane camera's (ramp) and the "
        "Doppler across the lane vs the camera heading (step), one GLR"
    )
    uses: ClassVar[tuple[str, ...]] = LANE_INPUTS + LANE_VELOCITY_INPUTS
    #: ("lateral", "velocity") once fitted on data with Doppler (:meth:`fit`).
    series: tuple[str, ...] = ("lateral",)
    step_series: ClassVar[frozenset[str]] = frozenset({"velocity"})
    _map_fix: ClassVar[str] = LANE_FIX

    def __init__(self, env=None, *, velocity: bool = True, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        if not isinstance(velocity, bool):
            raise ConfigError(f"lane: option velocity must be true or false, got {velocity!r}")
        self.velocity = velocity

    def _check_table(self, obs: pd.DataFrame) -> None:
        missing = [c for c in ("cam_lateral", "cam_conf") if c not in obs]
        if missing:
            raise DetectorError(
                f"detector {self.info_key!r} needs the lane camera, and the data have no "
                f"{', '.join(missing)}; {LANE_FIX}"
            )
        if "velocity" in self.series:
            missing = [c for c in LANE_VELOCITY_INPUTS if c not in obs]
            if missing:
                raise DetectorError(
                    f"detector {self.info_key!r} was fitted with its velocity channel, and "
                    f"these data have no {', '.join(missing)}; score data with GNSS Doppler "
                    "or fit it on data without (or with velocity=False)"
                )

    def fit(self, clean: Sequence[pd.DataFrame]) -> LaneConsistency:
        self.series = ("lateral",)
        for obs in clean:
            self._check_table(obs)
        if not any((obs["cam_conf"].to_numpy(dtype=float) > 0).any() for obs in clean):
            raise DetectorError(
                f"detector {self.info_key!r} needs the lane camera, and no clean frame sees "
                f"a lane (cam_conf is 0 throughout: the profile has no camera); {LANE_FIX}"
            )
        if self.velocity and all(_has_doppler(obs) for obs in clean):
            self.series = ("lateral", "velocity")
        super().fit(clean)
        return self

    def _start(self) -> None:
        self._ref = math.nan  # the smoothed residual the next one is unwrapped against
        self._t = math.nan
        self._t_ref = math.nan

    def _inputs(
        self, frame: Mapping[str, float], match: tuple[float, float, float] | None
    ) -> tuple[list[float], list[float]]:
        t = frame["t"]
        u = 0.0 if math.isnan(self._t) else t - self._t
        self._t = t
        cam = frame["cam_lateral"]
        velocity = "velocity" in self.series
        if match is None or not (frame["cam_conf"] > 0 and math.isfinite(cam)):
            return ([math.nan, math.nan], [u, u]) if velocity else ([math.nan], [u])
        lateral, lane_heading, width = match
        r = lateral - cam
        if math.isnan(self._ref):
            y = self._ref = r
        else:
            y = self._ref + _wrap(r - self._ref, width)
            self._ref += min(1.0, (t - self._t_ref) / UNWRAP_TAU_S) * (y - self._ref)
        self._t_ref = t
        if not velocity:
            return [y], [u]
        return [y, lateral_velocity_residual(frame, lane_heading)], [u, u]


def _has_doppler(obs: pd.DataFrame) -> bool:
    """Whether a table carries what the velocity channel reads, with some Doppler in it."""
    if any(c not in obs for c in LANE_VELOCITY_INPUTS):
        return False
    return bool(np.isfinite(obs["gnss_speed"].to_numpy(dtype=float)).any())


def lateral_velocity_residual(frame: Mapping[str, float], lane_heading: float) -> float:
    """The Doppler's velocity across the map's lane at the fix minus the camera's: the
    wheel speed along the car's heading in its lane plus the bicycle slip angle
    atan(½ tan δ) (the velocity points along heading + slip, docs/sensors.md). NaN when
    either is missing. A consistent spoofer's lateral ramp of rate r steps it by r."""
    v, course = frame["gnss_speed"], frame["gnss_course"]
    cam_heading, wheel, steering = frame["cam_heading"], frame["speed"], frame["steering"]
    z = v * math.sin(course - lane_heading) - wheel * math.sin(
        cam_heading + math.atan(0.5 * math.tan(steering))
    )
    return z if math.isfinite(z) else math.nan


class MapMatch(_RoadDetector):
    """Map-only consistency: the fix's motion in the road frame (along the lane and across
    it, by the map's lane direction) against the wheels' along the heading, a GLR of a
    ramp in either, with a per-segment drift per metre (heading bias, wheel scale).

    Needs the road map, no camera; see the module doc.
    """

    name: ClassVar[str] = "map-match"
    description: ClassVar[str] = (
        "map only: fix motion along/across the lane vs odometry, GLR of a ramp"
    )
    uses: ClassVar[tuple[str, ...]] = MAP_MATCH_INPUTS
    series: tuple[str, ...] = ("along", "lateral")

    def _start(self) -> None:
        self._prev: tuple[float, float, float, float] | None = None  # t, speed, cos, sin
        self._fix_at: tuple[float, float, float] | None = None  # e, n, lane heading
        self._odo = [0.0, 0.0]  # odometry displacement since the last fix (e, n)
        self._y = [0.0, 0.0]  # along, lateral

    def _inputs(
        self, frame: Mapping[str, float], match: tuple[float, float, float] | None
    ) -> tuple[list[float], list[float]]:
        t, v, psi = frame["t"], frame["speed"], frame["heading"]
        c, s = math.cos(psi), math.sin(psi)
        u = 0.0
        if self._prev is not None:
            t0, v0, c0, s0 = self._prev
            dt = t - t0
            self._odo[0] += 0.5 * dt * (v0 * c0 + v * c)
            self._odo[1] += 0.5 * dt * (v0 * s0 + v * s)
            u = 0.5 * dt * (v0 + v)
        self._prev = (t, v, c, s)
        fix = _fix(frame)
        if fix is None or match is None:
            return [math.nan, math.nan], [u, u]
        e, n = fix
        heading = match[1]
        if self._fix_at is not None:
            e0, n0, h0 = self._fix_at
            de, dn = e - e0 - self._odo[0], n - n0 - self._odo[1]
            mid = h0 + 0.5 * math.remainder(heading - h0, 2 * math.pi)  # the chord's heading
            cm, sm = math.cos(mid), math.sin(mid)
            self._y[0] += de * cm + dn * sm
            self._y[1] += dn * cm - de * sm
        self._fix_at = (e, n, heading)
        self._odo = [0.0, 0.0]
        return list(self._y), [u, u]

    def fit(self, clean: Sequence[pd.DataFrame]) -> MapMatch:
        super().fit(clean)
        # The structure function's drift term is per second²; the filter's drift is per
        # metre driven: divide by the clean data's mean squared speed.
        v2 = np.concatenate([obs["speed"].to_numpy(dtype=float) ** 2 for obs in clean])
        v2 = v2[np.isfinite(v2)]
        mean_v2 = float(v2.mean()) if len(v2) and v2.mean() > 0 else 1.0
        self.noise_ = tuple(nz._replace(drift=nz.drift / mean_v2) for nz in self.noise_)
        self._glr = self._make_glr()
        return self


#: The road-aware detectors: registered by name, not in the default run set.
LANE_DETECTORS: tuple[type[Detector], ...] = (LaneConsistency, MapMatch)
