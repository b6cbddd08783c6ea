"""Is a detector better than its bound? The one rule every caller applies.

docs/scoring.md, 'The bound': a bound is the best any detector can do on the same frames,
so a detector that beats it by more than the sampling error means the bound's model
misses something. "More than the sampling error" is read from the intervals the core
already reports: the detector's Wilson interval on the detection rate lies above the
bound's, or, where it detects at least the bound's share of events, its bootstrap
interval on the median delay lies below the bound's. A bound
whose model cannot represent the run (``bound_status`` "reference: …") is not compared.
"""

from __future__ import annotations

import math
from typing import Any

from spoofbench.evaluation.judge import DetectorResult

__all__ = ["beats_bound", "bound_beaten", "span"]


def span(values: dict[str, Any], key: str) -> str:
    """``0.85 [0.64,0.95]`` from ``values[key]`` and its ``_low``/``_high`` (2 decimals)."""
    mid, low, high = (values.get(k, math.nan) for k in (key, f"{key}_low", f"{key}_high"))
    if mid is None or not math.isfinite(mid):
        return "-"
    if low is None or high is None or not (math.isfinite(low) and math.isfinite(high)):
        return f"{mid:.2f}"
    return f"{mid:.2f} [{low:.2f},{high:.2f}]"


def _value(events: dict[str, Any], key: str) -> float:
    value = events.get(key, math.nan)
    return math.nan if value is None else float(value)


def beats_bound(detector: DetectorResult, bound: DetectorResult) -> str | None:
    """Why ``detector`` beats ``bound`` beyond the sampling error, or None."""
    if detector.is_bound or detector.error or bound.error or bound.bound_status != "bound":
        return None
    de, be = detector.events, bound.events
    why = []
    if _value(de, "detection_rate_low") > _value(be, "detection_rate_high"):
        why.append(
            f"detection rate {span(de, 'detection_rate')} above the bound's "
            f"{span(be, 'detection_rate')}"
        )
    # A median delay is over the detected events only. A detector that detects fewer
    # events than the bound (at a slow rate, perhaps only those its false alarms happen
    # to hit) has an early median without knowing more: its delays are evidence against
    # the bound only where it detects at least the bound's share.
    comparable = _value(de, "detection_rate") >= _value(be, "detection_rate")
    if comparable and _value(de, "median_delay_s_high") < _value(be, "median_delay_s_low"):
        why.append(
            f"median delay {span(de, 'median_delay_s')} s below the bound's "
            f"{span(be, 'median_delay_s')} s"
        )
    return "; ".join(why) or None


def bound_beaten(results: list[DetectorResult]) -> list[dict[str, str]]:
    """Every (detector, bound) pair of ``results`` where the detector beats the bound."""
    out = []
    for bound in (r for r in results if r.is_bound):
        for det in results:
            why = beats_bound(det, bound)
            if why:
                out.append({"detector": det.name, "bound": bound.name, "why": why})
    return out
