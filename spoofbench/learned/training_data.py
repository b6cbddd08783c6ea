"""Labelled training data for the learned detectors: synthetic episodes or AV-GPS files.

A :class:`LabelledData` holds observation tables with their ``label`` column, split into
training and validation, plus the *clean* training tables that Σ is fitted on (never an
attacked row). :func:`prepare_windows` turns it into scaled windows for one input set and
window length; windows never cross a segment.

**Synthetic** (:func:`synthetic_data`): traffic seeds are disjoint from everything a run
scores — ``spoofbench run`` tests traffic seeds 0…N−1 and calibrates on sensor seeds
≥ 1 000 000 — so training uses traffic seeds from :data:`SEED_BASE` ``["train"]``
(100 000) and validation from 200 000, with sensor seeds from :data:`SENSOR_SEED_BASE`
(2 000 000 / 3 000 000; the ablation's held-out test split uses traffic seeds 0… with
sensor seeds from 4 000 000). Each traffic seed gives ``clean_per_seed`` clean episodes
and ``attacked_per_seed`` attacked ones, each with its own sensor seed (sensor noise is
cheap, simulation is not). Every attack is drawn from :func:`draw_attack`: a family from
ramp / drift / meander / step, a rate from that family's log-spaced grid
(:data:`RATE_GRID`), an onset uniform in 15–60 % of the episode, a lateral,
longitudinal or random direction, and in one attack of :data:`LOSS_OF_LOCK_SHARE` the
receiver reporting loss of lock (AV-GPS-like). The draws come from
``SeedSequence([seed, split])``, so the same seed gives the same data bit for bit.

**AV-GPS** (:func:`avgps_data`): ``2`` (Dataset 2) is split *inside every segment*,
chronologically: the first :data:`AVGPS_TRAIN_SHARE` (75 %) of each segment's rows train,
the rest validate, each part its own segment. (Whole segments cannot be split: D2 has one
segment per recording and, once the rows duplicated in D3 are dropped, a single attack
segment.) Rows whose recorded clock stamp also occurs in Dataset 3 are dropped when D3
is at hand: D2's attack rows were cut from D3's drive, so a model trained on them would
have seen D3's test rows. ``1`` (Dataset 1) uses the paper's split of its segments
(:func:`spoofbench.datasets.selection.split_segments`, 21/5/3, seeded): training and
validation segments here, the test segments stay unseen for the evaluation. Σ is fitted
on the normal stretches of the training part.

A quality-blind input set trains on :func:`~spoofbench.datasets.shortcuts.blind_episode`
copies, the same view the blind evaluation track gives the detector.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.attacks import Attack, make_attack
from spoofbench.datasets.avgps import load_avgps
from spoofbench.datasets.fetch import AVGPS_FILES, avgps_dir
from spoofbench.datasets.selection import runs, select_segments, split_segments
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.episode import Episode, segment_slices
from spoofbench.errors import ConfigError, DataError
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.features import FeatureScaler, InputSpec, build_features
from spoofbench.learned.windows import Windows, concat, make_windows
from spoofbench.recipes import build_many, recipe
from spoofbench.world import load_scenario

#: First traffic seed of each split (the harness tests traffic seeds 0…N−1).
SEED_BASE: dict[str, int] = {"train": 100_000, "val": 200_000, "test": 0}
#: First sensor seed of each split (the harness calibrates on sensor seeds ≥ 1 000 000).
SENSOR_SEED_BASE: dict[str, int] = {"train": 2_000_000, "val": 3_000_000, "test": 4_000_000}
#: Log-spaced rate grid of each attack family (its rate unit: m/s, m/s², m/s, m).
RATE_GRID: dict[str, tuple[float, ...]] = {
    "ramp": tuple(np.geomspace(0.1, 2.0, 6).round(4)),
    "drift": tuple(np.geomspace(0.01, 0.2, 6).round(4)),
    "meander": tuple(np.geomspace(0.1, 1.0, 6).round(4)),
    "step": tuple(np.geomspace(2.0, 20.0, 6).round(4)),
}
DIRECTIONS: tuple[str, ...] = ("lateral", "longitudinal", "random")
ONSET_FRACTION: tuple[float, float] = (0.15, 0.6)
LOSS_OF_LOCK_SHARE = 0.125
AVGPS_TRAIN_SHARE = 0.75
_SPLIT_SALT = {"train": 1, "val": 2, "test": 3}


@dataclass
class LabelledData:
    """Training and validation tables (observations + ``label``) and Σ's clean tables."""

    train: list[pd.DataFrame]
    val: list[pd.DataFrame]
    reference: list[pd.DataFrame]
    rate_hz: float
    info: dict[str, Any] = field(default_factory=dict)


def draw_attack(rng: np.random.Generator) -> Attack:
    """One attack of the training mixture (see the module docstring)."""
    family = str(rng.choice(list(RATE_GRID)))
    rate = float(rng.choice(RATE_GRID[family]))
    options: dict[str, Any] = {
        "rate": rate,
        "onset_fraction": float(rng.uniform(*ONSET_FRACTION)),
        "direction": str(rng.choice(DIRECTIONS)),
        "seed": int(rng.integers(2**31)),
        # The shipped checkpoints were trained on the naive spoofer (truthful Doppler, the
        # old default); pinned so their recorded recipe still rebuilds their data.
        "velocity": "truthful",
    }
    if rng.random() < LOSS_OF_LOCK_SHARE:
        options["quality"] = "loss-of-lock"
    return make_attack(family, **options)


def observed_table(ep: Episode, blind: bool) -> pd.DataFrame:
    """What a detector sees of ``ep`` (on the blind track if ``blind``), plus ``label``."""
    shown = blind_episode(ep) if blind else ep
    return shown.observations().assign(label=shown.labels.astype(np.int8))


def synthetic_split(
    env: str | Path,
    split: str,
    episodes: int,
    *,
    profile: str | None = None,
    clean_per_seed: int = 1,
    attacked_per_seed: int = 3,
    seed: int = 0,
    blind: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> tuple[list[pd.DataFrame], list[pd.DataFrame], dict[str, Any]]:
    """``(all tables, clean tables, description)`` of one split of synthetic episodes."""
    if split not in SEED_BASE:
        raise ConfigError(f"unknown split {split!r}; known: {', '.join(SEED_BASE)}")
    for name, value in (
        ("episodes", episodes),
        ("clean_per_seed", clean_per_seed),
        ("attacked_per_seed", attacked_per_seed),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ConfigError(f"{name} must be a whole number >= 0, got {value!r}")
    if episodes < 1 or clean_per_seed + attacked_per_seed < 1:
        raise ConfigError(
            f"the {split} split needs at least one traffic seed and one "
            "episode per seed (--episodes, clean/attacked per seed)"
        )
    scenario = load_scenario(env)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _SPLIT_SALT[split]]))
    per_seed = clean_per_seed + attacked_per_seed
    recipes, attacks = [], []
    for i in range(episodes):
        traffic = SEED_BASE[split] + i
        for k in range(per_seed):
            attack = draw_attack(rng) if k >= clean_per_seed else None
            sensor = SENSOR_SEED_BASE[split] + i * per_seed + k
            recipes.append(
                recipe(scenario, traffic, sensor_seed=sensor, profile=profile, attack=attack)
            )
            attacks.append(
                None
                if attack is None
                else {
                    "family": attack.family,
                    "rate": attack.rate,
                    "direction": attack.direction,
                    "onset_fraction": attack.onset_fraction,
                    "quality": attack.quality,
                }
            )
    built = build_many(recipes, cache_dir=cache_dir, progress=progress)
    tables = [observed_table(ep, blind) for ep in built]
    clean = [t for t, a in zip(tables, attacks, strict=True) if a is None]
    families = Counter(a["family"] for a in attacks if a is not None)
    info = {
        "scenario": scenario.name,
        "spec_hash": scenario.spec_hash,
        "profile": recipes[0].profile,
        "traffic_seeds": [SEED_BASE[split], SEED_BASE[split] + episodes - 1],
        "sensor_seeds": [
            SENSOR_SEED_BASE[split],
            SENSOR_SEED_BASE[split] + episodes * per_seed - 1,
        ],
        "episodes": len(recipes),
        "clean_episodes": len(clean),
        "attack_families": dict(sorted(families.items())),
    }
    return tables, clean, info


def synthetic_data(
    env: str | Path = "highway",
    *,
    profile: str | None = None,
    episodes: int = 40,
    val_episodes: int = 10,
    clean_per_seed: int = 1,
    attacked_per_seed: int = 3,
    seed: int = 0,
    blind: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> LabelledData:
    """Training data from synthetic episodes (see the module docstring)."""
    common = dict(
        profile=profile,
        clean_per_seed=clean_per_seed,
        attacked_per_seed=attacked_per_seed,
        seed=seed,
        blind=blind,
        cache_dir=cache_dir,
        progress=progress,
    )
    train, clean, train_info = synthetic_split(env, "train", episodes, **common)
    val, _, val_info = synthetic_split(env, "val", val_episodes, **common)
    if not clean:
        raise DataError("no clean training episode to fit Σ on; give clean_per_seed >= 1")
    rate = load_scenario(env).gnss_hz
    info = {
        "source": "synthetic",
        "mixture_seed": seed,
        "blind": blind,
        "attack_mixture": {
            "rate_grid": {k: list(v) for k, v in RATE_GRID.items()},
            "directions": list(DIRECTIONS),
            "onset_fraction": list(ONSET_FRACTION),
            "loss_of_lock_share": LOSS_OF_LOCK_SHARE,
        },
        "train": train_info,
        "val": val_info,
    }
    return LabelledData(train, val, clean, float(rate), info)


def synthetic_test(
    env: str | Path,
    episodes: int,
    *,
    profile: str | None = None,
    seed: int = 0,
    blind: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> list[pd.DataFrame]:
    """A held-out test split (traffic seeds 0…, sensor seeds 4 000 000…), same mixture."""
    tables, _, _ = synthetic_split(
        env,
        "test",
        episodes,
        profile=profile,
        seed=seed,
        blind=blind,
        cache_dir=cache_dir,
        progress=progress,
    )
    return tables


# -- AV-GPS -------------------------------------------------------------------------------
def _blocks(frame: pd.DataFrame, share: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Each segment's first ``share`` of rows and the rest, every block its own segment."""
    train, val = [], []
    seg_id = 0
    for _, rows in segment_slices(frame["segment"].to_numpy()):
        n = rows.stop - rows.start
        cut = rows.start + int(round(share * n))
        for part, bucket in ((slice(rows.start, cut), train), (slice(cut, rows.stop), val)):
            if part.stop > part.start:
                piece = frame.iloc[part].assign(segment=seg_id)
                piece["t"] = piece["t"] - piece["t"].iloc[0]
                bucket.append(piece)
                seg_id += 1
    return (
        pd.concat(train, ignore_index=True) if train else frame.iloc[:0],
        pd.concat(val, ignore_index=True) if val else frame.iloc[:0],
    )


def _drop_rows(frame: pd.DataFrame, keep: np.ndarray) -> pd.DataFrame:
    """``frame`` without the rows where ``keep`` is False; a gap starts a new segment."""
    idx = np.flatnonzero(keep)
    seg = frame["segment"].to_numpy()[idx]
    starts = np.ones(len(idx), dtype=bool)
    starts[1:] = (np.diff(idx) > 1) | (seg[1:] != seg[:-1])
    out = frame.iloc[idx].assign(segment=np.cumsum(starts) - 1).reset_index(drop=True)
    out["t"] = out["t"] - out.groupby("segment")["t"].transform("first")
    return out


def _normal_runs(frame: pd.DataFrame) -> list[pd.DataFrame]:
    """The label-0 runs of a table (3 rows or more), each its own table: Σ's data."""
    found = runs(frame["label"].to_numpy() == 0, frame["segment"].to_numpy())
    return [frame.iloc[sl] for sl in found if sl.stop - sl.start >= 3]


def avgps_data(
    dataset: str,
    *,
    data_dir: str | Path | None = None,
    blind: bool = False,
    seed: int = 0,
    exclude_d3: bool = True,
) -> LabelledData:
    """Training data from AV-GPS Dataset 2 or 1 (see the module docstring)."""
    key = str(dataset).removeprefix("av-gps-")
    if key not in ("1", "2"):
        raise ConfigError(
            f"cannot train on AV-GPS dataset {dataset!r}; give av-gps-2 or "
            "av-gps-1 (Dataset 3 is the held-out test)"
        )
    folder = avgps_dir(data_dir)
    path = folder / AVGPS_FILES[key].name
    if not path.is_file():
        raise DataError(
            f"AV-GPS Dataset {key} is not in {folder} ({path.name} missing); "
            f"fetch it with `spoofbench data fetch av-gps --only {key}` "
            "(or give --data-dir)"
        )
    episode = load_avgps(key, data_dir)
    info: dict[str, Any] = {
        "source": f"av-gps-{key}",
        "file": path.name,
        "blob": episode.meta.get("blob"),
        "blind": blind,
    }
    if key == "2":
        table = observed_table(episode, blind).assign(clock_s=episode.frame["clock_s"])
        d3 = folder / AVGPS_FILES["3"].name
        info["dropped_rows_in_d3"] = None
        if exclude_d3 and d3.is_file():
            stamps = load_avgps("3", data_dir).frame["clock_s"].to_numpy()
            keep = ~table["clock_s"].isin(stamps).to_numpy()
            info["dropped_rows_in_d3"] = int((~keep).sum())
            table = _drop_rows(table, keep)
        train, val = _blocks(table.drop(columns="clock_s"), AVGPS_TRAIN_SHARE)
        info["split"] = (
            f"chronological inside every segment: first {AVGPS_TRAIN_SHARE:.0%} "
            "of its rows train, the rest validate"
        )
        train_tables, val_tables = [train], [val]
    else:
        split = split_segments(episode, seed)
        info["split"] = {"rule": "paper 21/5/3 segment split", **split.to_dict()}
        train_tables = [observed_table(select_segments(episode, split.train), blind)]
        val_tables = [observed_table(select_segments(episode, split.validation), blind)]
    reference = [r for t in train_tables for r in _normal_runs(t)]
    if not reference:
        raise DataError(f"{path}: the training part has no normal stretch to fit Σ on")
    info["rows"] = {
        "train": int(sum(map(len, train_tables))),
        "val": int(sum(map(len, val_tables))),
    }
    return LabelledData(train_tables, val_tables, reference, float(episode.rate_hz), info)


# -- windows -------------------------------------------------------------------------------
@dataclass
class PreparedWindows:
    """Scaled training/validation windows and the statistics that made them."""

    train: Windows
    val: Windows
    normalizer: ResidualNormalizer
    scaler: FeatureScaler


def _longest_segment(tables: Sequence[pd.DataFrame]) -> int:
    return max(
        (s.stop - s.start for t in tables for _, s in segment_slices(t["segment"].to_numpy())),
        default=0,
    )


def table_windows(
    tables: Sequence[pd.DataFrame],
    spec: InputSpec,
    window: int,
    normalizer: ResidualNormalizer,
    scaler: FeatureScaler,
    *,
    full_only: bool = False,
) -> Windows:
    """Scaled, labelled windows of every row of ``tables`` (each table on its own)."""
    parts = [
        make_windows(
            scaler.transform(build_features(t, normalizer, spec)),
            t["segment"].to_numpy(),
            window,
            labels=t["label"].to_numpy(),
            full_only=full_only,
        )
        for t in tables
    ]
    return concat(parts)


def prepare_windows(data: LabelledData, spec: InputSpec, window: int) -> PreparedWindows:
    """Σ on the clean training tables, the scaler on training rows, then all windows.

    Every row is an endpoint (rows near a segment start get zero-padded windows, as in
    streaming), so a window longer than every segment would train on padding only: that
    is refused.
    """
    longest = _longest_segment([*data.train, *data.val])
    if window > longest:
        raise ConfigError(
            f"window length {window} is longer than every segment of the "
            f"training data (longest {longest} rows); choose --window <= "
            f"{longest}"
        )
    normalizer = ResidualNormalizer().fit(data.reference)
    features = [build_features(t, normalizer, spec) for t in data.train]
    scaler = FeatureScaler().fit(features)
    train = concat(
        [
            make_windows(
                scaler.transform(f), t["segment"].to_numpy(), window, labels=t["label"].to_numpy()
            )
            for f, t in zip(features, data.train, strict=True)
        ]
    )
    val = table_windows(data.val, spec, window, normalizer, scaler)
    return PreparedWindows(train, val, normalizer, scaler)
