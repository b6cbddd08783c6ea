"""The robustness leaderboard: one JSON entry per detector, ranked and rendered.

``entries`` builds, validates and loads the entries (from a sweep folder, the AV-GPS
results, a conformance check and a latency measurement), ``rank`` orders them, ``render``
writes ``results/leaderboard.md`` and the static page, and ``board`` does all of it for
``spoofbench leaderboard``. Definitions: docs/leaderboard.md.
"""

from spoofbench.leaderboard.entries import (
    ENTRY_FORMAT,
    build_entry,
    load_entries,
    load_entry,
    read_sweep,
    validate_entry,
    write_entry,
)
from spoofbench.leaderboard.rank import Board, rank_entries

__all__ = [
    "ENTRY_FORMAT",
    "Board",
    "build_entry",
    "load_entries",
    "load_entry",
    "rank_entries",
    "read_sweep",
    "validate_entry",
    "write_entry",
]
