"""A hand-made sweep folder for the leaderboard tests (the sweep's format, no simulation).

:func:`make_sweep` writes ``results/sweeps/toy/`` (``sweep.json``, ``curves.csv`` with
the cell coordinates and every curve-row column, ``mdr.csv`` read off the curves by
:func:`spoofbench.curves.minimum_detectable_rate`) and, on request, the figures under
``results/figures/toy/`` drawn by :func:`spoofbench.figures.plot_curve`. The numbers are
chosen (``SHARES``) so that the ranking rules each decide something: a tie on the grid
share broken by delay, an entry with no MDR, one that fails its check and one that beats
the bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from spoofbench.curves import CURVE_COLUMNS, minimum_detectable_rate
from spoofbench.scoring import wilson_interval

SUITE = "toy"
RATES = {"ramp": (0.05, 0.2, 1.0), "drift": (0.01, 0.05, 0.2)}
EVENTS = 20
HORIZON_S = 20.0
#: Per detector and family: the share detected within the horizon at each rate, and the
#: median delay (s) at each rate, on the consistent-velocity track.
SHARES: dict[str, dict[str, tuple[tuple[float, ...], tuple[float, ...]]]] = {
    "toy-bound": {"ramp": ((1, 1, 1), (3.0, 1.0, 0.5)), "drift": ((1, 1, 1), (6.0, 3.0, 1.5))},
    # MDR ramp 0.2, drift 0.05: 2 of 6 grid rates missed.
    "cusum": {"ramp": ((0.5, 0.95, 1), (15, 6.0, 2.0)), "drift": ((0.2, 0.9, 1), (18, 9.0, 4.0))},
    # The same MDRs, slower: ranks below cusum on the delay.
    "residual": {"ramp": ((0.4, 0.9, 1), (16, 8.0, 3.0)), "drift": ((0.1, 0.95, 1), (19, 11, 5))},
    # MDR ramp 1.0, drift 0.01: 2 of 6 missed too, mean delay between the two above.
    "quality": {"ramp": ((0.3, 0.6, 0.95), (9, 8, 8.0)), "drift": ((0.95, 0.95, 1), (8.0, 8, 8))},
    # No MDR anywhere (caught by luck at one slow rate only): last of the honest.
    "null": {"ramp": ((0.95, 0.0, 0.0), (10.0, 0, 0)), "drift": ((0, 0, 0), (0, 0, 0))},
    # Best numbers, but fails the check: flagged, after every honest entry.
    "flaky": {"ramp": ((1, 1, 1), (4.0, 2.0, 1.0)), "drift": ((1, 1, 1), (7.0, 4.0, 2.0))},
    # Faster than the bound at ramp 1 m/s beyond the intervals: flagged.
    "cheat": {"ramp": ((1, 1, 1), (3.5, 1.5, 0.05)), "drift": ((1, 1, 1), (6.5, 3.5, 2.0))},
}
#: The truthful-velocity track: ramp only, cusum better than on the consistent one.
TRUTHFUL = {name: {"ramp": ((1, 1, 1), (2.0, 1.0, 0.5))} for name in SHARES}
#: The order the board must give, derived by hand from docs/leaderboard.md, 'Ranking':
#: cusum, quality and residual each miss 2 of the 6 grid rates; their mean delays at the
#: MDR are 7.5, 8 and 9.5 s. null misses all 6. Flagged: cheat (mean delay 5 s) before
#: flaky (5.5 s).
HONEST_ORDER = ["cusum", "quality", "residual", "null"]
FLAGGED_ORDER = ["cheat", "flaky"]


def _row(name: str, family: str, velocity: str, rate: float, share: float, delay: float) -> dict:
    detected = round(share * EVENTS)
    low, high = wilson_interval(detected, EVENTS)
    found = detected > 0
    nan = float("nan")
    spread = 0.02 if name == "cheat" else 0.3 * delay
    return {
        "scenario": "highway",
        "profile": "automotive",
        "family": family,
        "velocity": velocity,
        "seed": 0,
        "rate": rate,
        "detector": name,
        "is_bound": name == "toy-bound",
        "bound_status": "bound" if name == "toy-bound" else "",
        "error": "",
        "n_events": EVENTS,
        "detection_rate": detected / EVENTS,
        "detection_rate_low": low,
        "detection_rate_high": high,
        "detected_within_horizon": detected / EVENTS,
        "detected_within_horizon_low": low,
        "detected_within_horizon_high": high,
        "median_delay_s": delay if found else nan,
        "median_delay_s_low": delay - spread if found else nan,
        "median_delay_s_high": delay + spread if found else nan,
        "delay_q25_s": 0.8 * delay if found else nan,
        "delay_q75_s": 1.2 * delay if found else nan,
        "median_offset_m": rate * delay if found else nan,
        "offset_q25_m": 0.8 * rate * delay if found else nan,
        "offset_q75_m": 1.2 * rate * delay if found else nan,
        "false_alarms_per_h": 0.5,
        "threshold": 1.0,
        # Alarmed before harm: one event in four of the detected ones came too late; the
        # margin shrinks as the rate grows (harm comes sooner).
        "before_harm": 0.75 * detected / EVENTS,
        "before_harm_low": 0.5 * detected / EVENTS,
        "before_harm_high": min(1.0, detected / EVENTS),
        "median_harm_margin_s": 1.0 / rate if found else nan,
    }


def curves_frame() -> pd.DataFrame:
    rows = []
    for velocity, table in (("consistent", SHARES), ("truthful", TRUTHFUL)):
        for name, families in table.items():
            for family, (shares, delays) in families.items():
                for rate, share, delay in zip(RATES[family], shares, delays, strict=True):
                    rows.append(_row(name, family, velocity, rate, share, delay))
    frame = pd.DataFrame(rows)
    coords = ["scenario", "profile", "family", "velocity", "seed"]
    return frame[[*coords, *CURVE_COLUMNS]]


def mdr_frame(curves: pd.DataFrame) -> pd.DataFrame:
    rows = []
    keys = ["scenario", "profile", "family", "velocity"]
    for coords, group in curves.groupby(keys, sort=False):
        for name, mdr in minimum_detectable_rate(group, p=0.9).items():
            rows.append(
                {
                    **dict(zip(keys, coords, strict=True)),
                    "detector": name,
                    "mdr": mdr,
                    "horizon_s": HORIZON_S,
                    "p": 0.9,
                }
            )
    return pd.DataFrame(rows)


def make_sweep(results: Path, *, figures: bool = False, drop: tuple[str, ...] = ()) -> Path:
    """Write the toy sweep under ``results`` (a results root); its folder. ``drop`` leaves
    detectors out (e.g. one a test then submits)."""
    folder = results / "sweeps" / SUITE
    folder.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": 1,
        "suite": {"name": SUITE, "target_far_per_hour": 1.0},
        "code_fingerprint": "toy",
        "versions": {},
        "created": "2026-01-01T00:00:00+00:00",
    }
    (folder / "sweep.json").write_text(json.dumps(meta))
    curves = curves_frame()
    curves = curves[~curves["detector"].isin(drop)]
    curves.to_csv(folder / "curves.csv", index=False)
    mdr_frame(curves).to_csv(folder / "mdr.csv", index=False)
    if figures:
        from spoofbench.figures import plot_curve

        out = results / "figures" / SUITE
        for family in RATES:
            curve = curves[(curves["family"] == family) & (curves["velocity"] == "consistent")]
            for what in ("delay", "detection", "offset"):
                plot_curve(curve, what, out / f"{family}-consistent-{what}.png", f"{family} {what}")
    return folder
