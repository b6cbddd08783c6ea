"""The learning core: inputs, windows, liquid-HO, learned baselines, training, checkpoints.

Layers, each consuming only the ones above it::

    features    InputSpec presets, per-frame feature matrix (batch + streaming), scaler
    windows     causal windows inside segments (zero-padded, with a ``full`` mask)
    liquid_ho   the paper's model; baselines: LSTM, GRU, TCN, Transformer, CfC, snapshot
    models      architecture registry, seeded construction
    inference   batch scoring and the streaming scorer (equal to 1e-5)
    train       weighted-BCE training with validation-F1 selection
    checkpoint  safetensors checkpoints with config, statistics and provenance
    training_data  labelled training data from synthetic episodes and AV-GPS files
    jobs        one training job end to end (data → windows → fit → checkpoint)

The names below are imported on first use (PEP 562): importing
``spoofbench.learned.features`` (what the detector registry needs at start-up) must not
pay for torch and scikit-learn, which only training and scoring use.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS: dict[str, str] = {
    "Checkpoint": "checkpoint",
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "INPUT_SPECS": "features",
    "FeatureScaler": "features",
    "FeatureStream": "features",
    "InputSpec": "features",
    "build_features": "features",
    "get_input_spec": "features",
    "StreamingScorer": "inference",
    "predict_proba": "inference",
    "score_rows": "inference",
    "LiquidHO": "liquid_ho",
    "MODELS": "models",
    "architectures": "models",
    "build_model": "models",
    "TrainResult": "train",
    "fit": "train",
    "Windows": "windows",
    "concat": "windows",
    "make_windows": "windows",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
