"""The position-vs-Doppler detector: its residual, the conformance check on data that has
Doppler, and a real run that shows it catches the naive spoofer and not the consistent one."""

from __future__ import annotations

import numpy as np
import pytest

import spoofbench.detectors.doppler as doppler_module
from spoofbench.attacks import make_attack
from spoofbench.detectors import make_detector
from spoofbench.detectors.check import check_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.doppler import Doppler, _lifetimes
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, DetectorError
from spoofbench.evidence import doppler_residuals
from spoofbench.runner import RunConfig, run

pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")
DOPPLER_WHITE = 0.05


def with_doppler(ep: Episode, seed: int) -> Episode:
    """``ep`` with a GNSS Doppler velocity: the true one plus white noise (NaN without a fix),
    as docs/sensors.md, 'GNSS', describes the receiver's."""
    f = ep.frame.copy()
    rng = np.random.default_rng(seed)
    ve = f["true_speed"] * np.cos(f["true_heading"]) + rng.normal(0, DOPPLER_WHITE, len(f))
    vn = f["true_speed"] * np.sin(f["true_heading"]) + rng.normal(0, DOPPLER_WHITE, len(f))
    fix = f["gnss_valid"].to_numpy() > 0
    f["gnss_speed"] = np.where(fix, np.hypot(ve, vn), np.nan)
    f["gnss_course"] = np.where(fix, np.arctan2(vn, ve), np.nan)
    return Episode(f, dict(ep.meta), source=ep.source)


def curvy(seed: int, **kw) -> Episode:
    return with_doppler(handmade_episode(seed, **kw), seed + 100)


# -- the residual ------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [0.2, 1.0])
def test_the_residual_sums_to_the_offset_against_truthful_doppler_and_to_zero_otherwise(rate):
    clean = curvy(3, duration_s=60.0)
    r0, avail, fix = doppler_residuals(clean.observations())
    assert fix.all() and avail[1:].all() and not avail[0]
    for velocity in ("truthful", "consistent"):
        attack = make_attack("ramp", rate=rate, onset_s=20.0, velocity=velocity)
        attacked = attack.apply(clean)
        r, _, _ = doppler_residuals(attacked.observations())
        drift = np.cumsum(r - r0, axis=0)  # the attack's part of the accumulated residual
        offset = attacked.frame[["offset_e", "offset_n"]].to_numpy()
        if velocity == "truthful":
            assert np.allclose(drift, offset, atol=1e-9)
            assert np.hypot(*drift[-1]) == pytest.approx(rate * 40.0)
        else:  # the fake track's Doppler integrates to its positions
            assert np.abs(drift).max() < rate * 0.1  # half a frame's growth at the onset
    no_doppler = handmade_episode(3, duration_s=60.0).observations()
    r, avail, fix = doppler_residuals(no_doppler)
    assert not avail.any() and not fix.any() and not r.any()


# -- the conformance check on data with Doppler -----------------------------------------------
def test_passes_the_conformance_check_on_episodes_with_doppler():
    kw = dict(duration_s=30.0, segments=2, outage=(12.0, 0.5))
    clean = curvy(0, **kw)
    attacked = make_attack("ramp", rate=0.5, onset_s=8.0, velocity="truthful").apply(curvy(1, **kw))
    fit_on = [curvy(2, duration_s=120.0).observations()]
    report = check_detector("doppler", episodes=[clean, attacked], fit_on=fit_on)
    assert report.passed, str(report)
    det = Doppler().fit(fit_on)
    scores = det.score_batch(attacked.observations())
    assert scores.max() > 2 * det.score_batch(clean.observations()).max() > 0  # not vacuous
    assert "max |diff|" in report["batch-stream"].reason


def test_without_doppler_it_scores_zero_and_a_model_fitted_without_it_says_so():
    plain = handmade_episode(0, duration_s=30.0).observations()
    det = Doppler().fit([plain])
    assert det.noise_ is None and not det.score_batch(plain).any()
    with pytest.raises(DetectorError, match="fitted on clean tables without GNSS Doppler") as info:
        det.score_batch(curvy(1, duration_s=30.0).observations())
    assert "\n" not in str(info.value)
    with pytest.raises(DetectorError, match="not fitted"):
        Doppler().score_batch(curvy(1, duration_s=30.0).observations())
    fixed = Doppler(white_m=0.2, level_psd=0.01)
    assert fixed.score_batch(curvy(1, duration_s=30.0).observations()).max() > 0
    for bad in ({"window_s": 0.0}, {"white_m": -1.0}, {"level_psd": "x"}):
        with pytest.raises(ConfigError, match="doppler: option") as info:
            make_detector("doppler", **bad)
        assert "\n" not in str(info.value)


def test_the_fit_recovers_the_noise_it_was_given():
    """White GNSS noise of 0.2 m·HDOP/1.5 and a 1 m, 100 s Gauss–Markov bias: σ_w² near
    0.04·E[(HDOP/1.5)²] and q near the bias's 2σ²/τ = 0.02 m²/s (plus the Doppler's)."""
    tables = [curvy(s, duration_s=300.0).observations() for s in range(4)]
    noise = Doppler().fit(tables).noise_
    assert 0.025 < noise.white < 0.06
    assert 0.01 < noise.level < 0.04


# -- a real run: the naive spoofer is caught, the consistent one is not ------------------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory, cache_dir):
    # The catalog highway: its drives are the ones other tests of the run simulate too.
    out = {}
    for rate in (0.2, 0.5):
        for velocity in ("truthful", "consistent"):
            config = RunConfig(
                env="highway",
                attack="ramp",
                attack_options={"rate": rate, "onset_s": [15.0, 30.0], "velocity": velocity},
                episodes=5,
                detectors=("doppler",),
                calibration_hours=0.1,
                out=str(tmp_path_factory.mktemp("runs") / f"{rate}-{velocity}"),
                cache_dir=str(cache_dir),
            )
            result = run(config, progress=False)
            (det,) = result.detectors
            assert det.error is None, det.error
            out[rate, velocity] = det
    return out


@pytest.mark.parametrize("rate", [0.2, 0.5])
def test_a_run_catches_the_naive_spoofer_and_is_blind_to_the_consistent_one(runs, rate):
    naive, consistent = runs[rate, "truthful"], runs[rate, "consistent"]
    assert naive.events["detection_rate"] >= 0.9
    n = len(naive.scores) // 2  # attacked episodes, then their clean twins
    attacked, twins = consistent.scores[:n], consistent.scores[n:]
    # The false-alarm level: the share of clean twins that alarm at all.
    twin_alarmed = np.mean([(s >= consistent.threshold).any() for s in twins])
    assert consistent.events["detection_rate"] <= twin_alarmed
    for a, c in zip(attacked, twins, strict=True):
        assert np.abs(a - c).max() < 0.5  # the consistent spoofer leaves the score as it was
    assert naive.threshold == pytest.approx(consistent.threshold)  # same clean calibration


def test_the_stealthy_preset_is_invisible_to_doppler_even_ten_times_faster():
    """stealthy-ramp's description: consistent GNSS velocity, so Doppler sees nothing; at
    its own 0.05 m/s even the naive twin hides in the GNSS bias over a 60 s window."""
    clean = curvy(5, duration_s=240.0)
    det = Doppler().fit([curvy(s, duration_s=240.0).observations() for s in (6, 7)])
    base = det.score_batch(clean.observations())
    for rate in (None, 0.5):
        stealthy = make_attack("stealthy-ramp", onset_s=60.0, rate=rate).apply(clean)
        assert np.abs(det.score_batch(stealthy.observations()) - base).max() < 0.5
    naive = make_attack("stealthy-ramp", onset_s=60.0, rate=0.5, velocity="truthful")
    assert det.score_batch(naive.apply(clean).observations()).max() > 5 * base.max()


def test_a_table_frame_by_frame_equals_the_batch_path():
    ep = curvy(9, duration_s=40.0, segments=2, outage=(10.0, 1.0))
    attacked = make_attack("ramp", rate=1.0, onset_s=12.0, velocity="truthful").apply(ep)
    obs = attacked.observations()
    det = Doppler(window_s=5.0).fit([curvy(10, duration_s=60.0).observations()])
    batch = det.score_batch(obs)
    det.begin_episode()
    streamed = np.array([det.observe(f) for f in obs.to_dict("records")])
    assert np.allclose(batch, streamed, rtol=1e-12, atol=1e-12) and batch.max() > 20


def test_many_tables_in_chunks_of_candidates_equal_streaming_to_the_bit(monkeypatch):
    """The batch path over several tables at once (segments, an outage, a window shorter
    than the runs) equals streaming bit for bit, however its lag loop chunks the
    candidates (chunk edges inside runs and across tables), with the filter run by run
    or over all runs side by side."""
    kw = dict(duration_s=120.0, segments=2, outage=(30.0, 2.0))
    attack = make_attack("ramp", rate=0.5, onset_s=40.0, velocity="truthful")
    tables = [curvy(0, **kw).observations(), attack.apply(curvy(1, **kw)).observations()]
    det = Doppler(window_s=15.0).fit([curvy(2, duration_s=120.0).observations()])
    whole = det.score_many(tables)
    monkeypatch.setattr(doppler_module, "LAG_CHUNK", 37)
    monkeypatch.setattr(doppler_module, "_FEW_RUNS", 0)
    chunked = det.score_many(tables)
    for table, one, other in zip(tables, whole, chunked, strict=True):
        det.begin_episode()
        streamed = np.array([det.observe(f) for f in table.to_dict("records")])
        assert np.array_equal(one, streamed) and np.array_equal(other, streamed)
    assert whole[1].max() > 2 * whole[0].max() > 0


def test_a_candidate_lives_until_its_first_frame_past_the_window():
    """Streaming's rule: a candidate is dropped at the first frame past the window and
    never returns, also where the times do not grow (a lag-by-lag definition here)."""
    for t in ([0.0, 1.0, 2.0, 3.5, 4.0, 9.0], [0.0, 1.0, 2.5, 1.5, 2.0, 2.2, 6.0, 6.0]):
        t = np.array(t)
        run = np.r_[np.full(len(t) - 1, 3), -1]  # one run, then a frame without one
        want = np.zeros(len(t), dtype=int)
        for j in range(len(t) - 1):
            while j + want[j] + 1 < len(t) - 1 and t[j + want[j] + 1] - t[j] <= 2.0:
                want[j] += 1
        assert np.array_equal(_lifetimes(t, run, 2.0), want)
