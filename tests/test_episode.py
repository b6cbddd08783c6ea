"""Episode schema: validation names the column and row; segments; CSV round trip."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spoofbench.episode import OBS_COLUMNS, Episode, segment_slices, segment_starts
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
