"""The oracle bound: its noise model, its likelihood ratio, and that it is the fastest.

Three claims, each checked against something independent of the implementation: the fit
recovers the parameters of data simulated from the local-linear-trend model; the score
equals the Gaussian log-likelihood ratio computed from the model's dense covariance
matrix; and on hand-made driving with automotive-grade GNSS noise (Gauss–Markov bias and
white noise) and a wheel scale error, the oracle detects ramps sooner than ``cusum`` and
every other real detector at thresholds set on the same clean driving.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from detector_data import first_alarm_delays
from scipy.signal import lfilter

from spoofbench.detectors import make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.oracle import Oracle, TrendNoise
from spoofbench.errors import DataError

DT = 0.1
#: σ_w² (m²), q (m²/s), σ_b² ((m/s)²), τ_b (s): close to the automotive profile's figures.
TRUTH = TrendNoise(white=0.09, level=0.02, drift=0.02, drift_tau_s=300.0, dt=DT)
#: Automotive-grade GNSS (spoofbench.sensors): 0.3 m white, 1.5 m Gauss–Markov bias, 200 s.
AUTOMOTIVE = {"gnss_white": 0.3, "gnss_sigma": 1.5, "gnss_tau": 200.0}


def trend_table(rng: np.random.Generator, n: int, model: TrendNoise = TRUTH) -> pd.DataFrame:
    """A parked car (no onboard motion) whose GNSS fixes follow the oracle's noise model,
    so the accumulated residual is the simulated position itself."""
    phi = math.exp(-model.dt / model.drift_tau_s)
    zeta = rng.normal(0.0, math.sqrt(model.drift * (1 - phi**2)), (n, 2))
    zeta[0] = rng.normal(0.0, math.sqrt(model.drift), 2)
    b = lfilter([1.0], [1.0, -phi], zeta, axis=0)
    steps = model.dt * b[:-1] + rng.normal(0.0, math.sqrt(model.level * model.dt), (n - 1, 2))
    y = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
    y += rng.normal(0.0, math.sqrt(model.white), (n, 2))
    return pd.DataFrame(
        {
            "t": np.arange(n) * model.dt,
            "segment": 0,
            "gnss_e": y[:, 0],
            "gnss_n": y[:, 1],
            "gnss_valid": 1,
            "speed": 0.0,
            "heading": 0.0,
        }
    )


def contrast_covariance(model: TrendNoise, n: int) -> np.ndarray:
    """Covariance of y_k − y_0 (k = 1..n−1) per axis under the model, built densely from
    the independent normals that drive it (the level is diffuse: only contrasts count)."""
    phi = math.exp(-model.dt / model.drift_tau_s)
    # Columns: b_0, ζ_1..ζ_{n−1}, ξ_1..ξ_{n−1}, w_0..w_{n−1}; rows: b_k, then a_k − a_0.
    cols = 1 + 2 * (n - 1) + n
    b = np.zeros((n, cols))
    b[0, 0] = math.sqrt(model.drift)
    for k in range(1, n):
        b[k] = phi * b[k - 1]
        b[k, k] = math.sqrt(model.drift * (1 - phi**2))
    level = np.zeros((n, cols))
    for k in range(1, n):
        level[k] = level[k - 1] + model.dt * b[k - 1]
        level[k, n - 1 + k] = math.sqrt(model.level * model.dt)
    white = np.zeros((n, cols))
    white[np.arange(n), 2 * n - 1 + np.arange(n)] = math.sqrt(model.white)
    z = (level + white)[1:] - white[0]
    return z @ z.T


def with_model(det: Oracle, model: TrendNoise) -> Oracle:
    det.noise_ = model
    det.reset_state()
    return det


# -- the fit ------------------------------------------------------------------------------
def test_the_fit_recovers_the_noise_model_it_is_given_data_from():
    rng = np.random.default_rng(7)
    fitted = TrendNoise.fit([trend_table(rng, 900) for _ in range(60)], max_lag_s=60.0)
    assert fitted.dt == pytest.approx(DT)
    assert fitted.white == pytest.approx(TRUTH.white, rel=0.05)
    assert fitted.level == pytest.approx(TRUTH.level, rel=0.15)
    assert fitted.drift == pytest.approx(TRUTH.drift, rel=0.25)
    assert TRUTH.drift_tau_s / 3 < fitted.drift_tau_s < TRUTH.drift_tau_s * 3
    lags = np.array([1, 10, 100, 600])
    assert fitted.structure(lags) == pytest.approx(TRUTH.structure(lags), rel=0.1)


def test_the_fit_on_handmade_driving_sees_its_gnss_white_noise_and_bias():
    """White GNSS noise 0.3 m scaled by HDOP/1.5 (HDOP 1.5 ± 0.3 sinusoidal, so its mean
    square is 1.02 × 0.3²) and a 1.5 m, 200 s Gauss–Markov bias, whose increments look
    like a random walk of q = 2σ²/τ over a minute."""
    det = Oracle().fit(
        [handmade_episode(s, duration_s=120, **AUTOMOTIVE).observations() for s in range(10)]
    )
    assert det.noise_.white == pytest.approx(1.02 * 0.3**2, rel=0.1)
    assert det.noise_.level == pytest.approx(2 * 1.5**2 / 200.0, rel=0.25)


def test_too_little_clean_data_is_a_one_line_error():
    short = trend_table(np.random.default_rng(0), 6)
    with pytest.raises(DataError, match="no gap-free run of 8 or more residuals") as err:
        Oracle().fit([short])
    assert "\n" not in str(err.value)


# -- the statistic --------------------------------------------------------------------------
@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, -0.8), "lateral", None])
def test_the_score_is_the_exact_gaussian_likelihood_ratio_maximised_over_the_onset(direction):
    n, rate, window_s = 70, 1.0, 2.05
    obs = trend_table(np.random.default_rng(3), n)
    t = obs["t"].to_numpy()
    toward = (0.0, 1.0) if direction in (None, "lateral") else direction
    ramp = rate * np.clip(t - 2.0, 0.0, None) / np.hypot(*toward)  # a ramp from t = 2 s
    obs["gnss_e"] += toward[0] * ramp
    obs["gnss_n"] += toward[1] * ramp
    det = with_model(
        Oracle(rate=rate, direction=direction, window_s=window_s).fit(
            [trend_table(np.random.default_rng(4), 200)]
        ),
        TRUTH,
    )
    y = obs[["gnss_e", "gnss_n"]].to_numpy()
    z = y[1:] - y[0]
    cov = contrast_covariance(TRUTH, n)
    expected = np.zeros(n)
    for k in range(1, n):
        prec = np.linalg.inv(cov[:k, :k])
        for j in range(k):  # onset candidate at frame j, live while t_{k−1} − t_j < window
            if t[k - 1] - t[j] >= window_s:
                continue
            s = rate * np.clip(t[1 : k + 1] - t[j], 0.0, None)
            v, q = s @ prec @ z[:k], s @ prec @ s
            if direction is None:
                llr = np.hypot(*v) - q / 2
            elif direction == "lateral":  # heading 0 (east): lateral is north, sign unknown
                llr = abs(v[1]) - q / 2
            else:
                u = np.array(direction) / np.hypot(*direction)
                llr = u @ v - q / 2
            expected[k] = max(expected[k], llr)
    np.testing.assert_allclose(det.score_batch(obs), expected, rtol=1e-7, atol=1e-9)
    det.begin_episode()
    streamed = [det.observe(f) for f in obs.to_dict("records")]
    np.testing.assert_allclose(streamed, expected, rtol=1e-7, atol=1e-9)
    assert expected.max() > 5  # the ramp is seen


# -- the bound --------------------------------------------------------------------------------
def test_the_oracle_is_faster_than_every_real_detector_with_realistic_noise():
    """Automotive GNSS noise and the hand-made wheel scale (and heading) error: the
    residual's per-episode mean and MA(1) structure defeat a white-noise GLR, which here
    is slower than cusum. Thresholds: the largest score on half an hour of clean driving."""
    fit_on = [
        handmade_episode(s, duration_s=120, **AUTOMOTIVE).observations() for s in range(100, 103)
    ]
    clean = [
        handmade_episode(s, duration_s=300, **AUTOMOTIVE).observations() for s in range(1000, 1006)
    ]
    for rate in (0.5, 1.0):
        attacked = [
            handmade_episode(s, duration_s=60, attack="ramp", rate=rate, onset_s=30, **AUTOMOTIVE)
            for s in range(200, 210)
        ]
        delays = {}
        for name in ("oracle", "cusum", "residual", "nis-window"):
            det = make_detector(name, **({"rate": rate} if name == "oracle" else {}))
            det.fit(fit_on)
            threshold = max(det.score_batch(o).max() for o in clean)
            delays[name] = first_alarm_delays(det, attacked, threshold)
        medians = {name: float(np.median(d)) for name, d in delays.items()}
        assert np.isfinite(delays["oracle"]).all(), (rate, delays["oracle"])
        assert medians["oracle"] < medians["cusum"], (rate, medians)
        assert all(medians["oracle"] <= m for m in medians.values()), (rate, medians)
