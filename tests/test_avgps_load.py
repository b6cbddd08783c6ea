"""AV-GPS loading on the real Datasets 2 and 3: sizes, labels, segments, mapping, EKF row."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import platformdirs
import pytest
from avgps_support import BLOB, D2, D3, flip_byte, git_blob, needs_data

from spoofbench.datasets import fetch
from spoofbench.datasets.avgps import (
    endpoint_mask,
    load_avgps,
    load_avgps_raw,
    resolve_dataset,
)
from spoofbench.datasets.shortcuts import BLIND_HDOP, BLIND_SATS, blind_episode
from spoofbench.episode import OBS_COLUMNS, Episode, validate_frame
from spoofbench.errors import ConfigError, DataError
from spoofbench.scoring import attack_events, event_metrics, step_metrics

pytestmark = needs_data


@pytest.fixture(scope="module")
def d2() -> Episode:
    return load_avgps(D2)


@pytest.fixture(scope="module")
def d3() -> Episode:
    return load_avgps(D3)


@pytest.fixture(scope="module")
def raw3() -> pd.DataFrame:
    return pd.read_csv(D3)  # read independently of the loader


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_sizes_and_labels(d2: Episode, d3: Episode) -> None:
    assert (len(d2), int((d2.labels == 0).sum()), int(d2.labels.sum())) == (6890, 5184, 1706)
    assert (len(d3), int((d3.labels == 0).sum()), int(d3.labels.sum())) == (636, 231, 405)


def test_d3_onsets_are_rows_142_and_412(d3: Episode) -> None:
    # Rows are 0-based data rows of the file (file line = row + 2).
    events = attack_events(d3.labels, d3.frame["t"], d3.frame["segment"])
    assert [(e.start, e.stop) for e in events] == [(142, 323), (412, 636)]


def test_d2_attack_rows_come_first(d2: Episode) -> None:
    assert d2.labels[:1706].all() and not d2.labels[1706:].any()


def test_segments(d2: Episode, d3: Episode) -> None:
    assert [s["start_row"] for s in d2.meta["segments"]] == [0, 171, 178, 389, 1706, 3964]
    assert [s["attack_rows"] for s in d2.meta["segments"]] == [171, 7, 211, 1317, 0, 0]
    assert d3.frame["segment"].nunique() == 1
    seg = d3.meta["segments"][0]
    assert (seg["clock_start"], seg["clock_stop"]) == ("2022-05-24 10:55:58", "2022-05-24 11:06:37")


def test_time(d2: Episode, d3: Episode) -> None:
    for ep in (d2, d3):
        for _, rows in ep.segments():
            t = ep.frame["t"].to_numpy()[rows]
            assert t[0] == 0 and (np.diff(t) > 0).all()
    # D3: first row has no stamp (filled 1 s before row 1's 10:55:59); ends at 11:06:37.
    assert d3.meta["time_filled_rows"] == [0]
    assert d3.frame["t"].iloc[-1] == 639.0
    stamp = pd.to_datetime(d3.frame["clock_s"], unit="s")
    assert str(stamp.iloc[1]) == "2022-05-24 10:55:59"
    # D2 has seven repeated stamps; each stays inside its stamped second.
    ties = d2.meta["time_tie_rows"]
    assert len(ties) == 7
    clock, t = d2.frame["clock_s"].to_numpy(), d2.frame["t"].to_numpy()
    offset = clock - t  # constant within a segment except on the moved rows
    for k in ties:
        assert 0 < offset[k - 1] - offset[k] < 1


def test_episodes_validate(d2: Episode, d3: Episode) -> None:
    for ep in (d2, d3, blind_episode(d2)):
        assert set(OBS_COLUMNS) <= set(ep.frame.columns)
        pd.testing.assert_frame_equal(validate_frame(ep.frame.copy()), ep.frame)
    assert d3.meta["rate_hz"] == 1.0 and d3.rate_hz == 1.0
    assert "Longitudinal Position (m)" not in d3.frame


def test_mapping_matches_raw_columns(d3: Episode, raw3: pd.DataFrame) -> None:
    f = d3.frame
    np.testing.assert_array_equal(f["label"], raw3["Data Type"])
    np.testing.assert_array_equal(f["ekf_flag"], raw3["EKF Detector"])
    np.testing.assert_array_equal(f["gnss_hdop"], raw3["GPS HDOP"])
    np.testing.assert_array_equal(f["gnss_sats"], raw3["Satellite Count"])
    np.testing.assert_array_equal(f["gnss_valid"], (raw3["Satellite Locks"] >= 2).astype(int))
    np.testing.assert_array_equal(f["speed"], raw3["Velocity (m/s)"])
    np.testing.assert_allclose(f["steering"], np.radians(raw3["Steering Angle (deg)"]))
    heading = np.pi / 2 - np.radians(raw3["Heading (deg)"].to_numpy())
    np.testing.assert_allclose(np.cos(f["heading"]), np.cos(heading), atol=1e-12)
    np.testing.assert_allclose(np.sin(f["heading"]), np.sin(heading), atol=1e-12)
    assert (f["heading"] > -math.pi).all() and (f["heading"] <= math.pi).all()


def test_east_north_plausible(d2: Episode, d3: Episode) -> None:
    for ep in (d2, d3):
        f = ep.frame
        keep = (
            (np.diff(f["segment"]) == 0)
            & (f["label"].to_numpy()[1:] == 0)
            & (f["label"].to_numpy()[:-1] == 0)
        )
        step = np.hypot(np.diff(f["gnss_e"]), np.diff(f["gnss_n"]))[keep]
        # A rover at ~1 m/s moves metres per 1 Hz step, not kilometres or millimetres.
        assert 0.5 < np.median(step) < 2.0
        assert np.percentile(step, 99) < 20
        normal = f["label"] == 0
        assert np.hypot(f["gnss_e"][normal], f["gnss_n"][normal]).max() < 3000
    ref = d3.meta["reference"]
    assert ref["row"] == 0 and (d3.frame["gnss_e"][0], d3.frame["gnss_n"][0]) == (0.0, 0.0)


def test_heading_follows_the_gnss_track(d3: Episode) -> None:
    """Our heading (CCW from east) points along the fixes; the compass reading does not."""
    f = d3.frame
    de, dn = np.diff(f["gnss_e"]), np.diff(f["gnss_n"])
    moving = (
        (np.hypot(de, dn) > 1)
        & (f["speed"].to_numpy()[1:] > 0.5)
        & (f["label"].to_numpy()[1:] == 0)
    )
    track = np.arctan2(dn, de)[moving]
    ours = np.abs(_wrap(track - f["heading"].to_numpy()[1:][moving]))
    compass_as_is = np.abs(
        _wrap(track - np.radians(pd.read_csv(D3)["Heading (deg)"].to_numpy()[1:][moving]))
    )
    assert np.degrees(np.median(ours)) < 20 < np.degrees(np.median(compass_as_is))


def test_yaw_rate_and_accelerations_are_causal_differences(d2: Episode) -> None:
    f = d2.frame
    first = np.r_[True, np.diff(f["segment"]) != 0]
    psi, v, t = f["heading"].to_numpy(), f["speed"].to_numpy(), f["t"].to_numpy()
    yaw = np.r_[0.0, _wrap(np.diff(psi))]
    yaw[first] = 0
    np.testing.assert_allclose(f["yaw_rate"], yaw, atol=1e-9)
    acc = np.r_[0.0, np.diff(v) / np.where(first[1:], 1.0, np.diff(t))]
    acc[first] = 0
    np.testing.assert_allclose(f["accel_long"], acc)
    np.testing.assert_allclose(f["accel_lat"], v * f["yaw_rate"])
    assert (f.loc[first, ["yaw_rate", "accel_long"]] == 0).all().all()


def test_recorded_ekf_row(d3: Episode) -> None:
    """The EKF flag as alarms on L = 10 endpoints: F1 0.9342, FAR 0, delays 22 and 28."""
    mask = endpoint_mask(d3, 10)
    assert mask.sum() == 636 - 9 and not mask[:9].any()
    y, a = d3.labels[mask], d3.frame["ekf_flag"].to_numpy()[mask]
    m = step_metrics(y, a)
    tp, fp, fn = int((y & a).sum()), int((~y & a).sum()), int((y & ~a).sum())
    assert (m["tp"], m["fp"], m["fn"]) == (tp, fp, fn) == (355, 0, 50)
    assert round(m["f1"], 4) == 0.9342 and m["far"] == 0
    events = event_metrics(y, a, d3.frame["t"][mask], d3.frame["segment"][mask])
    rows = np.flatnonzero(mask)
    assert rows[events["onset_row"]].tolist() == [142, 412]
    assert events["delay_steps"].tolist() == [22, 28]
    assert rows[events["detection_row"].astype(int)].tolist() == [164, 440]


def test_endpoint_mask_per_segment(d2: Episode) -> None:
    mask = endpoint_mask(d2, 10)
    lengths = [s["rows"] for s in d2.meta["segments"]]
    assert mask.sum() == sum(max(n - 9, 0) for n in lengths)
    assert not mask[171:178].any()  # the 7-row segment holds no full window
    assert mask[178 + 9] and not mask[178 + 8]
    np.testing.assert_array_equal(endpoint_mask(d2.frame["segment"], 10), mask)
    assert endpoint_mask(d2, 1).all()
    with pytest.raises(ConfigError, match="window"):
        endpoint_mask(d2, 0)


def test_blind_track_hides_quality_cues(d2: Episode) -> None:
    blind = load_avgps(D2, blind=True)
    f, g = d2.frame, blind.frame
    assert (g["gnss_hdop"] == BLIND_HDOP).all() and (g["gnss_sats"] == BLIND_SATS).all()
    assert (g["gnss_valid"] == 1).all()
    assert "ekf_flag" not in g and "clock_s" not in g
    for col in ("t", "segment", "gnss_e", "gnss_n", "speed", "heading", "yaw_rate", "label"):
        np.testing.assert_array_equal(f[col], g[col])
    # Nothing left in the quality columns to tell attack rows from normal ones.
    for col in ("gnss_hdop", "gnss_sats", "gnss_valid"):
        assert g[col].nunique() == 1
    assert blind.meta["blind"] and set(blind.meta["hidden_columns"]) >= {
        "gnss_hdop",
        "gnss_sats",
        "gnss_valid",
        "clock_s",
    }
    assert d2.meta["blind"] is False
    # On the full track the same columns separate the classes almost perfectly.
    assert f.loc[f["label"] == 1, "gnss_hdop"].median() == 100
    assert f.loc[f["label"] == 0, "gnss_hdop"].median() < 3
    assert f.loc[f["label"] == 1, "gnss_valid"].mean() < 0.01


def test_meta_and_blob(d3: Episode) -> None:
    assert d3.meta["blob"] == git_blob(D3.read_bytes()) == BLOB["3"]
    assert d3.meta["source"] == "AV-GPS-Dataset-3.csv" and d3.meta["dataset"] is None
    assert d3.meta["protocol"]["window"] == 10 and d3.meta["protocol"]["gamma"] == 0.5
    assert d3.meta["attack"] == {"family": "recorded"}


def test_named_dataset_from_data_dir(tmp_path, monkeypatch) -> None:
    folder = tmp_path / "av-gps"
    folder.mkdir()
    (folder / D3.name).symlink_to(D3)
    ep = load_avgps(3, tmp_path)
    assert ep.meta["dataset"] == "3" and ep.meta["commit"] == fetch.AVGPS_COMMIT
    assert ep.meta["scenario"] == "av-gps-3"
    monkeypatch.setenv("SPOOFBENCH_DATA", str(tmp_path))
    assert len(load_avgps("av-gps-3")) == 636
    assert len(load_avgps_raw("3")) == 636
    with pytest.raises(DataError, match=r"not downloaded.*fetch av-gps --only 2"):
        load_avgps(2)


def test_named_dataset_must_have_the_pinned_blob(tmp_path) -> None:
    folder = tmp_path / "av-gps"
    folder.mkdir()
    (folder / D3.name).write_bytes(flip_byte(D3.read_bytes(), 5000))
    with pytest.raises(DataError, match=r"git blob id .* is not the pinned 612aebf0.*fetch"):
        load_avgps(3, tmp_path)
    # As a plain path the same file loads unchecked, with its own blob id recorded.
    ep = load_avgps(folder / D3.name)
    assert ep.meta["blob"] != BLOB["3"]


def test_dataset_names() -> None:
    with pytest.raises(ConfigError, match="unknown AV-GPS dataset 'av-gps-7'"):
        resolve_dataset("av-gps-7")
    with pytest.raises(DataError, match="no such AV-GPS CSV"):
        resolve_dataset("/nonexistent/x.csv")


def test_data_dir_resolution(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("SPOOFBENCH_DATA", raising=False)
    assert fetch.resolve_data_dir() == Path(platformdirs.user_data_dir("spoofbench"))
    monkeypatch.setenv("SPOOFBENCH_DATA", str(tmp_path / "env"))
    assert fetch.resolve_data_dir() == tmp_path / "env"
    assert fetch.resolve_data_dir(tmp_path / "arg") == tmp_path / "arg"
    assert fetch.avgps_dir(tmp_path) == tmp_path / "av-gps"
    assert fetch.avgps_dir() == tmp_path / "env" / "av-gps"
