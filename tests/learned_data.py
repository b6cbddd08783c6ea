"""Hand-made observation tables for the learned-detector tests (no simulator).

A car drives straight at constant speed; the GNSS fix is the truth plus white noise; in
an attacked table the fix is pulled east at a constant rate from the onset on (a ramp
spoofer) and those rows are labelled 1. Features come from the real evidence pipeline:
a :class:`~spoofbench.evidence.ResidualNormalizer` fitted on clean tables, then
:func:`~spoofbench.learned.features.build_features`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.features import FeatureScaler, InputSpec, build_features
from spoofbench.learned.windows import Windows, concat, make_windows

RATE_HZ = 10.0


def drive(
    seed: int,
    *,
    duration_s: float = 40.0,
    onset_s: float | None = 25.0,
    ramp_mps: float = 1.0,
    noise_m: float = 0.2,
    segment: int = 0,
) -> pd.DataFrame:
    """One observation table (plus ``label``) of straight constant-speed driving."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    n = int(duration_s * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    speed, heading = 12.0 + rng.uniform(-2.0, 2.0), rng.uniform(-np.pi, np.pi)
    east = speed * np.cos(heading) * t + rng.normal(0.0, noise_m, n)
    north = speed * np.sin(heading) * t + rng.normal(0.0, noise_m, n)
    label = np.zeros(n, dtype=np.int64)
    if onset_s is not None:
        on = t >= onset_s
        east = east + np.where(on, ramp_mps * (t - onset_s), 0.0)
        label[on] = 1
    zeros = np.zeros(n)
    return pd.DataFrame(
        {
            "t": t,
            "segment": np.full(n, segment),
            "gnss_e": east,
            "gnss_n": north,
            "gnss_valid": np.ones(n, dtype=np.int64),
            "gnss_hdop": 1.2 + rng.uniform(0, 0.3, n),
            "gnss_sats": rng.integers(6, 10, n),
            "speed": speed + rng.normal(0.0, 0.05, n),
            "yaw_rate": rng.normal(0.0, 0.002, n),
            "heading": np.full(n, heading),
            "accel_long": rng.normal(0.0, 0.05, n),
            "accel_lat": rng.normal(0.0, 0.05, n),
            "steering": zeros,
            "label": label,
        }
    )


def fitted_normalizer(seeds: range = range(900, 903)) -> ResidualNormalizer:
    return ResidualNormalizer().fit([drive(s, onset_s=None) for s in seeds])


def window_set(
    seeds: range,
    spec: InputSpec,
    window: int,
    normalizer: ResidualNormalizer,
    scaler: FeatureScaler | None = None,
    *,
    full_only: bool = True,
    **drive_options: float,
) -> tuple[Windows, FeatureScaler]:
    """Labelled windows of attacked drives ``seeds``, scaled (scaler fitted if not given)."""
    tables = [drive(s, segment=i, **drive_options) for i, s in enumerate(seeds)]
    feats = [build_features(tab, normalizer, spec) for tab in tables]
    scaler = scaler or FeatureScaler().fit(feats)
    parts = [
        make_windows(
            scaler.transform(f),
            tab["segment"].to_numpy(),
            window,
            labels=tab["label"].to_numpy(),
            full_only=full_only,
        )
        for f, tab in zip(feats, tables, strict=True)
    ]
    return concat(parts), scaler
