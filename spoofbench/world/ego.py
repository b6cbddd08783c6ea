"""The ego vehicle: highway-env's IDM + MOBIL driver with the spec's ``[ego]`` habits.

A detector benchmark needs an ego that drives like a person: it keeps its lane, follows
traffic, changes lanes and speed and takes curves. A learned or scripted policy would be
one more thing to validate, so the ego is highway-env's own IDM + MOBIL driver
(:class:`EgoVehicle`, a subclass of ``IDMVehicle``) with the parameters of the spec's
``[ego]`` table. highway-env's driver is tuned for RL traffic, not for IMU truth, so the
ego adds what a plausible trajectory needs: softer lateral control (lane changes over
~5 s instead of ~1 s, which at default gains reach 2 rad/s of yaw rate), a
lateral-acceleration limit, slowing for curves and lane corners, giving way at roundabout
entries (``yield_at``), brakes that stop rather than reverse, and no phantom braking for
the far-away "leaders" that highway-env's lane projection invents on curved roads.

The habits are a mixin (:class:`EgoHabits`) over one of two bases: :class:`EgoVehicle`,
the ego drives use, stands on :class:`~spoofbench.world.traffic.FastIDMVehicle`;
:class:`ReferenceEgoVehicle` stands on highway-env's own ``IDMVehicle``, the reference the
fast class is tested bit-identical to (``tests/test_fast_traffic.py``).

How the ego is put on the road and stepped is :mod:`spoofbench.world.drive`'s job.

**Closed loop** (:mod:`spoofbench.closed_loop`, docs/closed-loop.md): after
:meth:`EgoHabits.close_loop` the ego's path following (``steering_control``, and
``follow_road``, which picks the next lane to follow from where the car is) reads an
:class:`EstimatedPose` that the loop sets once per sensor frame, never the simulator's
position and heading; between frames (1 Hz GNSS) the pose is dead-reckoned with the
ego's own steering commands and the measured speed. Lane changes are off: FusionRipper's
setting is lane keeping, and a lateral error is then a deviation from one lane centre.
Longitudinal control (IDM gaps, curve speed, giving way) still reads the simulator, as
radar would. Open loop (``pose is None``) runs highway-env's code unchanged, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.vehicle.behavior import IDMVehicle

from spoofbench.world.traffic import FastIDMVehicle, norm2


@dataclass(frozen=True)
class EstimatedPose:
    """What a closed-loop ego believes about itself at one sensor frame: position (east,
    north) [m], heading [rad], and the measured (wheel) speed [m/s] it steers and
    dead-reckons with until the next frame."""

    e: float
    n: float
    heading: float
    speed: float


class EgoHabits:
    """highway-env's IDM + MOBIL driver with the ``[ego]`` parameters, plus a few habits
    (a mixin: it goes before an ``IDMVehicle`` class in the bases).

    * **Curve speed**: the desired speed is capped at √(a_lat / κ) for the sharpest
      curvature κ within a few seconds ahead, so the ego slows before curves instead of
      taking them at the IDM speed (highway-env's racetrack asks ~7 m/s² otherwise); a
      corner where two lanes meet at an angle counts as a short curve.
    * **Smooth steering**: lateral acceleration never exceeds ``lateral_accel_max``.
    * **No phantom braking** for "leaders" that lane projection invents on curves.
    * **Give way**: approaching the end of a road listed in ``yield_at`` (a roundabout
      entry), it stops at the line while a vehicle on another road into the same node
      would arrive within ``yield_gap_s`` of it; IDM alone never yields.
    """

    #: How much farther [m] a leader may be in a straight line than its lane gap says
    #: (lateral offset of a neighbouring lane); beyond that it is a projection artefact.
    LEADER_SLACK_M = 6.0
    #: Free-road deceleration [m/s²] when the ego is above the speed it wants.
    EASE_OFF_ACCEL = 1.5
    #: Preview horizon for the curve speed, and its sampling step along the lanes.
    CURVE_PREVIEW_S = 4.0
    CURVE_STEP_M = 2.0
    #: A corner where two lanes meet at an angle counts as a curve of this length [m].
    CORNER_LENGTH_M = 5.0
    #: Where the ego stops to give way: this far [m] before the end of its road, so it
    #: stays clear of the traffic it yields to (half-way past it, it is committed); a
    #: vehicle that reaches the node this much [s] before the ego is no conflict; a yield
    #: decision holds this long [s]; traffic up to this far [m] from the node is watched,
    #: unless it stands still [m/s] or its route turns off before the node.
    STOP_LINE_SETBACK_M = 6.0
    STOP_LINE_JAM_M = 1.0
    PASSED_S = 1.5
    YIELD_HOLD_S = 1.0
    YIELD_LOOKBACK_M = 80.0
    STANDING_MPS = 0.5

    #: The pose the ego steers by in closed loop (:meth:`close_loop`); None in open loop,
    #: where highway-env's controller reads the true position and heading.
    pose: EstimatedPose | None = None
    #: :attr:`pose` dead-reckoned to now, ``(e, n, heading)`` (see :meth:`pose_now`).
    _reckoned: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def configure(self, ego: dict[str, Any], desired_speed: float) -> EgoHabits:
        self.desired_speed = desired_speed
        self.POLITENESS = ego["politeness"]
        self.enable_lane_change = ego["lane_change"]
        self.LANE_CHANGE_MIN_ACC_GAIN = ego["lane_change_min_gain"]
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = ego["lane_change_max_braking"]
        self.LANE_CHANGE_DELAY = ego["lane_change_delay_s"]
        self.TIME_WANTED = ego["time_wanted_s"]
        self.DISTANCE_WANTED = ego["distance_wanted_m"]
        self.COMFORT_ACC_MAX = ego["comfort_accel"]
        self.COMFORT_ACC_MIN = -ego["comfort_decel"]
        self.KP_LATERAL = 1.0 / ego["lateral_tau_s"]
        self.KP_HEADING = 1.0 / ego["heading_tau_s"]
        self.TAU_PURSUIT = ego["heading_tau_s"]
        self.curve_accel = ego["curve_accel"]
        self.lateral_accel_max = ego["lateral_accel_max"]
        self.yield_at = {tuple(road) for road in ego["yield_at"]}
        self.yield_gap_s = ego["yield_gap_s"]
        self.yield_hold = 0.0
        self._feeder_cache: dict[tuple[str, str], dict[tuple[str, str], float]] = {}
        return self

    def close_loop(self) -> None:
        """Keep the current lane and steer by :meth:`set_pose` from now on (call before
        the first step, then set a pose every sensor frame)."""
        self.enable_lane_change = False

    def set_pose(self, pose: EstimatedPose) -> None:
        """The fused estimate of this sensor frame; the path following reads it."""
        self.pose = pose
        self._reckoned = (pose.e, pose.n, pose.heading)

    def pose_now(self) -> tuple[float, float, float]:
        """``(e, n, heading)``: :attr:`pose`, dead-reckoned over the simulation steps since
        its frame as high-rate odometry does, through the kinematic bicycle with the ego's
        own steering commands and the frame's measured speed (:meth:`step`)."""
        return self._reckoned

    def _dead_reckon(self, dt: float) -> None:
        e, n, heading = self._reckoned
        speed = self.pose.speed
        beta = math.atan(0.5 * math.tan(float(self.action["steering"])))
        course = heading + beta
        self._reckoned = (
            e + speed * math.cos(course) * dt,
            n + speed * math.sin(course) * dt,
            heading + speed * math.sin(beta) / (self.LENGTH / 2) * dt,
        )

    def settle_speed(self) -> None:
        """Start at the fastest speed up to the desired one at which the leader asks for
        no more than gentle braking, so a drive does not open with an emergency stop."""
        front, _ = self.road.neighbour_vehicles(self, self.lane_index)
        self.target_speed = self.desired_speed
        for speed in np.linspace(self.desired_speed, 0.0, 41):
            self.speed = float(speed)
            if self.acceleration(self, front) >= -self.EASE_OFF_ACCEL:
                return

    def act(self, action: dict | str | None = None) -> None:
        if self.crashed:
            return
        # IDM brakes hard when well above its target speed (-6 m/s² at 1.4×); a driver who
        # wants to go slower eases off, so the target it sees is at most a step below.
        wanted = min(self.desired_speed, self._curve_speed())
        self.target_speed = max(
            wanted,
            self.speed / (1 + self.EASE_OFF_ACCEL / self.COMFORT_ACC_MAX) ** (1 / self.DELTA),
        )
        super().act(action)
        if self.lane_index[:2] not in self.yield_at:
            return
        lane = self.road.network.get_lane(self.lane_index)
        to_node = max(lane.length - lane.local_coordinates(self.position)[0], 0.0)
        to_line = to_node - self.LENGTH / 2 - self.STOP_LINE_SETBACK_M
        if to_line > -self.STOP_LINE_SETBACK_M / 2 and self._must_yield(to_node):
            self.yield_hold = self.YIELD_HOLD_S
        if self.yield_hold > 0:
            self.action["acceleration"] = float(
                np.clip(
                    min(self.action["acceleration"], self._stop_line_accel(to_line)),
                    -self.ACC_MAX,
                    self.ACC_MAX,
                )
            )

    def step(self, dt: float) -> None:
        if self.pose is not None:
            self._dead_reckon(dt)
        self.yield_hold = max(self.yield_hold - dt, 0.0)
        if not self.crashed and self.speed >= 0:  # brakes stop a car; they do not reverse it
            self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)
        super().step(dt)

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        """IDM, ignoring a "leader" whose lane gap contradicts where it actually is.

        highway-env finds leaders by projecting vehicles onto the follower's lane and the
        lanes after it; on curved lanes that projection can put a vehicle 40 m away at a
        5 m (or negative) gap, and IDM then brakes at full force for nothing. A real
        leader is never farther away in a straight line than along the road.
        """
        if front_vehicle is not None and ego_vehicle is not None:
            gap = ego_vehicle.lane_distance_to(front_vehicle)
            (x, y), (fx, fy) = ego_vehicle.position.tolist(), front_vehicle.position.tolist()
            distance = norm2(fx - x, fy - y)  # np.linalg.norm's value (traffic module doc)
            if gap <= 0 or distance > gap + self.LEADER_SLACK_M:
                front_vehicle = None
        return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)

    def steering_control(self, target_lane_index: tuple[str, str, int]) -> float:
        """IDM's lane-following steering, limited to ``lateral_accel_max``.

        highway-env's roads have corners where lanes meet (roundabout entries and exits);
        unlimited, the controller turns through them at over 1 rad/s. In closed loop the
        same law reads the estimated pose (:meth:`_steer_by_pose`).
        """
        if self.pose is None:
            steering = super().steering_control(target_lane_index)
            speed = max(abs(self.speed), 1e-3)
        else:
            steering = self._steer_by_pose(target_lane_index)
            speed = max(abs(self.pose.speed), 1e-3)
        sin_beta = self.lateral_accel_max * self.LENGTH / (2 * speed * speed)  # a = v² sinβ/(L/2)
        if sin_beta >= 1:
            return steering
        limit = math.atan(2 * math.tan(math.asin(sin_beta)))
        return float(min(max(steering, -limit), limit))  # np.clip's value

    def _steer_by_pose(self, target_lane_index: tuple[str, str, int]) -> float:
        """highway-env's ``ControlledVehicle.steering_control`` with :meth:`pose_now` and
        the measured speed in place of the true position, heading and speed: lateral P
        control to a heading reference that looks ``TAU_PURSUIT`` ahead along the lane,
        heading P control to a yaw rate, the kinematic bicycle's steering angle for it."""
        e, n, heading = self.pose_now()
        lane = self.road.network.get_lane(target_lane_index)
        longitudinal, lateral = lane.local_coordinates(np.array([e, n]))
        measured = self.pose.speed  # the wheel speed, not the simulator's
        speed = measured if abs(measured) > 1e-2 else 1e-2  # highway-env's not_zero
        future_heading = lane.heading_at(longitudinal + measured * self.TAU_PURSUIT)
        heading_command = math.asin(min(max(-self.KP_LATERAL * lateral / speed, -1.0), 1.0))
        heading_ref = future_heading + min(max(heading_command, -math.pi / 4), math.pi / 4)
        rate_command = self.KP_HEADING * _wrap_angle(heading_ref - heading)
        slip = math.asin(min(max(self.LENGTH / 2 / speed * rate_command, -1.0), 1.0))
        limit = self.MAX_STEERING_ANGLE
        return min(max(math.atan(2 * math.tan(slip)), -limit), limit)

    def follow_road(self) -> None:
        """highway-env's: at the end of the lane it follows, take the next one on the
        route. In closed loop "the end" is where the estimated pose says the car is."""
        if self.pose is None:
            super().follow_road()
            return
        e, n, _ = self.pose_now()
        position = np.array([e, n])
        network = self.road.network
        if network.get_lane(self.target_lane_index).after_end(position):
            self.target_lane_index = network.next_lane(
                self.target_lane_index,
                route=self.route,
                position=position,
                np_random=self.road.np_random,
            )

    def _curve_speed(self) -> float:
        """√(a_lat / κ_max) over the lanes the ego will drive in the next few seconds."""
        network = self.road.network
        index, route = self.target_lane_index, list(self.route or [])
        lane = network.get_lane(index)
        s = max(lane.local_coordinates(self.position)[0], 0.0)
        remaining = max(self.speed, self.desired_speed) * self.CURVE_PREVIEW_S
        kappa = 0.0
        for _ in range(4):  # a few lanes ahead at most
            end = min(lane.length, s + remaining)
            # A straight lane's heading is one number: its samples add 0 to kappa.
            samples = [] if type(lane) is StraightLane else np.arange(s, end, self.CURVE_STEP_M)
            if len(samples) > 1:
                headings = np.unwrap([lane.heading_at(x) for x in samples])
                kappa = max(kappa, float(np.max(np.abs(np.diff(headings)))) / self.CURVE_STEP_M)
            remaining -= max(end - s, 0.0)
            following = network.next_lane(
                index, route=route, position=lane.position(lane.length, 0.0)
            )
            if remaining <= 0 or following == index:
                break
            after = network.get_lane(following)
            corner = abs(_wrap_angle(after.heading_at(0.0) - lane.heading_at(lane.length)))
            kappa = max(kappa, corner / self.CORNER_LENGTH_M)
            index, lane, s = following, after, 0.0
        return math.sqrt(self.curve_accel / kappa) if kappa > 1e-6 else math.inf

    def _must_yield(self, to_node: float) -> bool:
        """Whether a vehicle on another road into the node ahead would arrive with the ego."""
        start, node = self.lane_index[:2]
        speed, accel = max(self.speed, 0.0), self.COMFORT_ACC_MAX  # time to the node if it goes
        t_ego = (math.sqrt(speed * speed + 2 * accel * to_node) - speed) / accel
        feeders = self._feeders(start, node)
        for vehicle in self.road.vehicles:
            extra = feeders.get(vehicle.lane_index[:2]) if vehicle is not self else None
            if extra is None or vehicle.speed < self.STANDING_MPS:
                continue
            route = getattr(vehicle, "route", None)
            if route and all(node not in road[:2] for road in route):
                continue  # it turns off before the node
            other = vehicle.lane
            distance = other.length - other.local_coordinates(vehicle.position)[0] + extra
            t_other = distance / max(vehicle.speed, 1.0)
            if t_ego - self.PASSED_S < t_other < t_ego + self.yield_gap_s:
                return True
        return False

    def _feeders(self, start: str, node: str) -> dict[tuple[str, str], float]:
        """Roads into ``node`` other than ``start -> node``, with the distance from their end
        to the node, searched backwards until traffic there could not reach it in time."""
        if (start, node) in self._feeder_cache:
            return self._feeder_cache[(start, node)]
        graph = self.road.network.graph
        feeders: dict[tuple[str, str], float] = {}
        frontier = [(node, 0.0)]
        while frontier:
            end, extra = frontier.pop()
            for before in graph:
                road = (before, end)
                if end in graph[before] and road != (start, node) and road not in feeders:
                    feeders[road] = extra
                    length = graph[before][end][0].length
                    if extra + length < self.YIELD_LOOKBACK_M:
                        frontier.append((before, extra + length))
        self._feeder_cache[(start, node)] = feeders
        return feeders

    def _stop_line_accel(self, to_line: float) -> float:
        """IDM acceleration towards a standing obstacle at the give-way line."""
        gap = max(to_line + self.STOP_LINE_JAM_M, 0.1)
        speed = max(self.speed, 0.0)
        # No time headway: a line does not move, stopping distance is all that matters.
        wanted = self.STOP_LINE_JAM_M + speed * speed / (
            2 * math.sqrt(-self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN)
        )
        free = 1 - (speed / max(self.target_speed, 0.1)) ** self.DELTA
        return self.COMFORT_ACC_MAX * (free - (wanted / gap) ** 2)


class EgoVehicle(EgoHabits, FastIDMVehicle):
    """The ego drives use: the habits on the fast, bit-identical IDM vehicle."""


class ReferenceEgoVehicle(EgoHabits, IDMVehicle):
    """The same ego on highway-env's own ``IDMVehicle``: the reference for the fast one."""


def _wrap_angle(angle: float) -> float:
    """Wrap to (−π, π]."""
    return angle - 2 * math.pi * math.ceil((angle - math.pi) / (2 * math.pi))
