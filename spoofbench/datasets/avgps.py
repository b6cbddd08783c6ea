"""AV-GPS recordings as Episodes: strict CSV reading, segmentation, column mapping.

The AV-GPS CSVs (ACL-Rover telemetry exported by Mission Planner at 1 Hz) become
Episodes with the same schema as synthetic data (see ``docs/avgps.md`` for every
choice). In short:

- Position: GPS Latitude/Longitude projected to local east/north with
  :func:`pymap3d.geodetic2enu` (altitude 0, reference = the file's first row with a fix);
  never the fused ``Longitudinal/Lateral Position`` columns, which freeze when the fix
  is lost.
- Angles: compass degrees (clockwise from north) become radians counter-clockwise from
  east, ψ = π/2 − heading, wrapped to (−π, π]; yaw rate changes sign with it.
- Time: ``Clock Date`` + ``Clock Time`` (``Run Time`` can stick at 0:00:00 for minutes
  at the start of a log, so it only marks resets). ``t`` is seconds since the first row
  of the row's segment; the stamp itself rides along as ``clock_s``.
- Segments split at clock gaps, clock steps backwards, date changes and Run Time
  resets (:class:`SegmentRules`).

Every problem in a file is one :class:`~spoofbench.errors.DataError` naming the file, the
column, the count and the first rows (0-based data rows; file line = row + 2).
"""

from __future__ import annotations

import csv
import io
import math
import re
import warnings
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pymap3d

from spoofbench.datasets.fetch import (
    AVGPS_COMMIT,
    AVGPS_FILES,
    AVGPS_REPOSITORY,
    AvgpsFile,
    avgps_dir,
    blob_id,
)
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.episode import Episode, segment_slices, segment_starts
from spoofbench.errors import ConfigError, DataError

#: Observation columns AV-GPS does not record (a detector that needs them is no row).
NOT_RECORDED: frozenset[str] = frozenset({"gnss_speed"})
#: The 44 columns of every AV-GPS CSV, in file order.
AVGPS_COLUMNS: tuple[str, ...] = (
    "Roll (deg)",
    "Pitch (deg)",
    "Heading (deg)",
    "Yaw (deg)",
    "Yaw Rate (deg/s)",
    "Velocity (m/s)",
    "Steering Angle (deg)",
    "Relative Altitude (m)",
    "Altitude AMSL (m)",
    "Altitude Tuning",
    "Altitude Tuning Setpoint",
    "X-Track Error (m)",
    "Travelled Distance (m)",
    "Run Time",
    "Distance To Home (m)",
    "Mission Index",
    "Heading To Next WP (deg)",
    "Heading To Home (deg)",
    "Distance To GCS (m)",
    "Throttle (%)",
    "Hobbs",
    "Clock Time",
    "Clock Date",
    "GPS Latitude",
    "GPS Longitude",
    "GPS MGRS",
    "GPS HDOP",
    "GPS VDOP",
    "GPS Course",
    "Satellite Locks",
    "Satellite Count",
    "Longitudinal Position (m)",
    "Lateral Position (m)",
    "Vertical Position (m)",
    "Longitudinal Velocity (m/s)",
    "Absolute Longitudinal Velocity (m/s)",
    "Lateral Velocity (m/s)",
    "Absolute Lateral Velocity (m/s)",
    "Vertical Velocity (m/s)",
    "Temperature (F)",
    "Longitudinal Vibration",
    "Lateral Vibration",
    "Vertical Vibration",
    "Data Type",
)
LABEL_COLUMN = "Data Type"
#: The autopilot's own spoofing flag; only Dataset 3 has it (a recorded baseline).
EKF_COLUMN = "EKF Detector"
#: Columns kept as text: H:MM:SS times, the M/D/YYYY date and the MGRS grid reference.
TEXT_COLUMNS: tuple[str, ...] = ("Run Time", "Hobbs", "Clock Time", "Clock Date", "GPS MGRS")
#: Columns the loader reads on every row: an empty or NaN value there is an error.
COMPLETE_COLUMNS: tuple[str, ...] = (
    "GPS Latitude",
    "GPS Longitude",
    "Heading (deg)",
    "Yaw Rate (deg/s)",
    "Velocity (m/s)",
    "Steering Angle (deg)",
    "GPS HDOP",
    "Satellite Count",
    "Satellite Locks",
    "GPS Course",
    "Run Time",
    LABEL_COLUMN,
)
#: The logger's sample rate, and the resolution of its whole-second time stamps.
RATE_HZ = 1.0
STAMP_RESOLUTION_S = 1.0
#: ``Satellite Locks`` is the receiver's fix type (1 no fix, 2 2D, 3 3D): a fix is >= 2.
MIN_FIX_TYPE = 2
#: The paper's protocol: causal windows of this many rows, endpoint threshold γ.
PAPER_WINDOW = 10
PAPER_GAMMA = 0.5

#: A fix farther from the last plausible fix than this speed (times the time between them)
#: plus :data:`FIX_SLACK_M` is no fix (docs/avgps.md, 'Implausible fixes'): ten times any
#: road vehicle's speed, fifteen times the fastest step of a recorded spoof (67 m/s).
MAX_FIX_SPEED_MPS = 1000.0
FIX_SLACK_M = 100.0
#: After this many rejected fixes in a row that agree with each other, the receiver is taken
#: to be where they say (the last one becomes the anchor).
REANCHOR_FIXES = 3
_EARTH_RADIUS_M = 6371008.8

_HMS = re.compile(r"^(\d+):([0-5]\d):([0-5]\d)$")
_DATE_FORMAT = "%m/%d/%Y"
_SECONDS_PER_DAY = 86400.0
_SHOWN_ROWS = 5


@dataclass(frozen=True)
class SegmentRules:
    """Where a recording splits into segments (nothing may cross a segment boundary).

    A new segment starts at a row whose clock stamp is

    - more than ``max_gap_s`` seconds after the previous row's (a gap: rows missing or
      cut out; the logger's 1 Hz stamps step by 1 s, sometimes 0 or 2 s from rounding);
    - before the previous row's (always: ``t`` must increase within a segment);
    - on another date than the previous row's, if ``split_on_date_change``;

    or whose ``Run Time`` is smaller than the previous row's (the autopilot started a new
    log), if ``split_on_run_reset``. ``max_gap_s=math.inf`` disables the gap rule.
    """

    max_gap_s: float = 5.0
    split_on_date_change: bool = True
    split_on_run_reset: bool = True

    def __post_init__(self) -> None:
        gap = self.max_gap_s
        if (
            isinstance(gap, bool)
            or not isinstance(gap, int | float)
            or math.isnan(gap)
            or gap < 1 / RATE_HZ
        ):
            raise ConfigError(
                f"SegmentRules.max_gap_s={gap!r}: give a number of seconds >= "
                f"{1 / RATE_HZ:g} (one sample period), or math.inf for no gap "
                "rule"
            )
        for name in ("split_on_date_change", "split_on_run_reset"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(
                    f"SegmentRules.{name}={getattr(self, name)!r}: give True or False"
                )


# -- finding the file ----------------------------------------------------------------------


def resolve_dataset(
    dataset: int | str | Path, data_dir: str | Path | None = None
) -> tuple[Path, AvgpsFile | None]:
    """The CSV for a dataset key (1, 2, 3, ``d1-normal``, ``av-gps-3``, …) or a path."""
    if isinstance(dataset, Path):
        spec, path = None, dataset
    else:
        text = str(dataset).strip()
        key = text.removeprefix("av-gps-")
        spec = AVGPS_FILES.get(key)
        if spec is None and not (text.lower().endswith(".csv") or "/" in text or "\\" in text):
            known = ", ".join(["av-gps-" + k for k in AVGPS_FILES])
            raise ConfigError(
                f"unknown AV-GPS dataset {dataset!r}; known: {known} (or 1, 2, 3, or a CSV path)"
            )
        path = avgps_dir(data_dir) / spec.name if spec is not None else Path(text)
    if path.is_dir():
        raise DataError(
            f"{path}: is a folder, not an AV-GPS CSV; give the CSV file"
            + (
                f" (remove the folder and run 'spoofbench data fetch av-gps --only {spec.key}')"
                if spec is not None
                else ""
            )
        )
    if not path.is_file():
        if spec is not None:
            raise DataError(
                f"{path}: AV-GPS dataset {spec.key} is not downloaded; run "
                f"'spoofbench data fetch av-gps --only {spec.key}' (or pass "
                "--data-dir, or the CSV path)"
            )
        raise DataError(f"{path}: no such AV-GPS CSV file")
    return path, spec


def _verified_blob(path: Path, spec: AvgpsFile | None) -> str:
    """The file's git blob id; for a named dataset it must be the pinned one."""
    got = blob_id(path)
    if spec is not None and got != spec.blob:
        raise DataError(
            f"{path}: git blob id {got} is not the pinned {spec.blob} (the file "
            f"was modified or is incomplete); re-run 'spoofbench data fetch "
            f"av-gps --only {spec.key}', or pass the path to load it unchecked"
        )
    return got


# -- strict CSV reading ----------------------------------------------------------------


def _rows_text(rows: np.ndarray) -> str:
    shown = ", ".join(str(int(r)) for r in rows[:_SHOWN_ROWS])
    more = f" (+{len(rows) - _SHOWN_ROWS} more)" if len(rows) > _SHOWN_ROWS else ""
    return f"data row{'s' if len(rows) > 1 else ''} {shown}{more} (0-based; file line = row + 2)"


def column_error(
    source: str | Path, column: str, rows: np.ndarray, problem: str, fix: str
) -> DataError:
    """One-line error naming the file, the column, how many rows and the first ones."""
    rows = np.asarray(rows)
    return DataError(
        f"{source}: column {column!r}: {len(rows)} {problem} at {_rows_text(rows)}; {fix}"
    )


def _decode(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    if not data.strip():
        raise DataError(
            f"{path}: the file is empty; re-fetch it with 'spoofbench data fetch av-gps'"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise DataError(
            f"{path}: line {line}, byte offset {exc.start}: byte "
            f"0x{data[exc.start]:02x} is not UTF-8 (damaged or re-encoded file); "
            "re-fetch it or save it as UTF-8"
        ) from None
    if not text.endswith(("\n", "\r")):
        line = text.count("\n") + 1
        raise DataError(
            f"{path}: line {line}: the file ends mid-row (no final line break), "
            "so it is truncated; re-fetch it"
        )
    return text.removeprefix("\ufeff")


def _check_header(path: Path, header: list[str]) -> None:
    if len(header) == 1:
        for sep in (";", "\t", "|"):
            if sep in header[0]:
                raise DataError(
                    f"{path}: line 1: the header is split by {sep!r}, not commas; "
                    "AV-GPS files are comma-separated — re-export with ','"
                )
    dupes = sorted(c for c, k in Counter(header).items() if k > 1)
    if dupes:
        raise DataError(
            f"{path}: line 1: duplicated column name(s) {', '.join(map(repr, dupes))}"
            "; each column must appear once"
        )
    missing = [c for c in AVGPS_COLUMNS if c not in header]
    if missing:
        raise DataError(
            f"{path}: line 1: missing column(s) {', '.join(map(repr, missing))}; "
            "an AV-GPS file has the 44 columns of the upstream CSVs"
        )
    extra = [c for c in header if c not in AVGPS_COLUMNS and c != EKF_COLUMN]
    if extra:
        raise DataError(
            f"{path}: line 1: unexpected column(s) {', '.join(map(repr, extra))}; "
            f"an AV-GPS file has the 44 upstream columns (plus {EKF_COLUMN!r} in "
            "Dataset 3) — remove the extra ones"
        )


def _check_rows(path: Path, header: list[str], rows: list[list[str]]) -> None:
    repeated = np.array([i for i, r in enumerate(rows) if r == header])
    if len(repeated):
        raise DataError(
            f"{path}: the header row is repeated inside the data at "
            f"{_rows_text(repeated)}; remove those lines"
        )
    widths = np.array([len(r) for r in rows])
    bad = np.flatnonzero(widths != len(header))
    if len(bad):
        blank = "a blank line, " if widths[bad[0]] == 0 else ""
        raise DataError(
            f"{path}: {len(bad)} row(s) with the wrong number of fields at "
            f"{_rows_text(bad)}: {blank}{widths[bad[0]]} field(s) where the header "
            f"has {len(header)} (truncated or hand-edited file); re-fetch it"
        )


def _numeric(path: Path, name: str, values: pd.Series) -> pd.Series:
    parsed = pd.to_numeric(values.where(values != ""), errors="coerce")
    bad = np.flatnonzero(
        parsed.isna().to_numpy()
        & (values != "").to_numpy()
        & (values.str.lower() != "nan").to_numpy()
    )
    if len(bad):
        raise column_error(
            path, name, bad, f"non-numeric value(s) (first {values.iloc[bad[0]]!r})", "give numbers"
        )
    return parsed.astype(float)


def read_avgps_csv(path: str | Path) -> pd.DataFrame:
    """Read an AV-GPS CSV strictly: numbers as floats (NaN where empty), text as text.

    Checks encoding, delimiter, header (missing, extra, duplicated columns), every row's
    field count, repeated header rows, and that the columns the loader needs are present
    on every row with valid values.
    """
    path = Path(path)
    text = _decode(path)
    try:
        table = list(csv.reader(io.StringIO(text, newline=""), strict=True))
    except csv.Error as exc:
        raise DataError(f"{path}: malformed CSV ({exc}); re-fetch the file") from None
    header, rows = table[0], table[1:]
    _check_header(path, header)
    if not rows:
        raise DataError(f"{path}: the header has no data rows below it; re-fetch the file")
    _check_rows(path, header, rows)
    strings = pd.DataFrame(rows, columns=header, dtype=object).astype(str)
    raw = pd.DataFrame(index=strings.index)
    for name in header:
        col = strings[name].str.strip()
        raw[name] = col.where(col != "") if name in TEXT_COLUMNS else _numeric(path, name, col)
    required = COMPLETE_COLUMNS + ((EKF_COLUMN,) if EKF_COLUMN in raw else ())
    for name in required:
        bad = np.flatnonzero(raw[name].isna().to_numpy())
        if len(bad):
            raise column_error(
                path,
                name,
                bad,
                "empty or NaN value(s)",
                "every row needs it — fix or drop those rows",
            )
    for name in (LABEL_COLUMN, EKF_COLUMN):
        if name in raw:
            bad = np.flatnonzero(~raw[name].isin((0.0, 1.0)).to_numpy())
            if len(bad):
                raise column_error(
                    path,
                    name,
                    bad,
                    f"value(s) other than 0/1 (first {raw[name].iloc[bad[0]]:g})",
                    "labels are 0 or 1",
                )
    for name, limit in (("GPS Latitude", 90.0), ("GPS Longitude", 180.0)):
        bad = np.flatnonzero((raw[name].abs() > limit).to_numpy())
        if len(bad):
            raise column_error(
                path,
                name,
                bad,
                f"value(s) outside ±{limit:g}° (first {raw[name].iloc[bad[0]]:g})",
                "give decimal degrees",
            )
    return raw


def open_avgps(
    dataset: int | str | Path, data_dir: str | Path | None = None
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Find, verify and read an AV-GPS file: ``(raw table, file metadata)``."""
    path, spec = resolve_dataset(dataset, data_dir)
    blob = _verified_blob(path, spec)
    info = {
        "scenario": f"av-gps-{spec.key}" if spec is not None else f"av-gps:{path.name}",
        "dataset": spec.key if spec is not None else None,
        "source": path.name,
        "path": str(path),
        "blob": blob,
        "repository": AVGPS_REPOSITORY,
        "commit": AVGPS_COMMIT if spec is not None else None,
    }
    return read_avgps_csv(path), info


def load_avgps_raw(dataset: int | str | Path, data_dir: str | Path | None = None) -> pd.DataFrame:
    """The validated raw table of an AV-GPS file (all upstream columns, file row order)."""
    return open_avgps(dataset, data_dir)[0]


# -- time and segments -------------------------------------------------------------------


def hms_seconds(
    raw: pd.DataFrame, column: str, source: str | Path, max_hours: int | None = None
) -> np.ndarray:
    """``H:MM:SS`` text as seconds (NaN where empty); unparsable values are an error."""
    text = raw[column]
    parts = text.str.extract(_HMS).astype(float)
    seconds = (parts[0] * 3600 + parts[1] * 60 + parts[2]).to_numpy()
    bad = np.isnan(seconds) & text.notna().to_numpy()
    if max_hours is not None:
        bad |= parts[0].to_numpy() >= max_hours
    rows = np.flatnonzero(bad)
    if len(rows):
        raise column_error(
            source,
            column,
            rows,
            f"unparsable time(s) (first {text.iloc[rows[0]]!r})",
            "write times as H:MM:SS",
        )
    return seconds


def clock_seconds(raw: pd.DataFrame, source: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The recorded local clock as seconds since 1970-01-01, and the rows it was filled on.

    A row with both ``Clock Date`` and ``Clock Time`` empty (the upstream files have one
    on the first row of a log) is stamped one sample period before the next row. An
    empty stamp next to another, on the last row, or with only one of the two fields
    empty, is an error.
    """
    time_s = hms_seconds(raw, "Clock Time", source, max_hours=24)
    dates = raw["Clock Date"]
    parsed = pd.to_datetime(dates, format=_DATE_FORMAT, errors="coerce")
    bad = np.flatnonzero(parsed.isna().to_numpy() & dates.notna().to_numpy())
    if len(bad):
        raise column_error(
            source,
            "Clock Date",
            bad,
            f"unparsable date(s) (first {dates.iloc[bad[0]]!r})",
            "write dates as M/D/YYYY",
        )
    days = (parsed - pd.Timestamp("1970-01-01")).dt.days.to_numpy(dtype=float)
    clock = days * _SECONDS_PER_DAY + time_s
    no_time, no_date = np.isnan(time_s), np.isnan(days)
    for name, rows in (("Clock Date", no_date & ~no_time), ("Clock Time", no_time & ~no_date)):
        if rows.any():
            raise column_error(
                source,
                name,
                np.flatnonzero(rows),
                "empty value(s) on stamped rows",
                "give both Clock Date and Clock Time, or neither",
            )
    filled = np.flatnonzero(no_time)
    unfillable = filled[
        (filled == len(clock) - 1) | np.isin(filled + 1, filled) | np.isin(filled - 1, filled)
    ]
    if len(unfillable):
        raise column_error(
            source,
            "Clock Time",
            unfillable,
            "missing stamp(s) next to another missing stamp or at the end",
            "give Clock Date and Clock Time",
        )
    clock[filled] = clock[filled + 1] - 1 / RATE_HZ
    return clock, filled


def segment_rows(
    clock: np.ndarray, run_time: np.ndarray, rules: SegmentRules | None = None
) -> np.ndarray:
    """Segment id (0, 1, …) of every row, from clock stamps and Run Time in seconds."""
    rules = rules or SegmentRules()
    step = np.diff(clock)
    cut = (step < 0) | (step > rules.max_gap_s)
    if rules.split_on_date_change:
        day = np.floor(clock / _SECONDS_PER_DAY)
        cut |= day[1:] != day[:-1]
    if rules.split_on_run_reset:
        cut |= np.diff(run_time) < 0
    return np.concatenate(([0], np.cumsum(cut))).astype(np.int64)


def break_ties(clock: np.ndarray, segment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strictly increasing times within segments, and the rows that were moved.

    The stamps have whole-second resolution, so two 1 Hz samples sometimes share one. A
    repeated stamp is moved halfway from the previous row's time to the end of its
    second: it stays inside the second it was stamped with, and only earlier rows decide
    it (causal).
    """
    t = clock.astype(float).copy()
    same = np.concatenate(([False], segment[1:] == segment[:-1]))
    ties = np.flatnonzero(same & (np.concatenate(([np.inf], np.diff(clock))) == 0))
    for k in ties:
        t[k] = t[k - 1] + (clock[k] + STAMP_RESOLUTION_S - t[k - 1]) / 2
    return t, ties


def endpoint_mask(
    episode: Episode | np.ndarray | pd.Series, window: int = PAPER_WINDOW
) -> np.ndarray:
    """True on rows that end a full window of ``window`` rows inside one segment.

    These are the rows the paper's protocol scores (each window is labelled by its last
    row): row ``window - 1`` onwards of every segment. Takes an Episode or segment ids.
    """
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ConfigError(f"window={window!r}: give a whole number of rows >= 1")
    seg = episode.frame["segment"] if isinstance(episode, Episode) else episode
    seg = np.asarray(seg)
    rows = np.arange(len(seg))
    start = np.maximum.accumulate(np.where(segment_starts(seg), rows, 0))
    return rows - start >= window - 1


# -- the Episode -----------------------------------------------------------------------


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap radians to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2 * np.pi)


def _compass_to_heading(degrees: np.ndarray) -> np.ndarray:
    """Compass degrees (clockwise from north) to radians counter-clockwise from east."""
    return _wrap(np.pi / 2 - np.radians(degrees))


def _segments_meta(segment: np.ndarray, label: np.ndarray, clock: np.ndarray) -> list[dict]:
    out = []
    for seg_id, rows in segment_slices(segment):
        stamps = pd.to_datetime(clock[[rows.start, rows.stop - 1]], unit="s")
        out.append(
            {
                "segment": seg_id,
                "start_row": rows.start,
                "stop_row": rows.stop,
                "rows": rows.stop - rows.start,
                "attack_rows": int(label[rows].sum()),
                "clock_start": str(stamps[0]),
                "clock_stop": str(stamps[1]),
            }
        )
    return out


def _distance_m(lat0: float, lon0: float, lat1: float, lon1: float) -> float:
    """Great-circle distance in metres (haversine; a sphere is plenty for a plausibility
    bound)."""
    p0, p1 = math.radians(lat0), math.radians(lat1)
    dp, dl = p1 - p0, math.radians(lon1 - lon0)
    h = math.sin(dp / 2) ** 2 + math.cos(p0) * math.cos(p1) * math.sin(dl / 2) ** 2
    return 2 * _EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


def implausible_fixes(
    lat: np.ndarray, lon: np.ndarray, t: np.ndarray, segment: np.ndarray, fix: np.ndarray
) -> np.ndarray:
    """True on fix rows no vehicle's receiver reports (docs/avgps.md, 'Implausible fixes').

    Causal, one pass in row order: a fix at latitude or longitude exactly 0 (the logger's
    placeholder for no position) or farther from the segment's last plausible fix than
    ``MAX_FIX_SPEED_MPS · Δt + FIX_SLACK_M``. :data:`REANCHOR_FIXES` rejected fixes in a
    row that agree with each other by the same bound make the last of them the anchor, so
    one bad anchor cannot reject the rest of a segment.
    """
    bad = np.zeros(len(fix), dtype=bool)
    anchor: int | None = None
    run: list[int] = []

    def near(a: int, b: int) -> bool:
        allowed = MAX_FIX_SPEED_MPS * abs(t[b] - t[a]) + FIX_SLACK_M
        return _distance_m(lat[a], lon[a], lat[b], lon[b]) <= allowed

    for k in np.flatnonzero(fix):
        if anchor is not None and segment[anchor] != segment[k]:
            anchor, run = None, []
        if lat[k] == 0.0 or lon[k] == 0.0:
            bad[k] = True
            continue
        if anchor is None or near(anchor, k):
            anchor, run = k, []
            continue
        run = [*run, k] if run and near(run[-1], k) else [k]
        if len(run) >= REANCHOR_FIXES:
            anchor, run = k, []
        else:
            bad[k] = True
    return bad


def avgps_frame(
    raw: pd.DataFrame, source: str | Path, rules: SegmentRules | None = None
) -> tuple[pd.DataFrame, dict]:
    """Map a validated raw table to Episode columns; returns ``(frame, meta)``.

    Columns: the observation columns, ``gnss_course``, ``label``, ``clock_s`` (the
    recorded stamp) and ``ekf_flag`` where the file has the EKF Detector.
    """
    rules = rules or SegmentRules()
    clock, filled = clock_seconds(raw, source)
    run_time = hms_seconds(raw, "Run Time", source)
    segment = segment_rows(clock, run_time, rules)
    stamps, ties = break_ties(clock, segment)
    first = segment_starts(segment)
    seg_start = stamps[np.maximum.accumulate(np.where(first, np.arange(len(first)), 0))]
    t = stamps - seg_start

    fix = raw["Satellite Locks"].to_numpy() >= MIN_FIX_TYPE
    lat, lon = raw["GPS Latitude"].to_numpy(), raw["GPS Longitude"].to_numpy()
    implausible = np.flatnonzero(implausible_fixes(lat, lon, stamps, segment, fix))
    if len(implausible):
        fix[implausible] = False
        warnings.warn(
            f"{source}: {len(implausible)} fix(es) jump farther than a vehicle can move or "
            f"sit at 0° at {_rows_text(implausible)}; they are read as rows without a "
            "position (gnss_valid 0, gnss_e/gnss_n NaN, meta['implausible_fix_rows']); "
            "see docs/avgps.md, 'Implausible fixes'",
            RuntimeWarning,
            stacklevel=3,
        )
    ref = int(np.argmax(fix)) if fix.any() else 0
    east, north, _ = pymap3d.geodetic2enu(lat, lon, 0.0, lat[ref], lon[ref], 0.0)
    east[implausible] = north[implausible] = np.nan

    speed = raw["Velocity (m/s)"].to_numpy()
    yaw_rate = -_wrap(np.radians(raw["Yaw Rate (deg/s)"].to_numpy()))
    yaw_rate[first] = 0.0
    accel_long = np.zeros(len(speed))
    inside = ~first[1:]
    accel_long[1:][inside] = np.diff(speed)[inside] / np.diff(t)[inside]
    label = raw[LABEL_COLUMN].to_numpy().astype(np.int64)
    frame = pd.DataFrame(
        {
            "t": t,
            "segment": segment,
            "gnss_e": east,
            "gnss_n": north,
            "gnss_valid": fix.astype(np.int64),
            "gnss_hdop": raw["GPS HDOP"].to_numpy(),
            "gnss_sats": raw["Satellite Count"].to_numpy().astype(np.int64),
            "speed": speed,
            "yaw_rate": yaw_rate,
            "heading": _compass_to_heading(raw["Heading (deg)"].to_numpy()),
            "accel_long": accel_long,
            "accel_lat": speed * yaw_rate,
            "steering": np.radians(raw["Steering Angle (deg)"].to_numpy()),
            "gnss_course": _compass_to_heading(raw["GPS Course"].to_numpy()),
            "label": label,
            "clock_s": clock,
        }
    )
    if EKF_COLUMN in raw:
        frame["ekf_flag"] = raw[EKF_COLUMN].to_numpy().astype(np.int64)
    meta = {
        "rate_hz": RATE_HZ,
        "rows": len(frame),
        "segment_rules": asdict(rules),
        "segments": _segments_meta(segment, label, clock),
        "reference": {
            "row": ref,
            "lat_deg": float(lat[ref]),
            "lon_deg": float(lon[ref]),
            "alt_m": 0.0,
        },
        "implausible_fix_rows": implausible.tolist(),
        "time_filled_rows": filled.tolist(),
        "time_tie_rows": ties.tolist(),
    }
    return frame, meta


def avgps_episode(
    raw: pd.DataFrame,
    info: dict[str, Any],
    *,
    segment_rules: SegmentRules | None = None,
    blind: bool = False,
) -> Episode:
    """The Episode of a raw table from :func:`open_avgps` (``info`` is its file metadata)."""
    frame, meta = avgps_frame(raw, info["path"], segment_rules)
    meta = {
        **info,
        "attack": {"family": "recorded"} if frame["label"].any() else None,
        "protocol": {
            "window": PAPER_WINDOW,
            "gamma": PAPER_GAMMA,
            "endpoints": "rows window-1.. of each segment, labelled by their own row",
        },
        "blind": False,
        "hidden_columns": [],
        **meta,
    }
    episode = Episode(frame, meta, source=info["path"])
    return blind_episode(episode) if blind else episode


def load_avgps(
    dataset: int | str | Path,
    data_dir: str | Path | None = None,
    *,
    segment_rules: SegmentRules | None = None,
    blind: bool = False,
) -> Episode:
    """Load an AV-GPS dataset (1, 2, 3, ``d1-normal``, ``av-gps-N``) or CSV as an Episode.

    A named dataset is read from :func:`~spoofbench.datasets.fetch.avgps_dir` and must
    have its pinned git blob id. ``blind=True`` applies
    :func:`~spoofbench.datasets.shortcuts.blind_episode` (quality cues hidden).
    """
    raw, info = open_avgps(dataset, data_dir)
    return avgps_episode(raw, info, segment_rules=segment_rules, blind=blind)
