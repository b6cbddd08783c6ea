"""Inputs of the learned detectors: input sets, feature rows (batch = streaming), windows."""

from __future__ import annotations

import numpy as np
import pytest
from learned_data import drive, fitted_normalizer

from spoofbench.errors import ConfigError, DataError
from spoofbench.evidence import DOPPLER_TAU_S, FEATURES, compute_evidence
from spoofbench.learned.features import (
    INPUT_SPECS,
    QUALITY_COLUMNS,
    FeatureScaler,
    FeatureStream,
    InputSpec,
    build_features,
    get_input_spec,
)
from spoofbench.learned.windows import Windows, concat, make_windows


def test_presets_follow_the_paper_nesting_and_the_blind_track():
    full, blind = INPUT_SPECS["full"], INPUT_SPECS["blind"]
    assert full.streams[0][:3] == ("eta0_e", "eta0_n", "eta0_norm")
    assert full.streams[2] == ("eta2_e", "eta2_n", "eta2_norm")  # χ^(2) is empty
    assert {"hdop", "sats"} <= set(full.columns) and not full.quality_blind
    for name, spec in INPUT_SPECS.items():
        if name.endswith("blind"):
            assert spec.quality_blind and not QUALITY_COLUMNS & set(spec.columns), name
            assert "gnss_hdop" not in spec.uses and "gnss_sats" not in spec.uses
    assert blind.quality_blind
    eta = {c for c in FEATURES if c.startswith("eta")}
    aux, level = INPUT_SPECS["aux-only"], INPUT_SPECS["level-only"]
    lf = INPUT_SPECS["level+first"]
    assert not eta & set(aux.columns) and aux.streams[2] == ()
    assert eta & set(level.columns) == {"eta0_e", "eta0_n", "eta0_norm"}
    assert {c[:4] for c in eta & set(lf.columns)} == {"eta0", "eta1"}
    assert set(aux.columns) < set(level.columns) < set(lf.columns) < set(full.columns)
    assert not set(INPUT_SPECS["eta-only"].columns) - eta


def test_a_shared_cue_is_one_column_and_streams_index_into_it():
    spec = InputSpec("shared", (("eta0_norm", "speed"), ("eta1_norm", "speed"), ()))
    assert spec.columns == ("eta0_norm", "speed", "eta1_norm")
    assert spec.stream_indices() == ((0, 1), (2, 1), ())
    assert InputSpec.from_dict(spec.to_dict()) == spec


def test_bad_input_sets_are_one_line_errors():
    with pytest.raises(ConfigError, match="unknown input set 'nope'"):
        get_input_spec("nope")
    with pytest.raises(ConfigError, match="unknown column"):
        InputSpec("x", (("hdop", "bogus"), (), ()))
    with pytest.raises(ConfigError, match="selects no column"):
        InputSpec("x", ((), (), ()))


def test_feature_matrix_takes_evidence_and_observation_columns():
    table = drive(1)
    norm = fitted_normalizer()
    spec = INPUT_SPECS["full"]
    x = build_features(table, norm, spec)
    ev = compute_evidence(table, norm)
    assert x.shape == (len(table), spec.n_features) and x.dtype == np.float32
    col = spec.columns.index
    np.testing.assert_allclose(x[:, col("acc_norm")], ev[:, FEATURES.index("acc_norm")], rtol=1e-6)
    np.testing.assert_allclose(x[:, col("abs_yaw_rate")], np.abs(table["yaw_rate"]), rtol=1e-6)
    np.testing.assert_allclose(x[:, col("hdop")], table["gnss_hdop"], rtol=1e-6)


def test_streaming_feature_rows_equal_the_batch_matrix_across_segments():
    table = drive(2, duration_s=12.0)
    table.loc[60:, "segment"] = 1  # a second segment mid-table
    norm = fitted_normalizer()
    for spec in (INPUT_SPECS["full"], INPUT_SPECS["behaviour"]):
        batch = build_features(table, norm, spec)
        stream = FeatureStream(norm, spec)
        rows = np.stack([stream.update(frame) for frame in table.to_dict("records")])
        np.testing.assert_allclose(rows, batch, rtol=1e-5, atol=1e-6)


def test_scaler_standardises_with_training_statistics_and_round_trips():
    rows = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 4))
    rows[:, 3] = 7.0  # constant column: scale 1
    scaler = FeatureScaler().fit(rows)
    z = scaler.transform(rows)
    np.testing.assert_allclose(z[:, :3].mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z[:, :3].std(0), 1.0, atol=1e-5)
    assert np.all(z[:, 3] == 0.0)
    again = FeatureScaler.from_dict(scaler.to_dict())
    np.testing.assert_array_equal(again.transform(rows), z)
    with pytest.raises(DataError, match="columns"):
        scaler.transform(rows[:, :2])
    with pytest.raises(DataError, match="not fitted"):
        FeatureScaler().transform(rows)


def _tagged(segments: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows whose features say (segment, position in segment, global row)."""
    seg = np.concatenate([np.full(n, i) for i, n in enumerate(segments)])
    pos = np.concatenate([np.arange(n) for n in segments])
    return np.column_stack([seg + 1, pos + 1, np.arange(len(seg)) + 1]).astype(np.float32), seg


def test_windows_end_at_their_row_and_never_cross_a_segment():
    feats, seg = _tagged([3, 12, 7, 1])
    w = make_windows(feats, seg, 5, labels=(np.arange(len(seg)) % 2))
    x = w.take()
    assert x.shape == (len(seg), 5, 3) and len(w) == len(seg)
    for i in range(len(seg)):
        real = x[i][x[i, :, 0] > 0]
        assert np.all(real[:, 0] == seg[i] + 1)  # one segment only
        assert real[-1, 2] == i + 1  # ends at its row
        np.testing.assert_array_equal(np.diff(real[:, 2]), 1)  # consecutive rows
        n_pad = 5 - len(real)
        assert np.all(x[i, :n_pad] == 0) and n_pad == max(0, 4 - int(feats[i, 1] - 1))
    np.testing.assert_array_equal(w.full, feats[:, 1] >= 5)
    np.testing.assert_array_equal(w.labels, np.arange(len(seg)) % 2)
    np.testing.assert_array_equal(w.endpoint_rows(), feats)
    assert w.rows.shape == (len(seg) + 4 * 4, 3)  # F floats per frame


def test_full_only_keeps_the_papers_endpoints():
    feats, seg = _tagged([3, 12, 7])
    w = make_windows(feats, seg, 5, full_only=True)
    assert len(w) == (12 - 4) + (7 - 4) and w.full.all()
    assert np.all(w.take()[:, :, 0] > 0)  # no padding left
    with pytest.raises(ConfigError, match="longer than every segment.*longest 12"):
        make_windows(feats, seg, 13, full_only=True)
    assert len(make_windows(feats, seg, 13)) == len(seg)  # padded: allowed


def test_window_sets_join_and_subset():
    a, sa = _tagged([6])
    b, sb = _tagged([4, 5])
    wa = make_windows(a, sa, 3, labels=np.zeros(6))
    wb = make_windows(b, sb, 3, labels=np.ones(9))
    both = concat([wa, wb])
    np.testing.assert_array_equal(both.take(), np.concatenate([wa.take(), wb.take()]))
    sub = both.subset(both.full)
    assert len(sub) == 4 + 2 + 3 and sub.labels.sum() == 5
    arr = np.arange(2 * 3 * 2, dtype=np.float32).reshape(2, 3, 2)
    np.testing.assert_array_equal(Windows.from_arrays(arr).take(), arr)


def test_bad_window_requests_are_one_line_errors():
    feats, seg = _tagged([4])
    with pytest.raises(ConfigError, match="positive integer"):
        make_windows(feats, seg, 0)
    with pytest.raises(DataError, match="same rows"):
        make_windows(feats, seg[:-1], 2)
    feats[2, 1] = np.nan
    with pytest.raises(DataError, match="feature row 2"):
        make_windows(feats, seg, 2)


def test_the_velocity_cue_is_the_receivers_velocity_against_the_wheels(highway_short, cache_dir):
    from spoofbench.attacks import make_attack
    from spoofbench.recipes import build, recipe

    spec = INPUT_SPECS["velocity"]
    assert {"gnss_speed", "gnss_course"} <= set(spec.uses)
    assert set(INPUT_SPECS["full"].columns) < set(spec.columns)
    assert INPUT_SPECS["velocity-blind"].quality_blind
    tables = {}
    for velocity in ("consistent", "truthful"):
        attack = make_attack("ramp", rate=1.0, onset_fraction=0.5, velocity=velocity)
        ep = build(recipe(highway_short, 3, attack=attack), cache_dir=cache_dir)
        tables[velocity] = (ep, ep.observations())
    ep, obs = tables["consistent"]
    obs = obs.copy()
    obs.loc[5:9, "gnss_valid"] = 0.0  # no fix: no velocity evidence
    obs.loc[5:9, ["gnss_speed", "gnss_course"]] = np.nan
    norm = fitted_normalizer()
    x = build_features(obs, norm, spec)
    col = spec.columns.index
    ve = obs["gnss_speed"] * np.cos(obs["gnss_course"]) - obs["speed"] * np.cos(obs["heading"])
    vn = obs["gnss_speed"] * np.sin(obs["gnss_course"]) - obs["speed"] * np.sin(obs["heading"])
    ok = obs["gnss_valid"].to_numpy() > 0.5
    np.testing.assert_allclose(x[ok, col("vel_res_e")], ve[ok], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(x[ok, col("vel_res_n")], vn[ok], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(
        x[:, col("vel_res_norm")],
        np.hypot(x[:, col("vel_res_e")], x[:, col("vel_res_n")]),
        rtol=1e-6,
        atol=1e-6,
    )
    assert np.all(x[~ok][:, [col(c) for c in ("vel_res_e", "vel_res_n", "vel_res_norm")]] == 0)
    stream = FeatureStream(norm, spec)
    rows = np.stack([stream.update(frame) for frame in obs.to_dict("records")])
    np.testing.assert_allclose(rows, x, rtol=1e-5, atol=1e-6)
    # A consistent spoofer moves the receiver's velocity by its rate; a truthful one not.
    for velocity, step in (("consistent", 1.0), ("truthful", 0.0)):
        ep, obs = tables[velocity]
        x = build_features(obs, norm, spec)
        on = ep.labels == 1
        before = x[~on, col("vel_res_norm")].mean()
        after = x[on, col("vel_res_norm")].mean()
        assert abs(after - before - step) < 0.35, (velocity, before, after)
        # The Doppler cue the other way round: a truthful spoofer's positions leave the
        # receiver's own velocity behind, the leaky sum tending to rate × DOPPLER_TAU_S.
        t = obs["t"].to_numpy()
        lasted = t[on][-1] - t[on][0]
        expected = (1.0 - step) * DOPPLER_TAU_S * (1.0 - np.exp(-lasted / DOPPLER_TAU_S))
        noise = x[~on, col("dop_acc_norm")].max()
        assert abs(x[on, col("dop_acc_norm")][-1] - expected) < noise, (velocity, noise)
