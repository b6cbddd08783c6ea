"""The road map of an episode: every lane's centre-line, as a static, JSON-able object.

A detector on a real car has a map: where the lanes are, how wide, which way they run.
:class:`RoadMap` is that map for a synthetic episode (exported from highway-env's road
network by :mod:`spoofbench.world.roadmap_export`); it is pure numpy so a detector, an
attack or the scorer can use it without the simulator.

**Geometry.** A :class:`Lane` is a centre-line sampled at ``points`` (a straight lane two
points, a curve every metre or less), with the lane direction ``headings`` at each point.
Between two samples the centre-line is the circular arc that leaves the first point along
its heading and passes through the second (a straight segment when the heading points at
the next sample). Circular lanes are therefore exact, whatever the sampling, and a sine
lane (highway-env's ramps) is followed to well under a millimetre at 1 m sampling. ``s``
is the arc length along those segments from the lane's start.

**Coordinates** (docs/ARCHITECTURE.md, 'Conventions'): east/north in metres; ``lateral``
is signed along the lane's left normal (−sin ψ, cos ψ), positive left of the lane
direction, the sign of highway-env's lateral coordinate and of the truth column
``lane_lateral``; headings wrapped to (−π, π].

**Projection** (:meth:`RoadMap.project`) finds, for each point, the nearest centre-line
point over all lanes (Euclidean distance; ties go to the lower lane index). Beyond a lane's
first or last sample the lane continues along its end tangent (as highway-env's straight
lanes do), so ``s`` may be negative or past the lane's length there. Segments are grouped
in blocks with a bounding circle; a block is examined only when its circle can beat the
best distance found so far, so a 900-row episode projects in a few milliseconds.
"""

from __future__ import annotations

import bisect
import functools
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spoofbench.errors import DataError

#: Segments per bounding block of the projection search (see the module doc).
_BLOCK = 8
#: Query rows per chunk of the projection (bounds the rows × blocks temporary arrays).
_CHUNK = 2048
#: Tolerance of a given ``s`` against the arc length of the points (metres).
_S_TOLERANCE = 1e-6
#: The one-point path (:meth:`RoadMap.project_one`) skips a segment or block only when its
#: bounding circle is this much (metres) farther than the best distance so far: far above
#: the rounding of either distance for coordinates within :data:`_ONE_LIMIT`, so a skipped
#: segment can neither win nor tie.
_ONE_MARGIN = 1e-6
#: Coordinates (metres) within which the one-point path runs; beyond, the array path does.
_ONE_LIMIT = 1e6


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π] (the project's heading convention)."""
    wrapped = np.mod(angle + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def _wrap_one(angle: float) -> float:
    """:func:`_wrap` of a Python float: Python's float ``%`` is numpy's floor-mod (fmod,
    then the same sign fix), so the bits are the same."""
    wrapped = (angle + math.pi) % math.tau - math.pi
    return math.pi if wrapped == -math.pi else wrapped


def _ufunc_one(ufunc: np.ufunc, *values: float) -> list[float]:
    """``ufunc`` of a few Python floats through one small array: numpy's loop (the SIMD
    code the array path runs, which may differ from :mod:`math` by an ulp)."""
    return ufunc(np.array(values)).tolist()


def _clip_one(u: float, high: float) -> float:
    """``np.clip(u, 0.0, high)`` of a finite float: numpy's clip takes the bound on a
    tie (``-0.0`` clips to ``0.0``), which ``max``/``min`` would not."""
    low = u if u > 0.0 else 0.0
    return low if low < high else high


def _frozen(values: Any, dtype: type = np.float64) -> np.ndarray:
    array = np.array(values, dtype=dtype, copy=True)
    array.flags.writeable = False
    return array


def _segment_geometry(
    points: np.ndarray, headings: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment: the heading change Δψ, the curvature κ and the arc length.

    The arc leaves point i along ψ_i and passes through point i+1, so its chord runs at
    ψ_i + Δψ/2: Δψ = 2·wrap(chord angle − ψ_i), κ = 2 sin(Δψ/2) / chord, length Δψ/κ
    (the chord itself when Δψ = 0).
    """
    delta = np.diff(points, axis=0)
    chord = np.hypot(delta[:, 0], delta[:, 1])
    turn = 2.0 * _wrap(np.arctan2(delta[:, 1], delta[:, 0]) - headings[:-1])
    curvature = np.divide(2.0 * np.sin(turn / 2), chord, out=np.zeros_like(chord), where=chord > 0)
    length = np.divide(turn, curvature, out=chord.copy(), where=curvature != 0)
    return turn, curvature, length


@dataclass(frozen=True, eq=False)
class Lane:
    """One lane's centre-line.

    ``lane_id`` is highway-env's ``"from>to:index"``; ``points`` k×2 east/north samples
    (k ≥ 2); ``width`` metres; ``s`` the cumulative arc length at each point (computed
    from the geometry when omitted; a given one must match it to 1 µm); ``headings`` the
    lane direction at each point (the direction of each point's segment when omitted,
    i.e. a polyline).
    """

    lane_id: str
    points: np.ndarray
    width: float
    s: np.ndarray | None = None
    headings: np.ndarray | None = None

    def __post_init__(self) -> None:
        name = f"lane {self.lane_id!r}"
        if not isinstance(self.lane_id, str) or not self.lane_id:
            raise DataError(f"lane id must be a non-empty string, got {self.lane_id!r}")
        try:
            points = np.array(self.points, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(f"{name}: points must be a k×2 array of numbers") from None
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise DataError(f"{name}: points must be k×2 with k >= 2, got shape {points.shape}")
        if not np.isfinite(points).all():
            raise DataError(f"{name}: points must be finite numbers")
        delta = np.diff(points, axis=0)
        if (np.hypot(delta[:, 0], delta[:, 1]) == 0).any():
            raise DataError(f"{name}: two consecutive points are equal; drop the repeat")
        width = self.width
        if isinstance(width, bool) or not isinstance(width, int | float | np.floating):
            raise DataError(f"{name}: width must be a number of metres, got {width!r}")
        if not (math.isfinite(width) and width > 0):
            raise DataError(f"{name}: width must be a positive number of metres, got {width!r}")
        if self.headings is None:
            chord_heading = np.arctan2(delta[:, 1], delta[:, 0])
            headings = np.append(chord_heading, chord_heading[-1])
        else:
            headings = _as_vector(self.headings, len(points), name, "headings")
            headings = _wrap(headings)
        turn, _, length = _segment_geometry(points, headings)
        if (np.abs(turn) >= np.pi / 2).any():
            raise DataError(
                f"{name}: a segment turns by 90° or more between two points; sample the "
                f"curve more finely (every metre or less)"
            )
        arc = np.concatenate(([0.0], np.cumsum(length)))
        if self.s is None:
            s = arc
        else:
            s = _as_vector(self.s, len(points), name, "s")
            if np.abs(s - arc).max() > _S_TOLERANCE:
                raise DataError(
                    f"{name}: s does not match the arc length of its points (off by "
                    f"{np.abs(s - arc).max():.3g} m); omit s to compute it"
                )
        object.__setattr__(self, "points", _frozen(points))
        object.__setattr__(self, "width", float(width))
        object.__setattr__(self, "s", _frozen(s))
        object.__setattr__(self, "headings", _frozen(headings))

    @property
    def length(self) -> float:
        """The centre-line's arc length (metres)."""
        return float(self.s[-1])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able lane (floats as Python floats, so ``json`` round-trips them exactly)."""
        return {
            "lane_id": self.lane_id,
            "points": self.points.tolist(),
            "width": self.width,
            "s": self.s.tolist(),
            "headings": self.headings.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Lane:
        """The lane of :meth:`to_dict`; a malformed one is a one-line DataError."""
        if not isinstance(data, dict):
            raise DataError(f"a lane must be a JSON object, got {type(data).__name__}")
        missing = {"lane_id", "points", "width"} - set(data)
        if missing:
            raise DataError(f"lane {data.get('lane_id')!r}: missing {', '.join(sorted(missing))}")
        unknown = set(data) - {"lane_id", "points", "width", "s", "headings"}
        if unknown:
            raise DataError(f"lane {data['lane_id']!r}: unknown keys {', '.join(sorted(unknown))}")
        return cls(
            lane_id=data["lane_id"],
            points=data["points"],
            width=data["width"],
            s=data.get("s"),
            headings=data.get("headings"),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Lane):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))


def _as_vector(values: Any, k: int, name: str, what: str) -> np.ndarray:
    try:
        vector = np.array(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{name}: {what} must be an array of numbers") from None
    if vector.shape != (k,):
        raise DataError(f"{name}: {what} must have one value per point ({k}), got {vector.shape}")
    if not np.isfinite(vector).all():
        raise DataError(f"{name}: {what} must be finite numbers")
    return vector


@dataclass(frozen=True)
class MapMatch:
    """Where points lie on a :class:`RoadMap` (arrays of the query's shape).

    ``lane``: index into ``RoadMap.lanes`` (−1 for a NaN point); ``s``: arc length along
    that lane; ``lateral``: signed offset from its centre-line, positive left of the lane
    direction; ``heading``: the lane direction at ``s``; ``width``: that lane's width.
    """

    lane: np.ndarray
    s: np.ndarray
    lateral: np.ndarray
    heading: np.ndarray
    width: np.ndarray


@dataclass(frozen=True)
class _Segments:
    """All lanes' segments, concatenated (one 1-D array per quantity, for fast gathers)."""

    lane: np.ndarray  # lane index of each segment
    e0: np.ndarray  # first point
    n0: np.ndarray
    tx: np.ndarray  # unit direction at the first point
    ty: np.ndarray
    heading: np.ndarray  # heading at the first point
    curvature: np.ndarray  # signed, positive turning left
    length: np.ndarray  # arc length
    s0: np.ndarray  # lane arc length at the first point
    e1: np.ndarray  # last point
    n1: np.ndarray
    cx: np.ndarray  # unit direction at the last point
    cy: np.ndarray
    end_heading: np.ndarray  # heading at the last point (ψ + Δψ)
    block_start: np.ndarray  # first segment of each block
    block_size: np.ndarray  # segments in each block
    block_e: np.ndarray  # centre of each block's bounding circle
    block_n: np.ndarray
    block_radius: np.ndarray  # every point of the block's curve lies within it


def _build_segments(lanes: tuple[Lane, ...]) -> _Segments:
    keys = ("lane", "start", "head", "curv", "length", "s0", "end", "end_head")
    parts: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    blocks: list[tuple[int, int, float, float, float]] = []
    offset = 0
    for index, lane in enumerate(lanes):
        turn, curvature, length = _segment_geometry(lane.points, lane.headings)
        m = len(length)
        parts["lane"].append(np.full(m, index, dtype=np.int64))
        parts["start"].append(lane.points[:-1])
        parts["head"].append(lane.headings[:-1])
        parts["curv"].append(curvature)
        parts["length"].append(length)
        parts["s0"].append(lane.s[:-1])
        parts["end"].append(lane.points[1:])
        parts["end_head"].append(_wrap(lane.headings[:-1] + turn))
        chord = np.hypot(*np.diff(lane.points, axis=0).T)
        sagitta = 0.5 * chord * np.tan(np.abs(turn) / 4)
        for first in range(0, m, _BLOCK):
            last = min(first + _BLOCK, m)
            pts = lane.points[first : last + 1]
            ce, cn = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            reach = np.hypot(pts[:, 0] - ce, pts[:, 1] - cn).max() + sagitta[first:last].max()
            blocks.append((offset + first, last - first, ce, cn, float(reach) * (1 + 1e-9)))
        offset += m
    start, end = np.concatenate(parts["start"]), np.concatenate(parts["end"])
    heading, end_heading = np.concatenate(parts["head"]), np.concatenate(parts["end_head"])
    block = np.array(blocks, dtype=np.float64)
    return _Segments(
        lane=np.concatenate(parts["lane"]),
        e0=start[:, 0].copy(),
        n0=start[:, 1].copy(),
        tx=np.cos(heading),
        ty=np.sin(heading),
        heading=heading,
        curvature=np.concatenate(parts["curv"]),
        length=np.concatenate(parts["length"]),
        s0=np.concatenate(parts["s0"]),
        e1=end[:, 0].copy(),
        n1=end[:, 1].copy(),
        cx=np.cos(end_heading),
        cy=np.sin(end_heading),
        end_heading=end_heading,
        block_start=block[:, 0].astype(np.int64),
        block_size=block[:, 1].astype(np.int64),
        block_e=block[:, 2].copy(),
        block_n=block[:, 3].copy(),
        block_radius=block[:, 4].copy(),
    )


def _frame(
    seg: _Segments, index: np.ndarray, e: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The point against segments ``index``, in each segment's frame at its first point
    (x along ψ, y along the left normal): x, y, κ, lateral, inside, to first, to last.

    The arc's centre is at (0, 1/κ); the lateral offset l solves κl² − 2l + (2y − κρ²) = 0,
    whose root l = a / (1 + √((1 − κy)² + (κx)²)), a = 2y − κρ², is exact and stable for
    any κ, zero included (then l = y). The foot lies on the arc (``inside``) when the point
    is past the first point's normal (x ≥ 0), before the last point's (x' ≤ 0) and on
    the near side of the centre (1 − κy > 0; segments turn by less than 90°); otherwise
    the nearest point of the arc is one of its ends.
    """
    take = np.take
    dx = e - take(seg.e0, index)
    dy = n - take(seg.n0, index)
    tx, ty = take(seg.tx, index), take(seg.ty, index)
    x = dx * tx + dy * ty
    y = dy * tx - dx * ty
    k = take(seg.curvature, index)
    one = 1.0 - k * y
    kx = k * x
    lateral = (2.0 * y - k * (x * x + y * y)) / (1.0 + np.sqrt(one * one + kx * kx))
    ex = e - take(seg.e1, index)
    ey = n - take(seg.n1, index)
    inside = (x >= 0) & (one > 0) & (ex * take(seg.cx, index) + ey * take(seg.cy, index) <= 0)
    return x, y, k, one, lateral, inside, dx * dx + dy * dy, ex * ex + ey * ey, ex, ey


def _distance(seg: _Segments, index: np.ndarray, e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point to segment ``index`` (see :func:`_frame`)."""
    _, _, _, _, lateral, inside, to_first, to_last, _, _ = _frame(seg, index, e, n)
    return np.where(inside, np.abs(lateral), np.sqrt(np.minimum(to_first, to_last)))


def _local(
    seg: _Segments, index: np.ndarray, e: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, lateral, heading) of each point on segment ``index``.

    On the arc, the arc length to the foot is atan2(κx, 1 − κy) / κ (x when κ = 0). Off
    it, s and lateral continue along the tangent of the nearer end.
    """
    x, y, k, one, lateral, inside, to_first, to_last, ex, ey = _frame(seg, index, e, n)
    u = np.divide(np.arctan2(k * x, one), k, out=x.copy(), where=k != 0)
    s0 = seg.s0[index]
    s = s0 + u
    heading = seg.heading[index] + k * u
    before = ~inside & (to_first <= to_last)
    after = ~inside & ~before
    if before.any():
        s = np.where(before, s0 + x, s)
        lateral = np.where(before, y, lateral)
        heading = np.where(before, seg.heading[index], heading)
    if after.any():
        cx, cy = seg.cx[index], seg.cy[index]
        s = np.where(after, s0 + seg.length[index] + ex * cx + ey * cy, s)
        lateral = np.where(after, ey * cx - ex * cy, lateral)
        heading = np.where(after, seg.end_heading[index], heading)
    return s, lateral, _wrap(heading)


@dataclass(frozen=True)
class _OnePoint:
    """The map's segments as Python floats for the one-point path (the map is immutable,
    so these are built once, on the first one-point call)."""

    frame: list[tuple[float, ...]]  # per segment: e0, n0, tx, ty, κ, e1, n1, cx, cy
    local: list[tuple[float, ...]]  # per segment: s0, heading, length, end heading
    circle: list[tuple[float, ...]]  # per segment: bounding circle (e, n, r)
    lane: list[int]  # lane index of each segment
    blocks: list[range]  # the segments of each block
    knots: list[list[float]]  # each lane's s
    offsets: list[int]  # each lane's first segment
    widths: list[float]
    usable: bool  # the map lies within _ONE_LIMIT (else every call takes the array path)


def _one_point(seg: _Segments, lanes: tuple[Lane, ...]) -> _OnePoint:
    chord = np.hypot(seg.e1 - seg.e0, seg.n1 - seg.n0)
    # the arc lies in the chord × sagitta box, within chord/2 + sagitta of its middle
    sagitta = 0.5 * chord * np.tan(np.abs(seg.curvature * seg.length) / 4)
    radius = (0.5 * chord + sagitta) * (1 + 1e-9)
    points = np.concatenate([lane.points for lane in lanes])

    def rows(*columns: np.ndarray) -> list[tuple[float, ...]]:
        return [tuple(row) for row in np.stack(columns, axis=1).tolist()]

    return _OnePoint(
        frame=rows(seg.e0, seg.n0, seg.tx, seg.ty, seg.curvature, seg.e1, seg.n1, seg.cx, seg.cy),
        local=rows(seg.s0, seg.heading, seg.length, seg.end_heading),
        circle=rows(0.5 * (seg.e0 + seg.e1), 0.5 * (seg.n0 + seg.n1), radius),
        lane=seg.lane.tolist(),
        blocks=[
            range(a, a + b)
            for a, b in zip(seg.block_start.tolist(), seg.block_size.tolist(), strict=True)
        ],
        knots=[lane.s.tolist() for lane in lanes],
        offsets=np.concatenate(([0], np.cumsum([len(ln.s) - 1 for ln in lanes]))).tolist(),
        widths=[lane.width for lane in lanes],
        usable=bool(np.abs(points).max() < _ONE_LIMIT),
    )


def _distance_one(p: tuple[float, ...], e: float, n: float) -> float:
    """:func:`_distance` of one point to one segment (``p`` from :class:`_OnePoint`), the
    same operations in the same order on Python floats."""
    e0, n0, tx, ty, k, e1, n1, cx, cy = p
    dx = e - e0
    dy = n - n0
    x = dx * tx + dy * ty
    y = dy * tx - dx * ty
    one = 1.0 - k * y
    ex = e - e1
    ey = n - n1
    if x >= 0 and one > 0 and ex * cx + ey * cy <= 0:
        kx = k * x
        return abs((2.0 * y - k * (x * x + y * y)) / (1.0 + math.sqrt(one * one + kx * kx)))
    return math.sqrt(min(dx * dx + dy * dy, ex * ex + ey * ey))


def _local_one(
    p: tuple[float, ...], q: tuple[float, ...], e: float, n: float
) -> tuple[float, float, float]:
    """:func:`_local` of one point on one segment (``p``, ``q`` from :class:`_OnePoint`)."""
    e0, n0, tx, ty, k, e1, n1, cx, cy = p
    s0, heading, length, end_heading = q
    dx = e - e0
    dy = n - n0
    x = dx * tx + dy * ty
    y = dy * tx - dx * ty
    one = 1.0 - k * y
    kx = k * x
    ex = e - e1
    ey = n - n1
    if x >= 0 and one > 0 and ex * cx + ey * cy <= 0:
        lateral = (2.0 * y - k * (x * x + y * y)) / (1.0 + math.sqrt(one * one + kx * kx))
        u = x
        if k != 0:
            u = np.arctan2(np.array((kx,)), np.array((one,))).item() / k
        return s0 + u, lateral, _wrap_one(heading + k * u)
    if dx * dx + dy * dy <= ex * ex + ey * ey:
        return s0 + x, y, _wrap_one(heading)
    return s0 + length + ex * cx + ey * cy, ey * cx - ex * cy, _wrap_one(end_heading)


@dataclass(frozen=True, eq=False)
class RoadMap:
    """The static road map of an episode: its lanes' centre-lines (see the module doc)."""

    name: str
    lanes: tuple[Lane, ...]
    _segments: _Segments = field(init=False, repr=False, compare=False)
    _digest: str = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise DataError(f"road map name must be a non-empty string, got {self.name!r}")
        lanes = tuple(self.lanes)
        if not lanes:
            raise DataError(f"road map {self.name!r} has no lanes; a map needs at least one")
        for lane in lanes:
            if not isinstance(lane, Lane):
                raise DataError(
                    f"road map {self.name!r}: lanes must be Lane objects, got {type(lane).__name__}"
                )
        ids = [lane.lane_id for lane in lanes]
        if len(set(ids)) != len(ids):
            repeated = sorted({i for i in ids if ids.count(i) > 1})
            raise DataError(f"road map {self.name!r}: lane ids repeat: {', '.join(repeated)}")
        object.__setattr__(self, "lanes", lanes)
        object.__setattr__(self, "_segments", _build_segments(lanes))
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        object.__setattr__(self, "_digest", hashlib.sha256(canonical.encode()).hexdigest())

    # ------------------------------------------------------------------ identity

    def to_dict(self) -> dict[str, Any]:
        """JSON-able map; :meth:`from_dict` rebuilds it bit for bit."""
        return {"name": self.name, "lanes": [lane.to_dict() for lane in self.lanes]}

    @classmethod
    def from_dict(cls, data: Any) -> RoadMap:
        """The map of :meth:`to_dict`; a malformed one is a one-line DataError."""
        if not isinstance(data, dict) or set(data) != {"name", "lanes"}:
            raise DataError("a road map must be a JSON object with exactly 'name' and 'lanes'")
        if not isinstance(data["lanes"], list):
            raise DataError(f"road map {data['name']!r}: 'lanes' must be a list")
        return cls(name=data["name"], lanes=tuple(Lane.from_dict(d) for d in data["lanes"]))

    def digest(self) -> str:
        """sha256 (hex) of the canonical JSON of :meth:`to_dict`."""
        return self._digest

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RoadMap):
            return NotImplemented
        return self._digest == other._digest

    def __hash__(self) -> int:
        return hash(self._digest)

    def __repr__(self) -> str:
        return f"RoadMap({self.name!r}, {len(self.lanes)} lanes, digest {self._digest[:12]})"

    def __copy__(self) -> RoadMap:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> RoadMap:
        """The map itself: it is immutable (frozen, read-only arrays), and pandas deep-copies
        a table's ``attrs``, where detectors find the map, on every operation."""
        return self

    # ------------------------------------------------------------------ lookup

    @property
    def lane_ids(self) -> tuple[str, ...]:
        """The lanes' ids, in index order."""
        return tuple(lane.lane_id for lane in self.lanes)

    def lane_index(self, lane_id: str) -> int:
        """The index of the lane named ``lane_id`` (one-line DataError if there is none)."""
        for index, lane in enumerate(self.lanes):
            if lane.lane_id == lane_id:
                return index
        raise DataError(f"road map {self.name!r} has no lane {lane_id!r}")

    # ------------------------------------------------------------------ geometry

    def project(self, e: Any, n: Any) -> MapMatch:
        """The nearest centre-line point over all lanes, for each (e, n) (broadcast).

        NaN in, NaN out (lane −1). Ties go to the lower lane index, then the earlier
        segment.
        """
        e_arr, n_arr = np.broadcast_arrays(
            np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64)
        )
        shape = e_arr.shape
        qe, qn = e_arr.ravel(), n_arr.ravel()
        lane = np.full(qe.shape, -1, dtype=np.int64)
        out = {key: np.full(qe.shape, np.nan) for key in ("s", "lateral", "heading", "width")}
        rows = np.flatnonzero(np.isfinite(qe) & np.isfinite(qn))
        widths = np.array([ln.width for ln in self.lanes])
        for first in range(0, len(rows), _CHUNK):
            chunk = rows[first : first + _CHUNK]
            segment, s, lateral, heading = self._nearest(qe[chunk], qn[chunk])
            lane[chunk] = self._segments.lane[segment]
            out["s"][chunk] = s
            out["lateral"][chunk] = lateral
            out["heading"][chunk] = heading
            out["width"][chunk] = widths[lane[chunk]]
        return MapMatch(
            lane=lane.reshape(shape),
            **{key: value.reshape(shape) for key, value in out.items()},
        )

    def _nearest(self, e: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, ...]:
        """Nearest segment of each (finite) point and its (s, lateral, heading).

        Pass 1 measures the exact distance to two likely blocks (nearest centre, deepest
        inside its circle), a bound on the best; pass 2 examines every block whose
        circle comes within that bound.
        """
        seg = self._segments
        to_centre = np.hypot(e[:, None] - seg.block_e[None, :], n[:, None] - seg.block_n[None, :])
        inside = to_centre - seg.block_radius[None, :]
        rows = np.arange(len(e))
        guess = np.concatenate((np.argmin(to_centre, axis=1), np.argmin(inside, axis=1)))
        _, bound = self._best(np.concatenate((rows, rows)), guess, e, n)
        query, block = np.nonzero(inside <= bound[:, None])
        segment, _ = self._best(query, block, e, n)
        return (segment, *_local(seg, segment, e, n))

    def _best(
        self, query: np.ndarray, block: np.ndarray, e: np.ndarray, n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Over (query, block) pairs: each query's nearest segment and its distance (ties
        to the lower segment index, i.e. lane order)."""
        seg = self._segments
        order = np.lexsort((block, query))
        query, block = query[order], block[order]
        sizes = seg.block_size[block]
        first_of_pair = np.cumsum(sizes) - sizes
        index = np.arange(int(sizes.sum())) + np.repeat(
            seg.block_start[block] - first_of_pair, sizes
        )
        query = np.repeat(query, sizes)  # sorted by query, then segment index
        distance = _distance(seg, index, e[query], n[query])
        rows = np.arange(len(e))
        best = np.minimum.reduceat(distance, np.searchsorted(query, rows))
        winners = np.flatnonzero(distance == best[query])
        first = winners[np.searchsorted(query[winners], rows)]
        return index[first], best

    def point_at(self, lane: Any, s: Any, lateral: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(e, n) of the point at arc length ``s`` and ``lateral`` on lane index ``lane``
        (broadcast): the inverse of :meth:`project` where that lane is the nearest.
        Past a lane's ends it continues along the end tangent; lane −1 or NaN gives NaN."""
        segment, u, lat, shape = self._locate(lane, s, lateral)
        seg = self._segments
        ok = segment >= 0
        e = np.full(u.shape, np.nan)
        n = np.full(u.shape, np.nan)
        if ok.any():
            i, uu, ll = segment[ok], u[ok], lat[ok]
            k = seg.curvature[i]
            tu = np.clip(uu, 0.0, seg.length[i])
            turn = k * tu
            # x = sin(κu)/κ, y = (1 − cos κu)/κ = 2 sin²(κu/2)/κ, both → (u, 0) as κ → 0.
            x = np.where(k != 0, np.sin(turn) / np.where(k != 0, k, 1.0), tu)
            y = np.where(k != 0, 2 * np.sin(turn / 2) ** 2 / np.where(k != 0, k, 1.0), 0.0)
            tx, ty = seg.tx[i], seg.ty[i]
            pe = seg.e0[i] + x * tx - y * ty
            pn = seg.n0[i] + x * ty + y * tx
            heading = seg.heading[i] + turn
            rest = uu - tu  # beyond either end: along that end's tangent
            ce, cn = np.cos(heading), np.sin(heading)
            e[ok] = pe + rest * ce - ll * cn
            n[ok] = pn + rest * cn + ll * ce
        return e.reshape(shape), n.reshape(shape)

    def heading_at(self, lane: Any, s: Any) -> np.ndarray:
        """The lane direction at arc length ``s`` on lane index ``lane`` (broadcast)."""
        segment, u, _, shape = self._locate(lane, s, 0.0)
        seg = self._segments
        heading = np.full(u.shape, np.nan)
        ok = segment >= 0
        i = segment[ok]
        heading[ok] = seg.heading[i] + seg.curvature[i] * np.clip(u[ok], 0.0, seg.length[i])
        return _wrap(heading).reshape(shape)

    # ------------------------------------------------------------------ one point

    @functools.cached_property
    def _one(self) -> _OnePoint:
        return _one_point(self._segments, self.lanes)

    def project_one(self, e: float, n: float) -> tuple[int, float, float, float, float]:
        """:meth:`project` of one point as Python numbers, ``(lane, s, lateral, heading,
        width)``, bit for bit: the streamed frame's path (one point a frame), without the
        array path's per-call numpy overhead.

        The same two passes as :meth:`_nearest` on the same block distances (one numpy
        call over the blocks), then the segments in Python floats with the same
        operations; a segment or block whose bounding circle is :data:`_ONE_MARGIN`
        farther than the best so far is skipped (it can neither win nor tie).
        """
        e, n = float(e), float(n)
        one = self._one
        if not (math.isfinite(e) and math.isfinite(n)):
            return -1, math.nan, math.nan, math.nan, math.nan
        if not (one.usable and abs(e) < _ONE_LIMIT and abs(n) < _ONE_LIMIT):
            m = self.project(e, n)
            return int(m.lane), float(m.s), float(m.lateral), float(m.heading), float(m.width)
        seg = self._segments
        to_centre = np.hypot(e - seg.block_e, n - seg.block_n)
        inside = to_centre - seg.block_radius
        frame, circle, sqrt, margin = one.frame, one.circle, math.sqrt, _ONE_MARGIN
        known: dict[int, float] = {}
        bound = math.inf  # pass 1: the best distance over the two likely blocks
        for block in {int(to_centre.argmin()), int(inside.argmin())}:
            for j in one.blocks[block]:
                ce, cn, r = circle[j]
                de, dn = e - ce, n - cn
                if sqrt(de * de + dn * dn) - r > bound + margin:
                    continue
                known[j] = d = _distance_one(frame[j], e, n)
                if d < bound:
                    bound = d
        best, winner = math.inf, -1  # pass 2: every block whose circle beats the bound
        reach = inside.tolist()
        for block in np.flatnonzero(inside <= bound).tolist():
            if reach[block] > best + margin:
                continue
            for j in one.blocks[block]:
                d = known.get(j)
                if d is None:
                    ce, cn, r = circle[j]
                    de, dn = e - ce, n - cn
                    if sqrt(de * de + dn * dn) - r > best + margin:
                        continue
                    d = _distance_one(frame[j], e, n)
                if d < best:  # blocks and their segments run in index order: ties stay
                    best, winner = d, j
        s, lateral, heading = _local_one(frame[winner], one.local[winner], e, n)
        lane = one.lane[winner]
        return lane, s, lateral, heading, one.widths[lane]

    def _locate_one(self, lane: Any, s: float, lateral: float) -> tuple[int, float] | None:
        """:meth:`_locate` of one point: (segment, arc length within it), ``(-1, nan)``
        where undefined, None for a lane the array path must judge (it raises)."""
        if type(lane) is not int or not -1 <= lane < len(self.lanes):
            return None
        if lane < 0 or not (math.isfinite(s) and math.isfinite(lateral)):
            return -1, math.nan
        knots = self._one.knots[lane]
        local = min(max(bisect.bisect_right(knots, s) - 1, 0), len(knots) - 2)
        return self._one.offsets[lane] + local, s - knots[local]

    def point_at_one(self, lane: int, s: float, lateral: float = 0.0) -> tuple[float, float]:
        """:meth:`point_at` of one point as Python floats, bit for bit (the streamed
        frame's path)."""
        s, lateral = float(s), float(lateral)
        found = self._locate_one(lane, s, lateral)
        if found is None:
            e_a, n_a = self.point_at(lane, s, lateral)
            return float(e_a), float(n_a)
        i, u = found
        if i < 0:
            return math.nan, math.nan
        e0, n0, tx, ty, k = self._one.frame[i][:5]
        tu = _clip_one(u, self._one.local[i][2])
        turn = k * tu
        heading = self._one.local[i][1] + turn
        sin_turn, sin_half, sn = _ufunc_one(np.sin, turn, turn / 2, heading)
        (cs,) = _ufunc_one(np.cos, heading)
        if k != 0:
            x = sin_turn / k
            y = 2 * (sin_half * sin_half) / k
        else:
            x, y = tu, 0.0
        pe = e0 + x * tx - y * ty
        pn = n0 + x * ty + y * tx
        rest = u - tu
        return pe + rest * cs - lateral * sn, pn + rest * sn + lateral * cs

    def heading_at_one(self, lane: int, s: float) -> float:
        """:meth:`heading_at` of one point as a Python float, bit for bit."""
        s = float(s)
        found = self._locate_one(lane, s, 0.0)
        if found is None:
            return float(self.heading_at(lane, s))
        i, u = found
        if i < 0:
            return math.nan
        _, heading, length, _ = self._one.local[i]
        return _wrap_one(heading + self._one.frame[i][4] * _clip_one(u, length))

    def _locate(
        self, lane: Any, s: Any, lateral: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
        """Global segment index (−1 where undefined), arc length within it, lateral."""
        lane_a, s_a, lat_a = np.broadcast_arrays(
            np.asarray(lane), np.asarray(s, dtype=np.float64), np.asarray(lateral, np.float64)
        )
        shape = lane_a.shape
        lane_f = lane_a.ravel().astype(np.float64)
        s_f, lat_f = s_a.ravel(), lat_a.ravel()
        bad = ~np.isfinite(lane_f) | (lane_f != np.round(lane_f))
        bad |= ~((lane_f >= -1) & (lane_f < len(self.lanes)))
        if bad.any():
            value = lane_a.ravel()[np.flatnonzero(bad)[0]]
            raise DataError(
                f"road map {self.name!r}: lane must be an index 0..{len(self.lanes) - 1} "
                f"(or -1 for none), got {value!r}"
            )
        lane_i = lane_f.astype(np.int64)
        segment = np.full(lane_i.shape, -1, dtype=np.int64)
        u = np.full(lane_i.shape, np.nan)
        offsets = np.concatenate(([0], np.cumsum([len(ln.s) - 1 for ln in self.lanes])))
        for index in np.unique(lane_i[lane_i >= 0]):
            rows = np.flatnonzero((lane_i == index) & np.isfinite(s_f) & np.isfinite(lat_f))
            knots = self.lanes[index].s
            local = np.clip(np.searchsorted(knots, s_f[rows], side="right") - 1, 0, len(knots) - 2)
            segment[rows] = offsets[index] + local
            u[rows] = s_f[rows] - knots[local]
        return segment, u, lat_f, shape
