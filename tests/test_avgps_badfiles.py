"""Bad AV-GPS files, built from the real D3 header and rows: one clear error, no traceback."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from avgps_support import D3, csv_lines, needs_data, set_field, write_csv

from spoofbench.cli import main
from spoofbench.datasets.avgps import load_avgps, read_avgps_csv
from spoofbench.errors import DataError

pytestmark = needs_data

ROWS = 30  # data rows kept in each built file


def _good() -> list[str]:
    return csv_lines(D3)[: ROWS + 1]


def _header() -> str:
    return _good()[0]


def _truncated(tmp: Path) -> Path:
    path = write_csv(tmp / "f.csv", _good())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 25])  # cut inside the last row
    return path


def _short_last_row(tmp: Path) -> Path:
    lines = _good()
    lines[-1] = lines[-1][: len(lines[-1]) // 2]  # cut mid-row, then a line break
    return write_csv(tmp / "f.csv", lines)


def _semicolons(tmp: Path) -> Path:
    return write_csv(tmp / "f.csv", [line.replace(",", ";") for line in _good()])


def _extra_column(tmp: Path) -> Path:
    lines = _good()
    return write_csv(tmp / "f.csv", [lines[0] + ",Spare"] + [ln + ",0" for ln in lines[1:]])


def _missing_column(tmp: Path) -> Path:
    drop = _header().split(",").index("GPS HDOP")
    return write_csv(
        tmp / "f.csv",
        [",".join(f for i, f in enumerate(line.split(",")) if i != drop) for line in _good()],
    )


def _header_repeated(tmp: Path) -> Path:
    lines = _good()
    return write_csv(tmp / "f.csv", lines[:11] + [lines[0]] + lines[11:])


def _duplicate_names(tmp: Path) -> Path:
    lines = _good()
    return write_csv(tmp / "f.csv", [lines[0].replace("Pitch (deg)", "Roll (deg)")] + lines[1:])


def _non_utf8(tmp: Path) -> Path:
    path = write_csv(tmp / "f.csv", _good())
    data = bytearray(path.read_bytes())
    at = data.index(b"12SWA", 2000)
    data[at] = 0xE9  # a Latin-1 'é'
    path.write_bytes(bytes(data))
    return path


def _empty(tmp: Path) -> Path:
    path = tmp / "f.csv"
    path.write_bytes(b"")
    return path


def _header_only(tmp: Path) -> Path:
    return write_csv(tmp / "f.csv", _good()[:1])


def _edit(rows: list[int], column: str, value: str) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        lines = _good()
        for r in rows:
            lines[r + 1] = set_field(lines[r + 1], lines[0], column, value)
        return write_csv(tmp / "f.csv", lines)

    return build


CASES = {
    "truncated": (_truncated, r"line 31: the file ends mid-row .*truncated"),
    "short last row": (
        _short_last_row,
        r"1 row\(s\) with the wrong number of fields at "
        r"data row 29 .*: 2\d field\(s\) where the header "
        r"has 45",
    ),
    "wrong delimiter": (_semicolons, r"line 1: the header is split by ';', not commas"),
    "extra column": (_extra_column, r"unexpected column\(s\) 'Spare'"),
    "missing column": (_missing_column, r"missing column\(s\) 'GPS HDOP'"),
    "header repeated": (
        _header_repeated,
        r"header row is repeated inside the data at data "
        r"row 10 ",
    ),
    "duplicate names": (_duplicate_names, r"duplicated column name\(s\) 'Roll \(deg\)'"),
    "non-UTF-8 byte": (_non_utf8, r"line \d+, byte offset \d+: byte 0xe9 is not UTF-8"),
    "empty file": (_empty, r"the file is empty"),
    "header only": (_header_only, r"no data rows"),
    "NaN coordinates": (
        _edit([3, 7, 8], "GPS Latitude", "nan"),
        r"column 'GPS Latitude': 3 empty or NaN value\(s\) at data rows "
        r"3, 7, 8 \(0-based; file line = row \+ 2\)",
    ),
    "empty coordinates": (
        _edit([5], "GPS Longitude", ""),
        r"column 'GPS Longitude': 1 empty or NaN value\(s\) at data row 5 ",
    ),
    "unparsable clock": (
        _edit([2, 4], "Clock Time", "10:5x:00"),
        r"column 'Clock Time': 2 unparsable time\(s\) \(first '10:5x:00'\) "
        r"at data rows 2, 4 ",
    ),
    "unparsable run time": (
        _edit([6], "Run Time", "later"),
        r"column 'Run Time': 1 unparsable time\(s\) \(first 'later'\)",
    ),
    "non-numeric value": (
        _edit([1], "Velocity (m/s)", "fast"),
        r"column 'Velocity \(m/s\)': 1 non-numeric value\(s\) \(first "
        r"'fast'\) at data row 1 ",
    ),
    "label not 0/1": (
        _edit([9], "Data Type", "2"),
        r"column 'Data Type': 1 value\(s\) other than 0/1",
    ),
    "latitude out of range": (
        _edit([0], "GPS Latitude", "132.2"),
        r"column 'GPS Latitude': 1 value\(s\) outside ±90°",
    ),
    "missing label": (
        _edit([12, 13], "Data Type", ""),
        r"column 'Data Type': 2 empty or NaN value\(s\) at data rows 12, 13 ",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_file_gets_one_clear_error(case: str, tmp_path: Path) -> None:
    build, message = CASES[case]
    path = build(tmp_path)
    with pytest.raises(DataError, match=message) as info:
        load_avgps(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(str(path))


@pytest.mark.parametrize(
    "case",
    [
        "truncated",
        "wrong delimiter",
        "non-UTF-8 byte",
        "NaN coordinates",
        "empty file",
        "header repeated",
    ],
)
def test_cli_prints_one_line_and_no_traceback(case: str, tmp_path: Path, capsys) -> None:
    path = CASES[case][0](tmp_path)
    assert main(["data", "audit", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith(f"spoofbench: error: {path}:")


def test_good_built_file_loads(tmp_path: Path) -> None:
    path = write_csv(tmp_path / "f.csv", _good())
    assert len(read_avgps_csv(path)) == ROWS
    assert len(load_avgps(path)) == ROWS
