"""Training under the paper's protocol (Eq. 16): weighted BCE, Adam, selection on val F1.

The loss is binary cross-entropy with the positive class weighted by ω+ = N0/N1 (normal
over attack training windows). After every epoch the model scores the validation windows
at the fixed threshold γ = 0.5; the weights with the best validation F1 are kept, and
training stops after ``patience`` epochs without improvement.

Reproducibility: weights are initialised by :func:`~spoofbench.learned.models.build_model`
from a seed; :func:`fit` shuffles with a generator derived from ``seed`` through
``numpy.random.SeedSequence``, seeds torch (dropout) inside a forked RNG so the caller's
global state is untouched, and turns on ``torch.use_deterministic_algorithms`` for the
run. Same seed and same data → bit-identical weights. Training runs on one torch thread by
default (``threads=1``): the numbers then do not depend on the machine's core count, and
for these small recurrent models a second thread mostly waits.

Snapshot classifiers (scikit-learn) go through the same function: one ``fit`` call on the
training windows, then the same validation scoring.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from spoofbench.errors import ConfigError, DataError
from spoofbench.learned.base import WindowModel, positive
from spoofbench.learned.baselines import SnapshotClassifier
from spoofbench.learned.inference import Model, predict_proba, torch_threads
from spoofbench.learned.windows import Windows
from spoofbench.scoring import alarms_from_scores, step_metrics

#: The paper's fixed operating threshold.
GAMMA = 0.5


@dataclass
class TrainResult:
    """What :func:`fit` did: the selected epoch, its validation F1 and the history."""

    best_epoch: int
    best_val_f1: float
    pos_weight: float
    epochs_run: int
    stopped_early: bool
    n_train: int
    n_val: int
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)

    @property
    def seconds_per_epoch(self) -> float:
        return self.seconds / max(self.epochs_run, 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _class_counts(windows: Windows, what: str) -> tuple[int, int]:
    if windows.labels is None:
        raise DataError(f"{what} windows have no labels; build them with labels=")
    n1 = int(np.sum(windows.labels == 1))
    n0 = int(np.sum(windows.labels == 0))
    if n1 == 0:
        raise DataError(
            f"{what} data has no attack rows (label 1); add attacked episodes or check the labels"
        )
    if n0 == 0:
        raise DataError(
            f"{what} data has no normal rows (label 0); add clean episodes or check the labels"
        )
    return n0, n1


def validation_f1(model: Model, val: Windows, batch_size: int = 4096) -> float:
    """F1 of the endpoint decisions at γ = 0.5 (0 where undefined)."""
    p = predict_proba(model, val, batch_size)
    f1 = step_metrics(val.labels, alarms_from_scores(p, GAMMA))["f1"]
    return 0.0 if math.isnan(f1) else float(f1)


def fit(
    model: Model,
    train: Windows,
    val: Windows,
    *,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    patience: int = 5,
    seed: int = 0,
    progress: bool = True,
    threads: int | None = 1,
) -> TrainResult:
    """Train ``model`` in place and leave it holding the best-validation-F1 weights."""
    n0, n1 = _class_counts(train, "training")
    _class_counts(val, "validation")
    if train.length != val.length or train.n_features != val.n_features:
        raise ConfigError(
            f"training windows ({train.length}×{train.n_features}) and "
            f"validation windows ({val.length}×{val.n_features}) differ"
        )
    for name, value in (("epochs", epochs), ("batch_size", batch_size), ("patience", patience)):
        positive(name, value, integer=True)
    positive("lr", lr)
    pos_weight = n0 / n1
    start = time.perf_counter()
    if isinstance(model, SnapshotClassifier):
        model.fit(train.endpoint_rows()[:, None, :], train.labels)
        f1 = validation_f1(model, val)
        return TrainResult(
            1,
            f1,
            pos_weight,
            1,
            False,
            len(train),
            len(val),
            time.perf_counter() - start,
            [{"epoch": 1, "val_f1": f1}],
        )
    if not isinstance(model, WindowModel):
        raise ConfigError(f"cannot train a {type(model).__name__}; build it with build_model")
    with torch_threads(threads), deterministic(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
        return _fit_torch(
            model, train, val, epochs, batch_size, lr, patience, seed, progress, pos_weight, start
        )


def _fit_torch(
    model: WindowModel,
    train: Windows,
    val: Windows,
    epochs: int,
    batch_size: int,
    lr: float,
    patience: int,
    seed: int,
    progress: bool,
    pos_weight: float,
    start: float,
) -> TrainResult:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight))
    labels = torch.from_numpy(train.labels.astype(np.float32))
    best_f1, best_epoch, best_state = -1.0, 0, copy.deepcopy(model.state_dict())
    history: list[dict[str, float]] = []
    bar = tqdm(
        range(1, epochs + 1),
        desc=f"train {model.arch}",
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
            idx = order[a : a + batch_size]
            logits = model(torch.from_numpy(train.take(idx)))
            loss = loss_fn(logits, labels[idx])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
        f1 = validation_f1(model, val)
        history.append(
            {
                "epoch": epoch,
                "train_loss": total / len(order),
                "val_f1": f1,
                "seconds": time.perf_counter() - t0,
            }
        )
        bar.set_postfix(loss=f"{total / len(order):.4f}", val_f1=f"{f1:.4f}")
        if f1 > best_f1:
            best_f1, best_epoch, best_state = f1, epoch, copy.deepcopy(model.state_dict())
        elif epoch - best_epoch >= patience:
            break
    bar.close()
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(
        best_epoch,
        best_f1,
        pos_weight,
        epoch,
        epoch < epochs,
        len(train),
        len(val),
        time.perf_counter() - start,
        history,
    )


@contextmanager
def deterministic() -> Iterator[None]:
    """Turn on torch's deterministic algorithms for a block, then restore the setting."""
    before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)
