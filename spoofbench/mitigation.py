"""What an alarm saves: the attacked closed-loop drives again, the car falling back on alarm.

A closed-loop run (``spoofbench run --closed-loop``, docs/closed-loop.md) drives every
attacked episode once as it is, the car following its spoofed estimate. ``--mitigate
NAME`` drives each again with NAME's alarm, at the threshold the run calibrated for it, as
the loop's monitor and mitigation on: from its first alarm the car falls back to dead
reckoning (plus the lane camera where the profile has one). The bound is driven the same
way where the run scores it: told the attack, it alarms as early as anything can, so its
row is what mitigation can at best save. Every row is measured on the same recipes, so
the drives differ only where an alarm changed the car's estimate.

Per monitor (:data:`MITIGATION_COLUMNS`; docs/closed-loop.md, 'Mitigation in a run'): how
many drives it alarmed in, how many before the unmitigated car's harm (its lane departure
or collision), and then, with mitigation, the drives that still departed their lane or
crashed, the peak deviation from the lane centre, and the harm avoided against the
unmitigated drive of the same recipe.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.closed_loop import ClosedLoopRun, DetectorMonitor
from spoofbench.closed_loop.many import drive_many
from spoofbench.recipes import EpisodeRecipe

#: The row of the drives without mitigation.
NO_MITIGATION = "none"
#: The columns of :func:`mitigation_table`, in order.
MITIGATION_COLUMNS: tuple[str, ...] = (
    "monitor",
    "is_bound",
    "threshold",
    "episodes",
    "alarmed",
    "alarmed_before_harm",
    "lane_departures",
    "collisions",
    "median_peak_deviation_m",
    "max_peak_deviation_m",
    "median_deviation_avoided_m",
    "departures_avoided",
)


@dataclass(frozen=True)
class Mitigator:
    """A calibrated detector to mitigate with: the fitted detector, its run threshold and
    whether it is a bound (shown apart, never ranked)."""

    detector: Any
    threshold: float
    is_bound: bool = False


def _row(
    name: str,
    monitor: Mitigator | None,
    runs: Sequence[ClosedLoopRun],
    unmitigated: Sequence[ClosedLoopRun],
) -> dict[str, Any]:
    peaks = np.array([r.harm.peak_deviation_m for r in runs], dtype=float)
    base = np.array([r.harm.peak_deviation_m for r in unmitigated], dtype=float)
    departed = [not math.isnan(r.harm.lane_departure_s) for r in runs]
    departed_before = [not math.isnan(r.harm.lane_departure_s) for r in unmitigated]
    alarms = [r.first_alarm_s if monitor is not None else math.nan for r in runs]
    harm = [r.harm.harm_s for r in unmitigated]
    before = [
        not math.isnan(a) and (math.isnan(h) or a < h) for a, h in zip(alarms, harm, strict=True)
    ]
    return {
        "monitor": name,
        "is_bound": bool(monitor is not None and monitor.is_bound),
        "threshold": math.nan if monitor is None else float(monitor.threshold),
        "episodes": len(runs),
        "alarmed": sum(not math.isnan(a) for a in alarms),
        "alarmed_before_harm": sum(before),
        "lane_departures": sum(departed),
        "collisions": sum(not math.isnan(r.harm.collision_s) for r in runs),
        "median_peak_deviation_m": float(np.median(peaks)) if len(peaks) else math.nan,
        "max_peak_deviation_m": float(np.max(peaks)) if len(peaks) else math.nan,
        "median_deviation_avoided_m": float(np.median(base - peaks)) if len(peaks) else math.nan,
        "departures_avoided": sum(
            b and not d for b, d in zip(departed_before, departed, strict=True)
        ),
    }


def mitigation_table(
    monitors: Mapping[str, Mitigator],
    recipes: Sequence[EpisodeRecipe],
    unmitigated: Sequence[ClosedLoopRun],
    *,
    workers: int | None = None,
    progress: bool = False,
) -> pd.DataFrame:
    """One row without mitigation (:data:`NO_MITIGATION`, the drives ``unmitigated`` of
    ``recipes``), then one per monitor: ``recipes`` driven again with it and mitigation
    on. Columns :data:`MITIGATION_COLUMNS`."""
    rows = [_row(NO_MITIGATION, None, unmitigated, unmitigated)]
    for name, monitor in monitors.items():
        watch = DetectorMonitor(monitor.detector, monitor.threshold)
        runs = drive_many(
            recipes,
            monitor=watch,
            mitigation=True,
            workers=workers,
            progress=progress,
            desc=f"mitigating with {name}",
        )
        rows.append(_row(name, monitor, runs, unmitigated))
    return pd.DataFrame(rows, columns=list(MITIGATION_COLUMNS))


def format_mitigation(table: pd.DataFrame) -> str:
    """The mitigation table as the run report prints it (bounds labelled, never ranked)."""
    shown = table.copy()
    shown["monitor"] = [
        f"{m} (bound)" if b else m for m, b in zip(shown["monitor"], shown["is_bound"], strict=True)
    ]
    shown = shown.drop(columns="is_bound")
    for col in ("threshold", "median_peak_deviation_m", "max_peak_deviation_m"):
        shown[col] = ["-" if math.isnan(v) else f"{v:.3g}" for v in shown[col]]
    shown["median_deviation_avoided_m"] = [
        "-" if math.isnan(v) else f"{v:+.3g}" for v in shown["median_deviation_avoided_m"]
    ]
    return shown.to_string(index=False)
