"""Fast traffic: highway-env's ``Road`` and ``IDMVehicle`` hot paths, bit for bit, in less time.

A drive spends nearly all its time in highway-env's per-step Python: every vehicle's
IDM/MOBIL decision asks the road for its neighbours, which projects every other vehicle
onto the lane (O(N²) lane projections per simulation step), and its scalar maths goes
through numpy calls on 0-d and 2-element arrays (an ``np.clip`` of a float costs ~2 µs).
:class:`FastRoad` and :class:`FastIDMVehicle` compute exactly what ``Road`` and
``IDMVehicle`` compute, by four means only (docs/sensors.md, 'Fast traffic'):

1. **Memoised lane projections.** Vehicles only move in ``Road.step``; during
   ``Road.act`` every position is fixed, so a vehicle's (longitudinal, lateral)
   coordinates on a lane, and the vehicles ``Road.neighbour_vehicles`` finds on a lane,
   are computed once per act phase instead of once per asking vehicle. The coordinates on
   every lane are already computed by the closest-lane search at the end of each
   vehicle's step; they are kept for the next act phase (and dropped if the vehicle has
   moved since). The same function of the same inputs gives the same result.
2. **The same float operations without numpy's call overhead.** Addition, subtraction,
   multiplication, division, square root and comparisons are correctly rounded IEEE
   operations, so they give the same bits on Python floats as on numpy scalars, in the
   same order as highway-env writes them. ``np.clip`` of a scalar is ``min(max(x, lo),
   hi)`` (the same NaN and signed-zero results). Transcendental functions (``arctan``,
   ``sin``, ``power``, …) stay numpy's ufuncs: numpy may compute them differently from
   ``math`` (SVML on AVX-512 machines), so ``math`` is never substituted for them.
3. **numpy's two-element dot product, reproduced.** ``np.dot`` of 2-vectors (lane
   projections, the IDM's projected speed difference, ``np.linalg.norm``) goes to
   OpenBLAS ``ddot``, whose kernel on FMA machines computes ``fma(a₁, b₁, a₀·b₀)``, not
   ``a₀·b₀ + a₁·b₁`` (the two differ in the last bit for 1–25 % of inputs). At import,
   :data:`DOT_FLAVOUR` probes which of the two this machine's numpy computes; the fused
   form is evaluated exactly (Dekker's error-free product and ``math.fsum``, which rounds
   the exact sum once). Inputs outside the range where that is exact, and machines whose
   ``np.dot`` is neither form, call ``np.dot`` itself.
4. **Pruning only what provably cannot win.** The closest-lane search (every lane, after
   every step) skips a lane when a cheap lower bound on its distance exceeds the best
   distance found (:func:`lane_bound_function`), and breaks ties by graph order, as
   ``np.argmin`` does; the neighbour search uses the same bound to skip lanes a vehicle
   cannot be on.

Only classes highway-env drives with are replaced, and only on spoofbench's own env
(:func:`install`, called by :mod:`spoofbench.world.drive` after each reset): its ``Road``
becomes a :class:`FastRoad` and its plain ``IDMVehicle`` objects :class:`FastIDMVehicle`
(by ``__class__``, as racetrack-v1 makes ``IDMVehicle`` itself, whatever the config says).
Any other road or vehicle class keeps highway-env's own code. The stock classes remain the
reference: ``tests/test_fast_traffic.py`` drives every packaged scenario both ways and
requires every truth column to be equal bit for bit.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from fractions import Fraction
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

Coords = tuple[float, float]
LaneIndex = tuple[str, str, int]

_PI = np.pi
_TWO_PI = 2 * np.pi
#: Veltkamp's splitter for float64 (2^27 + 1), and the magnitudes between which Dekker's
#: product is exact and its split cannot overflow (far outside any road's numbers).
_SPLIT = 134217729.0
_TINY = 2.0**-900
_HUGE = 2.0**900


# --------------------------------------------------------------------------- dot product


def _numpy_dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    """numpy's own 2-vector dot: the reference, and the fallback."""
    return float(np.dot(np.array((a0, a1)), np.array((b0, b1))))


def _plain_dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    """``ddot`` without fused multiply-add: ``0 + a₀b₀``, then ``+ a₁b₁`` (numpy adds the
    result to a 0.0 of its own, which turns a −0.0 into +0.0)."""
    return 0.0 + ((0.0 + a0 * b0) + a1 * b1)


def _fused_dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    """``ddot`` with fused multiply-add: ``fma(a₁, b₁, 0 + a₀b₀)``, rounded once.

    The exact product a₁b₁ = q + e (Dekker); ``math.fsum`` rounds p + q + e correctly,
    which is what the fused instruction does. Outside the magnitudes where the split is
    exact (never met on a road) numpy computes it.
    """
    p = 0.0 + a0 * b0
    q = a1 * b1
    if a1 == 0.0 or b1 == 0.0:  # an exact product: fused and plain agree
        return 0.0 + (p + q)
    if not (_TINY < abs(q) < _HUGE and abs(a1) < _HUGE and abs(b1) < _HUGE and abs(p) < _HUGE):
        return _numpy_dot2(a0, a1, b0, b1)  # also every NaN and infinity
    t = _SPLIT * a1
    a_hi = t - (t - a1)
    a_lo = a1 - a_hi
    t = _SPLIT * b1
    b_hi = t - (t - b1)
    b_lo = b1 - b_hi
    e = ((a_hi * b_hi - q) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo
    if e == 0.0:
        return 0.0 + (p + q)
    return 0.0 + math.fsum((p, q, e))


def _probe_dot_flavour() -> str:
    """Which form this machine's ``np.dot`` of 2-vectors takes: ``"fused"``, ``"plain"``,
    or ``"numpy"`` (neither: every dot calls numpy). Decided on 256 or more vectors, 64 or
    more of them where the two forms differ; the fused form is also
    checked against an exact fraction computation, so a broken emulation is never used."""
    rng = random.Random(20240611)
    fused = plain = differ = total = 0
    while differ < 64 or total < 256:
        a0, a1 = rng.uniform(-50.0, 50.0), rng.uniform(-50.0, 50.0)  # a quarter differ
        b0, b1 = rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)
        got = _numpy_dot2(a0, a1, b0, b1)
        exact_fused = float(Fraction(a1) * Fraction(b1) + Fraction(0.0 + a0 * b0))
        emulated = _fused_dot2(a0, a1, b0, b1)
        plain_value = _plain_dot2(a0, a1, b0, b1)
        total += 1
        differ += exact_fused != plain_value
        fused += got == emulated == exact_fused
        plain += got == plain_value
    if fused == total:
        return "fused"
    if plain == total:
        return "plain"
    return "numpy"


#: How ``np.dot`` of 2-vectors rounds on this machine (see the module doc, point 3).
DOT_FLAVOUR = _probe_dot_flavour()
_dot2: Callable[[float, float, float, float], float] = {
    "fused": _fused_dot2,
    "plain": _plain_dot2,
    "numpy": _numpy_dot2,
}[DOT_FLAVOUR]


def norm2(d0: float, d1: float) -> float:
    """``np.linalg.norm`` of a 2-vector: ``sqrt(x.dot(x))``; both roundings are IEEE's."""
    return math.sqrt(_dot2(d0, d1, d0, d1))


def _clip(x: Any, low: float, high: float) -> Any:
    """``np.clip`` of a scalar: the same value, NaN and signed zero included."""
    return min(max(x, low), high)


def _not_zero(x: float, eps: float = 1e-2) -> float:
    """highway-env's ``utils.not_zero``."""
    if abs(x) > eps:
        return x
    elif x >= 0:
        return eps
    else:
        return -eps


def _wrap_to_pi(x: Any) -> Any:
    """highway-env's ``utils.wrap_to_pi`` (Python's and numpy's float % agree)."""
    return ((x + _PI) % _TWO_PI) - _PI


# --------------------------------------------------------------------------- lane geometry


def _straight_coords(lane: StraightLane) -> Callable[[float, float], Coords]:
    """``StraightLane.local_coordinates`` on Python floats."""
    s0, s1 = (float(v) for v in lane.start)
    u0, u1 = (float(v) for v in lane.direction)
    n0, n1 = (float(v) for v in lane.direction_lateral)
    # Components 0 and ±1 make every product exact: then both dot forms are the plain one.
    exact = all(v in (0.0, 1.0, -1.0) for v in (u0, u1, n0, n1))
    dot = _plain_dot2 if exact else _dot2

    def coords(x: float, y: float) -> Coords:
        d0 = x - s0
        d1 = y - s1
        return dot(d0, d1, u0, u1), dot(d0, d1, n0, n1)

    return coords


def _sine_coords(lane: SineLane) -> Callable[[float, float], Coords]:
    """``SineLane.local_coordinates``: the straight base, less the sine (numpy's sin)."""
    base = _straight_coords(lane)
    amplitude, pulsation, phase = lane.amplitude, lane.pulsation, lane.phase
    sin = np.sin

    def coords(x: float, y: float) -> Coords:
        longitudinal, lateral = base(x, y)
        return longitudinal, lateral - amplitude * sin(pulsation * longitudinal + phase)

    return coords


def _circular_coords(lane: CircularLane) -> Callable[[float, float], Coords]:
    """``CircularLane.local_coordinates`` (numpy's arctan2; the norm as numpy takes it)."""
    c0, c1 = (float(v) for v in lane.center)
    start, radius, direction = lane.start_phase, lane.radius, lane.direction
    arctan2 = np.arctan2

    def coords(x: float, y: float) -> Coords:
        d0 = x - c0
        d1 = y - c1
        phi = arctan2(d1, d0)
        phi = start + _wrap_to_pi(phi - start)
        r = norm2(d0, d1)
        return direction * (phi - start) * radius, direction * (radius - r)

    return coords


def lane_coords_function(lane: AbstractLane) -> Callable[[float, float], Coords]:
    """An exact, faster ``lane.local_coordinates`` taking (x, y) floats; highway-env's own
    method for any lane class other than the three the packaged scenarios use."""
    kind = type(lane)
    if kind is StraightLane:
        return _straight_coords(lane)
    if kind is SineLane:
        return _sine_coords(lane)
    if kind is CircularLane:
        return _circular_coords(lane)
    return lambda x, y: lane.local_coordinates(np.array((x, y)))


def lane_bound_function(lane: AbstractLane) -> Callable[[float, float], float] | None:
    """A cheap number that is certainly below ``lane.distance_with_heading`` at (x, y),
    or None: the lateral and out-of-range terms in plain float arithmetic (a few ulps from
    the exact ones), less a margin a million times wider than those ulps; the heading
    term, never negative, is left out. The closest-lane search skips a lane whose bound
    exceeds a distance already found: it cannot be the minimum, nor tie with it."""
    kind = type(lane)
    length = float(lane.length)
    if kind is StraightLane or kind is SineLane:
        s0, s1 = (float(v) for v in lane.start)
        u0, u1 = (float(v) for v in lane.direction)
        n0, n1 = (float(v) for v in lane.direction_lateral)
        wave = abs(float(lane.amplitude)) if kind is SineLane else 0.0

        def straight_bound(x: float, y: float) -> float:
            d0 = x - s0
            d1 = y - s1
            s = d0 * u0 + d1 * u1
            lateral = max(abs(d0 * n0 + d1 * n1) - wave, 0.0)
            margin = 1e-9 * (abs(d0) + abs(d1) + length + wave + 1.0)
            return lateral + max(s - length, 0.0) + max(-s, 0.0) - margin

        return straight_bound
    if kind is CircularLane:
        c0, c1 = (float(v) for v in lane.center)
        start, radius, direction = float(lane.start_phase), float(lane.radius), lane.direction
        scale = radius * (1.0 + abs(start)) + length + 1.0

        def circular_bound(x: float, y: float) -> float:
            d0 = x - c0
            d1 = y - c1
            r = math.sqrt(d0 * d0 + d1 * d1)
            margin = 1e-9 * (r + scale)
            wrapped = (math.atan2(d1, d0) - start + _PI) % _TWO_PI
            if not 1e-6 < wrapped < _TWO_PI - 1e-6:  # near wrap_to_pi's jump: lateral only
                return abs(radius - r) - margin
            s = direction * (wrapped - _PI) * radius
            return abs(radius - r) + max(s - length, 0.0) + max(-s, 0.0) - margin

        return circular_bound
    return None


#: The lane classes with a fast projection (the packaged scenarios use only these).
_KNOWN_LANES = (StraightLane, SineLane, CircularLane)


def _plain_on_lane(lane: AbstractLane) -> bool:
    return type(lane).on_lane is AbstractLane.on_lane


def _on_lane(lane: AbstractLane, position: np.ndarray, s: float, lat: float, margin: float) -> bool:
    """``lane.on_lane(position, s, lat, margin)``, inlined for lanes that do not override it."""
    if not _plain_on_lane(lane):
        return lane.on_lane(position, s, lat, margin=margin)
    return (
        abs(lat) <= lane.width_at(s) / 2 + margin
        and -lane.VEHICLE_LENGTH <= s < lane.length + lane.VEHICLE_LENGTH
    )


# --------------------------------------------------------------------------- the road


class FastRoad(Road):
    """``Road`` with memoised lane projections and neighbour lists (module doc, point 1).

    ``act`` and ``step`` do what ``Road``'s do, in the same order; ``neighbour_vehicles``
    finds the same vehicles. The memo lives only while ``act`` runs; any call outside it
    (an observation, the ego's start-up) is computed afresh.
    """

    _in_act: bool = False
    _lane_table: list[tuple[LaneIndex, AbstractLane, Callable[..., Coords], Any]] | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.prepare_fast()

    def prepare_fast(self) -> None:
        """Build the lane table (the network is fixed once an env is reset) and empty
        the memos."""
        self._lanes: dict[Any, AbstractLane] = {}
        self._coords_fn: dict[AbstractLane, Callable[[float, float], Coords]] = {}
        table = []
        graph = self.network.graph if self.network is not None else {}
        for _from, to_dict in graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    fn, bound = self.coords_function(lane), lane_bound_function(lane)
                    table.append(((_from, _to, _id), lane, fn, bound))
        # The closest-lane search in graph order, as RoadNetwork.get_closest_lane_index
        # does it; only over lane classes whose distance the fast search repeats exactly.
        exact = all(type(entry[1]) in _KNOWN_LANES for entry in table)
        self._lane_table = table if exact and table else None
        self._lane_position = {entry[1]: k for k, entry in enumerate(table)}
        self._offsets: dict[tuple[Any, bool], list[tuple[AbstractLane, Any]]] = {}
        self._reaches: dict[AbstractLane, tuple[Any, float]] = {}
        self._other_coords: dict[int, dict[AbstractLane, Coords]] = {}
        self._entries: dict[Any, list[tuple[RoadObject, float]]] = {}
        self._in_act = False

    #: The memos and tables that prepare_fast builds (not pickled: they hold closures).
    _MEMOS = (
        "_lanes",
        "_coords_fn",
        "_lane_table",
        "_lane_position",
        "_offsets",
        "_reaches",
        "_other_coords",
        "_entries",
        "_in_act",
    )

    def __getstate__(self) -> dict[str, Any]:
        """A plain Road's state: an env with a fast road pickles as highway-env's does."""
        return {k: v for k, v in self.__dict__.items() if k not in self._MEMOS}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.prepare_fast()

    def lane(self, index: Any) -> AbstractLane:
        """``network.get_lane(index)``, memoised."""
        lane = self._lanes.get(index)
        if lane is None:
            lane = self._lanes[index] = self.network.get_lane(index)
        return lane

    def coords_function(self, lane: AbstractLane) -> Callable[[float, float], Coords]:
        fn = self._coords_fn.get(lane)
        if fn is None:
            fn = self._coords_fn[lane] = lane_coords_function(lane)
        return fn

    def _cache_of(self, obj: RoadObject) -> dict[AbstractLane, Coords]:
        """An object's lane coordinates memo for this act phase."""
        cache = getattr(obj, "_lane_coords", None)
        if cache is None:
            cache = self._other_coords.get(id(obj))
            if cache is None:
                cache = self._other_coords[id(obj)] = {}
        return cache

    def coords(self, lane: AbstractLane, obj: RoadObject) -> Coords:
        """``lane.local_coordinates(obj.position)``; memoised while ``act`` runs."""
        if not self._in_act:
            x, y = obj.position.tolist()
            return self.coords_function(lane)(x, y)
        cache = self._cache_of(obj)
        found = cache.get(lane)
        if found is None:
            x, y = obj.position.tolist()
            found = cache[lane] = self.coords_function(lane)(x, y)
        return found

    def act(self) -> None:
        """``Road.act``, with the act phase's memos in force."""
        self._other_coords = {}
        self._entries = {}
        for vehicle in self.vehicles:
            if getattr(vehicle, "_lane_coords", None) is not None:
                here = vehicle.position.tolist()
                if vehicle._coords_at != here:  # moved since its step (or never stepped)
                    vehicle._lane_coords = {}
                    vehicle._coords_at = here
        self._in_act = True
        try:
            for vehicle in self.vehicles:
                vehicle.act()
        finally:
            self._in_act = False

    def step(self, dt: float) -> None:
        """``Road.step``, skipping the collision checks that are no-ops by highway-env's
        own first test (neither object checks collisions); the others run in the same order."""
        for vehicle in self.vehicles:
            vehicle.step(dt)
        stock = RoadObject.handle_collisions
        vehicles, objects = self.vehicles, self.objects
        for i, vehicle in enumerate(vehicles):
            if type(vehicle).handle_collisions is stock and not vehicle.check_collisions:
                for other in vehicles[i + 1 :]:
                    if other.check_collisions:
                        vehicle.handle_collisions(other, dt)
                for other in objects:
                    if other.check_collisions:
                        vehicle.handle_collisions(other, dt)
            else:
                for other in vehicles[i + 1 :]:
                    vehicle.handle_collisions(other, dt)
                for other in objects:
                    vehicle.handle_collisions(other, dt)

    def _search_lanes(self, lane_index: LaneIndex, lane: AbstractLane) -> list[tuple[Any, Any]]:
        """``neighbour_vehicles``' (lane, offset) list for a lane index (fixed per network)."""
        key = (lane_index, self.neighbour_vehicles_connected_lanes)
        found = self._offsets.get(key)
        if found is not None:
            return found
        lanes_offsets: list[tuple[Any, Any]] = [(lane, 0)]
        if self.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_lanes in self.network.graph.get(_to, {}).values():
                if _id < len(next_lanes):
                    lanes_offsets.append((next_lanes[_id], lane.length))
                elif next_lanes:
                    lanes_offsets.append((next_lanes[0], lane.length))
            for to_dict in self.network.graph.values():
                if _from in to_dict:
                    prev_lanes = to_dict[_from]
                    if _id < len(prev_lanes):
                        prev_lane = prev_lanes[_id]
                    elif prev_lanes:
                        prev_lane = prev_lanes[0]
                    else:
                        continue
                    lanes_offsets.append((prev_lane, -prev_lane.length))
        self._offsets[key] = lanes_offsets
        return lanes_offsets

    def _lane_entries(self, lane_index: LaneIndex, lane: AbstractLane) -> list[tuple[Any, float]]:
        """Every vehicle and object ``neighbour_vehicles`` would consider on this lane, in
        road order, with its longitudinal coordinate in the lane's frame (the first search
        lane it is on wins, as in highway-env). A vehicle whose distance bound
        (:func:`lane_bound_function`) exceeds what ``on_lane`` allows is not on the lane,
        and is not projected onto it."""
        entries = self._entries.get(lane_index)
        if entries is not None:
            return entries
        search = [
            (search_lane, offset, self._reach(search_lane))
            for search_lane, offset in self._search_lanes(lane_index, lane)
        ]
        entries = []
        for v in self.vehicles + self.objects:
            if isinstance(v, Landmark):
                continue
            cache = self._cache_of(v)
            here, finite = None, False
            for search_lane, offset, (bound, reach) in search:
                found = cache.get(search_lane)
                if found is None:
                    if here is None:
                        here = v.position.tolist()
                        finite = abs(here[0]) < _HUGE and abs(here[1]) < _HUGE
                    if bound is not None and finite and bound(*here) > reach:
                        continue
                    found = cache[search_lane] = self.coords_function(search_lane)(*here)
                s_v, lat_v = found
                if not _on_lane(search_lane, v.position, s_v, lat_v, 1):
                    continue
                entries.append((v, s_v + offset))
                break
        self._entries[lane_index] = entries
        return entries

    def _reach(self, lane: AbstractLane) -> tuple[Any, float]:
        """A lane's distance bound and the most that ``on_lane(margin=1)`` allows of it:
        |lateral| ≤ width/2 + 1, and less than a vehicle length beyond one of its ends."""
        found = self._reaches.get(lane)
        if found is None:
            bound = lane_bound_function(lane) if _plain_on_lane(lane) else None
            reach = float(lane.width) / 2 + 1 + lane.VEHICLE_LENGTH if bound else 0.0
            found = self._reaches[lane] = (bound, reach)
        return found

    def neighbour_vehicles(
        self, vehicle: Any, lane_index: LaneIndex | None = None
    ) -> tuple[Any, Any]:
        """``Road.neighbour_vehicles``: the same front and rear vehicle, from the act
        phase's per-lane list instead of projecting every vehicle again."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        if not self._in_act or lane_index[2] is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane = self.lane(lane_index)
        s = self.coords(lane, vehicle)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v, s_v in self._lane_entries(lane_index, lane):
            if v is vehicle:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        return v_front, v_rear


# --------------------------------------------------------------------------- the vehicles


_IS_VEHICLE: dict[type, bool] = {}
_IS_FAST: dict[type, bool] = {}
_IS_CONTROLLED: dict[type, bool] = {}


def _is_vehicle(obj: Any) -> bool:
    """``isinstance(obj, Vehicle)``, remembered per class (an ABC's check is slow)."""
    kind = type(obj)
    found = _IS_VEHICLE.get(kind)
    if found is None:
        found = _IS_VEHICLE[kind] = isinstance(obj, Vehicle)
    return found


def _is_controlled(obj: Any) -> bool:
    """``isinstance(obj, ControlledVehicle)``, remembered per class."""
    kind = type(obj)
    found = _IS_CONTROLLED.get(kind)
    if found is None:
        found = _IS_CONTROLLED[kind] = isinstance(obj, ControlledVehicle)
    return found


def _is_fast(obj: Any) -> bool:
    """``isinstance(obj, FastIDMVehicle)``, remembered per class."""
    kind = type(obj)
    found = _IS_FAST.get(kind)
    if found is None:
        found = _IS_FAST[kind] = isinstance(obj, FastIDMVehicle)
    return found


def _direction(v: Any) -> tuple[Any, Any]:
    """``v.direction`` as two floats; a fast vehicle keeps it until its heading changes."""
    if _is_fast(v):
        heading = v.heading
        if v._direction_of is heading:
            return v._direction
        found = v._direction = (np.cos(heading), np.sin(heading))
        v._direction_of = heading
        return found
    d0, d1 = v.direction.tolist()
    return d0, d1


def _velocity(v: Any) -> tuple[Any, Any]:
    """``v.velocity`` (speed × direction) as two floats."""
    if _is_fast(v):
        c, s = _direction(v)
        return v.speed * c, v.speed * s
    w0, w1 = v.velocity.tolist()
    return w0, w1


class FastIDMVehicle(IDMVehicle):
    """``IDMVehicle`` whose per-step methods are rewritten with the same arithmetic
    (module doc): ``act``, ``step`` (the kinematic bicycle and the closest-lane search),
    ``acceleration``, ``desired_gap``, ``steering_control``, ``follow_road``,
    ``change_lane_policy``, ``lane_distance_to`` and the collision pre-check. The rare
    branches (``mobil``, the next lane at a lane's end) are highway-env's own code, which
    calls the fast methods. A subclass must not override ``direction`` or ``velocity``
    (the IDM reads them from the heading and speed)."""

    #: Lane → coordinates at ``_coords_at`` (the position after the last step); None on a
    #: road that is not a :class:`FastRoad`.
    _lane_coords: dict[AbstractLane, Coords] | None = None
    _coords_at: list[float] | None = None
    _direction_of: Any = None
    _direction: tuple[Any, Any] = (0.0, 0.0)
    #: The closest-lane search prunes with bounds on networks of more lanes than this; on
    #: fewer, every lane is computed (and memoised for the act phase) more cheaply.
    PRUNE_ABOVE_LANES = 8

    def prepare_fast(self) -> None:
        """Start with empty memos (called by :func:`install` on every fast vehicle)."""
        self._lane_coords = {} if isinstance(self.road, FastRoad) else None
        self._coords_at = None
        self._direction_of = None

    def _coords(self, lane: AbstractLane, obj: RoadObject) -> Coords:
        road = self.road
        if road.__class__ is FastRoad:
            return road.coords(lane, obj)
        return lane.local_coordinates(obj.position)

    def _lane(self, index: Any) -> AbstractLane:
        road = self.road
        if road.__class__ is FastRoad:
            return road.lane(index)
        return road.network.get_lane(index)

    # ------------------------------------------------------------------ decisions (act)

    def act(self, action: dict | str | None = None) -> None:
        """``IDMVehicle.act`` (``np.clip`` of floats as min/max)."""
        if self.crashed:
            return
        action = {}
        # Lateral: MOBIL
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = self.steering_control(self.target_lane_index)
        action["steering"] = _clip(
            action["steering"], -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE
        )
        # Longitudinal: IDM
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(
            ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
        )
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = _clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, action)

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road`` with the memoised projection."""
        lane = self._lane(self.target_lane_index)
        if type(lane).after_end is AbstractLane.after_end:
            end = self._coords(lane, self)[0] > lane.length - lane.VEHICLE_LENGTH / 2
        else:
            end = lane.after_end(self.position)
        if end:
            self.target_lane_index = self.road.network.next_lane(
                self.target_lane_index,
                route=self.route,
                position=self.position,
                np_random=self.road.np_random,
            )

    def change_lane_policy(self) -> None:
        """``IDMVehicle.change_lane_policy`` with the memoised projections."""
        # If a lane change is already ongoing
        if self.lane_index != self.target_lane_index:
            # If we are on correct route but bad lane: abort it if someone else is already
            # changing into the same lane
            if self.lane_index[:2] == self.target_lane_index[:2]:
                for v in self.road.vehicles:
                    if (
                        v is not self
                        and v.lane_index != self.target_lane_index
                        and _is_controlled(v)
                        and v.target_lane_index == self.target_lane_index
                    ):
                        d = self.lane_distance_to(v)
                        d_star = self.desired_gap(self, v)
                        if 0 < d < d_star:
                            self.target_lane_index = self.lane_index
                            break
            return
        # else, at a given frequency,
        if not self.timer > self.LANE_CHANGE_DELAY:  # utils.do_every(delay, timer)
            return
        self.timer = 0
        # decide to make a lane change
        for lane_index in self.road.network.side_lanes(self.lane_index):
            # Is the candidate lane close enough?
            lane = self._lane(lane_index)
            if type(lane).is_reachable_from is AbstractLane.is_reachable_from:
                if lane.forbidden:
                    continue
                longitudinal, lateral = self._coords(lane, self)
                if not (
                    abs(lateral) <= 2 * lane.width_at(longitudinal)
                    and 0 <= longitudinal < lane.length + lane.VEHICLE_LENGTH
                ):
                    continue
            elif not lane.is_reachable_from(self.position):
                continue
            # Only change lane when the vehicle is moving
            if abs(self.speed) < 1:
                continue
            # Does the MOBIL model recommend a lane change?
            if self.mobil(lane_index):
                self.target_lane_index = lane_index

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        """``ControlledVehicle.steering_control``, the same operations in the same order."""
        target_lane = self._lane(target_lane_index)
        lane_coords = self._coords(target_lane, self)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        # Lateral position control
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        # Lateral speed to heading
        speed = self.speed
        not_zero_speed = speed if abs(speed) > 1e-2 else (1e-2 if speed >= 0 else -1e-2)
        heading_command = np.arcsin(min(max(lateral_speed_command / not_zero_speed, -1.0), 1.0))
        heading_ref = lane_future_heading + min(max(heading_command, -_PI / 4), _PI / 4)
        # Heading control
        heading_rate_command = self.KP_HEADING * (
            ((heading_ref - self.heading + _PI) % _TWO_PI) - _PI
        )
        # Heading rate to steering angle
        slip_angle = np.arcsin(
            min(max(self.LENGTH / 2 / not_zero_speed * heading_rate_command, -1.0), 1.0)
        )
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        limit = self.MAX_STEERING_ANGLE
        return float(min(max(steering_angle, -limit), limit))

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        """``IDMVehicle.acceleration`` (numpy's power, as highway-env calls it)."""
        if not ego_vehicle or not _is_vehicle(ego_vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = _clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1
            - np.power(
                max(ego_vehicle.speed, 0) / abs(_not_zero(ego_target_speed)),
                self.DELTA,
            )
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                self.desired_gap(ego_vehicle, front_vehicle) / _not_zero(d), 2
            )
        return acceleration

    def desired_gap(
        self, ego_vehicle: Any, front_vehicle: Any = None, projected: bool = True
    ) -> float:
        """``IDMVehicle.desired_gap``; the projected speed difference is numpy's dot."""
        d0 = self.DISTANCE_WANTED
        tau = self.TIME_WANTED
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        if projected:
            e0, e1 = _velocity(ego_vehicle)
            f0, f1 = _velocity(front_vehicle)
            c, s = _direction(ego_vehicle)
            dv = _dot2(e0 - f0, e1 - f1, c, s)
        else:
            dv = ego_vehicle.speed - front_vehicle.speed
        root = math.sqrt(ab) if ab >= 0 else np.sqrt(ab)
        return d0 + ego_vehicle.speed * tau + ego_vehicle.speed * dv / (2 * root)

    def lane_distance_to(self, other: Any, lane: AbstractLane | None = None) -> float:
        """``RoadObject.lane_distance_to`` with the memoised projections."""
        if not other:
            return np.nan
        if not lane:
            assert self.lane is not None
            lane = self.lane
        return self._coords(lane, other)[0] - self._coords(lane, self)[0]

    # ------------------------------------------------------------------ dynamics (step)

    def step(self, dt: float) -> None:
        """``IDMVehicle.step`` and ``Vehicle.step``: the kinematic bicycle on floats."""
        self.timer += dt
        self.clip_actions()
        delta_f = self.action["steering"]
        beta = np.arctan(1 / 2 * np.tan(delta_f))
        speed = self.speed
        heading = self.heading
        # Vehicle.step: position += (speed * [cos, sin](heading + beta)) * dt
        position = self.position
        x, y = position.tolist()
        position[0] = x + speed * np.cos(heading + beta) * dt
        position[1] = y + speed * np.sin(heading + beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading = heading + speed * np.sin(beta) / (self.LENGTH / 2) * dt
        self.speed = speed + self.action["acceleration"] * dt
        self.on_state_update()

    def on_state_update(self) -> None:
        """``Vehicle.on_state_update``: the closest lane by highway-env's weighted distance,
        keeping the coordinates it computes for the next act phase.

        ``RoadNetwork.get_closest_lane_index`` takes the first minimum (``np.argmin``) of
        ``distance_with_heading`` over the lanes in graph order. This search starts at the
        vehicle's last lane, skips lanes whose bound (:func:`lane_bound_function`) shows
        they cannot win, and breaks ties by graph order: the same lane. Non-finite states,
        where a NaN would win, take the full search in graph order.
        """
        road = self.road
        table = road._lane_table if road.__class__ is FastRoad else None
        if table is None:
            super().on_state_update()
            return
        x, y = self.position.tolist()
        heading = self.heading
        coords: dict[AbstractLane, Coords] = {}
        found = None
        finite = abs(x) < _HUGE and abs(y) < _HUGE and abs(heading) < _HUGE
        if finite and len(table) > self.PRUNE_ABOVE_LANES:
            found = self._closest_lane(table, road._lane_position.get(self.lane, 0), x, y, coords)
        if found is None:
            coords = {}
            found = self._closest_lane_in_order(table, x, y, coords)
        self.lane_index, self.lane = found
        self._lane_coords = coords
        self._coords_at = [x, y]
        if road.record_history:
            self.history.appendleft(self.create_from(self))

    def _lane_distance(
        self, lane: AbstractLane, fn: Callable[[float, float], Coords], x: float, y: float
    ) -> tuple[Coords, Any]:
        """``lane.local_coordinates`` and ``lane.distance_with_heading`` (weight 1)."""
        s, r = found = fn(x, y)
        angle = abs(_wrap_to_pi(self.heading - lane.heading_at(s)))
        return found, abs(r) + max(s - lane.length, 0) + max(0 - s, 0) + 1.0 * angle

    def _closest_lane(
        self, table: list[Any], first: int, x: float, y: float, coords: dict[AbstractLane, Coords]
    ) -> tuple[LaneIndex, AbstractLane] | None:
        """The pruned search; None if a distance is NaN (then only graph order decides)."""
        index, lane, fn, _ = table[first]
        coords[lane], best_distance = self._lane_distance(lane, fn, x, y)
        best, best_position = (index, lane), first
        for position, (index, lane, fn, bound) in enumerate(table):
            if position == first or (bound is not None and bound(x, y) > best_distance):
                continue
            coords[lane], distance = self._lane_distance(lane, fn, x, y)
            if distance < best_distance or (distance == best_distance and position < best_position):
                best, best_distance, best_position = (index, lane), distance, position
            elif distance != distance:
                return None
        return None if best_distance != best_distance else best

    def _closest_lane_in_order(
        self, table: list[Any], x: float, y: float, coords: dict[AbstractLane, Coords]
    ) -> tuple[LaneIndex, AbstractLane]:
        """Every lane in graph order: the first minimum, or the first NaN (np.argmin)."""
        best = best_distance = None
        for index, lane, fn, _ in table:
            coords[lane], distance = self._lane_distance(lane, fn, x, y)
            first_nan = distance != distance and best_distance == best_distance
            if best is None or distance < best_distance or first_nan:
                best, best_distance = (index, lane), distance
        assert best is not None
        return best

    def _is_colliding(self, other: Any, dt: float) -> Any:
        """``RoadObject._is_colliding``; its distance pre-check on floats."""
        x, y = self.position.tolist()
        ox, oy = other.position.tolist()
        if norm2(ox - x, oy - y) > (self.diagonal + other.diagonal) / 2 + self.speed * dt:
            return False, False, np.zeros(2)
        return super()._is_colliding(other, dt)


def install(env: Any) -> bool:
    """Make a freshly reset env's road and plain IDM vehicles the fast classes, in place.

    Only an exact ``Road`` and exact ``IDMVehicle`` objects are changed (a subclass may do
    things the fast code does not), plus vehicles that already are :class:`FastIDMVehicle`
    (the ego). Returns whether the road was made fast.
    """
    road = env.road
    if type(road) not in (Road, FastRoad):
        return False
    road.__class__ = FastRoad
    road.prepare_fast()
    for vehicle in road.vehicles:
        if type(vehicle) is IDMVehicle:
            vehicle.__class__ = FastIDMVehicle
        if isinstance(vehicle, FastIDMVehicle):
            vehicle.prepare_fast()
    return True


__all__ = ["DOT_FLAVOUR", "FastIDMVehicle", "FastRoad", "install", "lane_coords_function"]
