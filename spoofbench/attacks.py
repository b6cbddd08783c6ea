"""GNSS spoofing attacks: an offset d(t) added to the reported GNSS position.

With τ = t − onset, an attack family gives the signed magnitude m(τ) of the offset along a
unit direction u fixed at onset, so d(t) = m(τ)·u for onset ≤ t (< onset + duration) and
0 otherwise:

==========  =========================  ==========  ===========================
family      m(τ)                       rate unit   residual signature
==========  =========================  ==========  ===========================
ramp        rate·τ                     m/s         constant bias (0th order)
drift       ½·rate·τ²                  m/s²        linearly growing bias
meander     rate·τ·sin(2πτ/P)          m/s         oscillation (2nd order)
step        rate                       m           one spike (non-gradual)
==========  =========================  ==========  ===========================

Directions: ``lateral`` (left of the true heading at onset, i.e. u = (−sin ψ, cos ψ) in
east/north), ``longitudinal`` (along it), ``bearing`` (``bearing_deg`` clockwise from
north) or ``random`` (an angle drawn from ``seed``). Two directions know the road and are
recomputed on every row instead (:data:`ROAD_DIRECTIONS`; the spoofer of the threat model
knows the map): ``along-lane``, u = (cos θ, sin θ) with θ the true lane's heading on the
row (truth ``lane_heading``), so the offset never has a component across the lane; and
``lane-following``, the fix put m(τ) further along the true car's lane centre-line at the
car's own lateral offset, through the episode's road map. ``cap`` bounds |m|. ``quality``
``loss-of-lock`` makes the receiver report no fix (``gnss_valid`` 0), HDOP 100 and 0
satellites while active, its position still reported and offset, as the AV-GPS attacks
do (Satellite Locks 1, HDOP 100, Satellite Count 0). ``velocity`` is ``consistent`` by
default: a signal-level spoofer's Doppler follows its fake track, so ``gnss_speed`` and
``gnss_course`` are shifted by ḋ(t) (where the data has both; data with neither has no
Doppler to fake). ``truthful`` leaves them as the receiver measured them: the naive spoofer
a position-vs-Doppler check catches (docs/attacks.md, 'Threat model').

The onset (``onset_s`` or ``onset_fraction``) is a number, or a ``[low, high]`` pair: the
onset is then drawn per episode, uniformly in the range, from a generator seeded by the
attack's ``seed`` and the episode's seeds (:func:`episode_seed`), so a detector cannot
learn "late means attack", and the live environment and :meth:`Attack.apply` draw the
same onset for the same recipe.

Streaming (:meth:`Attack.step`, one frame at a time, for the live environment and the
closed loop) and batch (:meth:`Attack.apply`, vectorised over an episode) share one
elementwise kernel (:meth:`Attack._offset`, :func:`vector_columns`), so they agree to the
bit (but for the sign of the zero offset before onset, where a stream does not know the
direction yet): streaming runs it on the frame's Python floats
(:class:`~spoofbench.sensors.FloatOps`; the lane-following direction on the road map's
one-point path, :meth:`~spoofbench.roadmap.RoadMap.project_one`), batch on arrays; a
family that overrides the kernel streams through 1-frame arrays instead. Families are
registered by name in :data:`ATTACKS` (entry-point group ``spoofbench.attacks``);
:func:`make_attack` builds one from a preset in ``attacks/``, a TOML path, or a family name.

A family of your own subclasses :class:`Attack`, gives :meth:`Attack.magnitude`, stores
each constructor keyword under its own name (as scikit-learn estimators do) and is
registered with :func:`register_attack`; its own keywords then appear in
:meth:`Attack.get_params` and :meth:`Attack.describe`, so a run records them.
"""

from __future__ import annotations

import abc
import functools
import inspect
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from spoofbench.catalog import catalog_names, resolve
from spoofbench.episode import INT_COLUMNS, Episode, frame_scalars
from spoofbench.errors import ConfigError, DataError, SpoofbenchError, one_line
from spoofbench.registry import Registry
from spoofbench.sensors import ARRAY_OPS, FLOAT_OPS, ArrayOps, FloatOps, wrap_angle

if TYPE_CHECKING:
    from spoofbench.roadmap import RoadMap

#: Directions fixed at onset (those the adaptive attacker and the training mixtures draw).
DIRECTIONS: tuple[str, ...] = ("lateral", "longitudinal", "bearing", "random")
#: Directions recomputed on every row from the road (docs/attacks.md, 'Directions that
#: know the road'): the lane heading (``along-lane``) or the road map (``lane-following``).
ROAD_DIRECTIONS: tuple[str, ...] = ("along-lane", "lane-following")
#: Every direction an attack family takes.
ALL_DIRECTIONS: tuple[str, ...] = DIRECTIONS + ROAD_DIRECTIONS
#: The truth an along-lane attack reads per row, and the previous row's (for the rate at
#: which the lane turns, which a consistent Doppler carries).
ALONG_LANE_INPUTS: tuple[str, ...] = ("lane_heading", "prev_t", "prev_lane_heading")
#: The truth a lane-following attack reads per row.
LANE_FOLLOWING_INPUTS: tuple[str, ...] = ("true_e", "true_n", "true_speed", "true_heading")
QUALITIES: tuple[str, ...] = ("nominal", "loss-of-lock")
#: What the spoofed receiver reports as its velocity (docs/attacks.md, 'Threat model').
VELOCITIES: tuple[str, ...] = ("consistent", "truthful")
#: The GNSS velocity columns a consistent attack shifts.
VELOCITY_COLUMNS: tuple[str, ...] = ("gnss_speed", "gnss_course")
#: Options that were replaced, and by what (an old preset or config gets one line).
RETIRED_OPTIONS: dict[str, str] = {
    "consistent_velocity": 'velocity = "consistent"|"truthful" ("consistent", the default, '
    "fakes the GNSS velocity along the fake track; true meant consistent, false truthful)",
}
#: Salt of the onset draw's seed sequence, so it never replays the random direction's.
_ONSET_SALT = 0x0A5E7
#: What a receiver that lost lock reports (AV-GPS attack rows).
LOSS_OF_LOCK_HDOP = 100.0
LOSS_OF_LOCK_SATS = 0
#: The largest offset an attack may add, in metres (docs/attacks.md, 'Plausibility limits'):
#: 1,000 km, far beyond any spoof a road vehicle's receiver would follow, and below where
#: observations leave the environment's declared space.
MAX_OFFSET_M = 1e6
#: The methods of the shared kernel: a family overriding one streams through the array path.
_KERNEL_METHODS = (
    "_corrupt",
    "_corrupt_one",
    "_offset",
    "_along_lane",
    "_lane_following",
    "_lane_following_one",
    "_shape",
    "_elementwise",
    "_check_offsets",
    "_need_lanes",
)
#: Preset keys that are not constructor options.
_PRESET_ONLY = ("family", "description")


def _number(name: str, value: Any, *, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"attack option {name} = {value!r} must be a finite number")
    return float(value)


#: An onset option: a number, or a ``(low, high)`` range to draw from per episode.
Onset = float | tuple[float, float]


def _onset(name: str, value: Any, rule: str, ok: Any) -> Onset | None:
    """A fixed onset (a number) or a range ``[low, high]`` with ``low <= high``; every
    number must satisfy ``ok`` (``rule`` says how, for the one-line error)."""
    if value is None:
        return None
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise ConfigError(
                f"attack option {name} = {list(value)!r}: give one number or a range "
                f"[low, high] of two, e.g. {name} = [0.2, 0.5]"
                if name == "onset_fraction"
                else f"attack option {name} = {list(value)!r}: give one number or a range "
                "[low, high] of two, e.g. onset_s = [20, 40]"
            )
        low, high = (_number(name, v) for v in value)
        if not (ok(low) and ok(high)):
            raise ConfigError(f"attack {name} range {[low, high]!r}: both ends must be {rule}")
        if low > high:
            raise ConfigError(
                f"attack {name} range {[low, high]!r}: low must be <= high, e.g. {[high, low]!r}"
            )
        return (low, high)
    number = _number(name, value)
    if not ok(number):
        raise ConfigError(f"attack {name} must be {rule}, got {value!r}")
    return number


def _jsonable(value: Any) -> Any:
    """A range as a JSON list (describe() is episode metadata)."""
    return list(value) if isinstance(value, tuple) else value


def offset_columns(
    cols: Mapping[str, np.ndarray],
    active: np.ndarray,
    m: np.ndarray,
    dm: np.ndarray,
    unit: tuple[float, float] | None,
    *,
    consistent: bool,
    quality: str = "nominal",
    ops: ArrayOps | FloatOps = ARRAY_OPS,
) -> dict[str, Any]:
    """The GNSS columns (and ``label``/``offset_e``/``offset_n``) of an offset path m·u
    whose Doppler carries dm·u: the one place an offset reaches a receiver's report.

    Elementwise over the frames of ``cols`` (the kernel's inputs, :meth:`Attack._inputs`);
    ``m``/``dm`` are already zero outside ``active``. Shared by every family's kernel and by
    the adaptive attacker (:mod:`spoofbench.adaptive`), whose path is chosen frame by frame.
    Arrays by default; one frame of Python floats with a :class:`~spoofbench.sensors.FloatOps`
    (:meth:`Attack.step`'s fast path), the same operations either way.
    """
    ue, un = unit if unit is not None else (0.0, 0.0)
    return vector_columns(
        cols,
        active,
        m * ue,
        m * un,
        dm * ue,
        dm * un,
        consistent=consistent,
        quality=quality,
        ops=ops,
    )


def vector_columns(
    cols: Mapping[str, np.ndarray],
    active: np.ndarray,
    d_e: np.ndarray,
    d_n: np.ndarray,
    v_e: np.ndarray,
    v_n: np.ndarray,
    *,
    consistent: bool,
    quality: str = "nominal",
    ops: ArrayOps | FloatOps = ARRAY_OPS,
) -> dict[str, Any]:
    """:func:`offset_columns` for an offset given as east/north vectors: ``d`` on the fix
    and, when ``consistent``, ``v`` (the fake track's velocity minus the true one) on the
    Doppler velocity. The road directions, whose direction turns row by row, give theirs
    here; zero outside ``active``. ``ops`` as in :func:`offset_columns`."""
    hit = active & (cols["gnss_valid"] > 0)
    out = {
        "label": ops.to_int(active),
        "offset_e": d_e,
        "offset_n": d_n,
        "gnss_e": ops.where(hit, cols["gnss_e"] + d_e, cols["gnss_e"]),
        "gnss_n": ops.where(hit, cols["gnss_n"] + d_n, cols["gnss_n"]),
    }
    if quality == "loss-of-lock":
        out["gnss_valid"] = ops.where(active, 0, cols["gnss_valid"])
        out["gnss_hdop"] = ops.where(active, LOSS_OF_LOCK_HDOP, cols["gnss_hdop"])
        out["gnss_sats"] = ops.where(active, LOSS_OF_LOCK_SATS, cols["gnss_sats"])
    if consistent and "gnss_speed" in cols:
        s, c = cols["gnss_speed"], cols["gnss_course"]
        if ops.any(hit):  # else every frame keeps the measured velocity
            ve = s * ops.cos(c) + v_e
            vn = s * ops.sin(c) + v_n
            out["gnss_speed"] = ops.where(hit, ops.hypot(ve, vn), s)
            out["gnss_course"] = ops.where(hit, wrap_angle(ops.arctan2(vn, ve)), c)
        else:
            out["gnss_speed"], out["gnss_course"] = s, c
    return out


#: How close a lane's start must be to another's end (metres, radians) for a map whose
#: lane ids do not name their nodes to say that one continues the other.
_JOIN_M, _JOIN_RAD = 0.05, 0.1


@functools.lru_cache(maxsize=16)
def lane_links(road: RoadMap) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each lane's successor and predecessor on ``road`` (−1: none) and where the walk
    enters them: ``(succ, succ_s, pred, pred_s)``, ``succ_s`` the successor's arc length
    at this lane's end and ``pred_s`` the predecessor's at this lane's start.

    The map says which lane follows as highway-env's road network does: by the node chain
    of the ids ``from>to:index`` (a successor starts at this lane's ``to``). At a fork the
    spoofer, who cannot know where the car will turn, takes the straightest next road (the
    ring, not the exit), and on it the lane that starts nearest this one's end (then the
    same lane number, then the lowest index). Ids without nodes fall back on geometry: a
    lane that starts where this one ends, heading on (:data:`_JOIN_M`, :data:`_JOIN_RAD`).
    Where lanes do not meet exactly (the racetrack's, by up to a metre) the entry point is
    this lane's end projected on the next lane's end tangent, so the walk runs on without a
    jump along the road.
    """
    lanes = road.lanes
    nodes = [_lane_nodes(ln.lane_id) for ln in lanes]
    n = len(lanes)
    succ, pred = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
    succ_s, pred_s = np.zeros(n), np.zeros(n)
    for i, lane in enumerate(lanes):
        for ahead in (True, False):
            here = lane.points[-1] if ahead else lane.points[0]
            heading = lane.headings[-1] if ahead else lane.headings[0]
            found = []
            for j, other in enumerate(lanes):
                if j == i:
                    continue
                there = other.points[0] if ahead else other.points[-1]
                turn = abs(float(wrap_angle(float(other.headings[0 if ahead else -1] - heading))))
                gap = float(np.hypot(*(there - here)))
                if nodes[i][0] is not None and nodes[j][0] is not None:
                    road_i, road_j = nodes[i][0], nodes[j][0]
                    if (road_j[0] != road_i[1]) if ahead else (road_j[1] != road_i[0]):
                        continue
                elif gap > _JOIN_M or turn > _JOIN_RAD:
                    continue
                found.append((j, road_j if nodes[j][0] is not None else None, turn, gap))
            if not found:
                continue
            straightest = {}
            for _j, next_road, turn, _ in found:
                straightest[next_road] = min(turn, straightest.get(next_road, math.inf))
            best_road = min(straightest, key=lambda r: (straightest[r], str(r)))
            j = min(
                (f for f in found if f[1] == best_road),
                key=lambda f: (f[3], nodes[f[0]][1] != nodes[i][1], f[0]),
            )[0]
            other = lanes[j]
            if ahead:
                start, h0 = other.points[0], float(other.headings[0])
                succ[i] = j
                succ_s[i] = float(np.dot(here - start, (math.cos(h0), math.sin(h0))))
            else:
                end, h1 = other.points[-1], float(other.headings[-1])
                pred[i] = j
                pred_s[i] = other.length + float(np.dot(here - end, (math.cos(h1), math.sin(h1))))
    return succ, succ_s, pred, pred_s


def _lane_nodes(lane_id: str) -> tuple[tuple[str, str] | None, str | None]:
    """``("from", "to"), "index"`` of a highway-env lane id ``from>to:index``, or Nones."""
    nodes, _, index = lane_id.rpartition(":")
    start, sep, end = nodes.partition(">")
    return ((start, end), index) if sep and nodes else (None, None)


def follow_lane(
    road: RoadMap, lane: np.ndarray, s: np.ndarray, lateral: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(east, north, lane heading) of the point at arc length ``s`` of ``lane`` and
    ``lateral`` from its centre-line, where ``s`` may run past the lane's end (or before
    its start): the walk goes on along the successors (predecessors) :func:`lane_links`
    finds, and where the map names none the point continues along the last lane's end
    tangent (:meth:`RoadMap.point_at`). Elementwise, so one row gives the bits it gives
    in a batch."""
    succ, succ_s, pred, pred_s = lane_links(road)
    lengths = np.array([ln.length for ln in road.lanes])
    lane = np.asarray(lane, dtype=np.int64).copy()
    s = np.asarray(s, dtype=float).copy()
    known = lane >= 0
    forward = known & (s > lengths[np.where(known, lane, 0)])  # the walk's way, fixed
    backward = known & (s < 0)  # (entry points of lanes that overlap must not ping-pong)
    while True:
        at = np.where(known, lane, 0)
        ahead = forward & (s > lengths[at]) & (succ[at] >= 0)
        behind = backward & (s < 0) & (pred[at] >= 0)
        if not (ahead.any() or behind.any()):
            break
        s = np.where(ahead, succ_s[at] + (s - lengths[at]), s)
        s = np.where(behind, pred_s[at] + s, s)
        lane = np.where(ahead, succ[at], np.where(behind, pred[at], lane))
    e, n = road.point_at(lane, s, lateral)
    return e, n, road.heading_at(lane, s)


@functools.lru_cache(maxsize=16)
def _lane_walk(road: RoadMap) -> tuple[list[int], list[float], list[int], list[float], list[float]]:
    """:func:`lane_links` and the lanes' lengths as Python lists (for :func:`follow_lane_one`)."""
    succ, succ_s, pred, pred_s = lane_links(road)
    lengths = [ln.length for ln in road.lanes]
    return succ.tolist(), succ_s.tolist(), pred.tolist(), pred_s.tolist(), lengths


def follow_lane_one(
    road: RoadMap, lane: int, s: float, lateral: float
) -> tuple[float, float, float]:
    """:func:`follow_lane` of one point as Python floats, bit for bit: the same walk on
    the same numbers, then :meth:`RoadMap.point_at_one` and :meth:`RoadMap.heading_at_one`
    (the streamed frame's path, without the array path's per-call numpy overhead)."""
    succ, succ_s, pred, pred_s, lengths = _lane_walk(road)
    known = lane >= 0
    forward = known and s > lengths[lane if known else 0]  # the walk's way, fixed
    backward = known and s < 0
    while True:
        at = lane if known else 0
        ahead = forward and s > lengths[at] and succ[at] >= 0
        behind = backward and s < 0 and pred[at] >= 0
        if not (ahead or behind):
            break
        if ahead:
            s = succ_s[at] + (s - lengths[at])
        if behind:
            s = pred_s[at] + s
        lane = succ[at] if ahead else (pred[at] if behind else lane)
    e, n = road.point_at_one(lane, s, lateral)
    return e, n, road.heading_at_one(lane, s)


def _follow_one(
    road: RoadMap, cols: Mapping[str, float], m: float, dm: float
) -> tuple[float, float, float, float]:
    """``Attack._lane_following`` of one active frame in Python floats: the same operations
    in the same order on the road map's one-point path, numpy's own cos and sin."""
    e, n = cols["true_e"], cols["true_n"]
    lane, s, lateral, here_heading, _ = road.project_one(e, n)
    fe, fn, heading = follow_lane_one(road, lane, s + m, lateral)
    turn = heading - here_heading
    speed, psi = cols["true_speed"], cols["true_heading"]
    cos_psi, c, he = np.cos(np.array((psi, turn, heading))).tolist()
    sin_psi, sn, hn = np.sin(np.array((psi, turn, heading))).tolist()
    ve, vn = speed * cos_psi, speed * sin_psi
    v_e = (c * ve - sn * vn - ve) + dm * he
    v_n = (sn * ve + c * vn - vn) + dm * hn
    return fe - e, fn - n, v_e, v_n


def episode_seed(meta: Mapping[str, Any]) -> tuple[int, ...]:
    """The seeds that pick one episode's onset draw: its traffic and sensor seeds.

    :meth:`Attack.apply` reads them from the clean episode's metadata and the live
    environment passes the recipe's, so both draw the same onset. Data without them
    (AV-GPS replays) draw from the attack's ``seed`` alone.
    """
    seeds = []
    for key in ("seed", "sensor_seed"):
        value = meta.get(key)
        if isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0:
            seeds.append(int(value))
    return tuple(seeds)


class Attack(abc.ABC):
    """Base class: subclasses give :meth:`magnitude` (and ideally :meth:`magnitude_rate`).

    Parameters
    ----------
    rate:
        Growth rate of the offset, in the family's :attr:`rate_unit`; must be > 0.
    onset_s, onset_fraction:
        Exactly one: onset in seconds, or as a fraction in [0, 1) of the episode duration;
        either a number or a ``[low, high]`` range the onset is drawn from per episode.
    direction, bearing_deg, seed:
        Offset direction (see the module doc); ``bearing_deg`` only with ``bearing``,
        ``seed`` draws the ``random`` angle and, with the episode's seeds, a ranged onset.
    cap:
        Largest offset magnitude in metres (≥ 0), or None.
    duration_s:
        Length of the active interval in seconds, or None (until the end).
    quality:
        ``nominal`` keeps the fix flag, HDOP and satellites; ``loss-of-lock`` reports no
        fix, HDOP 100 and 0 satellites (the position is still reported, offset).
    velocity:
        ``consistent`` (default) shifts ``gnss_speed``/``gnss_course`` by the offset's rate
        of change, as a signal-level spoofer's Doppler does; ``truthful`` leaves them.
    """

    family: ClassVar[str] = ""
    rate_unit: ClassVar[str] = "m/s"

    def __init__(
        self,
        rate: float,
        *,
        onset_s: Onset | None = None,
        onset_fraction: Onset | None = None,
        direction: str = "lateral",
        bearing_deg: float | None = None,
        cap: float | None = None,
        duration_s: float | None = None,
        quality: str = "nominal",
        velocity: str = "consistent",
        seed: int = 0,
    ) -> None:
        self.name = self.family
        self.rate = _number("rate", rate)
        if self.rate <= 0:
            raise ConfigError(
                f"attack rate must be > 0 ({self.rate_unit}), got {rate!r}; "
                "e.g. rate=0.2 or --rate 0.2"
            )
        if (onset_s is None) == (onset_fraction is None):
            raise ConfigError(
                "give exactly one attack onset: onset_s (seconds, --onset) or "
                "onset_fraction (of the episode duration, --onset-fraction)"
            )
        self.onset_s = _onset("onset_s", onset_s, ">= 0 s", lambda v: v >= 0)
        self.onset_fraction = _onset(
            "onset_fraction", onset_fraction, "in [0, 1)", lambda v: 0 <= v < 1
        )
        if direction not in ALL_DIRECTIONS:
            raise ConfigError(
                f"unknown attack direction {direction!r}; known: {', '.join(ALL_DIRECTIONS)}"
            )
        self.direction = direction
        self.bearing_deg = _number("bearing_deg", bearing_deg, optional=True)
        if (direction == "bearing") != (self.bearing_deg is not None):
            raise ConfigError(
                "direction 'bearing' needs bearing_deg (degrees clockwise from "
                "north, --bearing) and bearing_deg needs direction 'bearing'"
            )
        self.cap = _number("cap", cap, optional=True)
        if self.cap is not None and self.cap < 0:
            raise ConfigError(f"attack cap must be >= 0 m, got {cap!r}; omit it for no cap")
        self.duration_s = _number("duration_s", duration_s, optional=True)
        if self.duration_s is not None and self.duration_s <= 0:
            raise ConfigError(
                f"attack duration_s must be > 0 s, got {duration_s!r}; omit "
                "it to attack until the end"
            )
        if quality not in QUALITIES:
            raise ConfigError(f"unknown attack quality {quality!r}; known: {', '.join(QUALITIES)}")
        self.quality = quality
        if velocity not in VELOCITIES:
            raise ConfigError(
                f"unknown attack velocity {velocity!r}; known: {', '.join(VELOCITIES)} "
                "(consistent: the Doppler follows the fake track; truthful: it does not)"
            )
        self.velocity = velocity
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"attack seed must be a whole number >= 0, got {seed!r}")
        self.seed = seed
        self.onset_s_: float | None = None
        self._duration_: float | None = None
        self.unit_: tuple[float, float] | None = None
        self.road_map_: RoadMap | None = None
        #: The previous streamed frame's time and lane heading (an along-lane attack's
        #: Doppler carries the rate at which the lane turns).
        self._prev: tuple[float, float] = (math.nan, math.nan)
        self._fast = False  # set by reset: whether step may take the float path

    # -- the family's shape ------------------------------------------------------------
    @abc.abstractmethod
    def magnitude(self, tau: np.ndarray) -> np.ndarray:
        """Signed offset magnitude m(τ) in metres for τ ≥ 0 (elementwise)."""

    def magnitude_rate(self, tau: np.ndarray) -> np.ndarray:
        """dm/dτ in m/s; a central difference unless a family gives the closed form."""
        h = 1e-3
        return (self.magnitude(tau + h) - self.magnitude(tau - h)) / (2 * h)

    def _shape(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Capped magnitude and its rate (zero while the cap holds).

        A family's :meth:`magnitude` / :meth:`magnitude_rate` that raises or returns
        anything but one number per τ is a one-line error naming the attack and its class.
        """
        m = self._elementwise("magnitude", tau)
        dm = self._elementwise("magnitude_rate", tau) if self.consistent else np.zeros_like(m)
        if self.cap is not None:
            held = np.abs(m) > self.cap
            m = np.clip(m, -self.cap, self.cap)
            dm = np.where(held, 0.0, dm)
        return m, dm

    def _elementwise(self, method: str, tau: np.ndarray) -> np.ndarray:
        """``self.<method>(tau)`` as floats of τ's shape, or a one-line ConfigError."""
        try:
            values = getattr(self, method)(tau)
        except SpoofbenchError:
            raise
        except Exception as exc:
            raise ConfigError(
                f"{self.who}: {method}(tau) raised {one_line(exc)}; fix the attack family"
            ) from exc
        try:
            out = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                f"{self.who}: {method}(tau) returned {type(values).__name__}, not numbers; "
                "return a float array of tau's shape"
            ) from None
        if out.shape != np.shape(tau):
            raise ConfigError(
                f"{self.who}: {method}(tau) returned shape {out.shape} for tau of shape "
                f"{np.shape(tau)}; return one value per tau (elementwise, e.g. self.rate * tau)"
            )
        return out

    @property
    def who(self) -> str:
        """The attack as an error names it: its name, and the class of a plugin family."""
        cls = type(self)
        builtin = cls.__module__ == __name__
        return f"attack {self.name!r}" + (
            "" if builtin else f" ({cls.__module__}.{cls.__qualname__})"
        )

    def _check_offsets(
        self, t: np.ndarray, active: np.ndarray, m: np.ndarray, dm: np.ndarray
    ) -> None:
        """Refuse offsets (and their rates) that are not finite or beyond
        :data:`MAX_OFFSET_M` on the attacked frames (docs/attacks.md, 'Plausibility
        limits'); the error names the attack, not the data."""
        for values, what in ((m, "offset"), (dm, "offset rate")):
            bad = np.flatnonzero(active & ~np.isfinite(values))
            if len(bad):
                raise ConfigError(
                    f"{self.who}: {what} is {values[bad[0]]} at t = {t[bad[0]]:g} s "
                    f"({len(bad)} attacked frame(s)); an attack's {what} must be finite, so "
                    "fix the family's magnitude/magnitude_rate or its options"
                )
        big = np.flatnonzero(active & (np.abs(m) > MAX_OFFSET_M))
        if len(big):
            raise ConfigError(
                f"{self.who}: offset reaches {abs(m[big[0]]):.3g} m at t = {t[big[0]]:g} s, "
                f"beyond the plausibility limit of {MAX_OFFSET_M:g} m; lower the rate "
                f"(now {self.rate:g} {self.rate_unit}) or set a cap (--cap)"
            )

    @property
    def needs_road_map(self) -> bool:
        """Whether the stream must pass the episode's road map to :meth:`reset`."""
        return self.direction == "lane-following"

    @property
    def consistent(self) -> bool:
        """Whether the spoofer fakes the GNSS velocity along its track."""
        return self.velocity == "consistent"

    # -- lifecycle -----------------------------------------------------------------------
    def onset_range(self, duration_s: float) -> tuple[float, float]:
        """``(low, high)`` of the onset in seconds for an episode of ``duration_s``
        (equal ends for a fixed onset)."""
        if self.onset_s is not None:
            value, scale = self.onset_s, 1.0
        else:
            value, scale = self.onset_fraction, duration_s
        low, high = value if isinstance(value, tuple) else (value, value)
        return low * scale, high * scale

    def reset(
        self,
        duration_s: float,
        *,
        episode_seed: int | Sequence[int] | None = None,
        road_map: RoadMap | None = None,
    ) -> Attack:
        """Start an episode of ``duration_s`` seconds: resolve the onset, forget the direction.

        A ranged onset is drawn uniformly in its range from ``SeedSequence([seed,
        *episode_seed])`` (see :func:`episode_seed`); the whole range must lie before the
        episode end, whatever the draw. ``road_map`` is the episode's road
        (:class:`spoofbench.roadmap.RoadMap`): a ``lane-following`` attack moves the fix
        along it, so the streaming path must pass it (:meth:`apply` takes the episode's).
        """
        duration = _number("duration_s", duration_s)
        if duration <= 0:
            raise ConfigError(f"episode duration must be > 0 s, got {duration_s!r}")
        low, high = self.onset_range(duration)
        if high >= duration:
            shown = f"{high:g} s" if low == high else f"range ends at {high:g} s, which"
            raise ConfigError(
                f"attack onset {shown} is past the episode end "
                f"({duration:g} s); give an onset below {duration:g} s or an "
                "onset_fraction < 1"
            )
        if low == high:
            onset = low
        else:
            keys = [episode_seed] if isinstance(episode_seed, int) else list(episode_seed or ())
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, *keys, _ONSET_SALT]))
            onset = float(rng.uniform(low, high))
        self.onset_s_ = onset
        self._duration_ = duration
        self.unit_ = self._fixed_unit()
        self.road_map_ = road_map
        self._prev = (math.nan, math.nan)
        # The streaming fast path runs the kernel on floats (the road map's one-point path
        # for lane-following): not for a family that changes the kernel.
        self._fast = all(
            getattr(type(self), name) is getattr(Attack, name) for name in _KERNEL_METHODS
        )
        return self

    def _fixed_unit(self) -> tuple[float, float] | None:
        """The direction when it does not depend on the heading at onset."""
        if self.direction == "bearing":
            b = math.radians(self.bearing_deg)
            return math.sin(b), math.cos(b)
        if self.direction == "random":
            a = float(np.random.default_rng(self.seed).uniform(0.0, 2 * math.pi))
            return math.cos(a), math.sin(a)
        return None

    def _unit_at_onset(self, heading: Any, where: str) -> tuple[float, float]:
        if heading is None or not math.isfinite(float(heading)):
            raise DataError(
                f"{where}: a {self.direction} attack needs a finite "
                "'true_heading' at onset; use direction 'bearing' or 'random' "
                "for data without it"
            )
        psi = float(heading)
        if self.direction == "lateral":
            return -math.sin(psi), math.cos(psi)
        return math.cos(psi), math.sin(psi)

    def _check_ready(self) -> float:
        if self.onset_s_ is None:
            raise ConfigError("call attack.reset(duration_s) before attack.step()")
        return self.onset_s_

    # -- the shared elementwise kernel -----------------------------------------------------
    def _corrupt(self, cols: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Attacked GNSS columns plus ``label``/``offset_e``/``offset_n`` (elementwise only)."""
        onset = self._check_ready()
        t = cols["t"]
        active = t >= onset
        if self.duration_s is not None:
            active &= (t - onset) < self.duration_s
        m, dm = self._shape(np.where(active, t - onset, 0.0))
        self._check_offsets(t, active, m, dm)
        m, dm = np.where(active, m, 0.0), np.where(active, dm, 0.0)
        if self.direction == "lane-following":
            vectors = self._lane_following(cols, active, m, dm)
            return vector_columns(
                cols, active, *vectors, consistent=self.consistent, quality=self.quality
            )
        return self._offset(cols, active, m, dm, ARRAY_OPS)

    def _corrupt_one(self, cols: Mapping[str, float]) -> dict[str, Any]:
        """:meth:`_corrupt` of one frame as Python floats (:meth:`step`'s fast path). The
        family's magnitude still sees a 1-element τ array, as in a batch; the offset goes
        through the same :meth:`_offset` kernel (lane-following: :meth:`_lane_following_one`
        and the same :func:`vector_columns`)."""
        onset = self._check_ready()
        t = cols["t"]
        active = t >= onset
        if self.duration_s is not None:
            active &= (t - onset) < self.duration_s
        m_arr, dm_arr = self._shape(np.array((t - onset if active else 0.0,)))
        m, dm = m_arr.item(), dm_arr.item()
        if active and not (math.isfinite(m) and math.isfinite(dm) and abs(m) <= MAX_OFFSET_M):
            self._check_offsets(np.array((t,)), np.array((True,)), m_arr, dm_arr)  # raises
        m, dm = (m, dm) if active else (0.0, 0.0)
        if self.direction == "lane-following":
            vectors = self._lane_following_one(cols, active, m, dm)
            return vector_columns(
                cols,
                active,
                *vectors,
                consistent=self.consistent,
                quality=self.quality,
                ops=FLOAT_OPS,
            )
        return self._offset(cols, active, m, dm, FLOAT_OPS)

    def _offset(
        self, cols: Mapping[str, Any], active: Any, m: Any, dm: Any, ops: ArrayOps | FloatOps
    ) -> dict[str, Any]:
        """The attacked columns of the offset magnitude ``m`` (rate ``dm``, both zero
        outside ``active``) along the attack's direction: the elementwise kernel that batch
        (:data:`~spoofbench.sensors.ARRAY_OPS`) and streaming (``FloatOps``) share, for
        every direction but lane-following."""
        if self.direction == "along-lane":
            vectors = self._along_lane(cols, active, m, dm, ops)
            return vector_columns(
                cols, active, *vectors, consistent=self.consistent, quality=self.quality, ops=ops
            )
        return offset_columns(
            cols,
            active,
            m,
            dm,
            self.unit_,
            consistent=self.consistent,
            quality=self.quality,
            ops=ops,
        )

    def _along_lane(
        self,
        cols: Mapping[str, Any],
        active: Any,
        m: Any,
        dm: Any,
        ops: ArrayOps | FloatOps = ARRAY_OPS,
    ) -> tuple[Any, Any, Any, Any]:
        """Offset m·u(θ) with θ the row's true lane heading, and the fake track's velocity
        change ṁ·u + m·θ̇·n (n = (−sin θ, cos θ) the lane's left normal): the lane turns
        under a fix that stays m ahead along it. θ̇ is the backward difference to the
        previous row (0 on the first), so streaming and batch see the same rows."""
        theta = cols["lane_heading"]
        self._need_lanes(cols["t"], active, theta, "the true lane heading ('lane_heading')", ops)
        th = ops.where(active, theta, 0.0)
        ue, un = ops.cos(th), ops.sin(th)
        with np.errstate(invalid="ignore"):
            step = cols["t"] - cols["prev_t"]
            turn = wrap_angle(theta - cols["prev_lane_heading"])
            ok = active & ops.isfinite(turn) & (step > 0)
            w = ops.where(ok, turn / ops.where(ok, step, 1.0), 0.0)
        mw = m * w
        return m * ue, m * un, dm * ue - mw * un, dm * un + mw * ue

    def _lane_following(
        self, cols: Mapping[str, np.ndarray], active: np.ndarray, m: np.ndarray, dm: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Offset to the point m further along the true car's lane centre-line at the
        car's own lateral offset (:func:`follow_lane`), and the fake track's velocity
        change: the true velocity turned by the lane's heading change between the two
        points, plus ṁ along the lane at the fake one."""
        road = self.road_map_
        if road is None:
            raise ConfigError(self._no_map("the stream (pass road_map= to attack.reset)"))
        e, n = cols["true_e"], cols["true_n"]
        self._need_lanes(cols["t"], active, e + n, "the true position ('true_e', 'true_n')")
        rows = np.flatnonzero(active)
        d_e, d_n, v_e, v_n = (np.zeros(len(m)) for _ in range(4))
        if not len(rows):
            return d_e, d_n, v_e, v_n
        if len(m) == 1:  # one streamed frame: the one-point map path, the same bits
            one = {c: float(cols[c][0]) for c in LANE_FOLLOWING_INPUTS}
            vectors = _follow_one(road, one, float(m[0]), float(dm[0]))
            return tuple(np.array((v,)) for v in vectors)  # type: ignore[return-value]
        here = road.project(e[rows], n[rows])
        fe, fn, heading = follow_lane(road, here.lane, here.s + m[rows], here.lateral)
        d_e[rows], d_n[rows] = fe - e[rows], fn - n[rows]
        turn = heading - here.heading
        speed, psi = cols["true_speed"][rows], cols["true_heading"][rows]
        ve, vn = speed * np.cos(psi), speed * np.sin(psi)
        c, s = np.cos(turn), np.sin(turn)
        he, hn = np.cos(heading), np.sin(heading)
        v_e[rows] = (c * ve - s * vn - ve) + dm[rows] * he
        v_n[rows] = (s * ve + c * vn - vn) + dm[rows] * hn
        return d_e, d_n, v_e, v_n

    def _lane_following_one(
        self, cols: Mapping[str, float], active: bool, m: float, dm: float
    ) -> tuple[float, float, float, float]:
        """:meth:`_lane_following` of one frame as Python floats (:meth:`step`'s fast path):
        the same checks, then :func:`_follow_one`."""
        road = self.road_map_
        if road is None:
            raise ConfigError(self._no_map("the stream (pass road_map= to attack.reset)"))
        e, n = cols["true_e"], cols["true_n"]
        what = "the true position ('true_e', 'true_n')"
        self._need_lanes(cols["t"], active, e + n, what, FLOAT_OPS)
        if not active:
            return 0.0, 0.0, 0.0, 0.0
        return _follow_one(road, cols, m, dm)

    def _need_lanes(
        self,
        t: Any,
        active: Any,
        values: Any,
        what: str,
        ops: ArrayOps | FloatOps = ARRAY_OPS,
    ) -> None:
        """A road direction needs its truth on every attacked frame: one line if not."""
        if ops.all(ops.where(active, ops.isfinite(values), True)):
            return
        t, values = np.atleast_1d(np.asarray(t, dtype=float)), np.atleast_1d(values)
        bad = np.flatnonzero(np.atleast_1d(active) & ~np.isfinite(values))
        if len(bad):
            raise DataError(
                f"{self.who}: direction {self.direction!r} needs {what} on every attacked "
                f"frame; it is missing at t = {t[bad[0]]:g} s ({len(bad)} frame(s)); use "
                "direction 'longitudinal' for data without lanes"
            )

    def _no_map(self, where: str) -> str:
        return (
            f"{self.who}: direction 'lane-following' moves the fix along the road map, and "
            f"{where} has none (replayed recordings such as AV-GPS have no road map); use "
            "direction 'longitudinal' there"
        )

    def _inputs(self, present: Any) -> tuple[str, ...]:
        """The columns the kernel reads: the GNSS fix, and its velocity when the attack is
        consistent and the data has it (data without Doppler has none to fake)."""
        cols = ("t", "gnss_e", "gnss_n", "gnss_valid", "gnss_hdop", "gnss_sats")
        doppler = self.consistent and all(c in present for c in VELOCITY_COLUMNS)
        cols += VELOCITY_COLUMNS if doppler else ()
        if self.direction == "along-lane":
            cols += ("lane_heading",)
        elif self.direction == "lane-following":
            cols += LANE_FOLLOWING_INPUTS
        return cols

    def _missing(self, present: Any, where: str) -> None:
        needed = self._inputs(present)
        if self.direction == "along-lane" and "lane_heading" not in present:
            raise ConfigError(
                f"{self.who}: direction {self.direction!r} follows the road, and {where} has "
                "no lanes (no 'lane_heading' truth: replayed recordings such as AV-GPS and "
                "hand-made trajectories have none); use direction 'longitudinal' there"
            )
        missing = [c for c in needed if c not in present]
        if missing:
            raise DataError(
                f"{where}: column(s) {', '.join(missing)} missing; the attack "
                f"needs {', '.join(needed)}"
            )
        half = [c for c in VELOCITY_COLUMNS if c in present]
        if self.consistent and len(half) == 1:
            other = next(c for c in VELOCITY_COLUMNS if c not in present)
            raise DataError(
                f"{where}: has {half[0]} but not {other}; a consistent-velocity attack "
                f"shifts both, so give both or velocity='truthful' (--velocity truthful)"
            )

    # -- streaming and batch ---------------------------------------------------------------
    def step(self, frame: Mapping[str, Any]) -> dict[str, Any]:
        """The attacked copy of one frame (call :meth:`reset` first, frames in time order).

        Plain numbers go through :meth:`_corrupt_one` (Python floats, the kernel batch
        runs); a family that overrides the kernel, or values that are not plain numbers
        (None reads as NaN) take the 1-frame array path.
        """
        onset = self._check_ready()
        inputs = self._inputs(frame)
        if not all(c in frame for c in inputs) or (
            self.consistent and ("gnss_speed" in frame) != ("gnss_course" in frame)
        ):
            self._missing(frame, "attack.step frame")  # says which column is missing
        road = self.direction in ROAD_DIRECTIONS
        if not road and self.unit_ is None and float(frame["t"]) >= onset:
            self.unit_ = self._unit_at_onset(frame.get("true_heading"), "attack.step frame")
        cols: dict[str, Any] | None = None
        if self._fast:
            try:
                cols = {c: float(frame[c]) for c in inputs}
            except (TypeError, ValueError):
                cols = None
        if cols is None:
            cols = {c: np.array([frame[c]], dtype=float) for c in inputs}
            if self.direction == "along-lane":
                cols["prev_t"], cols["prev_lane_heading"] = (np.array([v]) for v in self._prev)
                self._prev = (float(cols["t"][0]), float(cols["lane_heading"][0]))
            return {**frame, **frame_scalars(self._corrupt(cols))}
        if self.direction == "along-lane":
            cols["prev_t"], cols["prev_lane_heading"] = self._prev
            self._prev = (cols["t"], cols["lane_heading"])
        out = self._corrupt_one(cols)
        # frame_scalars' types: int for the integer columns, float for the rest
        return {**frame, **{c: int(v) if c in INT_COLUMNS else float(v) for c, v in out.items()}}

    def apply(self, episode: Episode) -> Episode:
        """The attacked copy of a clean episode (batch; equal to :meth:`step` per frame)."""
        if episode.meta.get("attack"):
            raise DataError(
                f"{episode.source}: the episode is already attacked "
                f"({episode.meta['attack'].get('name')}); apply attacks to the "
                "clean episode"
            )
        frame = episode.frame.copy()
        road_map = getattr(episode, "road_map", None)
        if self.direction == "lane-following" and road_map is None:
            raise ConfigError(self._no_map(episode.source))
        self._missing(frame.columns, episode.source)
        t = frame["t"].to_numpy(dtype=float)
        self.reset(
            episode.meta.get("duration_s", float(t.max())),
            episode_seed=episode_seed(episode.meta),
            road_map=road_map,
        )
        first = np.flatnonzero(t >= self.onset_s_)
        if self.direction not in ROAD_DIRECTIONS and self.unit_ is None and len(first):
            heading = frame["true_heading"].iloc[first[0]] if "true_heading" in frame else None
            self.unit_ = self._unit_at_onset(heading, episode.source)
        cols = {c: frame[c].to_numpy(dtype=float) for c in self._inputs(frame.columns)}
        if self.direction == "along-lane":  # each row's previous row, as streaming keeps it
            cols["prev_t"] = np.concatenate(([math.nan], cols["t"][:-1]))
            cols["prev_lane_heading"] = np.concatenate(([math.nan], cols["lane_heading"][:-1]))
        attacked = self._corrupt(cols)
        if not attacked["label"].any():
            raise ConfigError(self._empty_window(t, episode.source))
        for c, v in attacked.items():
            frame[c] = v
        meta = {**episode.meta, "attack": self.describe()}
        out = Episode(frame, meta, source=episode.source)
        if road_map is not None:  # the road is the same with or without the attack
            out.road_map = road_map
        return out

    def _empty_window(self, t: np.ndarray, source: str) -> str:
        """The line for an attack whose window holds no frame (nothing would be attacked,
        and a run would score detectors on an 'attacked' episode with no attack)."""
        end = "the end" if self.duration_s is None else f"{self.onset_s_ + self.duration_s:g} s"
        steps = np.diff(t)
        period = float(np.median(steps[steps > 0])) if (steps > 0).any() else float("nan")
        return (
            f"{self.who}: its window [{self.onset_s_:g} s, {end}) holds no frame of {source} "
            f"(frames {t.min():g}..{t.max():g} s, every {period:g} s); give duration_s >= "
            "one frame period (--duration) or an onset before the last frame"
        )

    def get_params(self) -> dict[str, Any]:
        """Every constructor option and its value, a plugin family's own ones included.

        Read from the attribute of the same name, else from the options
        :func:`make_attack` was given, else the signature's default; so
        ``type(a)(**a.get_params())`` rebuilds the attack.
        """
        given = getattr(self, "options_", {})
        defaults = _defaults(type(self))
        out: dict[str, Any] = {}
        for name in attack_options(type(self))[0]:
            if hasattr(self, name):
                out[name] = getattr(self, name)
            elif name in given:
                out[name] = given[name]
            else:
                out[name] = defaults.get(name)
        return out

    def describe(self) -> dict[str, Any]:
        """The attack as episode metadata (JSON-ready): the fixed keys below, then any
        option of a plugin family's own (from :meth:`get_params`).

        After :meth:`reset` (an attacked episode's meta), ``onset_s`` is the onset this
        episode drew, in seconds (truth), and ``onset_range_s`` the range it was drawn
        from (None for a fixed onset); ``onset_fraction`` is the option as given.
        """
        out = self._describe_fixed()
        for key, value in self.get_params().items():
            if out.get(key) is None:  # absent, or a slot only some families fill (period_s)
                out[key] = _jsonable(value)
        return out

    def _describe_fixed(self) -> dict[str, Any]:
        unit = self.unit_
        ranged = isinstance(self.onset_s, tuple) or isinstance(self.onset_fraction, tuple)
        span = None
        duration = getattr(self, "_duration_", None)
        if ranged and duration is not None:
            span = list(self.onset_range(duration))
        elif isinstance(self.onset_s, tuple):
            span = list(self.onset_s)
        return {
            "name": self.name,
            "family": self.family,
            "rate": self.rate,
            "rate_unit": self.rate_unit,
            "onset_s": self.onset_s_ if self.onset_s_ is not None else _jsonable(self.onset_s),
            "onset_fraction": _jsonable(self.onset_fraction),
            "onset_range_s": span,
            "direction": self.direction,
            "direction_e": None if unit is None else unit[0],
            "direction_n": None if unit is None else unit[1],
            "bearing_deg": None
            if unit is None
            else math.degrees(math.atan2(unit[0], unit[1])) % 360.0,
            "cap": self.cap,
            "duration_s": self.duration_s,
            "quality": self.quality,
            "velocity": self.velocity,
            "seed": self.seed,
            "period_s": None,
        }

    def __repr__(self) -> str:
        d = self.describe()
        shown = ", ".join(
            f"{k}={d[k]!r}"
            for k in (
                "rate",
                "onset_s",
                "onset_fraction",
                "direction",
                "cap",
                "duration_s",
                "quality",
            )
            if d[k] is not None
        )
        return f"{type(self).__name__}({shown})"


class Ramp(Attack):
    """d = rate·τ: the offset grows at a constant speed (FusionRipper-style)."""

    family = "ramp"
    rate_unit = "m/s"

    def magnitude(self, tau: np.ndarray) -> np.ndarray:
        return self.rate * tau

    def magnitude_rate(self, tau: np.ndarray) -> np.ndarray:
        return np.full_like(tau, self.rate)


class Drift(Attack):
    """d = ½·rate·τ²: constant acceleration of the fake track."""

    family = "drift"
    rate_unit = "m/s²"

    def magnitude(self, tau: np.ndarray) -> np.ndarray:
        return 0.5 * self.rate * tau * tau

    def magnitude_rate(self, tau: np.ndarray) -> np.ndarray:
        return self.rate * tau


class Meander(Attack):
    """d = rate·τ·sin(2πτ/P): a growing oscillation, lateral by default."""

    family = "meander"
    rate_unit = "m/s"

    def __init__(self, rate: float, *, period_s: float = 30.0, **options: Any) -> None:
        super().__init__(rate, **options)
        self.period_s = _number("period_s", period_s)
        if self.period_s <= 0:
            raise ConfigError(f"meander period_s must be > 0 s, got {period_s!r}")

    def magnitude(self, tau: np.ndarray) -> np.ndarray:
        return self.rate * tau * np.sin((2 * math.pi / self.period_s) * tau)

    def magnitude_rate(self, tau: np.ndarray) -> np.ndarray:
        w = 2 * math.pi / self.period_s
        return self.rate * (np.sin(w * tau) + w * tau * np.cos(w * tau))


class Step(Attack):
    """d = rate (metres) from onset: a jump, the non-gradual control."""

    family = "step"
    rate_unit = "m"

    def magnitude(self, tau: np.ndarray) -> np.ndarray:
        return np.full_like(tau, self.rate)

    def magnitude_rate(self, tau: np.ndarray) -> np.ndarray:
        return np.zeros_like(tau)


#: Attack families by name; plugins add theirs through the entry-point group.
ATTACKS: Registry[type[Attack]] = Registry("attack", "spoofbench.attacks")


def register_attack(name: str, cls: type[Attack], *, overwrite: bool = False) -> type[Attack]:
    """Make ``cls`` (an :class:`Attack` subclass) usable by ``name`` in :func:`make_attack`."""
    if not (isinstance(cls, type) and issubclass(cls, Attack)):
        raise ConfigError(
            f"attack {name!r}: {cls!r} is not a subclass of spoofbench.attacks.Attack"
        )
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        raise ConfigError(
            f"attack {name!r}: {cls.__module__}.{cls.__qualname__} does not define "
            f"{', '.join(missing)}; give it magnitude(self, tau) -> offset in metres"
        )
    return ATTACKS.register(name, cls, overwrite=overwrite)


for _cls in (Ramp, Drift, Meander, Step):
    register_attack(_cls.family, _cls)


def _init_parameters(cls: type[Attack]) -> list[inspect.Parameter]:
    """The constructor parameters of ``cls``, following ``**options`` up the MRO (a
    family that forwards its options to its base has the base's options too)."""
    found: list[inspect.Parameter] = []
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = list(inspect.signature(init).parameters.values())[1:]
        found += params
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return found


def attack_options(cls: type[Attack]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(all options, required options)`` of an attack class, following ``**options``."""
    params = option_parameters(cls)
    required = [name for name, p in params.items() if p.default is p.empty]
    return tuple(params), tuple(required)


def _defaults(cls: type[Attack]) -> dict[str, Any]:
    """Signature defaults of every option of ``cls`` (following ``**options``)."""
    found: dict[str, Any] = {}
    for p in _init_parameters(cls):
        if p.default is not p.empty:
            found.setdefault(p.name, p.default)
    return found


def option_parameters(cls: type[Attack]) -> dict[str, inspect.Parameter]:
    """The :class:`inspect.Parameter` of every option of ``cls`` (for type checks)."""
    found: dict[str, inspect.Parameter] = {}
    for p in _init_parameters(cls):
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            found.setdefault(p.name, p)
    return found


def merge_options(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Attack options ``defaults`` updated by ``overrides`` (see :func:`_merge`): what a
    preset and the CLI, or a recorded run and the CLI, combine with."""
    return _merge(defaults, overrides)


def _merge(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Preset defaults updated by overrides; an overridden onset or direction replaces the
    preset's whole onset or direction (so ``--onset`` beats a preset ``onset_fraction``)."""
    merged = dict(defaults)
    if {"onset_s", "onset_fraction"} & overrides.keys():
        merged.pop("onset_s", None)
        merged.pop("onset_fraction", None)
    if "bearing_deg" in overrides and "direction" not in overrides:
        merged["direction"] = "bearing"
    if overrides.get("direction", "bearing") != "bearing":
        merged.pop("bearing_deg", None)
    merged.update(overrides)
    return merged


def _build(
    cls: type[Attack],
    family: str,
    name: str,
    defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
    where: str,
) -> Attack:
    allowed, required = attack_options(cls)
    for keys, prefix in ((defaults, where), (overrides, f"attack {name!r}")):
        retired = [k for k in keys if k in RETIRED_OPTIONS and k not in allowed]
        if retired:
            raise ConfigError(
                f"{prefix}: option {retired[0]!r} was replaced by {RETIRED_OPTIONS[retired[0]]}"
            )
    checks = (
        (defaults, where, "key", (*_PRESET_ONLY, *allowed)),
        (overrides, f"attack {name!r}", "option", allowed),
    )
    for keys, prefix, what, known in checks:
        unknown = [k for k in keys if k not in allowed]
        if unknown:
            raise ConfigError(
                f"{prefix}: unknown {what} {unknown[0]!r}; allowed: {', '.join(known)}"
            )
    params = _merge(defaults, overrides)
    missing = [k for k in required if k not in params]
    if missing:
        raise ConfigError(
            f"attack {name!r}: give {', '.join(missing)} (a preset key, a "
            "keyword, or a CLI option such as --rate 0.2)"
        )
    try:
        attack = cls(**params)
    except ConfigError as exc:
        raise ConfigError(f"attack {name!r} ({where}): {exc}") from None
    attack.name = name
    attack.options_ = params
    if not attack.family:
        attack.family = family
    return attack


def _from_preset(
    name: str, table: dict[str, Any], path: Path, overrides: Mapping[str, Any]
) -> Attack:
    family = table.get("family")
    if not isinstance(family, str):
        raise ConfigError(f'{path}: needs family = "..." (one of {", ".join(ATTACKS)})')
    if not isinstance(table.get("description", ""), str):
        raise ConfigError(f"{path}: description must be a string")
    try:
        cls = ATTACKS.get(family)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    defaults = {k: v for k, v in table.items() if k not in _PRESET_ONLY}
    return _build(cls, family, name, defaults, overrides, str(path))


def make_attack(name_or_path: str | Path, **overrides: Any) -> Attack:
    """An attack from a preset name (``attacks/NAME.toml``), a TOML path, or a family name.

    ``overrides`` replace preset defaults; ``None`` values are ignored (unset CLI options).
    Presets take precedence over families of the same name (``ramp`` is both: the preset
    supplies defaults such as the onset).
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or text in catalog_names("attacks"):
        name, table, path = resolve("attacks", name_or_path)
        return _from_preset(name, table, path, given)
    if text in ATTACKS:
        return _build(ATTACKS.get(text), text, text, {}, given, f"family {text!r}")
    raise _unknown(text)


def _unknown(text: str) -> ConfigError:
    skipped = ATTACKS.skipped_error(text)
    if skipped is not None:
        return skipped
    return ConfigError(
        f"unknown attack {text!r}; presets: "
        f"{', '.join(catalog_names('attacks')) or '(none)'}; families: "
        f"{', '.join(ATTACKS)} (or give a .toml path; a family of your own needs "
        "--plugin FILE.py or an entry point in 'spoofbench.attacks')"
    )


def attack_class(name_or_path: str | Path) -> type[Attack]:
    """The class :func:`make_attack` would build for ``name_or_path`` (preset, TOML path or
    family), without building it: what ``--param ATTACK.KEY=VALUE`` is checked against."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or text in catalog_names("attacks"):
        _, table, path = resolve("attacks", name_or_path)
        family = table.get("family")
        if not isinstance(family, str):
            raise ConfigError(f'{path}: needs family = "..." (one of {", ".join(ATTACKS)})')
        try:
            return ATTACKS.get(family)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    if text in ATTACKS:
        return ATTACKS.get(text)
    raise _unknown(text)
