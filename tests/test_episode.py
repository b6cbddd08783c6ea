"""Episode schema: validation names the column and row; segments; CSV round trip."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spoofbench.episode import (
    _FINITE,
    _RANGES,
    INT_COLUMNS,
    OBS_COLUMNS,
    OPTIONAL_OBS_COLUMNS,
    TRUTH_COLUMNS,
    Episode,
    _fail,
    segment_slices,
    segment_starts,
    validate_columns,
    validate_frame,
)
from spoofbench.errors import DataError


def frame(n: int = 20, segments: tuple[int, ...] = (0,)) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    seg = np.repeat(segments, n // len(segments))
    t = np.concatenate([np.arange(np.sum(seg == s)) * 0.1 for s in segments])
    data = {c: np.zeros(len(seg)) for c in OBS_COLUMNS}
    data.update(
        t=t,
        segment=seg,
        gnss_e=rng.normal(size=len(seg)),
        gnss_n=rng.normal(size=len(seg)),
        gnss_valid=1,
        gnss_hdop=1.2,
        gnss_sats=8,
        speed=20.0,
        heading=0.3,
    )
    data["label"] = 0
    return pd.DataFrame(data)


def test_valid_frame_gets_canonical_dtypes() -> None:
    ep = Episode(frame(), {"rate_hz": 10})
    assert ep.frame["segment"].dtype == np.int64
    assert ep.frame["label"].dtype == np.int64
    assert ep.rate_hz == 10
    assert list(ep.observations().columns) == list(OBS_COLUMNS)
    assert list(ep.truth().columns) == ["label"]


def test_rate_from_time_steps() -> None:
    assert Episode(frame()).rate_hz == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("column", "value", "row", "needle"),
    [
        ("heading", 45.0, 3, "radians (not degrees)"),
        ("yaw_rate", 20.0, 4, "rad/s"),
        ("speed", 120.0, 2, "km/h"),
        ("gnss_valid", 2, 5, "0 or 1"),
        ("speed", np.nan, 7, "non-finite"),
        ("gnss_e", "abc", 6, "not a number"),
    ],
)
def test_bad_values_name_column_and_row(column, value, row, needle) -> None:
    df = frame()
    df[column] = df[column].astype(object)
    df.loc[row, column] = value
    with pytest.raises(DataError) as err:
        Episode(df, source="x.csv")
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("x.csv: column") and repr(column) in msg and f"row {row}" in msg
    assert needle in msg


def test_missing_column_is_listed() -> None:
    with pytest.raises(DataError, match="missing column.*gnss_hdop"):
        Episode(frame().drop(columns=["gnss_hdop"]))


def test_time_must_increase_within_a_segment_only() -> None:
    Episode(frame(20, (0, 1)))  # t restarts at the segment boundary: fine
    df = frame()
    df.loc[5, "t"] = df.loc[4, "t"]
    with pytest.raises(DataError, match=r"'t', row 5: time does not increase"):
        Episode(df)


def test_invalid_fix_may_have_no_position() -> None:
    df = frame()
    df.loc[3, ["gnss_e", "gnss_valid"]] = [np.nan, 0]
    Episode(df)
    df.loc[3, "gnss_valid"] = 1
    with pytest.raises(DataError, match=r"'gnss_e', row 3"):
        Episode(df)


def test_empty_episode_is_rejected() -> None:
    with pytest.raises(DataError, match="no rows"):
        Episode(frame().iloc[:0])


def test_segments() -> None:
    seg = np.array([0, 0, 1, 1, 1, 3])
    assert list(segment_slices(seg)) == [(0, slice(0, 2)), (1, slice(2, 5)), (3, slice(5, 6))]
    assert segment_starts(seg).tolist() == [True, False, True, False, False, True]
    assert [s for s, _ in Episode(frame(20, (0, 1))).segments()] == [0, 1]


def test_csv_round_trip(tmp_path) -> None:
    ep = Episode(frame(), {"scenario": "x", "rate_hz": 10})
    ep.to_csv(tmp_path / "ep.csv")
    back = Episode.read_csv(tmp_path / "ep.csv")
    pd.testing.assert_frame_equal(back.frame, ep.frame)
    assert back.meta == ep.meta
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.csv", "ep.csv.json"]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b'{"scenario": "x",', r"broken episode metadata \(JSON: .* at line 1, column \d+\)"),
        (b"\xff\xfe{}", r"byte 0 is not UTF-8"),
        (b"[1, 2]", r"episode metadata must be a JSON object \{\.\.\.\}, got list"),
    ],
)
def test_broken_metadata_sidecar_is_one_line_naming_it(tmp_path, content, needle) -> None:
    Episode(frame(), {"scenario": "x"}).to_csv(tmp_path / "ep.csv")
    sidecar = tmp_path / "ep.csv.json"
    sidecar.write_bytes(content)
    with pytest.raises(DataError, match=needle) as info:
        Episode.read_csv(tmp_path / "ep.csv")
    text = str(info.value)
    assert text.startswith(f"{sidecar}: ") and "\n" not in text
    assert text.endswith("fix it, or delete it to read ep.csv without metadata")
    sidecar.unlink()  # as the message says: without it the table reads, with no metadata
    assert Episode.read_csv(tmp_path / "ep.csv").meta == {}


def test_writing_onto_a_folder_is_refused_and_writes_nothing(tmp_path) -> None:
    from spoofbench.errors import ConfigError

    ep = Episode(frame(), {"scenario": "x"})
    (tmp_path / "out").mkdir()
    with pytest.raises(
        ConfigError, match=r"out: is a folder; give a CSV file path .*out/episode\.csv"
    ):
        ep.to_csv(tmp_path / "out")
    (tmp_path / "ep.csv.json").mkdir()  # a folder where the metadata goes: no CSV either
    with pytest.raises(
        ConfigError, match=r"ep\.csv\.json: is a folder where the episode's metadata"
    ):
        ep.to_csv(tmp_path / "ep.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.csv.json", "out"]
    assert list((tmp_path / "out").iterdir()) == []


# -- the array-based validator is the column-by-column one -----------------------------------


def reference_validate(frame: pd.DataFrame, source: str = "<episode>") -> pd.DataFrame:
    """The validator as it was, one pandas operation per column: the reference that
    :func:`validate_frame` (checks on numpy arrays, one table at the end) must equal, in
    its result and in its errors."""
    missing = [c for c in (*OBS_COLUMNS, "label") if c not in frame.columns]
    if missing:
        raise DataError(
            f"{source}: missing column(s) {', '.join(missing)}; an episode needs "
            f"{', '.join((*OBS_COLUMNS, 'label'))}"
        )
    if len(frame) == 0:
        raise DataError(f"{source}: the episode has no rows")
    frame = frame.reset_index(drop=True)
    for col in (*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS, *TRUTH_COLUMNS):
        if col not in frame:
            continue
        values = pd.to_numeric(frame[col], errors="coerce")
        bad = np.flatnonzero(values.isna().to_numpy() & frame[col].notna().to_numpy())
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                f"not a number ({frame[col].iloc[bad[0]]!r})",
                "give numeric values",
            )
        frame[col] = values.astype(float)
    for col in _FINITE + ("label",):
        bad = np.flatnonzero(~np.isfinite(frame[col].to_numpy()))
        if len(bad):
            raise _fail(source, col, bad, "missing or non-finite value", "fill or drop those rows")
    valid = frame["gnss_valid"].to_numpy() > 0
    for col in ("gnss_e", "gnss_n"):
        bad = np.flatnonzero(valid & ~np.isfinite(frame[col].to_numpy()))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                "non-finite position on a row with gnss_valid=1",
                "set gnss_valid=0 there or give the position",
            )
    for col, (lo, hi, unit) in _RANGES.items():
        if col not in frame:
            continue
        v = frame[col].to_numpy()
        bad = np.flatnonzero(np.isfinite(v) & ((v < lo) | (v > hi)))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                f"value {v[bad[0]]:g} outside [{lo:g}, {hi:g}]",
                f"expected {unit}",
            )
    t, seg = frame["t"].to_numpy(), frame["segment"].to_numpy()
    bad = np.flatnonzero((seg[1:] == seg[:-1]) & (np.diff(t) <= 0)) + 1
    if len(bad):
        raise _fail(
            source,
            "t",
            bad,
            "time does not increase within its segment",
            "sort by time or start a new segment there",
        )
    for col in INT_COLUMNS:
        if col not in frame:
            continue
        v = frame[col].to_numpy()
        bad = np.flatnonzero(np.isfinite(v) & ((v != np.round(v)) | (np.abs(v) > 2.0**53)))
        if len(bad):
            raise _fail(
                source,
                col,
                bad,
                f"value {v[bad[0]]!r} is not a whole number below 2**53",
                "give whole numbers",
            )
        frame[col] = frame[col].astype(np.int64)
    return frame


def outcome(check, frame: pd.DataFrame):
    """The validated table, or the error's type and line."""
    try:
        return check(frame, "hostile.csv")
    except Exception as exc:  # noqa: BLE001 (compared, not handled)
        return f"{type(exc).__name__}: {exc}"


def assert_same(a, b) -> None:
    """Equal outcomes: the same error line, or the same table to the bit (-0.0 is not 0.0)."""
    assert type(a) is type(b), (a, b)
    if isinstance(a, str):
        assert a == b
        return
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    for col in a.columns:
        if a[col].dtype.kind in "fi":
            assert a[col].to_numpy().tobytes() == b[col].to_numpy().tobytes(), col


cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.sampled_from([0, 1, 0.5, -0.0, 1e300, float("nan"), "x", "1.5", None, True]),
)


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(
    n=st.integers(1, 8),
    seed=st.integers(0, 2**16),
    edits=st.lists(
        st.tuples(
            st.sampled_from([*OBS_COLUMNS, "label", "gnss_speed", "true_e", "extra"]),
            st.integers(0, 7),
            cells,
        ),
        max_size=4,
    ),
    as_object=st.booleans(),
    drop=st.one_of(st.none(), st.sampled_from([*OBS_COLUMNS, "label"])),
    shuffle=st.booleans(),
)
def test_validate_frame_equals_the_column_by_column_reference(
    n, seed, edits, as_object, drop, shuffle
) -> None:
    rng = np.random.default_rng(seed)
    df = frame(n)
    df["gnss_speed"] = rng.uniform(0, 30, n)
    df["true_e"] = df["gnss_e"] + 0.1
    df["extra"] = rng.integers(0, 5, n)
    df["note"] = [f"r{i}" for i in range(n)]
    if as_object:
        df = df.astype(object)
    for col, row, value in edits:
        if not as_object:
            df[col] = df[col].astype(object)
        df.loc[row % n, col] = value
    if drop is not None:
        df = df.drop(columns=drop)
    if shuffle:
        df = df[list(rng.permutation(df.columns))]
        df.index = rng.permutation(n) + 100
    assert_same(outcome(validate_frame, df.copy()), outcome(reference_validate, df.copy()))
    columns = {c: df[c].to_numpy(copy=True) for c in df.columns}
    if df.columns.is_unique and not isinstance(outcome(reference_validate, df.copy()), str):
        assert_same(
            outcome(lambda f, s: validate_columns(columns, s), df),
            outcome(reference_validate, pd.DataFrame(columns)),
        )


def test_episode_owns_its_table_and_keeps_extra_columns() -> None:
    df = frame()
    df["note"] = "kept"
    ep = Episode(df)
    df.loc[0, "gnss_e"] = 99.0
    assert ep.frame.loc[0, "gnss_e"] != 99.0 and list(ep.frame["note"]) == ["kept"] * len(df)
    columns = {c: df[c].to_numpy(copy=True) for c in df.columns}
    built = Episode.from_columns(columns, {"rate_hz": 10}, source="cols")
    columns["speed"][:] = -1.0
    assert (built.frame["speed"] == 20.0).all() and built.rate_hz == 10
    assert built.frame["segment"].dtype == np.int64


def test_a_schema_column_twice_is_one_line() -> None:
    twice = pd.concat([frame(), frame()[["speed"]]], axis=1)
    with pytest.raises(DataError, match="'speed' appears more than once"):
        Episode(twice)
    # a column outside the schema may repeat, and both copies ride along
    extra = pd.concat([frame(), frame()[["speed", "speed"]].set_axis(["x", "x"], axis=1)], axis=1)
    assert list(Episode(extra).frame.columns).count("x") == 2
