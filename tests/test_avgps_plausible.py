"""AV-GPS fixes no vehicle's receiver reports (latitude 0, a 3,382 km jump) are read as rows
without a position, with one warning; the real files have none (docs/avgps.md,
'Implausible fixes')."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from avgps_support import D3, csv_lines, needs_data, set_field, write_csv

from spoofbench.datasets.avgps import (
    FIX_SLACK_M,
    MAX_FIX_SPEED_MPS,
    implausible_fixes,
    load_avgps,
    load_avgps_raw,
)

pytestmark = needs_data


def _fix_rows() -> np.ndarray:
    raw = load_avgps_raw(D3)
    return np.flatnonzero(raw["Satellite Locks"].to_numpy() >= 2)


def _edited(tmp_path: Path, edits: dict[int, dict[str, str]]) -> Path:
    lines = csv_lines(D3)
    header = lines[0]
    for row, fields in edits.items():
        for column, value in fields.items():
            lines[row + 1] = set_field(lines[row + 1], header, column, value)
    return write_csv(tmp_path / "d3-edited.csv", lines)


def test_real_files_have_no_implausible_fix() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        episode = load_avgps(D3)
    assert episode.meta["implausible_fix_rows"] == []


def test_latitude_zero_with_a_fix_is_no_position(tmp_path: Path) -> None:
    fixes = _fix_rows()
    row = int(fixes[len(fixes) // 2])
    clean = load_avgps(D3)
    path = _edited(tmp_path, {row: {"GPS Latitude": "0"}})
    with pytest.warns(RuntimeWarning, match=rf"1 fix\(es\) jump.*data row {row} ") as caught:
        episode = load_avgps(path)
    assert len(caught) == 1
    assert episode.meta["implausible_fix_rows"] == [row]
    frame = episode.frame
    assert frame["gnss_valid"].iloc[row] == 0
    assert math.isnan(frame["gnss_e"].iloc[row]) and math.isnan(frame["gnss_n"].iloc[row])
    others = np.arange(len(frame)) != row
    # every other row is exactly what the untouched file gives (the next fix is not blamed)
    for col in ("gnss_valid", "gnss_e", "gnss_n"):
        np.testing.assert_array_equal(
            frame[col].to_numpy()[others], clean.frame[col].to_numpy()[others]
        )


def test_a_bad_first_fix_is_not_the_reference(tmp_path: Path) -> None:
    first = int(_fix_rows()[0])
    clean = load_avgps(D3)
    path = _edited(tmp_path, {first: {"GPS Latitude": "0"}})
    with pytest.warns(RuntimeWarning):
        episode = load_avgps(path, blind=True)
    assert episode.meta["implausible_fix_rows"] == [first]
    assert episode.meta["reference"]["row"] != first
    e = episode.frame["gnss_e"].to_numpy()
    # blind: no position there, so no valid row is thousands of kilometres away
    assert episode.frame["gnss_valid"].iloc[first] == 0
    valid = episode.frame["gnss_valid"].to_numpy() > 0
    assert np.nanmax(np.abs(e[valid & (clean.frame["gnss_valid"].to_numpy() > 0)])) < 1e3


def test_jump_bound_and_reanchoring() -> None:
    """Unit check of the causal rule on hand-made fixes 1 s apart along a meridian."""
    metres_per_deg = math.pi * 6371008.8 / 180
    allowed = MAX_FIX_SPEED_MPS + FIX_SLACK_M
    north = np.array([0.0, 10.0, 10.0 + 0.99 * allowed, 1e7, 20.0, 30.0])
    lat = 32.0 + north / metres_per_deg
    lon = np.full(len(lat), -106.0)
    t = np.arange(len(lat), dtype=float)
    seg = np.zeros(len(lat), dtype=int)
    fix = np.ones(len(lat), dtype=bool)
    bad = implausible_fixes(lat, lon, t, seg, fix)
    assert bad.tolist() == [False, False, False, True, False, False]
    # a receiver that really moved: three agreeing fixes far away make a new anchor
    far = np.array([0.0, 1e7, 1e7 + 1, 1e7 + 2, 1e7 + 3])
    bad = implausible_fixes(
        32.0 + far / metres_per_deg,
        np.full(5, -106.0),
        np.arange(5.0),
        np.zeros(5, int),
        np.ones(5, bool),
    )
    assert bad.tolist() == [False, True, True, False, False]
    # a new segment has no anchor; rows without a fix are never judged
    seg = np.array([0, 0, 1, 1, 1])
    fix = np.array([True, True, True, True, False])
    bad = implausible_fixes(
        32.0 + far / metres_per_deg, np.full(5, -106.0), np.arange(5.0), seg, fix
    )
    assert bad.tolist() == [False, True, False, False, False]
