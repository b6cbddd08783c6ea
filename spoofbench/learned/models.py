"""Architecture names → model classes, and seeded construction.

Plugins can add an architecture through the entry-point group
``spoofbench.learned_models`` (a :class:`~spoofbench.learned.base.WindowModel` subclass).
"""

from __future__ import annotations

from typing import Any

import torch

from spoofbench.learned.base import WindowModel
from spoofbench.learned.baselines import (
    CfCClassifier,
    GRUClassifier,
    LSTMClassifier,
    SnapshotClassifier,
    TCNClassifier,
    TransformerClassifier,
)
from spoofbench.learned.features import InputSpec, get_input_spec
from spoofbench.learned.liquid_ho import LiquidHO
from spoofbench.registry import Registry

MODELS: Registry[type[WindowModel]] = Registry("learned model", "spoofbench.learned_models")
for _cls in (
    LiquidHO,
    LSTMClassifier,
    GRUClassifier,
    TCNClassifier,
    TransformerClassifier,
    CfCClassifier,
):
    MODELS.register(_cls.arch, _cls)


def build_model(
    arch: str, spec: InputSpec | str, window: int = 10, *, seed: int = 0, **hparams: Any
) -> WindowModel | SnapshotClassifier:
    """Build ``arch`` with weights initialised from ``seed`` (global RNG state untouched).

    ``snapshot-mlp`` and ``snapshot-rf`` give the scikit-learn snapshot classifiers.
    """
    spec = get_input_spec(spec)
    if arch.startswith("snapshot-"):
        return SnapshotClassifier(
            spec, window, kind=arch.removeprefix("snapshot-"), seed=seed, **hparams
        )
    cls = MODELS.get(arch)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return cls(spec, window, **hparams)


def architectures() -> list[str]:
    return [*MODELS.names(), "snapshot-mlp", "snapshot-rf"]
