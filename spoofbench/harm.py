"""Harm times: when an attack's spoofed fix becomes dangerous, from the truth columns alone.

A detection rate says little unless it says *in time for what*. FusionRipper (Shen et al.,
USENIX Security 2020) measures harm as the lateral deviation of the victim's position
estimate: at :data:`OFF_ROAD_M` a highway car starts to leave its lane, at
:data:`WRONG_WAY_M` a local-road car reaches the wrong way. :func:`harm_times` gives, per
episode, the first frame time at which each happens, and the first at which the spoofed
fix leaves the lane the true car is in (highway-env's lane geometry, the truth columns
``lane_lateral``, ``lane_width`` and ``lane_heading``; see docs/ARCHITECTURE.md, 'Truth
columns').

**The spoofed fix is truth + the attack's offset** (``offset_e``, ``offset_n``), not the
reported GNSS position. Harm is what the attack does: the GNSS noise is there with or
without an attack, a fusion filter averages it away, and what pulls the victim's estimate
off the road is the offset the spoofer adds. Taken this way the harm times depend only on
the traffic and the attack, so they are the same for every sensor seed and profile, and a
detector's "alarmed before harm" is measured against a fixed deadline.

Everything here is vectorised over the rows of one episode and reads only truth columns;
it is for scoring, never for a detector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

#: Lateral deviation (m) at which a highway car starts to leave its lane (FusionRipper).
OFF_ROAD_M = 0.895
#: Lateral deviation (m) at which a local-road car reaches the wrong way (FusionRipper).
WRONG_WAY_M = 2.405
#: Truth columns the lane test needs; data without them (AV-GPS) has no lane exit.
LANE_COLUMNS: tuple[str, ...] = ("lane_lateral", "lane_width", "lane_heading")
#: Truth column of a closed-loop episode: the real car's signed offset from the centre-line
#: of the lane it keeps (spoofbench.closed_loop); ``lane_lateral`` stands in without it.
KEPT_LATERAL = "kept_lateral"


@dataclass(frozen=True)
class HarmTimes:
    """First frame time ``t`` (s) of each harm in one episode; NaN when it never happens.

    ``off_road_s`` and ``wrong_way_s``: the offset's norm reaches :data:`OFF_ROAD_M` /
    :data:`WRONG_WAY_M`. ``lane_exit_s``: the spoofed fix lies outside the lane the true
    car is in (NaN without lane columns).
    """

    off_road_s: float
    lane_exit_s: float
    wrong_way_s: float


def _first_time(t: np.ndarray, hit: np.ndarray) -> float:
    """``t`` of the first True row of ``hit``, NaN when there is none."""
    idx = np.flatnonzero(hit)
    return float(t[idx[0]]) if len(idx) else math.nan


def lane_exit_mask(frame: pd.DataFrame) -> np.ndarray:
    """Rows on which the spoofed fix is outside the true car's lane while the car is in it.

    The lane is the one highway-env assigns the true car on that row (its closest lane),
    so a real lane change moves ``lane_lateral`` too: from near ±w/2 of the old lane it
    jumps to ∓w/2 of the new one. The spoofed fix's signed lateral offset from that lane's
    centre is ``lane_lateral + offset · n`` with the lane's left normal
    n = (−sin θ, cos θ); it has left the lane when its magnitude exceeds ``lane_width / 2``.
    Requiring the true car itself to be inside (|lane_lateral| ≤ w/2) makes the mask a
    property of the attack: with no offset it is all False. All False without lane columns.
    """
    n = len(frame)
    if any(c not in frame for c in (*LANE_COLUMNS, "offset_e", "offset_n")):
        return np.zeros(n, dtype=bool)
    lateral = frame["lane_lateral"].to_numpy(dtype=float)
    half = 0.5 * frame["lane_width"].to_numpy(dtype=float)
    theta = frame["lane_heading"].to_numpy(dtype=float)
    d_e = frame["offset_e"].to_numpy(dtype=float)
    d_n = frame["offset_n"].to_numpy(dtype=float)
    spoofed = lateral - d_e * np.sin(theta) + d_n * np.cos(theta)
    with np.errstate(invalid="ignore"):
        return (np.abs(spoofed) > half) & (np.abs(lateral) <= half)


def harm_times(frame: pd.DataFrame) -> HarmTimes:
    """The first frame time of each harm of one episode's table (see :class:`HarmTimes`).

    Rows are taken in table order and times are the table's ``t``; an episode without
    offset columns never comes to harm (all NaN). A closed-loop episode (one with the
    truth column :data:`KEPT_LATERAL`) comes to harm when the *real car* does: off-road at
    a deviation from its lane's centre of :data:`OFF_ROAD_M`, lane exit when its centre
    leaves the lane (deviation > half the lane width), wrong way at :data:`WRONG_WAY_M`
    (docs/closed-loop.md, 'Harm'): where the car reacts, the offset alone says nothing.
    """
    t = frame["t"].to_numpy(dtype=float)
    if "offset_e" not in frame or "offset_n" not in frame:
        return HarmTimes(math.nan, math.nan, math.nan)
    if KEPT_LATERAL in frame:
        deviation = lateral_deviation(frame)
        with np.errstate(invalid="ignore"):
            exits = (
                deviation > 0.5 * frame["lane_width"].to_numpy(dtype=float)
                if "lane_width" in frame
                else None
            )
            return HarmTimes(
                off_road_s=_first_time(t, deviation >= OFF_ROAD_M),
                lane_exit_s=math.nan if exits is None else _first_time(t, exits),
                wrong_way_s=_first_time(t, deviation >= WRONG_WAY_M),
            )
    norm = np.hypot(
        frame["offset_e"].to_numpy(dtype=float), frame["offset_n"].to_numpy(dtype=float)
    )
    return HarmTimes(
        off_road_s=_first_time(t, norm >= OFF_ROAD_M),
        lane_exit_s=_first_time(t, lane_exit_mask(frame)) if _has_lanes(frame) else math.nan,
        wrong_way_s=_first_time(t, norm >= WRONG_WAY_M),
    )


def _has_lanes(frame: pd.DataFrame) -> bool:
    return all(c in frame for c in LANE_COLUMNS)


# -- closed loop: harm to the real car ------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoopHarm:
    """What a closed-loop attack did to the real car (docs/closed-loop.md, 'Harm').

    Deviation is |kept_lateral| (|lane_lateral| without it): the real car's distance from
    its lane's centre-line. ``lane_departure_s``: first ``t`` it reaches :data:`OFF_ROAD_M`
    (FusionRipper's highway off-road/lane departure); ``wrong_way_s``: :data:`WRONG_WAY_M`
    (its local-road wrong way); ``collision_s``: the ego's first crash; ``onset_s``: the
    first attacked frame (``label`` 1); ``time_to_harm_s``: from onset to the first of lane
    departure and collision; ``peak_deviation_m`` at ``peak_s``. NaN for what never happens.
    """

    onset_s: float
    peak_deviation_m: float
    peak_s: float
    lane_departure_s: float
    wrong_way_s: float
    collision_s: float
    time_to_harm_s: float

    @property
    def harm_s(self) -> float:
        """When the car came to harm: the first of lane departure and collision (NaN if
        neither), the time :attr:`time_to_harm_s` counts to."""
        return _first_harm(self.lane_departure_s, self.collision_s)


def _first_harm(departure_s: float, collision_s: float) -> float:
    """The earlier of two harm times; NaN if neither happened."""
    return float(np.fmin(departure_s, collision_s))


def lateral_deviation(frame: pd.DataFrame) -> np.ndarray:
    """|offset of the real car from its lane's centre-line| per row (see
    :class:`ClosedLoopHarm`); NaN without lane truth (AV-GPS)."""
    column = KEPT_LATERAL if KEPT_LATERAL in frame else "lane_lateral"
    if column not in frame:
        return np.full(len(frame), np.nan)
    return np.abs(frame[column].to_numpy(dtype=float))


def closed_loop_harm(frame: pd.DataFrame) -> ClosedLoopHarm:
    """The :class:`ClosedLoopHarm` of one closed-loop episode's table, from truth alone."""
    t = frame["t"].to_numpy(dtype=float)
    deviation = lateral_deviation(frame)
    label = frame["label"].to_numpy() > 0 if "label" in frame else np.zeros(len(t), dtype=bool)
    onset = _first_time(t, label)
    finite = np.isfinite(deviation)
    if finite.any():
        peak = int(np.argmax(np.where(finite, deviation, -np.inf)))
        peak_m, peak_s = float(deviation[peak]), float(t[peak])
    else:
        peak_m = peak_s = math.nan
    with np.errstate(invalid="ignore"):
        departure = _first_time(t, deviation >= OFF_ROAD_M)
        wrong_way = _first_time(t, deviation >= WRONG_WAY_M)
    crashed = (
        frame["crashed"].to_numpy(dtype=float) > 0
        if "crashed" in frame
        else np.zeros(len(t), dtype=bool)
    )
    collision = _first_time(t, crashed)
    harm = _first_harm(departure, collision)
    return ClosedLoopHarm(
        onset_s=onset,
        peak_deviation_m=peak_m,
        peak_s=peak_s,
        lane_departure_s=departure,
        wrong_way_s=wrong_way,
        collision_s=collision,
        time_to_harm_s=harm - onset,
    )
