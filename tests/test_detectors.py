"""The classical detectors: registry, parameters, each detector's statistic, and power.

Data are hand-made (``tests/detector_data.py``): a car at ~25 m/s on a curvy road at
10 Hz, GNSS Gauss–Markov (1 m, 100 s) plus white (0.2 m) noise, odometry with scale and
heading errors, and a lateral ramp. At 10 Hz a 0.5 m/s ramp moves the fix 5 cm per step
against ~0.28 m of residual noise, so memoryless and short-window tests (residual, NIS,
the EKF gate) gain only a few points of (paired) AUC and never alarm at one false alarm
per hour; the accumulating one (CUSUM) detects every ramp within seconds.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from detector_data import (
    clean_tables,
    first_alarm_delays,
    fit_tables,
    paired_auc,
    pooled_auc,
    ramp_pairs,
)

from spoofbench.detectors import (
    ALARM_KEY,
    BUILTIN_DETECTORS,
    DETECTORS,
    ERROR_KEY,
    SCORE_KEY,
    Detector,
    builtin_detectors,
    make_detector,
    register_detector,
)
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.kalman import fit_odometry_noise
from spoofbench.detectors.residual import ETA0_NORM, mcusum_step
from spoofbench.env import SpoofEnv
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS
from spoofbench.errors import ConfigError, DetectorError
from spoofbench.evidence import ResidualNormalizer, compute_evidence

VENV_BIN = Path(sys.executable).parent
#: The real detectors that hand-made episodes (no Doppler, not the sensor models) can test;
#: ``doppler`` and ``bound`` are tested on emulated episodes (tests/test_doppler.py,
#: tests/test_bound.py).
REAL = ("residual", "cusum", "nis", "nis-window", "ekf-gate")


@pytest.fixture(scope="module")
def fit_on():
    return fit_tables()


def fitted(name: str, fit_on, **params) -> Detector:
    return make_detector(name, **params).fit(fit_on)


# -- registry and class attributes ------------------------------------------------------------
def test_every_builtin_is_registered_with_its_attributes():
    names = set(builtin_detectors())
    assert names == {
        "null",
        "random",
        "quality",
        "residual",
        "cusum",
        "nis",
        "nis-window",
        "ekf-gate",
        "doppler",
        "liquid-ho",
        "bound",
    }
    known = set(OBS_COLUMNS) | set(OPTIONAL_OBS_COLUMNS)
    for cls in BUILTIN_DETECTORS:
        assert DETECTORS.get(cls.name) is cls
        assert cls.description and "\n" not in cls.description
        assert cls.score_kind in ("probability", "statistic")
        assert set(cls.uses) <= known
        assert math.isfinite(cls.default_threshold)
    assert [c.name for c in BUILTIN_DETECTORS if c.is_bound] == ["bound"]
    quality_cols = {"gnss_hdop", "gnss_sats"}
    # liquid-HO's full input set takes HDOP as a context cue (the paper's χ); its
    # quality-blind variant, liquid-ho-blind, is not a default; the bound scales the GNSS
    # noise by the reported HDOP, as the sensors do
    assert [c.name for c in BUILTIN_DETECTORS if quality_cols & set(c.uses)] == [
        "quality",
        "liquid-ho",
        "bound",
    ]


def test_parameters_round_trip_and_bad_values_are_one_line_errors():
    told = {"family": "drift", "rate": 0.05, "direction": "bearing", "bearing_deg": 30.0}
    det = make_detector("bound", attack={**told, "cap": 20.0}, window_s=30.0)
    params = det.get_params()
    assert params["attack"]["bearing_deg"] == 30.0 and params["window_s"] == 30.0
    assert det.clone().get_params() == params
    x = make_detector("nis-window", window=4).alarm_threshold / 2
    sf_chi2_8 = math.exp(-x) * (1 + x + x**2 / 2 + x**3 / 6)  # χ²₈ tail, closed form
    assert sf_chi2_8 == pytest.approx(1 / 36_000, rel=1e-6)
    bad = [
        ("cusum", {"k": -1}),
        ("random", {"seed": -3}),
        ("random", {"seed": 1.5}),
        ("quality", {"min_sats": "4"}),
        ("nis", {"gnss_sigma": 0}),
        ("nis-window", {"window": 0}),
        ("ekf-gate", {"gate": math.inf}),
        ("bound", {"attack": {"family": "wobble", "rate": 1}}),
        ("bound", {"attack": {"family": "ramp", "rate": 0}}),
        ("bound", {"window_s": -1}),
        ("bound", {"attack": {"family": "ramp", "rate": 1, "direction": "sideways"}}),
        ("bound", {"profile": "granite"}),
    ]
    for name, kw in bad:
        with pytest.raises(ConfigError) as err:
            make_detector(name, **kw)
        assert "\n" not in str(err.value) and name.split("-")[0] in str(err.value)


def test_register_detector_rejects_non_detectors_and_duplicates():
    with pytest.raises(DetectorError, match="subclass"):
        register_detector("not-a-detector", dict)
    with pytest.raises(ConfigError, match="already registered"):
        register_detector("cusum", type("Other", (Detector,), {"update": lambda s, f: 0.0}))


def test_unfitted_detectors_say_how_to_fix_it():
    obs = handmade_episode(0, duration_s=5).observations()
    for name in REAL:
        with pytest.raises(DetectorError, match=f"{name!r} is not fitted; call fit"):
            make_detector(name).score_batch(obs)
    given = make_detector("nis", gnss_sigma=0.2, odo_psd=0.05)
    assert np.all(np.isfinite(given.score_batch(obs)))


# -- the hand-made data ------------------------------------------------------------------------
def test_handmade_episodes_are_realistic_paired_and_ramped():
    att, clean = ramp_pairs(1, rate=0.5, duration_s=60, onset_s=20)[0]
    f, c = att.frame, clean.frame
    assert set(OBS_COLUMNS) | set(TRUTH_COLUMNS) <= set(f.columns)
    assert att.rate_hz == 10 and len(att) == 601
    speed = np.hypot(np.diff(f["true_e"]), np.diff(f["true_n"])) * 10
    assert speed.min() > 22 and speed.max() < 28
    assert 0.01 < np.abs(f["yaw_rate"]).max() < 0.12
    err = np.hypot(c["gnss_e"] - c["true_e"], c["gnss_n"] - c["true_n"])
    assert 0.3 < np.sqrt(np.mean(err**2)) < 3.0
    assert f["gnss_hdop"].between(1.1, 1.9).all() and f["gnss_sats"].between(5, 10).all()
    differs = [col for col in f.columns if not np.allclose(f[col], c[col], equal_nan=True)]
    assert sorted(differs) == ["gnss_e", "gnss_n", "label", "offset_e", "offset_n"]
    on = f["t"] >= 20
    assert (f["label"] == on.astype(int)).all()
    mag = np.hypot(f["offset_e"], f["offset_n"])
    np.testing.assert_allclose(mag, 0.5 * np.clip(f["t"] - 20, 0, None), atol=1e-12)
    psi = np.interp(20, f["t"], np.unwrap(f["true_heading"]))
    lateral = -np.sin(psi) * f["offset_e"] + np.cos(psi) * f["offset_n"]
    np.testing.assert_allclose(lateral, mag, atol=1e-9)


def test_handmade_quality_outage_and_segments():
    ep = handmade_episode(
        3,
        duration_s=30,
        attack="ramp",
        onset_s=10,
        quality="loss-of-lock",
        outage=(5.0, 1.0),
        segments=3,
    )
    f = ep.frame
    attacked = f["label"] == 1
    assert (f.loc[attacked, "gnss_hdop"] == 100).all() and (f.loc[attacked, "gnss_sats"] == 0).all()
    gap = (f["t"] >= 5) & (f["t"] < 6)
    assert (f.loc[gap, "gnss_valid"] == 0).all() and f.loc[gap, "gnss_e"].isna().all()
    assert (f.loc[attacked, "gnss_valid"] == 0).all() and f.loc[attacked, "gnss_e"].notna().all()
    assert f["gnss_valid"].sum() == len(f) - 10 - attacked.sum()
    assert [sid for sid, _ in ep.segments()] == [0, 1, 2]
    a = handmade_episode(3, duration_s=30).frame
    b = handmade_episode(3, duration_s=30).frame
    pd.testing.assert_frame_equal(a, b)
    with pytest.raises(ConfigError, match="unknown attack quality"):
        handmade_episode(0, attack="ramp", quality="jammed")


# -- baselines ---------------------------------------------------------------------------------
def test_null_never_alarms_and_random_is_seeded_and_history_free():
    obs = handmade_episode(1, duration_s=20, segments=2).observations()
    assert not make_detector("null").score_batch(obs).any()
    r = make_detector("random", seed=7)
    a = r.score_batch(obs)
    assert np.array_equal(a, make_detector("random", seed=7).score_batch(obs))
    assert not np.array_equal(a, make_detector("random", seed=8).score_batch(obs))
    assert a.min() >= 0 and a.max() < 1 and abs(a.mean() - 0.5) < 0.05
    other = handmade_episode(2, duration_s=7).observations()
    r.score_batch(other)
    assert np.array_equal(r.score_batch(obs), a)
    seg1 = obs["segment"] == 1
    alone = make_detector("random", seed=7).score_batch(obs[seg1].reset_index(drop=True))
    assert np.array_equal(a[seg1.to_numpy()], alone)


def test_quality_rule_reads_hdop_and_satellites_only():
    obs = handmade_episode(0, duration_s=1).observations().iloc[:4].copy()
    obs["gnss_hdop"] = [1.2, 99.0, 1.2, 150.0]
    obs["gnss_sats"] = [8, 8, 3, 0]
    q = make_detector("quality")
    assert q.score_batch(obs).tolist() == [0.0, 1.0, 1.0, 1.0]
    assert make_detector("quality", min_sats=2).score_batch(obs).tolist() == [0, 1, 0, 1]
    assert q.alarm_threshold == 0.5 and q.score_kind == "probability"


def test_quality_shortcut_wins_on_loss_of_lock_and_ties_null_on_nominal(fit_on):
    q = fitted("quality", fit_on)
    auc_lol, _ = pooled_auc(q, ramp_pairs(2, quality="loss-of-lock"))
    auc_nom, _ = pooled_auc(q, ramp_pairs(2))
    assert auc_lol == 1.0
    assert auc_nom == 0.5  # exactly null: a quality-nominal spoofer is invisible to it


# -- residual and CUSUM --------------------------------------------------------------------------
def test_residual_is_the_shared_evidence_norm(fit_on):
    obs = handmade_episode(4, duration_s=30, attack="ramp", outage=(10, 1)).observations()
    det = fitted("residual", fit_on)
    expected = compute_evidence(obs, ResidualNormalizer().fit(fit_on))[:, ETA0_NORM]
    assert np.array_equal(det.score_batch(obs), expected)


def test_mcusum_step_by_hand():
    assert mcusum_step(0.0, 0.0, 3.0, 4.0, 1.0) == pytest.approx((2.4, 3.2))
    assert mcusum_step(2.4, 3.2, -2.0, -2.7, 1.0) == (0.0, 0.0)  # |(0.4, 0.5)| <= k
    e, n = mcusum_step(1.0, 0.0, 1.0, 0.0, 0.5)
    assert (e, n) == pytest.approx((1.5, 0.0))


def test_cusum_median_delay_does_not_grow_with_the_ramp_rate(fit_on):
    cusum = fitted("cusum", fit_on)
    threshold = max(cusum.score_batch(o).max() for o in clean_tables(12))  # 1 h clean
    medians = []
    for rate in (0.2, 0.5, 1.0, 2.0):
        attacked = [a for a, _ in ramp_pairs(8, rate=rate, duration_s=150, onset_s=30)]
        medians.append(float(np.median(first_alarm_delays(cusum, attacked, threshold))))
    assert np.all(np.isfinite(medians))
    assert all(b <= a for a, b in zip(medians, medians[1:], strict=False)), medians


# -- Kalman innovation tests ---------------------------------------------------------------------
def test_kalman_noise_fit_recovers_the_white_gnss_noise_and_nis_is_chi_square(fit_on):
    sigma, psd = fit_odometry_noise(fit_on)
    assert 0.15 < sigma < 0.25  # the hand-made white GNSS noise is 0.2 m (HDOP-scaled)
    assert 0 < psd < 0.2
    nis, win = fitted("nis", fit_on), fitted("nis-window", fit_on, window=5)
    clean = clean_tables(3, duration_s=200)
    assert 1.7 < np.mean(np.concatenate([nis.score_batch(o) for o in clean])) < 2.3
    tail = np.concatenate([win.score_batch(o)[10:] for o in clean])
    assert 8.5 < tail.mean() < 11.5  # χ² with 2·5 dof


def test_nis_is_predict_only_on_invalid_fixes_and_restarts_per_segment(fit_on):
    obs = handmade_episode(5, duration_s=30, outage=(10.0, 2.0), segments=2).observations()
    nis = fitted("nis", fit_on)
    scores = nis.score_batch(obs)
    invalid = obs["gnss_valid"].to_numpy() == 0
    assert np.all(scores[invalid] == 0) and np.all(np.isfinite(scores))
    starts = np.flatnonzero(np.diff(obs["segment"].to_numpy(), prepend=-1))
    assert np.all(scores[starts] == 0)
    after = np.flatnonzero(invalid)[-1] + 1
    assert scores[after] > 0


@pytest.mark.parametrize("rate_hz, failing_frames", [(10.0, 10), (1.0, 1)])
def test_ekf_gate_alarms_after_one_second_outside_the_gate(fit_on, rate_hz, failing_frames):
    ep = handmade_episode(6, duration_s=40, rate_hz=rate_hz, attack="step", rate=30.0, onset_s=20.0)
    gate = fitted("ekf-gate", fit_on)
    scores = gate.score_batch(ep.observations())
    on = int(np.flatnonzero(ep.labels)[0])
    assert np.all(scores[:on] <= 0) and np.all(scores[:on] >= -1)
    t = ep.frame["t"].to_numpy()
    np.testing.assert_allclose(scores[on : on + 5], t[on : on + 5] - t[on - 1])
    alarms = scores >= gate.alarm_threshold
    assert np.flatnonzero(alarms)[0] == on + failing_frames - 1


# -- power: every real detector beats null ---------------------------------------------------------
@pytest.mark.parametrize("name", REAL)
def test_every_real_detector_beats_null_on_a_half_metre_per_second_ramp(fit_on, name):
    pairs = ramp_pairs(8, rate=0.5)
    params = {}
    auc, se = paired_auc(fitted(name, fit_on, **params), pairs)
    null_auc, null_se = paired_auc(fitted("null", fit_on), pairs)
    assert (null_auc, null_se) == (0.5, 0.0)
    assert auc - 4 * se > null_auc, (auc, se)


def test_accumulating_detectors_separate_attacked_from_clean_frames(fit_on):
    pairs = ramp_pairs(4, rate=0.5)
    auc, _ = pooled_auc(fitted("cusum", fit_on), pairs)
    assert auc > 0.9, auc


# -- the wrapper ----------------------------------------------------------------------------------
def test_all_detectors_stack_on_one_env_and_match_their_batch_path(fit_on):
    ep = handmade_episode(8, duration_s=20, attack="ramp", onset_s=5, outage=(9, 0.5), segments=2)
    env = SpoofEnv(ep)
    dets = [fitted(cls.name, fit_on) for cls in BUILTIN_DETECTORS]
    for det in dets:
        env = det.wrap(env)
    scores = {d.info_key: [] for d in dets}
    alarms = {d.info_key: [] for d in dets}
    _, info = env.reset(seed=0)
    done = False
    while True:
        assert ERROR_KEY not in info
        for key in scores:
            scores[key].append(info[SCORE_KEY][key])
            alarms[key].append(info[ALARM_KEY][key])
        if done:
            break
        _, _, done, _, info = env.step(0)
    for det in dets:
        streamed = np.array(scores[det.info_key])
        batch = det.clone().fit(fit_on).score_batch(ep.observations())
        np.testing.assert_allclose(streamed, batch, rtol=1e-9, atol=1e-9)
        assert alarms[det.info_key] == (streamed >= det.alarm_threshold).tolist()
    assert not any(alarms["null"])


def test_a_failing_frame_is_trapped_the_same_way_in_batch_and_stream(fit_on):
    obs = handmade_episode(9, duration_s=5).observations().copy()
    obs.loc[20, "speed"] = np.nan
    for name in ("residual", "cusum", "nis"):
        det = fitted(name, fit_on)
        batch = det.score_batch(obs)
        batch_error = str(det.error_)
        det.begin_episode()
        stream = np.array([det.observe(f) for f in obs.to_dict("records")])
        assert np.isnan(batch[20:]).all() and np.isfinite(batch[:20]).all(), name
        assert np.array_equal(np.isnan(batch), np.isnan(stream)), name
        assert (
            batch_error
            == str(det.error_)
            == (f"detector {name!r} failed at step 20: returned a non-finite score (nan)")
        )


# -- plugins --------------------------------------------------------------------------------------
PLUGIN_MODULE = '''
"""A throwaway spoofbench detector plugin."""
from spoofbench.detectors import Detector


class SpeedJump(Detector):
    name = "{name}"
    description = "absolute change of wheel speed between frames (test plugin)"
    score_kind = "statistic"
    default_threshold = 2.0
    uses = ("speed",)

    def reset_state(self):
        self._last = None

    def update(self, frame):
        last, self._last = self._last, frame["speed"]
        return 0.0 if last is None else abs(frame["speed"] - last)


class Leaky(SpeedJump):
    name = "{name}-leaky"
    description = "keeps its frame count across episodes (a broken test plugin)"

    def update(self, frame):
        self.count = getattr(self, "count", 0) + 1
        return float(self.count)
'''


@pytest.fixture
def installed_plugin(tmp_path):
    """A real package declaring the entry point, pip-installed into this venv (offline)."""
    tag = uuid.uuid4().hex[:8]
    dist, module, det_name = f"sb-plugin-{tag}", f"sb_plugin_{tag}", f"speed-jump-{tag}"
    pkg = tmp_path / dist
    (pkg / module).mkdir(parents=True)
    (pkg / module / "__init__.py").write_text(PLUGIN_MODULE.format(name=det_name))
    (pkg / "pyproject.toml").write_text(
        textwrap.dedent(f"""
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "{dist}"
        version = "0.0.1"

        [tool.setuptools]
        packages = ["{module}"]

        [project.entry-points."spoofbench.detectors"]
        "{det_name}" = "{module}:SpeedJump"
        "{det_name}-leaky" = "{module}:Leaky"
        """)
    )
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "install", "--no-deps", "--no-build-isolation", "--no-index", str(pkg)],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    try:
        yield det_name
    finally:
        subprocess.run([*pip, "uninstall", "-y", dist], check=True, capture_output=True)
        shutil.rmtree(pkg, ignore_errors=True)


def test_entry_point_plugin_is_listed_and_passes_the_check(installed_plugin):
    cli = str(VENV_BIN / "spoofbench")
    listed = subprocess.run([cli, "detectors"], capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0, listed.stderr
    line = next(ln for ln in listed.stdout.splitlines() if ln.startswith(installed_plugin))
    assert "statistic" in line and "test plugin" in line
    for cls in BUILTIN_DETECTORS:
        assert any(ln.startswith(cls.name + " ") for ln in listed.stdout.splitlines())
    checked = subprocess.run(
        [cli, "check", installed_plugin], capture_output=True, text=True, timeout=120
    )
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "PASSED" in checked.stdout and "causality" in checked.stdout
    broken = subprocess.run(
        [cli, "check", f"{installed_plugin}-leaky"], capture_output=True, text=True, timeout=120
    )
    assert broken.returncode == 1, broken.stdout + broken.stderr
    assert "FAILED (episode-reset, segment-reset)" in broken.stdout
