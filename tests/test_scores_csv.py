"""scores.csv.gz is written by the runner's own CSV formatter: the same text as pandas'
``to_csv`` and the same bytes as :func:`spoofbench.atomic.write_csv_gz`, for every table
it takes, and pandas writes the tables it does not take."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pandas as pd
import pytest

from spoofbench import atomic
from spoofbench.atomic import run_ids, scores_header_name
from spoofbench.runner import RunConfig, csv_rows, run, write_scores

# The run here calibrates on minutes, not hours, of clean driving: the warning is expected.
pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")

#: Floats whose text is easy to get wrong: signed zero, the extremes, the switch to an
#: exponent at 1e-4 and 1e16, values with 17 significant digits, infinities, NaN.
AWKWARD = [
    0.0,
    -0.0,
    5e-324,
    -2.2250738585072014e-308,
    1.7976931348623157e308,
    1e-4,
    9.999999999999999e-05,
    1e16,
    9999999999999998.0,
    0.1 + 0.2,
    1 / 3,
    -1e-7,
    123456.789,
    math.inf,
    -math.inf,
    math.nan,
]


def awkward_table(rows: int = 400) -> pd.DataFrame:
    """A scores-like table: text, integers, a boolean and floats with every awkward value
    (repeated, as times and zero scores are) beside random ones."""
    rng = np.random.default_rng(7)
    floats = np.resize(np.array(AWKWARD), rows)
    rng.shuffle(floats)
    raw_bits = rng.integers(-(2**63), 2**63, rows, dtype=np.int64)
    raw_bits[:4] = [0x7FF8000000000001, -0x0007FFFFFFFFFFFF, 0x7FF0000000000001, 1]  # NaNs, tiny
    raw_bits = raw_bits.view(np.float64)
    return pd.DataFrame(
        {
            "kind": np.where(np.arange(rows) % 3 == 0, "attacked", "clean"),
            "seed": rng.integers(-(2**62), 2**62, rows),
            "label": (np.arange(rows) % 2).astype(np.int64),
            "flag": np.arange(rows) % 5 == 0,
            "t": np.round(np.arange(rows) % 50 * 0.1, 1),
            "awkward": floats,
            "bits": raw_bits,
            "nis-window": rng.standard_normal(rows) * 10.0 ** rng.integers(-8, 8, rows),
        }
    )


def text(table: pd.DataFrame) -> str | None:
    rows = csv_rows(table)
    return None if rows is None else "".join(rows)


def test_csv_rows_are_pandas_text_for_awkward_floats_and_every_plain_kind():
    table = awkward_table()
    assert table["bits"].isna().sum() >= 3  # NaNs with payloads, the sign bit set too
    assert text(table) == table.to_csv(index=False)
    assert text(table.iloc[:0]) == table.iloc[:0].to_csv(index=False)  # header only
    rows = csv_rows(table)
    assert rows is not None and len(rows) == len(table) + 1  # one line per row, header first


@pytest.mark.parametrize(
    "change",
    [
        "quoted name",
        "quoted text",
        "missing text",
        "float32",
        "duplicate names",
        "number as name",
        "one column",
    ],
)
def test_csv_rows_leave_a_table_it_does_not_cover_to_pandas(change: str) -> None:
    table = awkward_table(20)
    if change == "quoted name":
        table = table.rename(columns={"awkward": 'my,"detector"'})
    elif change == "quoted text":
        table.loc[3, "kind"] = "a,b"
    elif change == "missing text":
        table["kind"] = table["kind"].astype(object)
        table.loc[3, "kind"] = None
    elif change == "float32":
        table["t"] = table["t"].astype(np.float32)
    elif change == "duplicate names":
        table.columns = ["kind", "seed", "label", "flag", "t", "t", "bits", "x"]
    elif change == "number as name":
        table = table.rename(columns={"awkward": 3})
    else:  # a lone empty cell is quoted
        table = table[["awkward"]]
    assert csv_rows(table) is None


@pytest.mark.parametrize("quoted", [False, True])
def test_write_scores_writes_the_bytes_write_csv_gz_writes(tmp_path, quoted: bool) -> None:
    table = awkward_table()
    if quoted:  # the fallback: pandas writes it
        table = table.rename(columns={"awkward": "a,b"})
    assert (csv_rows(table) is None) == quoted
    ours, theirs = tmp_path / "ours.csv.gz", tmp_path / "theirs.csv.gz"
    write_scores(ours, table, "run-123")
    atomic.write_csv_gz(theirs, table, header_name=scores_header_name("run-123"))
    assert ours.read_bytes() == theirs.read_bytes()
    assert gzip.decompress(ours.read_bytes()).decode() == table.to_csv(index=False)


def test_a_run_s_scores_file_reads_back_to_the_same_text(tmp_path, highway_short, cache_dir):
    """The whole path: the run's own table through the formatter, the run id in the gzip
    header, and every float written as the text that reads back to its bits."""
    folder = tmp_path / "run"
    config = RunConfig(
        env=str(highway_short),
        attack="ramp",
        attack_options={"rate": 0.5, "onset_s": 5},
        detectors=("null", "random", "cusum"),
        episodes=2,
        calibration_hours=0.05,
        out=str(folder),
        cache_dir=str(cache_dir),
    )
    result = run(config, progress=False)
    text = gzip.decompress((folder / "scores.csv.gz").read_bytes()).decode()
    back = pd.read_csv(folder / "scores.csv.gz")  # pandas reads floats back to their bits
    assert list(back.columns) == [
        "kind",
        "seed",
        "t",
        "label",
        "offset_m",
        "null",
        "random",
        "cusum",
    ]
    assert back.to_csv(index=False) == text
    assert run_ids(folder)["scores.csv.gz"] == result.run_id
