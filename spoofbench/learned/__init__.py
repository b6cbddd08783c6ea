"""The learning core: inputs, windows, liquid-HO, learned baselines, training, checkpoints.

Layers, each consuming only the ones above it::

    features    InputSpec presets, per-frame feature matrix (batch + streaming), scaler
    windows     causal windows inside segments (zero-padded, with a ``full`` mask)
    liquid_ho   the paper's model; baselines: LSTM, GRU, TCN, Transformer, CfC, snapshot
    models      architecture registry, seeded construction
    inference   batch scoring and the streaming scorer (equal to 1e-5)
    train       weighted-BCE training with validation-F1 selection
    checkpoint  safetensors checkpoints with config, statistics and provenance
"""

from spoofbench.learned.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from spoofbench.learned.features import (
    INPUT_SPECS,
    FeatureScaler,
    FeatureStream,
    InputSpec,
    build_features,
    get_input_spec,
)
from spoofbench.learned.inference import StreamingScorer, predict_proba, score_rows
from spoofbench.learned.liquid_ho import LiquidHO
from spoofbench.learned.models import MODELS, architectures, build_model
from spoofbench.learned.train import TrainResult, fit
from spoofbench.learned.windows import Windows, concat, make_windows

__all__ = [
    "INPUT_SPECS", "MODELS", "Checkpoint", "FeatureScaler", "FeatureStream", "InputSpec",
    "LiquidHO", "StreamingScorer", "TrainResult", "Windows", "architectures", "build_model",
    "build_features", "concat", "fit", "get_input_spec", "load_checkpoint", "make_windows",
    "predict_proba", "save_checkpoint", "score_rows",
]
