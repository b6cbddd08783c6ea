"""Property-based tests (issue 11, item 6): hostile input gives a valid result or one line.

Hypothesis feeds the parsers that face users — the Episode validator, the AV-GPS loader,
the scenario and attack-preset TOML readers — tables and files built to break them, and
the evidence builder valid episodes of every shape. The contract (docs/evaluation.md,
'Failure isolation'; spoofbench.errors): every input either gives a result that satisfies
the schema, or raises a ``SpoofbenchError`` whose message is one line; any other exception
is a bug. Evidence is finite on every valid episode of physical size, and an episode too
large for float64 is a one-line DataError, never a silent inf.

Settings are derandomized (the same examples on every machine, so CI is reproducible),
with modest example counts so the file runs in well under a minute.
"""

from __future__ import annotations

import math
import string
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, Phase, assume, event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from spoofbench.attacks import attack_class, make_attack
from spoofbench.catalog import catalog_dir
from spoofbench.datasets.avgps import AVGPS_COLUMNS, EKF_COLUMN, load_avgps
from spoofbench.episode import INT_COLUMNS, OBS_COLUMNS, Episode, validate_frame
from spoofbench.errors import SpoofbenchError
from spoofbench.evidence import EvidenceStream, ResidualNormalizer, compute_evidence
from spoofbench.world import load_scenario

PROPERTY = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    database=None,
)
#: For a property that is known to fail until another module's fix lands (xfail): the
#: same examples, but no shrinking, so the expected failure costs no time.
KNOWN_BUG = settings(PROPERTY, phases=[Phase.explicit, Phase.generate])
#: For cheap parsers whose successes are rare among hostile inputs: more examples.
CHEAP = settings(PROPERTY, max_examples=150)


def _count(call: Any, outcome: str) -> None:
    """Tally outcomes (pytest --hypothesis-show-statistics shows that both kinds occur)."""
    if currently_in_test_context():
        event(f"{getattr(call, '__name__', 'call')}: {outcome}")


def one_line_or_result(call: Any, *args: Any, **kwargs: Any) -> tuple[Any, SpoofbenchError | None]:
    """Run ``call``; a SpoofbenchError must be one line, anything else propagates (a bug)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = call(*args, **kwargs)
        _count(call, "result")
        return result, None
    except SpoofbenchError as exc:
        _count(call, type(exc).__name__)
        text = str(exc)
        assert text, f"{type(exc).__name__} with an empty message"
        assert "\n" not in text and "\r" not in text, f"multi-line error: {text!r}"
        return None, exc


# -- the Episode validator ------------------------------------------------------------------

#: Cell values a hostile table may hold: numbers of every size, non-finite ones, text.
hostile_cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10, 10),
    st.integers(-(2**70), 2**70),
    st.sampled_from([0, 1, 0.5, -0.0, 1e300, -1e300, float("nan"), float("inf")]),
    st.text(string.printable, max_size=6),
    st.none(),
    st.booleans(),
)


def clean_frame(n: int, rng: np.random.Generator, segments: int = 1) -> pd.DataFrame:
    """A small valid observation table: a straight drive with noisy GNSS."""
    t = np.arange(n) * 0.1
    heading = float(rng.uniform(-math.pi, math.pi))
    speed = float(rng.uniform(0, 30))
    data = {c: np.zeros(n) for c in OBS_COLUMNS}
    data.update(
        t=t,
        segment=np.repeat(np.arange(segments), -(-n // segments))[:n],
        gnss_valid=np.ones(n, dtype=int),
        gnss_hdop=np.full(n, 1.2),
        gnss_sats=np.full(n, 8),
        speed=np.full(n, speed),
        heading=np.full(n, heading),
        gnss_e=speed * t * math.cos(heading) + rng.normal(0, 0.5, n),
        gnss_n=speed * t * math.sin(heading) + rng.normal(0, 0.5, n),
        label=np.zeros(n, dtype=int),
    )
    return pd.DataFrame(data)


def assert_schema(frame: pd.DataFrame) -> None:
    """What every validated episode table guarantees (spoofbench.episode)."""
    for col in INT_COLUMNS:
        assert frame[col].dtype == np.int64, col
    for col in ("t", "speed", "heading", "yaw_rate", "gnss_hdop"):
        assert np.isfinite(frame[col].to_numpy()).all(), col
    valid = frame["gnss_valid"].to_numpy()
    assert set(np.unique(valid)) <= {0, 1}
    assert set(np.unique(frame["label"].to_numpy())) <= {0, 1}
    pos = frame[["gnss_e", "gnss_n"]].to_numpy()
    assert np.isfinite(pos[valid == 1]).all()
    seg, t = frame["segment"].to_numpy(), frame["t"].to_numpy()
    same = seg[1:] == seg[:-1]
    assert (np.diff(t)[same] > 0).all()


@PROPERTY
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 2**16),
    edits=st.lists(
        st.tuples(st.sampled_from([*OBS_COLUMNS, "label", "gnss_speed"]), st.integers(0, 11)),
        max_size=4,
    ),
    cells=st.lists(hostile_cells, min_size=4, max_size=4),
    drop=st.one_of(st.none(), st.sampled_from([*OBS_COLUMNS, "label"])),
)
def test_episode_validator_gives_schema_or_one_line(
    n: int, seed: int, edits: list[tuple[str, int]], cells: list[Any], drop: str | None
) -> None:
    frame = clean_frame(n, np.random.default_rng(seed)).astype(object)
    for (col, row), value in zip(edits, cells, strict=False):
        frame.loc[row % n, col] = value
    if drop is not None:
        frame = frame.drop(columns=drop)
    episode, err = one_line_or_result(Episode, frame, source="hostile.csv")
    if err is None:
        assert_schema(episode.frame)
    else:
        assert "hostile.csv" in str(err)


@PROPERTY
@given(n=st.integers(1, 12), seed=st.integers(0, 2**16), value=hostile_cells)
def test_integer_columns_are_kept_exactly_or_refused(n: int, seed: int, value: Any) -> None:
    """A value in an integer column is kept as given or refused, never truncated."""
    frame = clean_frame(n, np.random.default_rng(seed)).astype(object)
    frame.loc[n - 1, "segment"] = value
    result, err = one_line_or_result(validate_frame, frame, "hostile.csv")
    if err is None:
        number = float(pd.to_numeric(pd.Series([value]), errors="coerce")[0])
        assert result["segment"].iloc[-1] == number, (value, result["segment"].iloc[-1])


@PROPERTY
@given(
    garbage=st.one_of(
        st.binary(max_size=40),
        st.text(max_size=40),
        st.sampled_from(["", "{", "[1, 2]", "null", '{"rate_hz": "x"}', '{"rate_hz": 0}']),
    )
)
def test_episode_read_csv_with_any_sidecar(tmp_path: Path, garbage: bytes | str) -> None:
    """A CSV with a damaged ``.json`` sidecar loads or says so in one line."""
    path = tmp_path / "ep.csv"
    clean_frame(5, np.random.default_rng(0)).to_csv(path, index=False)
    sidecar = path.with_suffix(".csv.json")
    if isinstance(garbage, bytes):
        sidecar.write_bytes(garbage)
    else:
        sidecar.write_text(garbage)
    episode, _ = one_line_or_result(Episode.read_csv, path)
    if episode is not None:
        assert isinstance(episode.meta, dict)
        assert_schema(episode.frame)


# -- the AV-GPS loader ------------------------------------------------------------------------


def avgps_rows(n: int, rng: np.random.Generator, ekf: bool) -> list[list[str]]:
    """Rows of a plausible AV-GPS CSV (1 Hz, a rover moving ~3 m/s near Tucson)."""
    rows = []
    lat, lon = 32.2314954, -110.9079631
    for i in range(n):
        fields = {c: "0" for c in AVGPS_COLUMNS}
        hh, mm, ss = 10, 55 + (i // 60), i % 60
        fields.update(
            {
                "Run Time": f"0:{i // 60:02d}:{i % 60:02d}",
                "Hobbs": "0:00:00",
                "Clock Time": f"{hh}:{mm:02d}:{ss:02d}",
                "Clock Date": "5/24/2022",
                "GPS Latitude": f"{lat + 2.7e-5 * i:.7f}",
                "GPS Longitude": f"{lon + rng.normal(0, 1e-6):.7f}",
                "GPS MGRS": "12SWA 08671 66099",
                "GPS HDOP": "1.2",
                "GPS Course": "0",
                "Satellite Locks": "3",
                "Satellite Count": "9",
                "Heading (deg)": f"{rng.uniform(-2, 2):.1f}",
                "Velocity (m/s)": f"{3 + rng.normal(0, 0.1):.2f}",
                "Yaw Rate (deg/s)": "0",
                "Steering Angle (deg)": "0",
                "Data Type": "1" if i >= n - 3 else "0",
            }
        )
        row = [fields[c] for c in AVGPS_COLUMNS]
        if ekf:
            row.append("0")
        rows.append(row)
    return rows


def write_avgps(path: Path, rows: list[list[str]], ekf: bool) -> Path:
    header = [*AVGPS_COLUMNS, *([EKF_COLUMN] if ekf else [])]
    text = "\r\n".join(",".join(r) for r in [header, *rows]) + "\r\n"
    path.write_bytes(text.encode("utf-8"))
    return path


avgps_values = st.one_of(
    st.sampled_from(
        ["", "nan", "NaN", "inf", "-1", "0", "1", "2", "1e308", "91", "-181", "0:00:00", "x"]
    ),
    st.sampled_from(["99:99:99", "25:00:00", "10:55:59", "2/30/2022", "5/24/2022", "13/1/2022"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(string.printable.replace(",", "").replace("\r", "").replace("\n", ""), max_size=8),
)
#: Columns where the loader's checks live (the others are carried as numbers or text).
avgps_targets = st.sampled_from(
    [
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
        "Clock Time",
        "Clock Date",
        "Data Type",
        "Roll (deg)",
        "GPS MGRS",
    ]
)


@PROPERTY
@given(
    n=st.integers(2, 25),
    seed=st.integers(0, 2**16),
    ekf=st.booleans(),
    edits=st.lists(st.tuples(avgps_targets, st.integers(0, 24), avgps_values), max_size=4),
    shuffle=st.booleans(),
)
def test_avgps_loader_gives_an_episode_or_one_line(
    tmp_path: Path,
    n: int,
    seed: int,
    ekf: bool,
    edits: list[tuple[str, int, str]],
    shuffle: bool,
) -> None:
    rng = np.random.default_rng(seed)
    rows = avgps_rows(n, rng, ekf)
    for column, row, value in edits:
        rows[row % n][AVGPS_COLUMNS.index(column)] = value
    if shuffle:
        rng.shuffle(rows)
    path = write_avgps(tmp_path / "generated.csv", rows, ekf)
    episode, err = one_line_or_result(load_avgps, path)
    if err is None:
        assert len(episode) == n
        assert_schema(episode.frame)
        evidence_is_finite(episode.frame)
    else:
        assert str(path) in str(err) or "generated.csv" in str(err)


@PROPERTY
@given(
    n=st.integers(2, 12),
    cut=st.integers(0, 4000),
    insert=st.binary(min_size=0, max_size=6),
)
def test_avgps_damaged_bytes_give_one_line(tmp_path: Path, n: int, cut: int, insert: bytes) -> None:
    """A file cut short or with stray bytes spliced in loads or says why, in one line."""
    path = write_avgps(
        tmp_path / "damaged.csv", avgps_rows(n, np.random.default_rng(n), False), False
    )
    data = path.read_bytes()
    at = cut % (len(data) + 1)
    path.write_bytes(data[:at] + insert + data[at + len(insert) :])
    episode, _ = one_line_or_result(load_avgps, path)
    if episode is not None:
        assert_schema(episode.frame)


# -- the TOML parsers ------------------------------------------------------------------------


def toml_value(value: Any) -> str:
    """A minimal TOML writer for the values the strategies make (no TOML writer is a
    dependency)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f'"{k}" = {toml_value(v)}' for k, v in value.items()) + "}"
    raise TypeError(type(value))


def toml_text(table: dict[str, Any]) -> str:
    top = [f'"{k}" = {toml_value(v)}' for k, v in table.items() if not isinstance(v, dict)]
    subs = [
        f'["{k}"]\n' + "\n".join(f'"{sk}" = {toml_value(sv)}' for sk, sv in v.items())
        for k, v in table.items()
        if isinstance(v, dict)
    ]
    return "\n".join(top + subs) + "\n"


toml_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(string.ascii_letters + string.digits + "-_. ", max_size=10),
)
toml_values = st.one_of(
    toml_scalars,
    st.lists(toml_scalars, max_size=3),
    st.dictionaries(st.sampled_from(["a", "rate", "x"]), toml_scalars, max_size=2),
)


def catalog_table(kind: str, name: str) -> dict[str, Any]:
    import tomllib

    return tomllib.loads((catalog_dir(kind) / f"{name}.toml").read_text())


SCENARIO_KEYS = [
    "env_id",
    "duration_s",
    "policy_hz",
    "gnss_hz",
    "profile",
    "env_config",
    "ego",
    "ego.speed_range",
    "ego.politeness",
    "ego.route",
    "env_config.lanes_count",
    "env_config.simulation_frequency",
    "env_config.nope",
    "bogus",
]


def mutate(table: dict[str, Any], edits: list[tuple[str, Any]], deletes: list[str]) -> dict:
    table = {k: dict(v) if isinstance(v, dict) else v for k, v in table.items()}
    for key, value in edits:
        outer, _, inner = key.partition(".")
        if inner:
            sub = table.get(outer)
            if isinstance(sub, dict):
                sub[inner] = value
        else:
            table[outer] = value
    for key in deletes:
        table.pop(key, None)
    return table


@CHEAP
@given(
    base=st.sampled_from(["highway", "roundabout", "racetrack", "merge", "rover"]),
    edits=st.lists(st.tuples(st.sampled_from(SCENARIO_KEYS), toml_values), max_size=3),
    deletes=st.lists(st.sampled_from(["env_id", "ego", "profile", "gnss_hz"]), max_size=1),
)
def test_scenario_spec_gives_a_scenario_or_one_line(
    tmp_path: Path, base: str, edits: list[tuple[str, Any]], deletes: list[str]
) -> None:
    path = tmp_path / "spec.toml"
    path.write_text(toml_text(mutate(catalog_table("envs", base), edits, deletes)))
    scenario, err = one_line_or_result(load_scenario, path)
    if err is None:
        assert scenario.duration_s > 0 and scenario.policy_hz % scenario.gnss_hz == 0
        assert scenario.n_rows >= 2
    else:
        assert str(path) in str(err)


ATTACK_KEYS = [
    "family",
    "description",
    "rate",
    "onset_s",
    "onset_fraction",
    "direction",
    "bearing_deg",
    "cap",
    "duration_s",
    "quality",
    "velocity",
    "seed",
    "period_s",
    "consistent_velocity",
    "bogus",
]


@CHEAP
@given(
    base=st.sampled_from(["ramp", "drift", "meander", "step", "fusionripper", "loss-of-lock"]),
    edits=st.lists(st.tuples(st.sampled_from(ATTACK_KEYS), toml_values), max_size=3),
    deletes=st.lists(st.sampled_from(["family", "rate", "onset_fraction"]), max_size=1),
)
def test_attack_preset_gives_an_attack_or_one_line(
    tmp_path: Path, base: str, edits: list[tuple[str, Any]], deletes: list[str]
) -> None:
    path = tmp_path / "preset.toml"
    path.write_text(toml_text(mutate(catalog_table("attacks", base), edits, deletes)))
    cls, _ = one_line_or_result(attack_class, path)
    attack, err = one_line_or_result(make_attack, path)
    if err is None:
        assert isinstance(attack, cls)
        assert attack.rate > 0 and math.isfinite(attack.rate)
        episode = Episode(clean_frame(40, np.random.default_rng(1)), {"seed": 0})
        attacked, _ = one_line_or_result(attack.apply, episode)
        if attacked is not None:
            assert_schema(attacked.frame)


@PROPERTY
@given(
    which=st.sampled_from(["envs/highway", "attacks/ramp", "attacks/meander"]),
    at=st.integers(0, 2000),
    insert=st.one_of(st.binary(min_size=1, max_size=4), st.sampled_from([b"[", b"=", b'"', b"\n"])),
)
def test_damaged_toml_bytes_give_one_line(
    tmp_path: Path, which: str, at: int, insert: bytes
) -> None:
    """Any byte spliced into a spec: a result or one line (not UTF-8, malformed TOML…)."""
    kind, name = which.split("/")
    data = (catalog_dir(kind) / f"{name}.toml").read_bytes()
    at %= len(data) + 1
    path = tmp_path / f"{name}.toml"
    path.write_bytes(data[:at] + insert + data[at:])
    load = load_scenario if kind == "envs" else make_attack
    one_line_or_result(load, path)


# -- the evidence builder --------------------------------------------------------------------


def evidence_is_finite(frame: pd.DataFrame) -> None:
    """Batch and streaming evidence of a valid table: finite and equal, or one line."""
    obs = frame[[c for c in OBS_COLUMNS]]
    reference = clean_frame(200, np.random.default_rng(7))
    norm = ResidualNormalizer().fit([reference])
    ev, err = one_line_or_result(compute_evidence, obs, norm)
    if err is not None:
        return
    assert np.isfinite(ev).all()
    stream = EvidenceStream(norm)
    rows = np.array([stream.update(dict(r)) for r in obs.to_dict("records")])
    np.testing.assert_allclose(rows, ev, rtol=1e-9, atol=1e-9)


finite_obs = st.floats(-1e3, 1e3, allow_nan=False)


@PROPERTY
@given(
    n=st.integers(1, 30),
    segments=st.integers(1, 4),
    seed=st.integers(0, 2**16),
    invalid=st.lists(st.integers(0, 29), max_size=6),
    jumps=st.lists(st.tuples(st.integers(0, 29), st.floats(-1e7, 1e7)), max_size=4),
    scale=st.sampled_from([1.0, 1e-6, 1e3]),
)
def test_evidence_is_finite_on_every_valid_episode(
    n: int,
    segments: int,
    seed: int,
    invalid: list[int],
    jumps: list[tuple[int, float]],
    scale: float,
) -> None:
    rng = np.random.default_rng(seed)
    frame = clean_frame(n, rng, segments=min(segments, n))
    frame["t"] = frame["t"] * scale
    for row in invalid:
        frame.loc[row % n, ["gnss_valid", "gnss_e", "gnss_n"]] = [0, np.nan, np.nan]
    for row, jump in jumps:
        frame.loc[row % n, "gnss_e"] += jump
    frame = validate_frame(frame)
    obs = frame[list(OBS_COLUMNS)]
    norm = ResidualNormalizer().fit([clean_frame(200, np.random.default_rng(seed + 1))])
    ev = compute_evidence(obs, norm)
    assert ev.shape == (n, 16)
    assert np.isfinite(ev).all()
    evidence_is_finite(frame)


@PROPERTY
@given(
    magnitude=st.sampled_from([1e150, 1e200, 1e300, 1.7e308]),
    column=st.sampled_from(["gnss_e", "gnss_n", "t"]),
    n=st.integers(3, 10),
)
def test_evidence_of_a_float_sized_episode_is_one_line(
    magnitude: float, column: str, n: int
) -> None:
    """Values the schema accepts but float64 cannot difference: one line, never inf."""
    frame = clean_frame(n, np.random.default_rng(n))
    if column == "t":
        frame["t"] = (np.arange(n) / n) * magnitude
    else:
        frame[column] = np.where(np.arange(n) % 2, magnitude, -magnitude)
    frame = validate_frame(frame)
    norm = ResidualNormalizer().fit([clean_frame(200, np.random.default_rng(3))])
    ev, err = one_line_or_result(compute_evidence, frame[list(OBS_COLUMNS)], norm)
    if err is None:
        assert np.isfinite(ev).all()


@PROPERTY
@given(
    n=st.integers(0, 40),
    seed=st.integers(0, 2**16),
    magnitude=st.sampled_from([0.0, 1e-300, 1.0, 1e150, 1e300]),
)
def test_normalizer_fit_gives_a_whitener_or_one_line(n: int, seed: int, magnitude: float) -> None:
    """Σ from any clean tables: a finite whitener or one line (too few frames, overflow)."""
    frames = []
    if n:
        frame = clean_frame(n, np.random.default_rng(seed))
        frame["gnss_e"] = frame["gnss_e"] + magnitude * np.random.default_rng(seed).normal(size=n)
        frames.append(validate_frame(frame))
    norm, _ = one_line_or_result(ResidualNormalizer().fit, frames)
    if norm is not None:
        assert np.isfinite(norm.whitener_).all()
        assume(n > 0)
        ev, _ = one_line_or_result(compute_evidence, frames[0][list(OBS_COLUMNS)], norm)
        if ev is not None:
            assert np.isfinite(ev).all()


def test_property_helper_can_fail() -> None:
    """The one-line check itself rejects a multi-line error and lets other errors through."""
    from spoofbench.errors import DataError

    def multi() -> None:
        raise DataError("first\nsecond")

    with pytest.raises(AssertionError, match="multi-line"):
        one_line_or_result(multi)
    with pytest.raises(KeyError):
        one_line_or_result(lambda: {}["x"])
