"""Delay-vs-rate curves: one row per (attack rate, detector), and the minimum detectable rate.

A table at one rate says how a detector did against one attack; a user choosing a
detector wants the curve: how its delay grows as the attack gets slower, and the slowest
attack it still catches in time. :func:`curve_rows` turns the core's results at several
rates (the same episodes and thresholds at every rate: ``spoofbench run --rate
0.05,0.1,0.2``, a sweep cell) into those rows, with the intervals the core already gives
plus the spread of delays and offsets; :func:`minimum_detectable_rate` reads the curve's
MDR. Definitions: docs/scoring.md, 'Curves'.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.errors import ConfigError, DataError
from spoofbench.evaluation import DetectorResult
from spoofbench.scoring import wilson_interval

__all__ = [
    "CURVE_COLUMNS",
    "DEFAULT_HORIZON_S",
    "MDR_PROBABILITY",
    "curve_rows",
    "minimum_detectable_rate",
    "read_curve",
]

#: Detection probability within the horizon that a rate must reach to be "detectable".
MDR_PROBABILITY = 0.9

#: Seconds after onset within which a detection counts for the MDR (docs/scoring.md,
#: 'Curves'). 20 s fits inside every attack of every shipped scenario with the presets'
#: onsets (the shortest drive, roundabout's 40 s, leaves at least 20 s after an onset at
#: half of it), so a miss within the horizon is never an attack that had ended; and a
#: lateral ramp at 0.05 m/s has pulled the fix 1 m (past the 0.895 m harm line) by then.
DEFAULT_HORIZON_S = 20.0

#: Columns a curve written before they existed may lack; read back as NaN.
LATER_COLUMNS: tuple[str, ...] = (
    "before_harm",
    "before_harm_low",
    "before_harm_high",
    "median_harm_margin_s",
)
#: The columns of :func:`curve_rows`, in order (docs/scoring.md, 'Curves').
CURVE_COLUMNS: tuple[str, ...] = (
    "rate",
    "detector",
    "is_bound",
    "bound_status",
    "error",
    "n_events",
    "detection_rate",
    "detection_rate_low",
    "detection_rate_high",
    "detected_within_horizon",
    "detected_within_horizon_low",
    "detected_within_horizon_high",
    "median_delay_s",
    "median_delay_s_low",
    "median_delay_s_high",
    "delay_q25_s",
    "delay_q75_s",
    "median_offset_m",
    "offset_q25_m",
    "offset_q75_m",
    "false_alarms_per_h",
    "threshold",
    *LATER_COLUMNS,
)
#: The harm the ``before_harm`` columns time alarms against (a key of the core's
#: ``HARMS``): the offset reaching 0.895 m, known for every synthetic episode (docs/
#: scoring.md, 'Harm'; in closed loop the real car's deviation, docs/closed-loop.md).
CURVE_HARM = "off_road"

#: Text columns: empty text, never NaN, where there is nothing to say.
_TEXT = ("detector", "bound_status", "error")


def _quartiles(values: Sequence[float]) -> tuple[float, float]:
    """25th and 75th percentiles (linear interpolation), NaN for no values."""
    if not len(values):
        return math.nan, math.nan
    q25, q75 = np.percentile(np.asarray(values, dtype=float), [25, 75])
    return float(q25), float(q75)


def _row(rate: float, result: DetectorResult, horizon_s: float) -> dict[str, Any]:
    ev, harm = result.events, result.harm
    records = result.event_records
    detected = [r for r in records if r.get("detected")]
    delays = [float(r["delay_s"]) for r in detected if r.get("delay_s") is not None]
    offsets = [
        float(r["offset_at_detection_m"])
        for r in detected
        if r.get("offset_at_detection_m") is not None
    ]
    n = len(records)
    within = sum(1 for d in delays if d <= horizon_s)
    low, high = wilson_interval(within, n)
    delay_q25, delay_q75 = _quartiles(delays)
    offset_q25, offset_q75 = _quartiles(offsets)
    return {
        "rate": float(rate),
        "detector": result.name,
        "is_bound": bool(result.is_bound),
        "bound_status": result.bound_status or "",
        "error": result.error or "",
        "n_events": int(ev.get("n_events", n)),
        "detection_rate": float(ev.get("detection_rate", math.nan)),
        "detection_rate_low": float(ev.get("detection_rate_low", math.nan)),
        "detection_rate_high": float(ev.get("detection_rate_high", math.nan)),
        "detected_within_horizon": within / n if n else math.nan,
        "detected_within_horizon_low": low,
        "detected_within_horizon_high": high,
        "median_delay_s": float(ev.get("median_delay_s", math.nan)),
        "median_delay_s_low": float(ev.get("median_delay_s_low", math.nan)),
        "median_delay_s_high": float(ev.get("median_delay_s_high", math.nan)),
        "delay_q25_s": delay_q25,
        "delay_q75_s": delay_q75,
        "median_offset_m": float(ev.get("median_offset_at_detection_m", math.nan)),
        "offset_q25_m": offset_q25,
        "offset_q75_m": offset_q75,
        "false_alarms_per_h": float(result.false_alarms_per_hour),
        "threshold": float(result.threshold),
        "before_harm": float(harm.get(f"before_{CURVE_HARM}", math.nan)),
        "before_harm_low": float(harm.get(f"before_{CURVE_HARM}_low", math.nan)),
        "before_harm_high": float(harm.get(f"before_{CURVE_HARM}_high", math.nan)),
        "median_harm_margin_s": float(harm.get(f"median_margin_{CURVE_HARM}_s", math.nan)),
    }


def curve_rows(
    results_by_rate: Mapping[float, Sequence[DetectorResult]], *, horizon_s: float
) -> pd.DataFrame:
    """One row per (rate, detector), rates ascending, detectors in the order given, with
    the columns :data:`CURVE_COLUMNS`.

    Intervals are the core's 95 % ones (Wilson for detection, the episode bootstrap for
    the median delay); ``detected_within_horizon`` is the share of attack events detected
    no later than ``horizon_s`` after onset, with its Wilson interval; the quartiles are
    over detected events (offsets: those with a known offset). A failed detector's row
    keeps its error and has NaN measurements.
    """
    if not (isinstance(horizon_s, int | float) and horizon_s > 0 and math.isfinite(horizon_s)):
        raise ConfigError(f"horizon_s must be a number of seconds > 0, got {horizon_s!r}")
    rows = []
    for rate in sorted(results_by_rate):
        if not (isinstance(rate, int | float) and rate > 0 and math.isfinite(rate)):
            raise ConfigError(f"curve rate {rate!r}: rates must be numbers > 0")
        rows += [_row(rate, result, float(horizon_s)) for result in results_by_rate[rate]]
    frame = pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
    return frame.astype({"is_bound": bool, "n_events": "int64"})


def minimum_detectable_rate(
    curve: pd.DataFrame, *, p: float = MDR_PROBABILITY
) -> dict[str, float | None]:
    """Per detector (in order of first appearance), the lowest rate ``r`` of the curve
    such that ``detected_within_horizon >= p`` at ``r`` and at every larger rate of the
    curve (the monotone envelope: a rate caught only by luck below a missed one does not
    count); None when even the largest rate falls short (or the detector failed)."""
    if not 0 < p <= 1:
        raise ConfigError(f"p must be a probability in (0, 1], got {p!r}")
    missing = [c for c in ("rate", "detector", "detected_within_horizon") if c not in curve]
    if missing:
        raise DataError(
            f"curve lacks column(s) {', '.join(missing)}; pass the output of curve_rows"
        )
    out: dict[str, float | None] = {}
    for name in dict.fromkeys(curve["detector"]):
        rows = curve[curve["detector"] == name].sort_values("rate", kind="stable")
        mdr: float | None = None
        for rate, share in zip(
            rows["rate"].to_numpy()[::-1],
            rows["detected_within_horizon"].to_numpy()[::-1],
            strict=True,
        ):
            if not share >= p:  # NaN (no events, a failed detector) is not detected
                break
            mdr = float(rate)
        out[str(name)] = mdr
    return out


def read_curve(path: str | Path) -> pd.DataFrame:
    """A curve CSV written by :func:`spoofbench.figures.plot_curve` (or a sweep) read
    back exactly as :func:`curve_rows` gave it (floats round-trip, text columns empty
    rather than NaN); extra leading columns (a sweep's coordinates) are kept. A curve
    from before the :data:`LATER_COLUMNS` existed reads them as NaN."""
    path = Path(path)
    try:
        frame = pd.read_csv(
            path,
            keep_default_na=False,
            na_values={c: [""] for c in CURVE_COLUMNS if c not in _TEXT},
        )
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable curve CSV ({exc}); rewrite it") from None
    for col in LATER_COLUMNS:
        if col not in frame:
            frame[col] = math.nan
    missing = [c for c in CURVE_COLUMNS if c not in frame]
    if missing:
        raise DataError(f"{path}: lacks curve column(s) {', '.join(missing)}; not a curve CSV")
    for col in _TEXT:
        frame[col] = frame[col].astype(str)
    floats = [c for c in CURVE_COLUMNS if c not in (*_TEXT, "is_bound", "n_events")]
    return frame.astype({**dict.fromkeys(floats, "float64"), "is_bound": bool, "n_events": "int64"})
