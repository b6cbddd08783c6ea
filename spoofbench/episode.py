"""The Episode: one table schema for synthetic and real (AV-GPS) data.

An Episode is a pandas table sampled at the detector rate (the GNSS rate), in SI units:
planar local east/north in metres, angles in radians, time in seconds. Observation
columns are what a detector may see; truth columns are for scoring only. Keeping both in
one table makes a run easy to inspect and plot, and :meth:`Episode.observations` is the
only door through which detectors receive data.

``segment`` marks continuous stretches; nothing (differences, windows, detector state)
may cross a segment boundary.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench import atomic
from spoofbench.errors import ConfigError, DataError
from spoofbench.roadmap import RoadMap

#: Columns every episode has and a detector may see.
OBS_COLUMNS: tuple[str, ...] = (
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "gnss_hdop",
    "gnss_sats",
    "speed",
    "yaw_rate",
    "heading",
    "accel_long",
    "accel_lat",
    "steering",
)
#: The lane camera's observation columns (docs/sensors.md, 'Lane camera'): in the
#: episodes of a profile with a camera (``cam_conf = 0``, the others NaN, where it sees no
#: lane); a profile without one, and AV-GPS, have none.
CAMERA_COLUMNS: tuple[str, ...] = ("cam_lateral", "cam_heading", "cam_width", "cam_conf")
#: Observation columns an episode may add (GNSS-reported velocity and course, the lane
#: camera).
OPTIONAL_OBS_COLUMNS: tuple[str, ...] = ("gnss_speed", "gnss_course", *CAMERA_COLUMNS)
#: Truth columns: scoring only, never passed to a detector. ``label`` is required.
TRUTH_COLUMNS: tuple[str, ...] = (
    "label",
    "true_e",
    "true_n",
    "offset_e",
    "offset_n",
    "true_heading",
    "true_speed",
    "lane_lateral",
    "lane_width",
    "lane_heading",
)

#: Columns stored as integers (every other column is float).
INT_COLUMNS: tuple[str, ...] = ("segment", "gnss_valid", "gnss_sats", "label")

#: Columns that must be finite on every row (GNSS position may be NaN while invalid).
_FINITE = (
    "t",
    "segment",
    "gnss_valid",
    "gnss_hdop",
    "gnss_sats",
    "speed",
    "yaw_rate",
    "heading",
    "accel_long",
    "accel_lat",
    "steering",
)
#: Plausible ranges in SI units; values outside usually mean degrees or km/h slipped in.
_RANGES: dict[str, tuple[float, float, str]] = {
    "heading": (-2 * math.pi - 1e-6, 2 * math.pi + 1e-6, "radians (not degrees)"),
    "yaw_rate": (-6.0, 6.0, "rad/s (not deg/s)"),
    "steering": (-math.pi / 2, math.pi / 2, "radians (not degrees)"),
    "gnss_course": (-2 * math.pi - 1e-6, 2 * math.pi + 1e-6, "radians (not degrees)"),
    "speed": (-5.0, 90.0, "m/s (not km/h)"),
    "gnss_valid": (0, 1, "0 or 1"),
    "label": (0, 1, "0 or 1"),
    "gnss_hdop": (0.0, 1000.0, "a dilution of precision"),
    "gnss_sats": (0, 200, "a satellite count"),
    "cam_conf": (0.0, 1.0, "a confidence in [0, 1] (0 = no lane seen)"),
    "cam_heading": (-2 * math.pi - 1e-6, 2 * math.pi + 1e-6, "radians (not degrees)"),
}


@dataclass
class Episode:
    """A validated episode table plus metadata (scenario, seeds, attack, rate, …) and the
    static road map of its scenario (``road_map``; None where there is none, e.g. AV-GPS).

    The map is what a detector may know of the road (docs/ARCHITECTURE.md, 'The road
    map'); it is not written to an episode CSV.
    """

    frame: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)
    source: str = "<episode>"
    road_map: RoadMap | None = None

    def __post_init__(self) -> None:
        self.frame = validate_frame(self.frame, self.source)
        _check_road_map(self.road_map, self.source)

    @classmethod
    def from_columns(
        cls,
        columns: Mapping[str, Any],
        meta: dict[str, Any] | None = None,
        source: str = "<episode>",
        road_map: RoadMap | None = None,
    ) -> Episode:
        """An episode from named column arrays, validated as its table would be
        (:func:`validate_columns`) without building that table first."""
        episode = cls.__new__(cls)
        episode.frame = validate_columns(columns, source)
        episode.meta = {} if meta is None else meta
        episode.source = source
        episode.road_map = _check_road_map(road_map, source)
        return episode

    # -- views -------------------------------------------------------------------------
    @property
    def obs_columns(self) -> list[str]:
        return [c for c in (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS) if c in self.frame]

    def observations(self) -> pd.DataFrame:
        """What a detector may see: observation columns only, never truth, and the road
        map in the table's ``attrs["road_map"]`` (None where the episode has none)."""
        obs = self.frame[self.obs_columns]
        obs.attrs["road_map"] = self.road_map
        return obs

    def truth(self) -> pd.DataFrame:
        return self.frame[[c for c in TRUTH_COLUMNS if c in self.frame]]

    @property
    def labels(self) -> np.ndarray:
        return self.frame["label"].to_numpy(dtype=np.int8)

    @property
    def rate_hz(self) -> float:
        """Nominal sample rate: from metadata, else the median step of ``t``."""
        if "rate_hz" in self.meta:
            return float(self.meta["rate_hz"])
        dt = np.diff(self.frame["t"].to_numpy())
        same = np.diff(self.frame["segment"].to_numpy()) == 0
        return float(1.0 / np.median(dt[same])) if same.any() else 1.0

    def __len__(self) -> int:
        return len(self.frame)

    def segments(self) -> Iterator[tuple[int, slice]]:
        """Yield ``(segment_id, row_slice)`` for each continuous stretch, in order."""
        yield from segment_slices(self.frame["segment"].to_numpy())

    # -- files -------------------------------------------------------------------------
    def to_csv(self, path: str | Path) -> None:
        """Write the table atomically, with metadata in a ``.json`` file beside it.

        A folder at either path is refused before anything is written (a rename cannot
        replace a folder, and half an episode, CSV without metadata, must not appear).
        """
        path = check_csv_target(path)
        atomic.write_with(path, lambda tmp: self.frame.to_csv(tmp, index=False))
        atomic.write_json(meta_path(path), self.meta)

    @classmethod
    def read_csv(cls, path: str | Path) -> Episode:
        """Read an episode CSV and its ``.json`` metadata (optional); a metadata file that
        cannot be read or is not a JSON object is one error naming it."""
        path = Path(path)
        try:
            frame = pd.read_csv(path)
        except (OSError, pd.errors.ParserError, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: cannot read episode CSV: {exc}") from None
        except pd.errors.EmptyDataError:
            raise DataError(f"{path}: the episode CSV is empty; write it again") from None
        return cls(frame, read_meta(path), source=str(path))


def _check_road_map(road_map: Any, source: str) -> RoadMap | None:
    if road_map is not None and not isinstance(road_map, RoadMap):
        raise DataError(
            f"{source}: road_map must be a spoofbench.roadmap.RoadMap or None, got "
            f"{type(road_map).__name__}"
        )
    return road_map


def check_csv_target(path: str | Path) -> Path:
    """``path`` as a Path, once neither it nor its metadata file is a folder (what
    ``spoofbench episode --out`` checks before it simulates anything)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(
            f"{path}: is a folder; give a CSV file path for the episode, e.g. "
            f"{path / 'episode.csv'}"
        )
    if meta_path(path).is_dir():
        raise ConfigError(
            f"{meta_path(path)}: is a folder where the episode's metadata file goes; "
            "remove it or write the episode under another name"
        )
    return path


def meta_path(path: str | Path) -> Path:
    """The metadata file of an episode CSV: ``<name>.csv.json`` beside it."""
    path = Path(path)
    return path.with_suffix(path.suffix + ".json")


def read_meta(path: str | Path) -> dict[str, Any]:
    """The metadata of the episode CSV at ``path`` ({} when it has no ``.json`` file)."""
    target = meta_path(path)
    if not target.exists():
        return {}
    fix = f"fix it, or delete it to read {Path(path).name} without metadata"
    try:
        meta = json.loads(target.read_text(encoding="utf-8"))
    except IsADirectoryError:
        raise DataError(f"{target}: is a folder, not the episode's metadata file; {fix}") from None
    except OSError as exc:
        raise DataError(f"{target}: cannot read the episode metadata ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{target}: byte {exc.start} is not UTF-8, so this is not the episode's metadata "
            f"JSON; {fix}"
        ) from None
    except json.JSONDecodeError as exc:
        raise DataError(
            f"{target}: broken episode metadata (JSON: {exc.msg} at line {exc.lineno}, "
            f"column {exc.colno}); {fix}"
        ) from None
    if not isinstance(meta, dict):
        raise DataError(
            f"{target}: episode metadata must be a JSON object {{...}}, got "
            f"{type(meta).__name__}; {fix}"
        )
    return meta


def segment_slices(segment: np.ndarray) -> Iterator[tuple[int, slice]]:
    """Continuous runs of equal segment ids as ``(id, slice)``."""
    if len(segment) == 0:
        return
    cuts = np.flatnonzero(np.diff(segment) != 0) + 1
    starts = np.concatenate(([0], cuts))
    stops = np.concatenate((cuts, [len(segment)]))
    for a, b in zip(starts, stops, strict=True):
        yield int(segment[a]), slice(int(a), int(b))


def segment_starts(segment: np.ndarray) -> np.ndarray:
    """Boolean mask, True on the first row of every segment."""
    first = np.ones(len(segment), dtype=bool)
    first[1:] = segment[1:] != segment[:-1]
    return first


def _fail(source: str, column: str, rows: np.ndarray, problem: str, fix: str) -> DataError:
    shown = ", ".join(str(int(r)) for r in rows[:5])
    more = f" (+{len(rows) - 5} more)" if len(rows) > 5 else ""
    return DataError(f"{source}: column {column!r}, row {shown}{more}: {problem}; {fix}")


def validate_frame(frame: pd.DataFrame, source: str = "<episode>") -> pd.DataFrame:
    """Check the schema and return the frame with canonical dtypes.

    Raises :class:`DataError` naming the column and the first bad rows.
    """
    if not isinstance(frame, pd.DataFrame):
        raise DataError(
            f"{source}: an episode must be a pandas DataFrame, got {type(frame).__name__}"
        )
    _check_names(frame.columns, source)
    if len(frame) == 0:
        raise DataError(f"{source}: the episode has no rows")
    if not frame.columns.is_unique:
        twice = [c for c in _SCHEMA if (frame.columns == c).sum() > 1]
        if twice:
            raise DataError(f"{source}: column {twice[0]!r} appears more than once; keep one")
    values = [column for _, column in frame.items()]
    return _validated(frame.columns, values, len(frame), source)


def validate_columns(columns: Mapping[str, Any], source: str = "<episode>") -> pd.DataFrame:
    """:func:`validate_frame` of ``pd.DataFrame(columns)``, checked on the arrays before
    any table is built (how the sensors and attacks make their episodes)."""
    _check_names(columns, source)
    lengths = {len(v) for v in columns.values()}
    if len(lengths) > 1:
        raise DataError(f"{source}: columns of different lengths {sorted(lengths)}; give one")
    if lengths == {0}:
        raise DataError(f"{source}: the episode has no rows")
    names = list(columns)
    values = [
        pd.Series(v) if not isinstance(v, pd.Series | np.ndarray) else v for v in columns.values()
    ]
    return _validated(pd.Index(names), values, lengths.pop(), source)


#: Every column the schema knows, in the order they are checked.
_SCHEMA: tuple[str, ...] = (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS, *TRUTH_COLUMNS)


def _check_names(names: Any, source: str) -> None:
    missing = [c for c in (*OBS_COLUMNS, "label") if c not in names]
    if missing:
        raise DataError(
            f"{source}: missing column(s) {', '.join(missing)}; an episode needs "
            f"{', '.join((*OBS_COLUMNS, 'label'))}"
        )


def _validated(names: pd.Index, values: list[Any], n: int, source: str) -> pd.DataFrame:
    """The checks of :func:`validate_frame` on column values (Series or arrays) and the
    table they make. Every check runs on numpy arrays and the table is built once at the
    end: the main job validates hundreds of episodes, and a pandas operation per column
    per episode cost more than emulating the sensors."""
    where = {name: i for i, name in enumerate(names)}
    arrays = {col: _as_float(values[where[col]], source, col) for col in _SCHEMA if col in where}
    for col in _FINITE + ("label",):
        bad = np.flatnonzero(~np.isfinite(arrays[col]))
        if len(bad):
            raise _fail(source, col, bad, "missing or non-finite value", "fill or drop those rows")
    if "cam_conf" in arrays:
        bad = np.flatnonzero(~np.isfinite(arrays["cam_conf"]))
        if len(bad):
            raise _fail(
                source, "cam_conf", bad, "missing or non-finite value", "use 0 for no lane seen"
            )
    valid = arrays["gnss_valid"] > 0
    for col in ("gnss_e", "gnss_n"):
        bad = np.flatnonzero(valid & ~np.isfinite(arrays[col]))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                "non-finite position on a row with gnss_valid=1",
                "set gnss_valid=0 there or give the position",
            )
    for col, (lo, hi, unit) in _RANGES.items():
        if col not in arrays:
            continue
        v = arrays[col]
        bad = np.flatnonzero(np.isfinite(v) & ((v < lo) | (v > hi)))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                f"value {v[bad[0]]:g} outside [{lo:g}, {hi:g}]",
                f"expected {unit}",
            )
    t = arrays["t"]
    seg = arrays["segment"]
    same = seg[1:] == seg[:-1]
    bad = np.flatnonzero(same & (np.diff(t) <= 0)) + 1
    if len(bad):
        raise _fail(
            source,
            "t",
            bad,
            "time does not increase within its segment",
            "sort by time or start a new segment there",
        )
    for col in INT_COLUMNS:
        if col not in arrays:
            continue
        v = arrays[col]
        # Whole numbers that int64 holds exactly; 0.5 would become 0 and 9.3e18 wrap.
        bad = np.flatnonzero(np.isfinite(v) & ((v != np.round(v)) | (np.abs(v) > 2.0**53)))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                f"value {v[bad[0]]!r} is not a whole number below 2**53",
                "give whole numbers",
            )
        arrays[col] = v.astype(np.int64)
    # Columns outside the schema ride along as they are, in their places.
    parts = {
        i: arrays[name] if name in arrays else _extra(values[i], n) for i, name in enumerate(names)
    }
    out = pd.DataFrame(parts, index=pd.RangeIndex(n))
    out.columns = names
    return out


def _extra(values: Any, n: int) -> Any:
    """A column outside the schema, as a Series on the table's row numbers."""
    if isinstance(values, pd.Series):
        return values.reset_index(drop=True)
    return pd.Series(values, index=pd.RangeIndex(n))


def _as_float(column: pd.Series | np.ndarray, source: str, name: str) -> np.ndarray:
    """A schema column as a fresh float64 array (the episode owns its data), or one
    line naming the first cell that is not a number."""
    if isinstance(column.dtype, np.dtype) and column.dtype.kind in "biuf":
        return (
            np.array(column, dtype=float)
            if isinstance(column, np.ndarray)
            else np.array(column.to_numpy(), dtype=float)
        )
    if not isinstance(column, pd.Series):
        column = pd.Series(column)
    values = pd.to_numeric(column, errors="coerce")
    bad = np.flatnonzero(values.isna().to_numpy() & column.notna().to_numpy())
    if len(bad):
        raise _fail(
            source,
            name,
            bad,
            f"not a number ({column.iloc[bad[0]]!r})",
            "give numeric values",
        )
    return np.array(values.astype(float).to_numpy(), dtype=float)


def frame_scalars(columns: Mapping[str, np.ndarray]) -> dict[str, int | float]:
    """One frame's length-1 column arrays as Python scalars, with the schema's dtypes
    (what the streaming paths hand on, frame by frame)."""
    return {c: int(v[0]) if c in INT_COLUMNS else float(v[0]) for c, v in columns.items()}
