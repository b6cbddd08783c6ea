"""Fast traffic: highway-env's ``Road`` and ``IDMVehicle`` hot paths, bit for bit, in less time.

A drive spends nearly all its time in highway-env's per-step Python: every vehicle's
IDM/MOBIL decision asks the road for its neighbours, which projects every other vehicle
onto the lane (O(N²) lane projections per simulation step), and its scalar maths goes
through numpy calls on 0-d and 2-element arrays (an ``np.clip`` of a float costs ~2 µs).
:class:`FastRoad` and :class:`FastIDMVehicle` compute exactly what ``Road`` and
``IDMVehicle`` compute, by five means only (docs/sensors.md, 'Fast traffic'):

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
5. **No call that provably does nothing or repeats** (:class:`LaneFacts`' per-lane
   constants; ``change_lane_policy`` only when due; no rear-vehicle search for the IDM,
   which ignores it; MOBIL's own-lane terms once per decision; no ``handle_collisions``
   for a pair certainly apart, :func:`_apart`).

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
    # Components 0 and ±1 make every product exact: then both dot forms are the plain one,
    # written out here (the same operations as _plain_dot2, without two calls).
    if all(v in (0.0, 1.0, -1.0) for v in (u0, u1, n0, n1)):

        def exact_coords(x: float, y: float) -> Coords:
            d0 = x - s0
            d1 = y - s1
            return 0.0 + ((0.0 + d0 * u0) + d1 * u1), 0.0 + ((0.0 + d0 * n0) + d1 * n1)

        return exact_coords

    def coords(x: float, y: float) -> Coords:
        d0 = x - s0
        d1 = y - s1
        return _dot2(d0, d1, u0, u1), _dot2(d0, d1, n0, n1)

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
_power = np.power
_arcsin = np.arcsin
_arctan = np.arctan
_tan = np.tan
_sin = np.sin
_cos = np.cos
_QUARTER_PI = _PI / 4
_MINUS_QUARTER_PI = -_PI / 4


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


class LaneFacts:
    """A lane's constants that the per-step loops read, taken once per reset (the network
    is fixed by then): the very values highway-env derives from the lane's attributes on
    every call, or None where the lane's class computes them its own way."""

    __slots__ = ("end_s", "half_width", "heading", "high", "lane", "length", "low")

    def __init__(self, lane: AbstractLane) -> None:
        kind = type(lane)
        self.lane = lane
        #: ``lane.length`` (as a float: the same number, cheaper arithmetic).
        self.length = float(lane.length)
        #: ``heading_at(s)`` for every s: a StraightLane's one heading; else None.
        self.heading = float(lane.heading) if kind is StraightLane else None
        #: ``after_end``'s threshold ``length − VEHICLE_LENGTH / 2``, if it is AbstractLane's.
        self.end_s: Any = None
        if kind.after_end is AbstractLane.after_end:
            self.end_s = lane.length - lane.VEHICLE_LENGTH / 2
        #: ``on_lane(margin=1)``'s limits, |lateral| ≤ width / 2 + 1 and low ≤ s < high, for
        #: the known lane classes (a constant ``width_at``) that keep AbstractLane's on_lane.
        self.half_width: Any = None
        self.low = self.high = 0.0
        if kind in _KNOWN_LANES and _plain_on_lane(lane):
            self.half_width = lane.width / 2 + 1
            self.low = -lane.VEHICLE_LENGTH
            self.high = lane.length + lane.VEHICLE_LENGTH


# --------------------------------------------------------------------------- the road


class FastRoad(Road):
    """``Road`` with memoised lane projections and neighbour lists (module doc, point 1).

    ``act`` and ``step`` do what ``Road``'s do, in the same order; ``neighbour_vehicles``
    finds the same vehicles. The memo lives only while ``act`` runs; any call outside it
    (an observation, the ego's start-up) is computed afresh.
    """

    _in_act: bool = False
    _lane_table: list[tuple[LaneIndex, AbstractLane, Any, Any, LaneFacts]] | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.prepare_fast()

    def prepare_fast(self) -> None:
        """Build the lane table (the network is fixed once an env is reset) and empty
        the memos."""
        self._lanes: dict[Any, AbstractLane] = {}
        self._coords_fn: dict[AbstractLane, Callable[[float, float], Coords]] = {}
        self._facts: dict[AbstractLane, LaneFacts] = {}
        self._facts_at: dict[Any, LaneFacts] = {}
        table = []
        graph = self.network.graph if self.network is not None else {}
        for _from, to_dict in graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    fn, bound = self.coords_function(lane), lane_bound_function(lane)
                    table.append(((_from, _to, _id), lane, fn, bound, self.facts(lane)))
        # The closest-lane search in graph order, as RoadNetwork.get_closest_lane_index
        # does it; only over lane classes whose distance the fast search repeats exactly.
        exact = all(type(entry[1]) in _KNOWN_LANES for entry in table)
        self._lane_table = table if exact and table else None
        self._lane_position = {entry[1]: k for k, entry in enumerate(table)}
        self._offsets: dict[tuple[Any, bool], list[tuple[AbstractLane, Any]]] = {}
        self._reaches: dict[AbstractLane, tuple[Any, float]] = {}
        self._other_coords: dict[int, dict[AbstractLane, Coords]] = {}
        self._entries: dict[Any, tuple[AbstractLane, list[tuple[RoadObject, float]]]] = {}
        self._search: dict[Any, list[tuple[Any, ...]]] = {}
        self._in_act = False

    #: The memos and tables that prepare_fast builds (not pickled: they hold closures).
    _MEMOS = (
        "_lanes",
        "_coords_fn",
        "_facts",
        "_facts_at",
        "_lane_table",
        "_lane_position",
        "_offsets",
        "_reaches",
        "_other_coords",
        "_entries",
        "_search",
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

    def facts(self, lane: AbstractLane) -> LaneFacts:
        """The lane's :class:`LaneFacts`, memoised."""
        found = self._facts.get(lane)
        if found is None:
            found = self._facts[lane] = LaneFacts(lane)
        return found

    def facts_at(self, index: Any) -> LaneFacts:
        """The :class:`LaneFacts` of ``network.get_lane(index)``, memoised by index."""
        found = self._facts_at.get(index)
        if found is None:
            found = self._facts_at[index] = self.facts(self.lane(index))
        return found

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
        cache = getattr(obj, "_lane_coords", None)
        if cache is None:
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
        own first tests (neither object checks collisions, or their spheres are certainly
        apart: :func:`_apart`); the others run in the same order."""
        for vehicle in self.vehicles:
            vehicle.step(dt)
        stock = RoadObject.handle_collisions
        vehicles, objects = self.vehicles, self.objects
        for i, vehicle in enumerate(vehicles):
            kind = type(vehicle)
            if kind.handle_collisions is not stock:
                for other in vehicles[i + 1 :]:
                    vehicle.handle_collisions(other, dt)
                for other in objects:
                    vehicle.handle_collisions(other, dt)
            elif not vehicle.check_collisions:
                for other in vehicles[i + 1 :]:
                    if other.check_collisions:
                        vehicle.handle_collisions(other, dt)
                for other in objects:
                    if other.check_collisions:
                        vehicle.handle_collisions(other, dt)
            elif kind._is_colliding is FastIDMVehicle._is_colliding and vehicle.collidable:
                # handle_collisions(other) of a vehicle that checks: it returns at once if
                # `other` is not collidable, and after the spherical pre-check if apart.
                x, y = vehicle.position.tolist()
                diagonal, travel = vehicle.diagonal, vehicle.speed * dt
                for other in vehicles[i + 1 :]:
                    if other.collidable and _apart(x, y, diagonal, travel, other):
                        continue
                    vehicle.handle_collisions(other, dt)
                for other in objects:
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

    def _lane_entries(
        self, lane_index: LaneIndex
    ) -> tuple[AbstractLane, list[tuple[RoadObject, float]]]:
        """The lane at ``lane_index`` and every vehicle and object ``neighbour_vehicles``
        would consider on it, in road order, with its longitudinal coordinate in the lane's
        frame (the first search lane it is on wins, as in highway-env). A vehicle whose
        distance bound (:func:`lane_bound_function`) exceeds what ``on_lane`` allows is
        not on the lane, and is not projected onto it."""
        found = self._entries.get(lane_index)
        if found is not None:
            return found
        lane = self.lane(lane_index)
        key = (lane_index, self.neighbour_vehicles_connected_lanes)
        search = self._search.get(key)
        if search is None:
            search = self._search[key] = [
                (search_lane, offset, *self._reach(search_lane), *self._on_lane_limits(search_lane))
                for search_lane, offset in self._search_lanes(lane_index, lane)
            ]
        entries = []
        for v in self.vehicles + self.objects:
            landmark = _IS_LANDMARK.get(v.__class__)
            if landmark is None:
                landmark = _is_landmark(v)
            if landmark:
                continue
            cache = getattr(v, "_lane_coords", None)
            if cache is None:
                cache = self._cache_of(v)
            here, finite = None, False
            for search_lane, offset, bound, reach, half_width, low, high in search:
                found = cache.get(search_lane)
                if found is None:
                    if here is None:
                        here = v.position.tolist()
                        finite = abs(here[0]) < _HUGE and abs(here[1]) < _HUGE
                    if bound is not None and finite and bound(*here) > reach:
                        continue
                    found = cache[search_lane] = self.coords_function(search_lane)(*here)
                s_v, lat_v = found
                if half_width is not None:  # on_lane(margin=1), written out
                    if not (abs(lat_v) <= half_width and low <= s_v < high):
                        continue
                elif not _on_lane(search_lane, v.position, s_v, lat_v, 1):
                    continue
                entries.append((v, s_v + offset))
                break
        found = self._entries[lane_index] = (lane, entries)
        return found

    def _on_lane_limits(self, lane: AbstractLane) -> tuple[Any, float, float]:
        """``LaneFacts``' limits of ``on_lane(margin=1)``: (half width + 1, low, high)."""
        facts = self.facts(lane)
        return facts.half_width, facts.low, facts.high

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
        found = self._entries.get(lane_index)
        lane, entries = found if found is not None else self._lane_entries(lane_index)
        s = self.coords(lane, vehicle)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v, s_v in entries:
            if v is vehicle:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        return v_front, v_rear

    def front_vehicle(self, vehicle: Any, lane_index: LaneIndex | None = None) -> Any:
        """``neighbour_vehicles(vehicle, lane_index)[0]``: the IDM in ``act`` reads only
        the front vehicle, so the rear one is not searched for."""
        lane_index = lane_index or vehicle.lane_index
        if not self._in_act or not lane_index or lane_index[2] is None:
            return self.neighbour_vehicles(vehicle, lane_index)[0]
        found = self._entries.get(lane_index)
        lane, entries = found if found is not None else self._lane_entries(lane_index)
        s = self.coords(lane, vehicle)[0]
        s_front = v_front = None
        for v, s_v in entries:
            if s <= s_v and (s_front is None or s_v <= s_front) and v is not vehicle:
                s_front = s_v
                v_front = v
        return v_front


def _apart(x: float, y: float, diagonal: float, travel: float, other: Any) -> bool:
    """Whether ``_is_colliding``'s spherical pre-check of a vehicle at (x, y) certainly
    finds ``other`` apart: ``norm2(d) > (diagonal + other.diagonal) / 2 + travel``, decided
    on the plain-arithmetic norm (within a few ulps of norm2) with a margin 10⁶ times
    wider. A NaN or infinite distance is never called apart: such pairs, and every pair
    this cannot decide, go through highway-env's check."""
    ox, oy = other.position.tolist()
    dx = ox - x
    dy = oy - y
    distance = math.sqrt(dx * dx + dy * dy)
    reach = (diagonal + other.diagonal) / 2 + travel
    return distance - reach > 1e-9 * (distance + abs(reach)) and distance < _HUGE


# --------------------------------------------------------------------------- the vehicles


def _class_check(base: type) -> tuple[Callable[[Any], bool], dict[type, bool]]:
    """``isinstance(obj, base)`` remembered per class (an ABC's check is slow), and the
    memo itself, for a hot loop that reads it inline."""
    memo: dict[type, bool] = {}

    def check(obj: Any) -> bool:
        kind = type(obj)
        found = memo.get(kind)
        if found is None:
            found = memo[kind] = isinstance(obj, base)
        return found

    return check, memo


_is_vehicle, _ = _class_check(Vehicle)
_is_controlled, _ = _class_check(ControlledVehicle)
_is_landmark, _IS_LANDMARK = _class_check(Landmark)


def _motion(v: Any) -> tuple[Any, Any, Any, Any]:
    """``(*v.direction, *v.velocity)`` as four Python floats: (cos ψ, sin ψ, v cos ψ,
    v sin ψ), the same numbers (the dot product's many operations run ~3× faster on
    floats than on numpy scalars). A fast vehicle keeps them until its heading or speed
    is another object (the memo holds the old ones, so their ids cannot be reused)."""
    if _is_fast(v):
        heading, speed = v.heading, v.speed
        if v._motion_heading is heading and v._motion_speed is speed:
            return v._motion
        c, s = float(_cos(heading)), float(_sin(heading))
        found = v._motion = (c, s, float(speed * c), float(speed * s))
        v._motion_heading, v._motion_speed = heading, speed
        return found
    d0, d1 = v.direction.tolist()
    w0, w1 = v.velocity.tolist()
    return d0, d1, w0, w1


class FastIDMVehicle(IDMVehicle):
    """``IDMVehicle`` whose per-step methods are rewritten with the same arithmetic
    (module doc): ``act``, ``step`` (the kinematic bicycle and the closest-lane search),
    ``acceleration``, ``desired_gap``, ``steering_control``, ``follow_road``,
    ``change_lane_policy``, ``lane_distance_to`` and the collision pre-check. The rare
    branches (``mobil``, the next lane at a lane's end) are highway-env's own code, which
    calls the fast methods. A subclass must not override ``direction`` or ``velocity``
    (the IDM reads them from the heading and speed), and its ``acceleration`` gets no
    ``rear_vehicle`` from ``act`` (highway-env's IDM ignores it)."""

    #: Lane → coordinates at ``_coords_at`` (the position after the last step); None on a
    #: road that is not a :class:`FastRoad`.
    _lane_coords: dict[AbstractLane, Coords] | None = None
    _coords_at: list[float] | None = None
    #: The own lane's MOBIL terms of the decision under way in ``act`` (see ``mobil``).
    _own_lane_terms: dict[str, Any] | None = None
    _motion_heading: Any = None
    _motion_speed: Any = None
    _motion: tuple[Any, Any, Any, Any] = (0.0, 0.0, 0.0, 0.0)
    #: The closest-lane search prunes with bounds on networks of more lanes than this; on
    #: fewer, every lane is computed (and memoised for the act phase) more cheaply.
    PRUNE_ABOVE_LANES = 8

    def prepare_fast(self) -> None:
        """Start with empty memos (called by :func:`install` on every fast vehicle)."""
        self._lane_coords = {} if isinstance(self.road, FastRoad) else None
        self._coords_at = None
        self._motion_heading = self._motion_speed = None

    def _coords(self, lane: AbstractLane, obj: RoadObject) -> Coords:
        road = self.road
        if road.__class__ is FastRoad:
            return road.coords(lane, obj)
        return lane.local_coordinates(obj.position)

    def _own_coords(self, lane: AbstractLane) -> Coords:
        """``lane.local_coordinates(self.position)``, from the act phase's memo if any."""
        road = self.road
        if road.__class__ is FastRoad:
            cache = self._lane_coords
            if road._in_act and cache is not None:
                found = cache.get(lane)
                if found is None:
                    x, y = self.position.tolist()
                    found = cache[lane] = road.coords_function(lane)(x, y)
                return found
            return road.coords(lane, self)
        return lane.local_coordinates(self.position)

    def _facts(self, index: Any) -> LaneFacts:
        """The :class:`LaneFacts` of the lane at ``index``."""
        road = self.road
        if road.__class__ is FastRoad:
            found = road._facts_at.get(index)
            return found if found is not None else road.facts_at(index)
        return LaneFacts(road.network.get_lane(index))

    def _lane(self, index: Any) -> AbstractLane:
        road = self.road
        if road.__class__ is FastRoad:
            return road.lane(index)
        return road.network.get_lane(index)

    # ------------------------------------------------------------------ decisions (act)

    def act(self, action: dict | str | None = None) -> None:
        """``IDMVehicle.act`` (``np.clip`` of floats as min/max): the same calls in the same
        order, less those that provably do nothing (``change_lane_policy`` between its
        decisions, the rear-vehicle search that the IDM ignores)."""
        if self.crashed:
            return
        # Lateral: MOBIL
        self.follow_road()
        terms: dict[str, Any] = {}
        if self.enable_lane_change and (
            self.lane_index != self.target_lane_index or self.timer > self.LANE_CHANGE_DELAY
        ):  # otherwise change_lane_policy returns at once
            self._own_lane_terms = terms
            try:
                self.change_lane_policy()
            finally:
                self._own_lane_terms = None
        limit = self.MAX_STEERING_ANGLE
        steering = min(max(self.steering_control(self.target_lane_index), -limit), limit)
        # Longitudinal: IDM
        road = self.road
        fast = road.__class__ is FastRoad
        lane_index = self.lane_index
        acceleration = terms.get("self_a")  # MOBIL's acceleration(self, own front vehicle)
        if acceleration is None:
            if fast:
                front_vehicle = road.front_vehicle(self, lane_index)
            else:
                front_vehicle = road.neighbour_vehicles(self, lane_index)[0]
            acceleration = self.acceleration(self, front_vehicle)
        target_lane_index = self.target_lane_index
        if lane_index != target_lane_index:
            if fast:
                front_vehicle = road.front_vehicle(self, target_lane_index)
            else:
                front_vehicle = road.neighbour_vehicles(self, target_lane_index)[0]
            acceleration = min(acceleration, self.acceleration(self, front_vehicle))
        acc_max = self.ACC_MAX
        # Vehicle.act stores the (non-empty) action
        self.action = {
            "steering": steering,
            "acceleration": min(max(acceleration, -acc_max), acc_max),
        }

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road`` with the memoised projection."""
        facts = self._facts(self.target_lane_index)
        if facts.end_s is not None:
            end = self._own_coords(facts.lane)[0] > facts.end_s
        else:
            end = facts.lane.after_end(self.position)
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
                longitudinal, lateral = self._own_coords(lane)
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

    def mobil(self, lane_index: LaneIndex) -> bool:
        """``IDMVehicle.mobil``: the same tests on the same accelerations, in the same order.
        Inside ``act`` the own lane's terms (its neighbours and their accelerations, which
        do not depend on the candidate lane) are computed once per decision, for every
        candidate lane, and ``act``'s IDM reuses ``self_a``: positions, speeds and targets
        do not change while a vehicle decides."""
        road = self.road
        # Is the maneuver unsafe for the new following vehicle?
        new_preceding, new_following = road.neighbour_vehicles(self, lane_index)
        new_following_a = self.acceleration(new_following, new_preceding)
        new_following_pred_a = self.acceleration(new_following, self)
        if new_following_pred_a < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
            return False
        # Do I have a planned route for a specific lane which is safe for me to access?
        terms = self._own_lane_terms
        if terms is None:
            terms = {}
        if "old" not in terms:
            terms["old"] = road.neighbour_vehicles(self)
        old_preceding, old_following = terms["old"]
        self_pred_a = self.acceleration(self, new_preceding)
        route = self.route
        if route and route[0][2] is not None:
            target = self.target_lane_index[2]
            wrong_direction = np.sign(lane_index[2] - target) != np.sign(route[0][2] - target)
            if wrong_direction or self_pred_a < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
                return False  # wrong direction, or unsafe braking required
        # Is there an acceleration advantage for me and/or my followers to change lane?
        else:
            if "self_a" not in terms:
                terms["self_a"] = self.acceleration(self, old_preceding)
                terms["old_following_a"] = self.acceleration(old_following, self)
                terms["old_following_pred_a"] = self.acceleration(old_following, old_preceding)
            jerk = (
                self_pred_a
                - terms["self_a"]
                + self.POLITENESS
                * (
                    new_following_pred_a
                    - new_following_a
                    + terms["old_following_pred_a"]
                    - terms["old_following_a"]
                )
            )
            if jerk < self.LANE_CHANGE_MIN_ACC_GAIN:
                return False
        # All clear, let's go!
        return True

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        """``ControlledVehicle.steering_control``, the same operations in the same order
        (a straight lane's heading is one number, wherever it is asked)."""
        facts = self._facts(target_lane_index)
        target_lane = facts.lane
        longitudinal, lateral = self._own_coords(target_lane)
        speed = self.speed
        lane_future_heading = facts.heading
        if lane_future_heading is None:
            lane_future_heading = target_lane.heading_at(longitudinal + speed * self.TAU_PURSUIT)
        # Lateral position control
        lateral_speed_command = -self.KP_LATERAL * lateral
        # Lateral speed to heading
        not_zero_speed = speed if abs(speed) > 1e-2 else (1e-2 if speed >= 0 else -1e-2)
        heading_command = _arcsin(min(max(lateral_speed_command / not_zero_speed, -1.0), 1.0))
        heading_ref = lane_future_heading + min(
            max(heading_command, _MINUS_QUARTER_PI), _QUARTER_PI
        )
        # Heading control
        heading_rate_command = self.KP_HEADING * (
            ((heading_ref - self.heading + _PI) % _TWO_PI) - _PI
        )
        # Heading rate to steering angle
        slip_angle = _arcsin(
            min(max(self.LENGTH / 2 / not_zero_speed * heading_rate_command, -1.0), 1.0)
        )
        steering_angle = _arctan(2 * _tan(slip_angle))
        limit = self.MAX_STEERING_ANGLE
        return float(min(max(steering_angle, -limit), limit))

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        """``IDMVehicle.acceleration`` (numpy's power, as highway-env calls it: an integer
        exponent is converted to the float it equals before numpy's float loop runs), with
        ``desired_gap`` written out unless a subclass overrides it."""
        if not ego_vehicle or not _is_vehicle(ego_vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            ego_target_speed = min(max(ego_target_speed, 0), lane.speed_limit)
        if not abs(ego_target_speed) > 1e-2:  # utils.not_zero
            ego_target_speed = 1e-2 if ego_target_speed >= 0 else -1e-2
        comfort = self.COMFORT_ACC_MAX
        speed = ego_vehicle.speed
        acceleration = comfort * (1 - _power(max(speed, 0) / abs(ego_target_speed), self.DELTA))
        if not front_vehicle:
            return acceleration
        d = ego_vehicle.lane_distance_to(front_vehicle)
        if not abs(d) > 1e-2:  # utils.not_zero
            d = 1e-2 if d >= 0 else -1e-2
        if self.__class__.desired_gap is not _FAST_DESIRED_GAP:
            gap = self.desired_gap(ego_vehicle, front_vehicle)
        else:  # desired_gap(ego_vehicle, front_vehicle, projected=True)
            c, s, e0, e1 = _motion(ego_vehicle)
            f0, f1 = _motion(front_vehicle)[2:]
            dv = _dot2(e0 - f0, e1 - f1, c, s)
            ab = -comfort * self.COMFORT_ACC_MIN
            root = math.sqrt(ab) if ab >= 0 else np.sqrt(ab)
            gap = self.DISTANCE_WANTED + speed * self.TIME_WANTED + speed * dv / (2 * root)
        return acceleration - comfort * _power(gap / d, 2.0)

    def desired_gap(
        self, ego_vehicle: Any, front_vehicle: Any = None, projected: bool = True
    ) -> float:
        """``IDMVehicle.desired_gap``; the projected speed difference is numpy's dot."""
        d0 = self.DISTANCE_WANTED
        tau = self.TIME_WANTED
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        speed = ego_vehicle.speed
        if projected:
            c, s, e0, e1 = _motion(ego_vehicle)
            f0, f1 = _motion(front_vehicle)[2:]
            dv = _dot2(e0 - f0, e1 - f1, c, s)
        else:
            dv = speed - front_vehicle.speed
        root = math.sqrt(ab) if ab >= 0 else np.sqrt(ab)
        return d0 + speed * tau + speed * dv / (2 * root)

    def lane_distance_to(self, other: Any, lane: AbstractLane | None = None) -> float:
        """``RoadObject.lane_distance_to`` with the memoised projections."""
        if not other:
            return np.nan
        if not lane:
            assert self.lane is not None
            lane = self.lane
        road = self.road
        if road.__class__ is FastRoad:
            return road.coords(lane, other)[0] - road.coords(lane, self)[0]
        return lane.local_coordinates(other.position)[0] - lane.local_coordinates(self.position)[0]

    # ------------------------------------------------------------------ dynamics (step)

    def step(self, dt: float) -> None:
        """``IDMVehicle.step`` and ``Vehicle.step``: ``clip_actions`` (written out unless a
        subclass overrides it) and the kinematic bicycle on floats."""
        self.timer += dt
        action = self.action
        speed = self.speed
        if self.__class__.clip_actions is not _STOCK_CLIP_ACTIONS:
            self.clip_actions()
            action = self.action
            steering, acceleration = action["steering"], action["acceleration"]
        else:  # Vehicle.clip_actions
            if self.crashed:
                action["steering"] = 0
                action["acceleration"] = -1.0 * speed
            steering = action["steering"] = float(action["steering"])
            acceleration = float(action["acceleration"])
            if speed > self.MAX_SPEED:
                acceleration = min(acceleration, 1.0 * (self.MAX_SPEED - speed))
            elif speed < self.MIN_SPEED:
                acceleration = max(acceleration, 1.0 * (self.MIN_SPEED - speed))
            action["acceleration"] = acceleration
        beta = _arctan(1 / 2 * _tan(steering))
        heading = self.heading
        # Vehicle.step: position += (speed * [cos, sin](heading + beta)) * dt
        position = self.position
        x, y = position.tolist()
        position[0] = x + speed * _cos(heading + beta) * dt
        position[1] = y + speed * _sin(heading + beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading = heading + speed * _sin(beta) / (self.LENGTH / 2) * dt
        self.speed = speed + acceleration * dt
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

    def _lane_distance(self, facts: LaneFacts, s: float, r: float) -> Any:
        """``lane.distance_with_heading`` (weight 1) from the lane's coordinates (s, r)."""
        lane_heading = facts.heading
        if lane_heading is None:
            lane_heading = facts.lane.heading_at(s)
        angle = abs(((self.heading - lane_heading + _PI) % _TWO_PI) - _PI)  # wrap_to_pi
        over, under = s - facts.length, 0 - s  # max(x, 0): x unless 0 > x
        return abs(r) + (0 if over < 0 else over) + (0 if under < 0 else under) + 1.0 * angle

    def _closest_lane(
        self, table: list[Any], first: int, x: float, y: float, coords: dict[AbstractLane, Coords]
    ) -> tuple[LaneIndex, AbstractLane] | None:
        """The pruned search; None if a distance is NaN (then only graph order decides)."""
        index, lane, fn, _, facts = table[first]
        s, r = coords[lane] = fn(x, y)
        best_distance = self._lane_distance(facts, s, r)
        best, best_position = (index, lane), first
        for position, (index, lane, fn, bound, facts) in enumerate(table):
            if position == first or (bound is not None and bound(x, y) > best_distance):
                continue
            s, r = coords[lane] = fn(x, y)
            distance = self._lane_distance(facts, s, r)
            if distance < best_distance or (distance == best_distance and position < best_position):
                best, best_distance, best_position = (index, lane), distance, position
            elif distance != distance:
                return None
        return None if best_distance != best_distance else best

    def _closest_lane_in_order(
        self, table: list[Any], x: float, y: float, coords: dict[AbstractLane, Coords]
    ) -> tuple[LaneIndex, AbstractLane]:
        """Every lane in graph order: the first minimum, or the first NaN (np.argmin).
        ``_lane_distance`` is written out: this runs for every car after every step."""
        best = best_distance = None
        heading = float(self.heading)  # the same number; float arithmetic is cheaper
        for index, lane, fn, _, facts in table:
            s, r = coords[lane] = fn(x, y)
            lane_heading = facts.heading
            if lane_heading is None:
                lane_heading = lane.heading_at(s)
            angle = abs(((heading - lane_heading + _PI) % _TWO_PI) - _PI)
            over, under = s - facts.length, 0 - s
            distance = (
                abs(r) + (0 if over < 0 else over) + (0 if under < 0 else under) + 1.0 * angle
            )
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


_is_fast, _ = _class_check(FastIDMVehicle)


_STOCK_CLIP_ACTIONS = Vehicle.clip_actions
_FAST_DESIRED_GAP = FastIDMVehicle.desired_gap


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


__all__ = [
    "DOT_FLAVOUR",
    "FastIDMVehicle",
    "FastRoad",
    "LaneFacts",
    "install",
    "lane_coords_function",
]
