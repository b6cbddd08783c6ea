"""Residual evidence (paper Eqs. 2–8): exact on known motion, segment-aware, stream == batch."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spoofbench.episode import OBS_COLUMNS
from spoofbench.errors import DataError
from spoofbench.evidence import (
    FEATURES,
    EvidenceStream,
    ResidualNormalizer,
    compute_evidence,
    raw_residuals,
)


def drive(
    n: int = 200,
    dt: float = 0.1,
    speed: float = 20.0,
    heading: float = 0.4,
    noise: float = 0.0,
    seed: int = 0,
    segments: int = 1,
) -> pd.DataFrame:
    """A straight drive with exact odometry and optional white GNSS noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    data = {c: np.zeros(n) for c in OBS_COLUMNS}
    data.update(
        t=t,
        speed=speed,
        heading=heading,
        gnss_valid=1,
        gnss_hdop=1.2,
        gnss_sats=8,
        gnss_e=speed * t * np.cos(heading) + noise * rng.normal(size=n),
        gnss_n=speed * t * np.sin(heading) + noise * rng.normal(size=n),
        segment=np.repeat(np.arange(segments), -(-n // segments))[:n],
    )
    return pd.DataFrame(data)


def fitted(noise: float = 1.0) -> ResidualNormalizer:
    return ResidualNormalizer().fit([drive(2000, noise=noise, seed=1)])


def test_exact_odometry_gives_zero_residual() -> None:
    r, avail, gd, md = raw_residuals(drive())
    assert not avail[0] and avail[1:].all()
    np.testing.assert_allclose(r, 0.0, atol=1e-9)
    np.testing.assert_allclose(gd[1:], 2.0, atol=1e-9)
    np.testing.assert_allclose(md[1:], 2.0, atol=1e-9)


def test_ramp_offset_shows_as_constant_residual() -> None:
    obs = drive()
    obs.loc[100:, "gnss_e"] += 0.5 * (obs.loc[100:, "t"] - obs.loc[100, "t"])
    r, _, _, _ = raw_residuals(obs)
    np.testing.assert_allclose(r[101:, 0], 0.5 * 0.1, atol=1e-9)
    np.testing.assert_allclose(r[:101], 0.0, atol=1e-9)


def test_whitening_makes_clean_residuals_unit_covariance() -> None:
    norm = fitted()
    eta = norm.transform(raw_residuals(drive(4000, noise=1.0, seed=2))[0][1:])
    np.testing.assert_allclose(np.cov(eta, rowvar=False), np.eye(2), atol=0.1)


def test_orders_are_within_segment_differences() -> None:
    obs = drive(60, noise=1.0, seed=3, segments=3)
    ev = compute_evidence(obs, fitted())
    col = {f: i for i, f in enumerate(FEATURES)}
    starts = [0, 20, 40]
    for s in starts:  # nothing is available at a segment start
        assert ev[s, col["avail0"]] == 0 and ev[s, col["eta0_norm"]] == 0
        assert ev[s + 1, col["avail1"]] == 0 and ev[s + 2, col["avail2"]] == 0
    i = 30
    np.testing.assert_allclose(
        ev[i, [col["eta1_e"], col["eta1_n"]]],
        ev[i, [col["eta0_e"], col["eta0_n"]]] - ev[i - 1, [col["eta0_e"], col["eta0_n"]]],
    )
    np.testing.assert_allclose(
        ev[i, [col["eta2_e"], col["eta2_n"]]],
        ev[i, [col["eta1_e"], col["eta1_n"]]] - ev[i - 1, [col["eta1_e"], col["eta1_n"]]],
    )


def test_invalid_fix_makes_residual_unavailable() -> None:
    obs = drive(30, noise=1.0)
    obs.loc[10, ["gnss_valid", "gnss_e", "gnss_n"]] = [0, np.nan, np.nan]
    ev = compute_evidence(obs, fitted())
    assert np.isfinite(ev).all()
    a0 = FEATURES.index("avail0")
    assert ev[10, a0] == 0 and ev[11, a0] == 0 and ev[12, a0] == 1


def test_stream_equals_batch() -> None:
    obs = drive(300, noise=1.0, seed=4, segments=3)
    obs.loc[50, ["gnss_valid", "gnss_e", "gnss_n"]] = [0, np.nan, np.nan]
    obs.loc[200:, "gnss_n"] += 0.05 * np.arange(100) ** 1.5
    norm = fitted()
    batch = compute_evidence(obs, norm)
    stream = EvidenceStream(norm)
    rows = np.array([stream.update(f) for f in obs.to_dict("records")])
    np.testing.assert_allclose(rows, batch, rtol=0, atol=1e-12)


def test_unfitted_normalizer_and_too_little_data() -> None:
    with pytest.raises(DataError, match="not fitted"):
        compute_evidence(drive(), ResidualNormalizer())
    with pytest.raises(DataError, match="fewer than 3"):
        ResidualNormalizer().fit([drive(2)])
