"""Hand-made episodes: a car on a curvy road with seeded sensor noise, no simulator.

The conformance check and the detector tests need small, realistic observation tables
that do not depend on highway-env or the trajectory cache: a car at about 25 m/s on a
road of gentle curves, GNSS with Gauss–Markov plus white noise (as in docs/sensors.md,
'GNSS'), wheel speed with a scale-factor error, a biased heading, and optionally an
attack (docs/attacks.md, 'Families'), an outage and several segments. Attacks are the
real ones of :mod:`spoofbench.attacks`, applied to the clean episode, so the clean and
the attacked episode of one seed are paired: same noise, they differ only where the
attack acts.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from spoofbench.attacks import ATTACKS
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.harm import LANE_COLUMNS


def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.pi - (np.pi - angle) % (2 * np.pi)


def _road(rng: np.random.Generator, t: np.ndarray, speed: float):
    """Truth on a fine grid: (heading, yaw rate, speed, accel, east, north)."""
    amp = rng.uniform(0.02, 0.05, 2)
    omega = 2 * np.pi / rng.uniform(20.0, 60.0, 2)
    phase = rng.uniform(0, 2 * np.pi, 3)
    psi0 = rng.uniform(-np.pi, np.pi)
    yaw = amp[0] * np.sin(omega[0] * t + phase[0]) + amp[1] * np.sin(omega[1] * t + phase[1])
    psi = (
        psi0
        + (amp[0] / omega[0]) * (np.cos(phase[0]) - np.cos(omega[0] * t + phase[0]))
        + (amp[1] / omega[1]) * (np.cos(phase[1]) - np.cos(omega[1] * t + phase[1]))
    )
    w3 = 2 * np.pi / 45.0
    v = speed + np.sin(w3 * t + phase[2])
    acc = w3 * np.cos(w3 * t + phase[2])
    dt = np.diff(t)
    ve, vn = v * np.cos(psi), v * np.sin(psi)
    e = np.concatenate(([0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * dt)))
    n = np.concatenate(([0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * dt)))
    return psi, yaw, v, acc, e, n


def _gauss_markov(
    rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float
) -> np.ndarray:
    """Stationary first-order Gauss–Markov series b_{k+1} = φ b_k + w, per column (e, n)."""
    phi = np.exp(-dt / tau)
    w = rng.normal(0.0, sigma * np.sqrt(1 - phi**2), (n, 2))
    b = np.empty((n, 2))
    b[0] = rng.normal(0.0, sigma, 2)
    for k in range(1, n):
        b[k] = phi * b[k - 1] + w[k]
    return b


def handmade_episode(
    seed: int = 0,
    *,
    duration_s: float = 60.0,
    rate_hz: float = 10.0,
    speed: float = 25.0,
    segments: int = 1,
    attack: str | None = None,
    rate: float = 0.5,
    onset_s: float | None = None,
    quality: str = "nominal",
    attack_options: dict | None = None,
    outage: tuple[float, float] | None = None,
    gnss_white: float = 0.2,
    gnss_sigma: float = 1.0,
    gnss_tau: float = 100.0,
) -> Episode:
    """One episode of ``duration_s`` at ``rate_hz``.

    ``attack`` names an attack family (:data:`spoofbench.attacks.ATTACKS`) applied with
    ``rate``, ``onset_s`` (default: a third of the way in), ``quality`` and any further
    ``attack_options``; its default direction is lateral (left of the true heading at
    onset). ``outage=(start_s, length_s)`` drops the fixes of that stretch
    (``gnss_valid=0``).
    """
    if segments < 1 or duration_s * rate_hz < 2 * segments:
        raise ConfigError(
            f"cannot split {duration_s} s at {rate_hz} Hz into {segments} "
            "segment(s); give a longer duration or fewer segments"
        )
    road, gnss, odo = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    n = int(round(duration_s * rate_hz)) + 1
    dt = 1.0 / rate_hz
    sub = 10
    fine = np.arange((n - 1) * sub + 1) * (dt / sub)
    psi_f, yaw_f, v_f, acc_f, e_f, n_f = _road(road, fine, speed)
    idx = np.arange(n) * sub
    t, psi, yaw, v, acc = fine[idx], psi_f[idx], yaw_f[idx], v_f[idx], acc_f[idx]
    true_e, true_n = e_f[idx], n_f[idx]

    hdop = np.clip(
        1.5 + 0.3 * np.sin(2 * np.pi * t / gnss.uniform(80, 200) + gnss.uniform(0, 2 * np.pi)),
        1.1,
        1.9,
    )
    sats = np.clip(
        np.round(
            8 + 1.5 * np.sin(2 * np.pi * t / gnss.uniform(60, 180) + gnss.uniform(0, 2 * np.pi))
        ),
        5,
        10,
    )
    err = (
        _gauss_markov(gnss, n, dt, gnss_sigma, gnss_tau)
        + gnss.normal(0.0, gnss_white, (n, 2)) * (hdop / 1.5)[:, None]
    )

    valid = np.ones(n, dtype=int)
    if outage is not None:
        valid[(t >= outage[0]) & (t < outage[0] + outage[1])] = 0
    gnss_e = np.where(valid > 0, true_e + err[:, 0], np.nan)
    gnss_n = np.where(valid > 0, true_n + err[:, 1], np.nan)

    scale = 1.0 + odo.normal(0.0, 0.005)
    head_bias, gyro_bias = odo.normal(0.0, 0.002), odo.normal(0.0, 0.001)
    frame = pd.DataFrame(
        {
            "t": t,
            "segment": np.arange(n) * segments // n,
            "gnss_e": gnss_e,
            "gnss_n": gnss_n,
            "gnss_valid": valid,
            "gnss_hdop": hdop,
            "gnss_sats": sats,
            "speed": v * scale + odo.normal(0.0, 0.05, n),
            "yaw_rate": yaw + gyro_bias + odo.normal(0.0, 0.002, n),
            "heading": _wrap(psi + head_bias + odo.normal(0.0, 0.005, n)),
            "accel_long": acc + odo.normal(0.0, 0.05, n),
            "accel_lat": v * yaw + odo.normal(0.0, 0.05, n),
            "steering": np.arctan(2.7 * yaw / v) + odo.normal(0.0, 0.001, n),
            "label": 0,
            "true_e": true_e,
            "true_n": true_n,
            "offset_e": 0.0,
            "offset_n": 0.0,
            "true_heading": _wrap(psi),
            "true_speed": v,
            **dict.fromkeys(LANE_COLUMNS, np.nan),  # no road geometry behind it
        }
    )
    meta = {
        "scenario": "handmade",
        "seed": seed,
        "sensor_seed": seed,
        "profile": "handmade",
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "attack": None,
    }
    clean = Episode(frame, meta, source=f"<handmade seed={seed}>")
    if attack is None:
        return clean
    spoofer = ATTACKS.get(attack)(
        rate,
        onset_s=duration_s / 3 if onset_s is None else onset_s,
        quality=quality,
        **(attack_options or {}),
    )
    return spoofer.apply(clean)
