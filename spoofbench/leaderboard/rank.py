"""The leaderboard's order (docs/leaderboard.md, 'Ranking').

Per attack family an entry has its minimum detectable rate (MDR, lower is better, None
worst) and, as the tie-break, its median delay at matched false-alarm rate: at its MDR,
or at the family's fastest rate when it has none. Across families an entry's score is
the share of the suite's rate grid below its MDR (the rates it misses, None missing the
whole grid), then the number of families without a delay at that rate, then the mean of
those delays. The score reads only the entry itself, so adding an entry never reorders
the others, and an entry whose MDR is at or below another's in every family never ranks
below it.

The bound is shown in its own row and never ranked. An entry that failed ``spoofbench
check`` or beat the bound beyond the sampling error is flagged and ranked after every
honest entry, among the flagged by the same score.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from spoofbench.leaderboard.entries import rate_key

__all__ = ["FAMILY_ORDER", "Board", "FamilyScore", "Row", "flags", "rank_entries"]

#: Families in the order the board lists them (others follow, in their first entry's order).
FAMILY_ORDER = ("ramp", "drift", "meander", "step")


@dataclass(frozen=True)
class FamilyScore:
    """One entry in one family: its MDR, the grid rates below it, and the delay the
    tie-break reads (``delay_rate`` is the rate it is read at)."""

    mdr: float | None
    missed: int
    grid: int
    delay_rate: float | None
    delay_s: float | None
    #: At ``delay_rate`` too: the share alarmed before harm and the median margin (s).
    before_harm: float | None = None
    harm_margin_s: float | None = None


@dataclass
class Row:
    """An entry on the board: its rank (None for a bound), flags and per-family scores."""

    entry: dict[str, Any]
    families: dict[str, FamilyScore]
    flags: list[str] = field(default_factory=list)
    rank: int | None = None

    @property
    def name(self) -> str:
        return str(self.entry["name"])

    @property
    def missed_share(self) -> float:
        """The share of the suite's rate grid below the MDRs (0: every rate detected)."""
        grid = sum(f.grid for f in self.families.values())
        return sum(f.missed for f in self.families.values()) / grid if grid else 1.0

    @property
    def key(self) -> tuple[float, int, float, str]:
        delays = [f.delay_s for f in self.families.values() if f.delay_s is not None]
        without = sum(1 for f in self.families.values() if f.delay_s is None)
        mean = sum(delays) / len(delays) if delays else math.inf
        return (self.missed_share, without, mean, self.name)


@dataclass
class Board:
    """The ranked board: families and their rate grids, the bounds (never ranked), the
    honest entries in rank order, then the flagged ones."""

    families: list[str]
    grids: dict[str, list[float]]
    bounds: list[Row]
    ranked: list[Row]
    flagged: list[Row]

    def rank_of(self, name: str) -> Row | None:
        return next(
            (r for r in [*self.ranked, *self.flagged, *self.bounds] if r.name == name), None
        )


def flags(entry: Mapping[str, Any]) -> list[str]:
    """Why an entry is not trusted: a failed conformance check, a bound beaten."""
    out = []
    check = entry["check"]
    if not check["passed"]:
        failed = ", ".join(str(f.get("check")) for f in check["failures"]) or "incomplete"
        out.append(f"failed check ({failed})")
    if entry["beats_bound"]:
        out.append("beats the bound")
    return out


def _families(entries: Iterable[Mapping[str, Any]]) -> list[str]:
    seen = dict.fromkeys(f for e in entries for f in e["synthetic"])
    return [f for f in FAMILY_ORDER if f in seen] + [f for f in seen if f not in FAMILY_ORDER]


def _score(entry: Mapping[str, Any], family: str, grid: list[float]) -> FamilyScore:
    metrics = entry["synthetic"].get(family)
    if metrics is None:
        return FamilyScore(None, len(grid), len(grid), None, None)
    mdr = metrics["mdr"]
    missed = len(grid) if mdr is None else sum(1 for r in grid if r < mdr)
    at = mdr if mdr is not None else (max(grid) if grid else None)
    key = None if at is None else rate_key(at)
    delay = None if key is None else metrics["median_delay_s_at"].get(key)
    # Entries written before the harm columns existed have neither: shown as missing.
    before = None if key is None else metrics.get("before_harm_at", {}).get(key)
    margin = None if key is None else metrics.get("harm_margin_s_at", {}).get(key)
    return FamilyScore(mdr, missed, len(grid), at, delay, before, margin)


def rank_entries(entries: Iterable[Mapping[str, Any]]) -> Board:
    """Order ``entries`` (one sweep's, one track) into a :class:`Board`."""
    entries = [dict(e) for e in entries]
    families = _families(entries)
    grids = {
        f: sorted(
            {
                float(r)
                for e in entries
                for r in e["synthetic"].get(f, {}).get("detection_rate_at", {})
            }
        )
        for f in families
    }
    rows = [Row(e, {f: _score(e, f, grids[f]) for f in families}, flags(e)) for e in entries]
    bounds = sorted((r for r in rows if r.entry["is_bound"]), key=lambda r: r.name)
    honest = sorted(
        (r for r in rows if not r.entry["is_bound"] and not r.flags), key=lambda r: r.key
    )
    flagged = sorted((r for r in rows if not r.entry["is_bound"] and r.flags), key=lambda r: r.key)
    for rank, row in enumerate([*honest, *flagged], start=1):
        row.rank = rank
    return Board(families, grids, bounds, honest, flagged)
