"""AV-GPS shortcut columns and the quality-blind transform.

In AV-GPS the attack rows are mostly loss of fix: HDOP = VDOP = 100, fix type 1, zero
satellites, dates and times that separate the attack recordings from the normal ones.
A detector that reads those columns scores almost perfectly without looking at motion
at all (docs/avgps-facts.md, 'The one-line quality rule'), so every AV-GPS result is
also reported on a *quality-blind* track where they are hidden. :func:`blind_episode` is
that track's only door.
"""

from __future__ import annotations

import numpy as np

from spoofbench.episode import Episode

#: Raw AV-GPS columns that reveal the attack without any motion evidence: receiver
#: quality (DOP, fix type, satellites), date/time, the MGRS text, the distance to home
#: (it jumps with the spoofed position) and the autopilot's own EKF flag.
SHORTCUT_COLUMNS: tuple[str, ...] = (
    "GPS HDOP",
    "GPS VDOP",
    "Satellite Locks",
    "Satellite Count",
    "Clock Date",
    "Clock Time",
    "Run Time",
    "Hobbs",
    "GPS MGRS",
    "Distance To Home (m)",
    "EKF Detector",
)
#: Neutral constants the blind track writes into the Episode's quality columns: a
#: good-fix HDOP and satellite count, the same on every row of every file.
BLIND_HDOP = 1.0
BLIND_SATS = 8
#: Episode columns derived from shortcut columns that the blind track drops (they ride
#: along outside the observation, but a blind table must not carry them at all).
BLIND_DROPPED: tuple[str, ...] = ("clock_s", "ekf_flag")


def blind_episode(episode: Episode) -> Episode:
    """A copy of ``episode`` with the receiver's quality cues hidden from detectors.

    ``gnss_hdop`` becomes :data:`BLIND_HDOP` and ``gnss_sats`` :data:`BLIND_SATS` on every
    row; ``gnss_valid`` becomes 1 wherever a position is present (it was the receiver's
    fix flag); :data:`BLIND_DROPPED` columns are removed. Positions, motion, time since
    the segment start, segments and labels are unchanged, so both tracks score the same
    rows. ``meta["blind"]`` is True and ``meta["hidden_columns"]`` lists what changed.
    """
    frame = episode.frame.copy()
    frame["gnss_hdop"] = BLIND_HDOP
    frame["gnss_sats"] = BLIND_SATS
    present = np.isfinite(frame["gnss_e"].to_numpy()) & np.isfinite(frame["gnss_n"].to_numpy())
    frame["gnss_valid"] = present.astype(np.int64)
    dropped = [c for c in BLIND_DROPPED if c in frame]
    frame = frame.drop(columns=dropped)
    hidden = ["gnss_hdop", "gnss_sats", "gnss_valid", *dropped]
    meta = {**episode.meta, "blind": True, "hidden_columns": hidden}
    return Episode(frame, meta, source=episode.source)
