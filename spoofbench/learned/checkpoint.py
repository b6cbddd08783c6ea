"""Checkpoints: weights in safetensors, everything needed to use them in its metadata.

One ``.safetensors`` file holds the model's tensors and, under the metadata key
``spoofbench``, a JSON config: architecture and hyper-parameters, input set, window length,
sensor rate, the residual normaliser's Σ, the feature scaler's statistics, the threshold,
the training summary and the provenance (what data, seeds, command, package versions).

Loading never unpickles: a torch ``.pt`` pickle is refused (unpickling can run code), and
so is a file whose tensors do not fit the architecture its config names. A checkpoint
trained for another sensor rate, input set or protocol is refused unless
``allow_mismatch=True``.

Loaded ``scoring=True`` (what the detectors do: they only score), a liquid-HO with stream
memory, the deployment protocol's, is read with ``safetensors.numpy`` into a
:class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO` in float64 and torch is never
imported; every other model is its torch model in float64. The metadata and tensor checks
are the same either way (docs/learned.md, 'Scoring without torch').

A checkpoint records the protocol it was trained under (``paper``: endpoint probability,
alarm at γ; ``deployment``: a stream-memory model whose calibrated logit ``scale·z +
shift`` is the score, thresholded at a false-alarm rate; docs/learned.md, 'Deployment
protocol'). A file from before protocols existed is a paper checkpoint.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from safetensors import SafetensorError, safe_open

from spoofbench import atomic
from spoofbench.errors import ConfigError, DataError, SpoofbenchError
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.features import (
    FeatureScaler,
    FeatureStream,
    InputSpec,
    build_features,
    get_input_spec,
)
from spoofbench.learned.inference import (
    StreamingScorer,
    is_stream,
    score_by_segment,
    score_logits,
    score_rows,
    stream_logits,
)
from spoofbench.learned.numpy_liquid import (
    LiquidWeights,
    NumpyLiquidHO,
    scores_in_numpy,
    state_layout,
)
from spoofbench.provenance import provenance as run_provenance

if TYPE_CHECKING:  # torch loads only to train, save or run a torch model
    from spoofbench.learned.base import WindowModel

FORMAT = "spoofbench-checkpoint/1"
_META_KEY = "spoofbench"
#: The training protocols a checkpoint can come from (docs/learned.md).
PROTOCOLS: tuple[str, ...] = ("deployment", "paper")


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode) and the statistics it was trained with
    (``model`` a :class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO` when loaded for
    scoring a stream liquid-HO)."""

    model: WindowModel | NumpyLiquidHO
    spec: InputSpec
    scaler: FeatureScaler
    normalizer: ResidualNormalizer
    rate_hz: float
    config: dict[str, Any]

    @property
    def window(self) -> int:
        return self.model.window

    @property
    def protocol(self) -> str:
        return str(self.config.get("protocol", "paper"))

    @property
    def calibration(self) -> tuple[float, float] | None:
        """The deployment protocol's ``(scale, shift)`` of the logit (None: paper)."""
        cal = self.config.get("calibration")
        return None if cal is None else (float(cal["scale"]), float(cal["shift"]))

    def features(self, obs: pd.DataFrame) -> np.ndarray:
        """The scaled model inputs of an observation table (batch path)."""
        return self.scaler.transform(build_features(obs, self.normalizer, self.spec))

    def score_rows(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        """The score of every scaled feature row: P(attack) over zero-padded windows
        (paper), or the calibrated logit (deployment), of the windows or the stream."""
        if not is_stream(self.model):
            if self.calibration is None:
                return score_rows(self.model, rows, segment)
            scale, shift = self.calibration
            return scale * score_logits(self.model, rows, segment) + shift
        return score_by_segment(self.score_segments, [rows], [segment])[0]

    def score_segments(self, segments: list[np.ndarray]) -> list[np.ndarray]:
        """Calibrated logits of scaled segments (deployment): a stream model's segments
        stepped together; a window model's windows, each segment as :meth:`score_rows`
        scores it (so the two paths agree bit for bit)."""
        if is_stream(self.model):
            logits = stream_logits(self.model, segments)
        else:
            logits = [score_logits(self.model, seg, np.zeros(len(seg), int)) for seg in segments]
        if self.calibration is None:
            return logits
        scale, shift = self.calibration
        return [scale * z + shift for z in logits]

    def score_table(self, obs: pd.DataFrame) -> np.ndarray:
        """:meth:`score_rows` of an observation table."""
        return self.score_rows(self.features(obs), obs["segment"].to_numpy())

    def streamers(self) -> tuple[FeatureStream, StreamingScorer]:
        """The streaming twins of :meth:`score_table`: frame → raw row → score."""
        scorer = StreamingScorer(self.model, self.scaler, calibration=self.calibration)
        return FeatureStream(self.normalizer, self.spec), scorer


def save_checkpoint(
    path: str | Path,
    model: WindowModel,
    *,
    scaler: FeatureScaler,
    normalizer: ResidualNormalizer,
    rate_hz: float,
    provenance: dict[str, Any] | None = None,
    train_result: Any = None,
    protocol: str = "paper",
    calibration: tuple[float, float] | None = None,
) -> Path:
    """Write ``model`` and its config atomically to ``path`` (a ``.safetensors`` file).

    ``train_result`` is the protocol's training summary (it has ``to_dict``); a
    ``deployment`` checkpoint needs ``calibration``, a ``paper`` one takes none.
    """
    from safetensors.torch import save

    from spoofbench.learned.base import WindowModel
    from spoofbench.learned.train import GAMMA

    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r}; choose {' or '.join(PROTOCOLS)}")
    if (protocol == "deployment") != (calibration is not None):
        raise ConfigError(
            f"a {protocol} checkpoint "
            + ("needs a (scale, shift) calibration" if calibration is None else "takes none")
        )
    if not isinstance(model, WindowModel):
        raise ConfigError(
            f"only torch window models have checkpoints, not "
            f"{type(model).__name__}; snapshot classifiers are retrained"
        )
    if normalizer.sigma_ is None:
        raise DataError("the residual normalizer is not fitted; fit it before saving")
    if not (isinstance(rate_hz, int | float) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number, got {rate_hz!r}")
    config = {
        "format": FORMAT,
        "arch": model.arch,
        "hparams": model.hparams,
        "window": model.window,
        "inputs": model.spec.to_dict(),
        "rate_hz": float(rate_hz),
        "sigma": np.asarray(normalizer.sigma_).tolist(),
        "eps": normalizer.eps,
        "scaler": scaler.to_dict(),
        "threshold": GAMMA if protocol == "paper" else None,
        "protocol": protocol,
        "calibration": None
        if calibration is None
        else {"scale": float(calibration[0]), "shift": float(calibration[1])},
        "train": None if train_result is None else train_result.to_dict(),
        "provenance": {**run_provenance(), **(provenance or {})},
    }
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    data = save(tensors, metadata={_META_KEY: atomic.dumps_json(config)})
    path = Path(path)
    atomic.write_bytes(path, data)
    return path


def read_config(path: str | Path) -> dict[str, Any]:
    """The JSON config of a checkpoint, without building the model."""
    return _open(Path(path))[0]


def load_checkpoint(
    path: str | Path,
    *,
    arch: str | None = None,
    rate_hz: float | None = None,
    inputs: str | InputSpec | None = None,
    protocol: str | None = None,
    allow_mismatch: bool = False,
    scoring: bool = False,
) -> Checkpoint:
    """Load and check a checkpoint.

    ``arch``, ``rate_hz``, ``inputs`` and ``protocol`` state what the caller needs; a
    checkpoint made for another architecture is always refused, one for another rate,
    input set or protocol unless ``allow_mismatch`` is true. ``scoring``: the model is
    only scored with, in float64 (what the detectors score in): a stream liquid-HO loads
    as a :class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO`, without torch.
    """
    path = Path(path)
    config, tensors = _open(path)
    numpy = scoring and scores_in_numpy(config)
    if arch is not None and config["arch"] != arch:
        raise ConfigError(
            f"{path}: checkpoint is for architecture {config['arch']!r}, not "
            f"{arch!r}; pass a {arch} checkpoint"
        )
    spec = InputSpec.from_dict(config["inputs"])
    if not allow_mismatch:
        _check_expected(path, config, spec, rate_hz, inputs, protocol)
    model = (_numpy_model if numpy else _torch_model)(path, config, spec, tensors)
    if scoring and not numpy:
        model.double()
    normalizer = ResidualNormalizer(eps=float(config["eps"])).set_sigma(np.array(config["sigma"]))
    return Checkpoint(
        model,
        spec,
        FeatureScaler.from_dict(config["scaler"]),
        normalizer,
        float(config["rate_hz"]),
        config,
    )


def _torch_model(
    path: Path, config: dict[str, Any], spec: InputSpec, tensors: dict[str, np.ndarray]
) -> WindowModel:
    """The checkpoint's torch model with its checked weights, in eval mode."""
    import torch

    from spoofbench.learned.models import build_model

    try:
        model = build_model(config["arch"], spec, int(config["window"]), **config["hparams"])
    except (SpoofbenchError, TypeError) as exc:
        raise DataError(
            f"{path}: cannot rebuild architecture {config['arch']!r} from its config: {exc}"
        ) from None
    _check_tensors(path, config["arch"], _layout(model.state_dict()), tensors)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in tensors.items()})
    model.eval()
    return model


def _numpy_model(
    path: Path, config: dict[str, Any], spec: InputSpec, tensors: dict[str, np.ndarray]
) -> NumpyLiquidHO:
    """A stream liquid-HO's weights checked as :func:`_torch_model` checks them (against
    the layout its torch model would have) and held in float64 numpy arrays."""
    hparams = config["hparams"]
    streams = spec.stream_indices()
    d_h, d_f = int(hparams["d_h"]), int(hparams["d_f"])
    _check_tensors(path, config["arch"], state_layout([len(s) for s in streams], d_h, d_f), tensors)
    weights = LiquidWeights.from_state(
        tensors,
        streams,
        n_features=spec.n_features,
        window=int(config["window"]),
        tau_min=float(hparams.get("tau_min", 0.1)),
        delta_l=float(hparams.get("delta_l", 1.0)),
        memory=str(hparams["memory"]),
        dtype=np.float64,
    )
    return NumpyLiquidHO(spec, int(config["window"]), weights, hparams)


def _open(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The config and the tensors (as numpy arrays: read without torch) of a checkpoint
    file, refusing a pickle or anything not written by spoofbench."""
    if not path.is_file():
        raise DataError(
            f"checkpoint {path} not found; train one with `spoofbench train` or "
            "give the path of an existing .safetensors file"
        )
    with path.open("rb") as fh:
        head = fh.read(9)
    # A safetensors file is an 8-byte header length, then the JSON header ("{"); its first
    # byte may well be 0x80, so only a file that is not safetensors-shaped can be a pickle.
    safetensors_shaped = head[8:9] == b"{"
    if not safetensors_shaped and (head.startswith(b"PK\x03\x04") or head[:1] == b"\x80"):
        raise DataError(
            f"{path}: a torch pickle checkpoint; spoofbench refuses pickles "
            "(loading one can run arbitrary code); use a .safetensors checkpoint "
            "written by spoofbench"
        )
    try:
        with safe_open(str(path), framework="np") as fh:
            meta = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError) as exc:
        raise DataError(
            f"{path}: not a readable safetensors checkpoint ({exc}); re-download or retrain it"
        ) from None
    try:
        config = json.loads(meta[_META_KEY])
    except (KeyError, json.JSONDecodeError):
        raise DataError(
            f"{path}: safetensors file without a spoofbench config; it was not "
            "written by spoofbench.learned.checkpoint.save_checkpoint"
        ) from None
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise DataError(
            f"{path}: unsupported checkpoint format "
            f"{config.get('format') if isinstance(config, dict) else config!r}; "
            f"this spoofbench reads {FORMAT}"
        )
    missing = [
        k
        for k in ("arch", "hparams", "window", "inputs", "rate_hz", "sigma", "eps", "scaler")
        if k not in config
    ]
    if missing:
        raise DataError(f"{path}: checkpoint config lacks {', '.join(missing)}")
    return config, tensors


def _check_expected(
    path: Path,
    config: dict[str, Any],
    spec: InputSpec,
    rate_hz: float | None,
    inputs: str | InputSpec | None,
    protocol: str | None = None,
) -> None:
    made = str(config.get("protocol", "paper"))
    if protocol is not None and made != protocol:
        raise ConfigError(
            f"{path}: checkpoint trained under the {made} protocol, not {protocol}; use a "
            f"{protocol} checkpoint (protocol={made!r} picks this one) or pass "
            "allow_mismatch=True (--allow-mismatch) to use it anyway"
        )
    trained = float(config["rate_hz"])
    if rate_hz is not None and not math.isclose(trained, rate_hz, rel_tol=1e-6):
        raise ConfigError(
            f"{path}: checkpoint trained for {trained:g} Hz data, these data "
            f"are {rate_hz:g} Hz; use a {rate_hz:g} Hz checkpoint or pass "
            "allow_mismatch=True (--allow-mismatch) to use it anyway"
        )
    if inputs is not None:
        wanted = get_input_spec(inputs)
        if wanted != spec:
            raise ConfigError(
                f"{path}: checkpoint trained on input set {spec.name!r}, not "
                f"{wanted.name!r}; use a matching checkpoint or pass "
                "allow_mismatch=True (--allow-mismatch) to use it anyway"
            )


def _layout(tensors: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    """Name → (shape, dtype name) of torch tensors or numpy arrays alike."""
    return {k: (tuple(v.shape), str(v.dtype).removeprefix("torch.")) for k, v in tensors.items()}


def _check_tensors(
    path: Path,
    arch: str,
    expected: Mapping[str, tuple[tuple[int, ...], str]],
    found: Mapping[str, Any],
) -> None:
    """Refuse tensors that do not fit ``arch`` (``expected``: name → (shape, dtype), a
    torch model's :func:`_layout` or the numpy model's) naming the first misfit."""
    found = _layout(found)
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
        raise DataError(
            f"{path}: weights do not match architecture {arch!r} ({what}, "
            f"{len(missing)} missing, {len(extra)} unexpected); the file is "
            "corrupt or from an incompatible version"
        )
    for key, (shape, dtype) in expected.items():
        if found[key] != (shape, dtype):
            raise DataError(
                f"{path}: weights do not match architecture {arch!r}: {key!r} "
                f"is {found[key][0]} {found[key][1]}, expected {shape} {dtype}"
            )
