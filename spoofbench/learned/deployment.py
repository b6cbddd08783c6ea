"""The deployment protocol: learned detectors trained to work at one false alarm per hour.

The paper's protocol (:mod:`spoofbench.learned.train`) scores windows of L rows at a
fixed γ on a 45 %-positive split. A deployed detector lives elsewhere: hours of clean
driving between rare attacks, an alarm budget of about one per hour, and attacks that
grow slowly over tens of seconds. docs/learned.md, 'Deployment protocol', gives the
reasoning; in short, every part of training is made to match that use:

- **Data.** Per traffic seed, :data:`CLEAN_PER_SEED` clean drives and
  :data:`ATTACKED_PER_SEED` attacked ones (sensor noise is cheap, traffic is not), so
  training sees about four clean hours for every attacked one. Attacks are drawn from
  :func:`draw_attack`: ramp, drift and meander at rates down to the slow end of the
  sweep's grid, with the spoofer's velocity consistent or truthful.
- **Memory.** A recurrent model carries its state over the whole segment
  (``memory="stream"``, :meth:`~spoofbench.learned.base.WindowModel.sequence_logits`), so
  evidence accumulates for as long as the attack lasts; streaming is the same
  recurrence, so it equals the batch path. The others (TCN, Transformer, CfC) score a
  window of L rows at every row (``memory="window"``; a longer L than the paper's 10 is
  theirs to tune). Training runs whole drives either way, so every loss term below sees
  a drive as a deployed detector does.
- **Loss.** Per row: clean rows are pushed to 0; attacked rows are pushed to 1 with a
  weight that grows with how detectable the attack is by then, the offset against the
  fix's own wander (:data:`DETECTABLE_OFFSET_M`), so centimetre offsets right after the
  onset are not demanded. And per clean drive: the *largest* logit is pushed down
  (:data:`QUIET_WEIGHT`), because false alarms per hour are set by the tail of the
  clean scores, which the mean per-row loss barely moves.
- **Selection.** After every epoch the model is judged by the evaluation core
  (:func:`spoofbench.evaluation.judge`) on validation traffic: thresholded at
  :data:`TARGET_FA_PER_H` on clean validation hours, then timed on attacked validation
  drives. The epoch with the lowest mean censored delay (an undetected attack counts
  its whole duration) is kept.
- **Calibration.** The selected model's logit z is mapped to ``scale·z + shift`` by a
  weighted logistic fit on the validation rows (Platt scaling), and that calibrated
  logit is the detector's score, thresholded in logit space: it never saturates, so a
  1 FA/h threshold is always resolvable.

Reproducible like the paper's protocol: seeded data, seeded weights, a seeded shuffle,
torch's deterministic algorithms, one thread by default.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from spoofbench.attacks import Attack, make_attack
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.episode import Episode, segment_slices
from spoofbench.errors import ConfigError, DataError
from spoofbench.evaluation import CalibrationSet, TargetFalseAlarmRate, TestSet, judge
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.base import WindowModel, positive
from spoofbench.learned.baselines import SnapshotClassifier
from spoofbench.learned.features import FeatureScaler, InputSpec, build_features
from spoofbench.learned.inference import score_by_segment, stream_logits, torch_threads
from spoofbench.learned.train import deterministic
from spoofbench.learned.training_data import (
    DIRECTIONS,
    ONSET_FRACTION,
    SEED_BASE,
    SENSOR_SEED_BASE,
    observed_table,
)
from spoofbench.recipes import build_many, recipe
from spoofbench.world import load_scenario

#: The false-alarm budget the protocol selects at (false alarms per clean hour).
TARGET_FA_PER_H = 1.0
#: An offset this large (m) is fully demanded; below it the row's weight is offset / this.
#: About the profiles' stationary GNSS bias σ (1.5–2.5 m, docs/sensors.md): a smaller
#: offset hides in the fix's own wander.
DETECTABLE_OFFSET_M = 2.0
#: Weight of the per-clean-drive maximum-logit penalty against the per-row losses.
QUIET_WEIGHT = 1.0
#: A snapshot classifier trains on one row per this many seconds of each drive: frames
#: a tenth of a second apart are near copies to a classifier of one frame, and a forest on
#: every 10 Hz row takes half an hour on one core.
SNAPSHOT_ROW_SPACING_S = 1.0
#: Clean and attacked drives per training traffic seed (about 4 clean hours per attacked).
CLEAN_PER_SEED = 4
ATTACKED_PER_SEED = 2
#: Clean validation drives per validation traffic seed (thresholded on: 2 h by default).
VAL_CLEAN_PER_SEED = 8
#: Each family's log-spaced training rates (its rate unit), down to the sweep's slow end.
RATE_GRID: dict[str, tuple[float, ...]] = {
    "ramp": tuple(np.geomspace(0.05, 2.0, 7).round(4)),
    "drift": tuple(np.geomspace(0.005, 0.2, 7).round(4)),
    "meander": tuple(np.geomspace(0.05, 1.0, 7).round(4)),
}
VELOCITIES: tuple[str, ...] = ("consistent", "truthful")
_SALT = {"train": 11, "val": 12}


def draw_attack(rng: np.random.Generator) -> Attack:
    """One attack of the deployment mixture (family, rate, onset, direction, velocity)."""
    family = str(rng.choice(list(RATE_GRID)))
    return make_attack(
        family,
        rate=float(rng.choice(RATE_GRID[family])),
        onset_fraction=float(rng.uniform(*ONSET_FRACTION)),
        direction=str(rng.choice(DIRECTIONS)),
        seed=int(rng.integers(2**31)),
        velocity=str(rng.choice(VELOCITIES)),
    )


@dataclass
class DeploymentData:
    """Episodes (with truth) of the deployment protocol.

    ``train``: clean and attacked training drives; ``val_attacked`` with their clean twins
    ``val_twins``; ``val_clean``: the clean validation hours thresholds are set on.
    """

    train: list[Episode]
    val_attacked: list[Episode]
    val_twins: list[Episode]
    val_clean: list[Episode]
    rate_hz: float
    info: dict[str, Any] = field(default_factory=dict)
    #: Each training and attacked validation drive's per-row detectability (the
    #: targets); ``None``: the protocol's offset rule (:func:`detectability`). Another
    #: rule can be set here (``benchmarks/deployment_velocity.py`` sets the bound's).
    train_weight: list[np.ndarray] | None = None
    val_weight: list[np.ndarray] | None = None
    #: The attack of each training drive (``None``: clean) and of each attacked
    #: validation drive, as drawn (truth: for training targets only).
    train_attacks: list[Attack | None] = field(default_factory=list)
    val_attacks: list[Attack] = field(default_factory=list)

    def weights(self, split: str) -> list[np.ndarray]:
        """Detectability of each drive of ``split`` (``train`` or ``val_attacked``)."""
        stored = self.train_weight if split == "train" else self.val_weight
        episodes = self.train if split == "train" else self.val_attacked
        return stored if stored is not None else [detectability(ep) for ep in episodes]

    def reference(self) -> list[pd.DataFrame]:
        """The clean training tables Σ is fitted on (never an attacked row)."""
        return [ep.observations() for ep in self.train if not ep.labels.any()]


def deployment_data(
    env: str | Path = "highway",
    *,
    profile: str | None = None,
    episodes: int = 60,
    val_episodes: int = 10,
    seed: int = 0,
    blind: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> DeploymentData:
    """Deployment episodes on training and validation traffic (disjoint from any test:
    the traffic and sensor seed bases of :mod:`~spoofbench.learned.training_data`)."""
    for name, value in (("episodes", episodes), ("val_episodes", val_episodes)):
        positive(name, value, integer=True)
    scenario = load_scenario(env)
    recipes: dict[str, list] = {"train": [], "val_attacked": [], "val_twins": [], "val_clean": []}
    for split, n, clean, attacked in (
        ("train", episodes, CLEAN_PER_SEED, ATTACKED_PER_SEED),
        ("val", val_episodes, VAL_CLEAN_PER_SEED, ATTACKED_PER_SEED),
    ):
        rng = np.random.default_rng(np.random.SeedSequence([seed, _SALT[split]]))
        per_seed = clean + attacked
        for i in range(n):
            traffic = SEED_BASE[split] + i
            for k in range(per_seed):
                sensor = SENSOR_SEED_BASE[split] + i * per_seed + k
                attack = draw_attack(rng) if k >= clean else None
                made = recipe(scenario, traffic, sensor_seed=sensor, profile=profile, attack=attack)
                if split == "train":
                    recipes["train"].append(made)
                elif attack is None:
                    recipes["val_clean"].append(made)
                else:
                    recipes["val_attacked"].append(made)
                    twin = recipe(scenario, traffic, sensor_seed=sensor, profile=profile)
                    recipes["val_twins"].append(twin)
    order = [r for part in recipes.values() for r in part]
    built = build_many(order, cache_dir=cache_dir, progress=progress)
    if blind:
        built = [blind_episode(ep) for ep in built]
    out, a = {}, 0
    for key, part in recipes.items():
        out[key] = built[a : a + len(part)]
        a += len(part)
    info = {
        "source": "synthetic",
        "protocol": "deployment",
        "scenario": scenario.name,
        "spec_hash": scenario.spec_hash,
        "profile": order[0].profile,
        "mixture_seed": seed,
        "blind": blind,
        "traffic_seeds": {"train": [SEED_BASE["train"], SEED_BASE["train"] + episodes - 1]},
        "episodes": {k: len(v) for k, v in out.items()},
        "attack_mixture": {
            "rate_grid": {k: list(v) for k, v in RATE_GRID.items()},
            "directions": list(DIRECTIONS),
            "velocities": list(VELOCITIES),
            "onset_fraction": list(ONSET_FRACTION),
        },
    }
    return DeploymentData(
        out["train"],
        out["val_attacked"],
        out["val_twins"],
        out["val_clean"],
        float(scenario.gnss_hz),
        info,
        train_attacks=[r.attack for r in recipes["train"]],
        val_attacks=[r.attack for r in recipes["val_attacked"]],
    )


# -- sequences ------------------------------------------------------------------------------
@dataclass
class Sequences:
    """Scaled feature rows of every segment, with each row's training target.

    ``weight[i][t]`` is how strongly row t of segment i is pushed to "attack"
    (0 on clean rows); ``attacked[i][t]`` marks rows after the onset; ``clean[i]`` says
    the whole segment is clean (its largest logit is penalised).
    """

    rows: list[np.ndarray]
    weight: list[np.ndarray]
    attacked: list[np.ndarray]
    clean: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, idx: np.ndarray, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        """Right-padded tensors of segments ``idx``: rows, weight, attacked, mask, clean."""
        longest = max(len(self.rows[i]) for i in idx)
        n_feat = self.rows[idx[0]].shape[1]
        x = np.zeros((len(idx), longest, n_feat), dtype=np.float32)
        w = np.zeros((len(idx), longest), dtype=np.float32)
        att = np.zeros((len(idx), longest), dtype=bool)
        mask = np.zeros((len(idx), longest), dtype=bool)
        for j, i in enumerate(idx):
            n = len(self.rows[i])
            x[j, :n], w[j, :n], att[j, :n], mask[j, :n] = (
                self.rows[i],
                self.weight[i],
                self.attacked[i],
                True,
            )
        return (
            torch.from_numpy(x).to(dtype),
            torch.from_numpy(w).to(dtype),
            torch.from_numpy(att),
            torch.from_numpy(mask),
            torch.from_numpy(self.clean[idx]),
        )


def detectability(ep: Episode) -> np.ndarray:
    """Per row: how much an alarm is demanded, ``min(1, ‖offset‖ / DETECTABLE_OFFSET_M)``
    on attacked rows, 0 elsewhere (reads the truth: training only, never a detector)."""
    norm = np.hypot(ep.frame["offset_e"].to_numpy(), ep.frame["offset_n"].to_numpy())
    return np.where(ep.labels == 1, np.minimum(1.0, norm / DETECTABLE_OFFSET_M), 0.0)


def model_rows(
    tables: Sequence[pd.DataFrame], normalizer: ResidualNormalizer, spec: InputSpec, scaler
) -> list[np.ndarray]:
    """Scaled feature rows of each table, non-finite rows zeroed (the detector's batch
    path scores NaN from such a row on; training just must not see NaN)."""
    out = []
    for t in tables:
        rows = scaler.transform(build_features(t, normalizer, spec))
        out.append(np.where(np.isfinite(rows), rows, 0.0).astype(np.float32))
    return out


def sequences(
    episodes: Sequence[Episode],
    normalizer: ResidualNormalizer,
    spec: InputSpec,
    scaler: FeatureScaler,
    weights: Sequence[np.ndarray],
) -> Sequences:
    """Every segment of ``episodes`` as a training sequence (``weights``: each episode's
    detectability)."""
    tables = [observed_table(ep, False).drop(columns="label") for ep in episodes]
    rows, weight, attacked, clean = [], [], [], []
    for ep, r, w in zip(
        episodes, model_rows(tables, normalizer, spec, scaler), weights, strict=True
    ):
        lab = ep.labels == 1
        for _, sl in segment_slices(ep.frame["segment"].to_numpy()):
            rows.append(r[sl])
            weight.append(w[sl].astype(np.float32))
            attacked.append(lab[sl])
            clean.append(not lab[sl].any())
    return Sequences(rows, weight, attacked, np.array(clean, dtype=bool))


def loss(logits: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """The protocol's loss on a padded batch (see the module docstring)."""
    _, w, att, mask, clean = batch
    neg = mask & ~att
    terms = F.softplus(logits[neg]).mean() if neg.any() else logits.new_zeros(())
    if (w > 0).any():
        pos = w > 0
        terms = terms + (w[pos] * F.softplus(-logits[pos])).sum() / w[pos].sum()
    if clean.any():
        peak = logits.masked_fill(~mask, -math.inf)[clean].amax(dim=1)
        terms = terms + QUIET_WEIGHT * F.softplus(peak).mean()
    return terms


# -- selection and calibration --------------------------------------------------------------
class ModelScorer:
    """The model in training as the evaluation core sees a detector: its stream logit on
    every row (uncalibrated; a monotone map would change no alarm)."""

    score_kind = "statistic"
    description = "a deployment-protocol model during training"

    def __init__(
        self,
        model: WindowModel | SnapshotClassifier,
        normalizer: ResidualNormalizer,
        spec: InputSpec,
        scaler: FeatureScaler,
    ) -> None:
        self.model, self.normalizer, self.spec, self.scaler = model, normalizer, spec, scaler
        self.threshold: float | None = None
        self.error_ = None

    @property
    def info_key(self) -> str:
        return f"{self.model.arch} (training)"

    @property
    def alarm_threshold(self) -> float:
        return math.inf if self.threshold is None else float(self.threshold)

    def get_params(self) -> dict[str, Any]:
        return {}

    def fit(self, clean: Sequence[pd.DataFrame]) -> ModelScorer:
        return self

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        return self.score_many([obs])[0]

    def score_many(self, tables: Sequence[pd.DataFrame]) -> list[np.ndarray]:
        rows = model_rows(tables, self.normalizer, self.spec, self.scaler)
        if isinstance(self.model, SnapshotClassifier):  # a frame alone: no segments to keep
            return [self.model.logit(r[:, None, :]) for r in rows]
        return score_by_segment(
            lambda segs: stream_logits(self.model, segs),
            rows,
            [t["segment"].to_numpy() for t in tables],
        )


@dataclass
class Validation:
    """One epoch's validation: delay at the target false-alarm rate on clean hours."""

    censored_delay_s: float
    detection_rate: float
    median_delay_s: float
    threshold: float
    false_alarms_per_hour: float

    @property
    def key(self) -> float:
        return self.censored_delay_s


def validate(
    scorer: ModelScorer, data: DeploymentData, per_hour: float = TARGET_FA_PER_H
) -> Validation:
    """Judge ``scorer`` as a run would: threshold on ``data.val_clean`` at ``per_hour``
    false alarms per hour, events on the attacked validation drives."""
    result = judge(
        scorer,
        CalibrationSet(tuple(data.val_clean)),
        TestSet(tuple(data.val_attacked), tuple(data.val_twins)),
        TargetFalseAlarmRate(per_hour, warn=False),
    )
    if result.error:
        raise DataError(f"validation failed: {result.error}")
    delays = [
        r["delay_s"] if r["detected"] else (r["stop_row"] - r["onset_row"]) / data.rate_hz
        for r in result.event_records
    ]
    return Validation(
        float(np.mean(delays)),
        float(result.events.get("detection_rate", math.nan)),
        float(result.events.get("median_delay_s", math.nan)),
        float(result.threshold),
        float(result.false_alarms_per_hour),
    )


def platt(logits: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    """``(scale, shift)`` of the weighted logistic fit σ(scale·z + shift) ≈ target; scale
    must come out positive, so no alarm moves.

    Platt's smoothed targets, (W₁ + 1)/(W₁ + 2) for the attack rows and 1/(W₀ + 2) for
    the clean ones (W: the classes' total weight), keep the fit finite when the
    validation rows are separable. The fit is Newton's method with a backtracking line
    search on z standardised (the problem is convex; the plain step can overshoot)."""
    z = np.asarray(logits, dtype=np.float64)
    y, w = np.asarray(targets, dtype=np.float64), np.asarray(weights, dtype=np.float64)
    pos = y > 0.5
    w1, w0 = float(w[pos].sum()), float(w[~pos].sum())
    y = np.where(pos, (w1 + 1.0) / (w1 + 2.0), 1.0 / (w0 + 2.0))
    mean, std = float(np.average(z, weights=w)), float(np.sqrt(np.cov(z, aweights=w)))
    if not std > 0:
        raise DataError("calibration failed: the validation logits are constant")
    u = (z - mean) / std

    def cost(theta: np.ndarray) -> float:
        t = theta[0] * u + theta[1]
        return float(np.sum(w * (np.logaddexp(0.0, t) - y * t)))

    theta = np.zeros(2)
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-(theta[0] * u + theta[1])))
        g = np.array([np.sum(w * (p - y) * u), np.sum(w * (p - y))])
        q = w * p * (1 - p)
        h = np.array([[np.sum(q * u * u), np.sum(q * u)], [np.sum(q * u), np.sum(q)]])
        step = np.linalg.solve(h + 1e-12 * np.trace(h) * np.eye(2), g)
        size, now = 1.0, cost(theta)
        while cost(theta - size * step) > now and size > 1e-8:
            size /= 2.0
        theta = theta - size * step
        if np.max(np.abs(size * step)) < 1e-12:
            break
    a, b = theta[0] / std, theta[1] - theta[0] * mean / std
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0:
        raise DataError(
            "calibration failed: the validation logits do not rank attacked rows above "
            f"clean ones (scale {a:.3g}); train longer or check the data"
        )
    return float(a), float(b)


def calibrate_logits(scorer: ModelScorer, data: DeploymentData) -> tuple[float, float]:
    """Platt scaling on the validation rows: clean drives as 0, attacked rows as 1 with
    their detectability weight (the same targets training used)."""
    eps = [*data.val_clean, *data.val_attacked]
    demand = [*(np.zeros(len(ep)) for ep in data.val_clean), *data.weights("val_attacked")]
    scores = scorer.score_many([ep.observations() for ep in eps])
    z, y, w = [], [], []
    for ep, s, d in zip(eps, scores, demand, strict=True):
        pos = d > 0
        z += [s[~(ep.labels == 1)], s[pos]]
        y += [np.zeros((~(ep.labels == 1)).sum()), np.ones(pos.sum())]
        w += [np.ones((~(ep.labels == 1)).sum()), d[pos]]
    return platt(np.concatenate(z), np.concatenate(y), np.concatenate(w))


# -- training -------------------------------------------------------------------------------
def _check_validation_hours(data: DeploymentData, per_hour: float) -> None:
    """Refuse clean validation data too short to resolve ``per_hour`` (one line)."""
    positive("per_hour", per_hour)
    if not data.val_clean or not data.val_attacked:
        raise DataError("the deployment protocol needs clean and attacked validation drives")
    hours = sum(len(ep) for ep in data.val_clean) / data.rate_hz / 3600.0
    if hours * per_hour < 1.0:
        per_seed = VAL_CLEAN_PER_SEED * len(data.val_clean[0]) / data.rate_hz / 3600.0
        need = math.ceil(1.0 / per_hour / per_seed)
        raise DataError(
            f"clean validation data: {hours:.2f} h cannot resolve {per_hour:g} false "
            f"alarm(s) per hour (it needs >= {1 / per_hour:g} h); give --val-episodes "
            f">= {need} ({per_seed:.2f} clean h per validation traffic seed)"
        )


@dataclass
class DeploymentResult:
    """What :func:`fit_deployment` did: the selected epoch and its validation."""

    best_epoch: int
    best: dict[str, float]
    calibration: dict[str, float]
    epochs_run: int
    stopped_early: bool
    n_train_sequences: int
    n_train_rows: int
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)
    protocol: str = "deployment"

    @property
    def seconds_per_epoch(self) -> float:
        return self.seconds / max(self.epochs_run, 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def fit_deployment(
    model: WindowModel,
    data: DeploymentData,
    normalizer: ResidualNormalizer,
    scaler: FeatureScaler,
    *,
    epochs: int = 20,
    batch_size: int = 16,
    lr: float = 3e-3,
    patience: int = 5,
    seed: int = 0,
    progress: bool = True,
    threads: int | None = 1,
    per_hour: float = TARGET_FA_PER_H,
) -> DeploymentResult:
    """Train ``model`` in place, keep the epoch with the shortest validation delay at
    ``per_hour`` false alarms per clean hour, and return it with the calibration fitted
    on validation data."""
    if not isinstance(model, WindowModel):
        raise ConfigError(
            f"fit_deployment trains torch models, not {type(model).__name__}; a snapshot "
            "classifier is fitted by fit_deployment_snapshot"
        )
    for name, value in (("epochs", epochs), ("batch_size", batch_size), ("patience", patience)):
        positive(name, value, integer=True)
    positive("lr", lr)
    _check_validation_hours(data, per_hour)
    spec = model.spec
    train = sequences(data.train, normalizer, spec, scaler, data.weights("train"))
    if not train.clean.any() or not any(w.any() for w in train.weight):
        raise DataError("deployment training data need clean and attacked drives")
    start = time.perf_counter()
    with torch_threads(threads), deterministic(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
        rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
        optimizer = torch.optim.Adam(model.parameters(), lr=lr)
        dtype = next(model.parameters()).dtype
        scorer = ModelScorer(model, normalizer, spec, scaler)
        best: Validation | None = None
        best_epoch, best_state = 0, copy.deepcopy(model.state_dict())
        history: list[dict[str, float]] = []
        bar = tqdm(
            range(1, epochs + 1),
            desc=f"train {model.arch} (deployment)",
            unit="epoch",
            disable=not progress,
            leave=False,
        )
        epoch = 0
        for epoch in bar:
            t0 = time.perf_counter()
            model.train()
            order = rng.permutation(len(train))
            total = 0.0
            for a in range(0, len(order), batch_size):
                batch = train.batch(order[a : a + batch_size], dtype)
                value = loss(model.sequence_logits(batch[0]), batch)
                optimizer.zero_grad(set_to_none=True)
                value.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                optimizer.step()
                total += float(value.detach())
            val = validate(scorer, data, per_hour)
            history.append(
                {
                    "epoch": epoch,
                    "train_loss": total / math.ceil(len(order) / batch_size),
                    **asdict(val),
                    "seconds": time.perf_counter() - t0,
                }
            )
            bar.set_postfix(delay=f"{val.censored_delay_s:.2f}", det=f"{val.detection_rate:.2f}")
            if best is None or val.key < best.key:
                best, best_epoch, best_state = val, epoch, copy.deepcopy(model.state_dict())
            elif epoch - best_epoch >= patience:
                break
        bar.close()
        model.load_state_dict(best_state)
        model.eval()
        scale, shift = calibrate_logits(scorer, data)
    assert best is not None
    return DeploymentResult(
        best_epoch=best_epoch,
        best=asdict(best),
        calibration={"scale": scale, "shift": shift},
        epochs_run=epoch,
        stopped_early=epoch < epochs,
        n_train_sequences=len(train),
        n_train_rows=int(sum(len(r) for r in train.rows)),
        seconds=time.perf_counter() - start,
        history=history,
    )


def fit_deployment_snapshot(
    classifier: SnapshotClassifier,
    data: DeploymentData,
    normalizer: ResidualNormalizer,
    scaler: FeatureScaler,
    *,
    per_hour: float = TARGET_FA_PER_H,
) -> DeploymentResult:
    """The deployment protocol for a scikit-learn snapshot classifier of one frame.

    The same data, targets and calibration as :func:`fit_deployment`, within what a
    classifier of one frame can take: a training row every
    :data:`SNAPSHOT_ROW_SPACING_S` is a sample (clean rows as 0,
    attacked rows as 1 weighted by their detectability, the drives' own clean-to-attacked
    mix as the prior, never re-balanced); there is no per-drive peak penalty (the
    classifier sees no drive) and no epoch to select (one fit; its validation delay is
    reported). Its clipped log-odds (:meth:`SnapshotClassifier.logit`) are Platt-scaled
    on the validation rows like a torch model's logit."""
    if not isinstance(classifier, SnapshotClassifier):
        raise ConfigError(f"fit_deployment_snapshot fits snapshot classifiers, not {classifier!r}")
    _check_validation_hours(data, per_hour)
    train = sequences(data.train, normalizer, classifier.spec, scaler, data.weights("train"))
    stride = max(1, round(SNAPSHOT_ROW_SPACING_S * data.rate_hz))
    thin = [np.arange(len(r)) % stride == 0 for r in train.rows]
    rows = np.concatenate([r[k] for r, k in zip(train.rows, thin, strict=True)])
    weight = np.concatenate([w[k] for w, k in zip(train.weight, thin, strict=True)])
    attacked = np.concatenate([a[k] for a, k in zip(train.attacked, thin, strict=True)])
    weight = weight.astype(np.float64)
    keep = ~attacked | (weight > 0)  # an attacked row with no offset yet is neither class
    labels = (weight > 0).astype(np.int64)
    start = time.perf_counter()
    classifier.fit(rows[keep, None, :], labels[keep], np.where(labels == 1, weight, 1.0)[keep])
    scorer = ModelScorer(classifier, normalizer, classifier.spec, scaler)
    val = validate(scorer, data, per_hour)
    scale, shift = calibrate_logits(scorer, data)
    return DeploymentResult(
        best_epoch=1,
        best=asdict(val),
        calibration={"scale": scale, "shift": shift},
        epochs_run=1,
        stopped_early=False,
        n_train_sequences=len(train),
        n_train_rows=int(keep.sum()),
        seconds=time.perf_counter() - start,
        history=[{"epoch": 1, **asdict(val)}],
    )


def fit_statistics(
    data: DeploymentData, spec: InputSpec
) -> tuple[ResidualNormalizer, FeatureScaler]:
    """Σ on the clean training drives, the scaler on every training row."""
    normalizer = ResidualNormalizer().fit(data.reference())
    tables = [observed_table(ep, False).drop(columns="label") for ep in data.train]
    scaler = FeatureScaler().fit([build_features(t, normalizer, spec) for t in tables])
    return normalizer, scaler
