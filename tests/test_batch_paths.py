"""The vectorised batch paths equal the streaming references they replace.

``score_batch`` of the Kalman detectors runs the filter on plain floats and vectorises
each statistic; streaming runs filterpy. The bound's batch path runs its recursion along
several episodes in lockstep; streaming steps one frame at a time (the same operations).
liquid-HO's batch path scores each segment's padded run of rows without gathering its
windows; streaming advances the in-flight windows in numpy. Each pair is held equal here
on hand-made curvy-road episodes with outages, several segments and attacks, and on a
(short) simulated highway episode: to 1e-9 relative (the conformance check's tolerance),
and bit for bit where both sides run the same operations.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from spoofbench.detectors import EkfGate, Nis, NisWindow, make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.kalman import KalmanDetector, chi2_isf
from spoofbench.learned import liquid_ho
from spoofbench.learned.features import INPUT_SPECS
from spoofbench.learned.models import build_model
from spoofbench.learned.windows import make_windows
from spoofbench.recipes import as_attack, build, recipe
from spoofbench.world import load_scenario

#: The conformance check's batch = streaming tolerance (relative, at least 1 absolute).
TOLERANCE = 1e-9


def curvy_tables() -> list[pd.DataFrame]:
    """Hand-made test tables: outages, 1–3 segments, ramp/step/meander/drift, 10 and 1 Hz."""
    episodes = [
        handmade_episode(1, duration_s=90, segments=3, outage=(40, 5), attack="ramp", rate=0.5),
        handmade_episode(2, duration_s=60, attack="step", rate=30.0, onset_s=15.0, outage=(16, 1)),
        handmade_episode(3, duration_s=60, segments=2, attack="meander", rate=3.0, onset_s=10.0),
        handmade_episode(4, duration_s=60, attack="drift", rate=0.1, onset_s=10.0),
        handmade_episode(5, duration_s=120, rate_hz=1.0, segments=2, outage=(50, 4)),
    ]
    return [ep.observations() for ep in episodes]


@pytest.fixture(scope="module")
def fit_on() -> list[pd.DataFrame]:
    return [handmade_episode(s, duration_s=120).observations() for s in (100, 101)]


@pytest.fixture(scope="module")
def highway(highway_short, cache_dir) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A simulated highway drive, clean and with a ramp (20 s at 10 Hz)."""
    scenario = load_scenario(str(highway_short))
    attacked = build(recipe(scenario, 0, attack=as_attack("ramp", rate=1.0)), cache_dir=cache_dir)
    clean = build(recipe(scenario, 0), cache_dir=cache_dir)
    return clean.observations(), attacked.observations()


def streamed(det, obs: pd.DataFrame) -> np.ndarray:
    """Scores of the streaming path (``observe``, frame by frame)."""
    det.begin_episode()
    return np.array([det.observe(frame) for frame in obs.to_dict("records")])


def assert_equal_to_tolerance(batch: np.ndarray, stream: np.ndarray) -> None:
    assert batch.shape == stream.shape
    assert np.isfinite(batch).all() and np.isfinite(stream).all()
    scale = np.maximum(1.0, np.abs(stream))
    worst = float(np.max(np.abs(batch - stream) / scale))
    assert worst <= TOLERANCE, worst


# -- the Kalman detectors ---------------------------------------------------------------------
KALMAN = [
    ("nis", {}),
    ("nis-window", {}),
    ("nis-window", {"window": 1}),
    ("nis-window", {"window": 37}),
    ("ekf-gate", {}),
    ("ekf-gate", {"gate": 2.0}),  # a tight gate: fixes are refused often
]


@pytest.mark.parametrize(("name", "params"), KALMAN)
def test_kalman_batch_equals_filterpy_streaming(name, params, fit_on, highway):
    det = make_detector(name, **params).fit(fit_on)
    for obs in [*curvy_tables(), *highway]:
        assert_equal_to_tolerance(det.score_batch(obs), streamed(det, obs))


def test_the_tight_gate_refuses_fixes_and_recovers(fit_on):
    """The gate branch is exercised: failing stretches start and end within episodes."""
    det = make_detector("ekf-gate", gate=2.0).fit(fit_on)
    scores = np.concatenate([det.score_batch(obs) for obs in curvy_tables()])
    failing = scores > 0
    assert failing.sum() > 50
    assert np.count_nonzero(np.diff(failing.astype(int)) == -1) > 5


class LoopNis(Nis):
    """Same statistic; overriding ``score`` sends the batch path frame by frame."""

    def score(self, t, innovation):
        return super().score(t, innovation)


class LoopNisWindow(NisWindow):
    def score(self, t, innovation):
        return super().score(t, innovation)


class LoopEkfGate(EkfGate):
    def accept(self, nis, yy, trs):
        return super().accept(nis, yy, trs)


@pytest.mark.parametrize(
    ("vectorised", "looped"),
    [
        (Nis(), LoopNis()),
        (NisWindow(window=4), LoopNisWindow(window=4)),
        (EkfGate(gate=2.0), LoopEkfGate(gate=2.0)),
    ],
    ids=["nis", "nis-window", "ekf-gate"],
)
def test_vectorised_statistics_equal_the_frame_by_frame_ones_bit_for_bit(
    vectorised, looped, fit_on
):
    """The array code of each built-in's statistic equals its ``score``/``accept`` called
    frame by frame, on the very same filter run: exactly, not to a tolerance."""
    assert vectorised._vectorised() and not looped._vectorised()
    vectorised.fit(fit_on)
    looped.fit(fit_on)
    for obs in curvy_tables():
        np.testing.assert_array_equal(vectorised.score_batch(obs), looped.score_batch(obs))


def test_batch_process_noise_is_filterpys_bit_for_bit():
    det = KalmanDetector(gnss_sigma=0.3, odo_psd=0.02, bias_psd=1e-5)
    for dt in (0.1, 0.1 + 1e-15, 0.09999999999999787, 1.0, 0.2, 1.0 / 3.0, 7.25):
        (q00, q01), (q10, q11) = det._q_block(dt).tolist()
        assert det._q_floats(dt) == (q00, q01, q11) and q10 == q01


def test_chi_square_thresholds_are_scipys_bit_for_bit():
    from scipy.stats import chi2

    for dof in (2, 8, 20, 74):
        assert chi2_isf(1 / 36_000, dof) == float(chi2.isf(1 / 36_000, dof))
    assert Nis.default_threshold == float(chi2.isf(1 / 36_000, 2))
    assert NisWindow(window=7).default_threshold == float(chi2.isf(1 / 36_000, 14))


# -- the bound --------------------------------------------------------------------------------
BOUNDS = [
    {},
    {"attack": {"family": "drift", "rate": 0.1, "direction": "longitudinal"}},
    {"attack": {"family": "meander", "rate": 0.5, "period_s": 20.0, "cap": 3.0}},
    {"attack": {"family": "step", "rate": 2.0}, "window_s": 10.0},
    {"attack": {"family": "ramp", "rate": 0.2, "direction": "bearing", "bearing_deg": 45.0}},
]


@pytest.mark.parametrize(
    "params", BOUNDS, ids=lambda p: str(p.get("attack", {}).get("family", "ramp"))
)
def test_bound_batch_equals_streaming(params, highway):
    det = make_detector("bound", **params)
    for obs in highway:
        part = obs.iloc[:250]
        assert_equal_to_tolerance(det.score_batch(part), streamed(det, part))


# -- liquid-HO --------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_run_logits_equal_forward_on_the_gathered_windows(dtype, monkeypatch):
    """The padded-run path against ``forward`` on the windows make_windows gathers, with
    some windows routed to the reference path (an outlier row)."""
    spec = INPUT_SPECS["full"]
    model = build_model("liquid-ho", spec, 10, seed=2).to(dtype).eval()
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(2600, spec.n_features)).astype(np.float32)
    rows[1500, 3] = 400.0  # the windows that read this row may overflow
    windows = make_windows(rows, np.zeros(len(rows)), 10)
    with torch.inference_mode():
        want = model(torch.from_numpy(windows.take()).to(dtype))
        run = torch.from_numpy(windows.rows).to(dtype)
        assert model._may_overflow(torch.from_numpy(windows.take()).to(dtype)) is not None
        got = model.run_logits(run, chunk=1024)
    tol = 1e-10 if dtype == torch.float64 else 2e-4
    assert got.shape == want.shape
    assert float((got - want).abs().max()) < tol
    # The routing is per window: only the windows holding the outlier differ without it.
    monkeypatch.setattr(liquid_ho, "_SAFE_EXP", math.inf)
    with torch.inference_mode():
        unrouted = model.run_logits(run, chunk=1024)
    differs = ((unrouted - got).abs() > 0).nonzero()[:, 0]
    assert set(differs.tolist()) <= set(range(1500, 1510))


def test_liquid_ho_batch_equals_streaming(highway):
    fit = [handmade_episode(100, duration_s=60).observations()]
    det = make_detector("liquid-ho").fit(fit)
    for obs in [*curvy_tables()[:3], *highway]:
        assert_equal_to_tolerance(det.score_batch(obs), streamed(det, obs))
