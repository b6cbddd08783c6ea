"""Training: it learns an easy attack, it is deterministic, and bad data is refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from learned_data import fitted_normalizer, window_set

from spoofbench.errors import DataError
from spoofbench.learned.features import INPUT_SPECS
from spoofbench.learned.models import build_model
from spoofbench.learned.train import fit, validation_f1
from spoofbench.learned.windows import Windows
from spoofbench.scoring import step_metrics

SPEC = INPUT_SPECS["full"]


@pytest.fixture(scope="module")
def easy():
    """Ramp attacks (1 m/s) on straight drives; Σ from clean drives; scaler from train."""
    norm = fitted_normalizer()
    train, scaler = window_set(range(10, 16), SPEC, 10, norm)
    val, _ = window_set(range(20, 23), SPEC, 10, norm, scaler)
    return train, val


def _null_f1(val: Windows) -> float:
    """The better of the two constant detectors: never alarm (F1 0) or always alarm."""
    always = step_metrics(val.labels, np.ones(len(val), dtype=bool))["f1"]
    return max(0.0, always)


@pytest.mark.parametrize("arch", ["liquid-ho", "lstm", "snapshot-rf"])
def test_a_tiny_model_learns_an_easy_ramp_attack(easy, arch):
    train, val = easy
    options = {"d_h": 16} if arch != "snapshot-rf" else {"n_estimators": 50}
    model = build_model(arch, SPEC, 10, seed=0, **options)
    result = fit(
        model,
        train,
        val,
        epochs=6,
        batch_size=128,
        lr=3e-3,
        patience=3,
        seed=0,
        progress=False,
        threads=1,
    )
    null = _null_f1(val)
    assert null < 0.6
    assert result.best_val_f1 > null + 0.25, (arch, result.best_val_f1, null)
    assert result.best_val_f1 == pytest.approx(validation_f1(model, val))  # best kept
    assert result.pos_weight == pytest.approx(np.sum(train.labels == 0) / np.sum(train.labels == 1))


def test_same_seed_gives_bit_identical_weights(easy):
    train, val = easy
    small = train.subset(np.arange(0, len(train), 3))

    def run(seed: int) -> dict[str, torch.Tensor]:
        model = build_model("liquid-ho", SPEC, 10, seed=seed, d_h=8)
        fit(model, small, val, epochs=2, batch_size=64, seed=seed, progress=False, threads=1)
        return model.state_dict()

    a, b, c = run(1), run(1), run(2)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_early_stopping_and_history(easy):
    train, val = easy
    model = build_model("lstm", SPEC, 10, seed=0, d_h=8)
    result = fit(
        model,
        train,
        val,
        epochs=40,
        batch_size=256,
        lr=1e-2,
        patience=1,
        seed=0,
        progress=False,
        threads=1,
    )
    assert result.epochs_run == len(result.history) <= 40
    assert result.stopped_early == (result.epochs_run < 40)
    assert result.best_epoch == 1 + int(np.argmax([h["val_f1"] for h in result.history]))
    assert result.seconds_per_epoch > 0


def test_training_data_without_one_class_is_refused(easy):
    train, val = easy
    normal = train.subset(train.labels == 0)
    attack = train.subset(train.labels == 1)
    model = build_model("liquid-ho", SPEC, 10, d_h=8)
    with pytest.raises(DataError, match="training data has no attack rows"):
        fit(model, normal, val, epochs=1, progress=False, threads=1)
    with pytest.raises(DataError, match="training data has no normal rows"):
        fit(model, attack, val, epochs=1, progress=False, threads=1)
    with pytest.raises(DataError, match="validation data has no attack rows"):
        fit(model, train, val.subset(val.labels == 0), epochs=1, progress=False, threads=1)
    with pytest.raises(DataError, match="no labels"):
        fit(model, Windows.from_arrays(train.take(np.arange(4))), val, progress=False, threads=1)
