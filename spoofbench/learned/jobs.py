"""One training job end to end: data → windows → model → validation-F1 fit → checkpoint.

``spoofbench train`` and ``spoofbench ablate`` both run :func:`train_model` on a
:class:`TrainJob`, so an ablation cell is trained by exactly the code path that trains a
shipped checkpoint. A job names an architecture (:func:`~spoofbench.learned.models.
architectures`), the protocol (:data:`PROTOCOLS`: ``deployment`` or ``paper``,
docs/learned.md), where the data come from (:data:`SOURCES`), the input set, the window
length and the hyper-parameters the command line exposes; ``hidden`` maps to each
architecture's width (``d_h``, ``channels``, ``d_model`` or ``units``). Options left
unset take the protocol's defaults (:data:`PROTOCOL_DEFAULTS`).
"""

from __future__ import annotations

import shlex
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from spoofbench.errors import ConfigError
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.base import MEMORIES, WindowModel
from spoofbench.learned.baselines import SnapshotClassifier
from spoofbench.learned.checkpoint import PROTOCOLS, save_checkpoint
from spoofbench.learned.deployment import (
    DeploymentData,
    DeploymentResult,
    deployment_data,
    fit_deployment,
    fit_deployment_snapshot,
    fit_statistics,
)
from spoofbench.learned.features import FeatureScaler, InputSpec, get_input_spec
from spoofbench.learned.models import architectures, build_model
from spoofbench.learned.train import TrainResult, fit
from spoofbench.learned.training_data import (
    LabelledData,
    PreparedWindows,
    avgps_data,
    prepare_windows,
    synthetic_data,
)

#: Each protocol's training options where a job leaves them unset.
PROTOCOL_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "epochs": 30,
        "batch_size": 256,
        "lr": 1e-3,
        "episodes": 40,
        "val_episodes": 10,
        "attacked_per_seed": 3,
    },
    # Batches are whole drives (sequences), not windows: 16 drives ≈ 14 000 rows.
    "deployment": {
        "epochs": 20,
        "batch_size": 16,
        "lr": 3e-3,
        "episodes": 60,
        "val_episodes": 15,
        "attacked_per_seed": None,
    },
}
#: The deployment protocol's memory per architecture (recurrent ones carry state).
DEFAULT_MEMORY: dict[str, str] = {"liquid-ho": "stream", "lstm": "stream", "gru": "stream"}
#: Where training data can come from.
SOURCES: tuple[str, ...] = ("synthetic", "av-gps-2", "av-gps-1")
#: The constructor keyword that ``hidden`` sets, per architecture.
WIDTH_PARAM: dict[str, str] = {
    "liquid-ho": "d_h",
    "lstm": "d_h",
    "gru": "d_h",
    "tcn": "channels",
    "transformer": "d_model",
    "cfc": "units",
}


@dataclass(frozen=True)
class TrainJob:
    """Everything that determines a trained model (recorded in its checkpoint)."""

    arch: str
    on: str = "synthetic"
    env: str = "highway"
    profile: str | None = None
    inputs: str = "full"
    window: int = 10
    hidden: int | None = None
    tau_min: float | None = None
    delta_l: float | None = None
    encoder: str | None = None
    epochs: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    patience: int = 5
    seed: int = 0
    episodes: int | None = None
    val_episodes: int | None = None
    attacked_per_seed: int | None = None
    protocol: str = "paper"
    memory: str | None = None

    def __post_init__(self) -> None:
        known = architectures()
        if self.arch not in known:
            raise ConfigError(f"unknown model {self.arch!r}; known: {', '.join(known)}")
        if self.protocol not in PROTOCOLS:
            raise ConfigError(
                f"unknown protocol {self.protocol!r} (--protocol); choose {' or '.join(PROTOCOLS)}"
            )
        if self.protocol == "deployment":
            if self.attacked_per_seed is not None:
                raise ConfigError(
                    "--attacked-per-seed is the paper protocol's; the deployment protocol "
                    "draws its own clean/attacked mix (docs/learned.md)"
                )
            if self.on != "synthetic":
                raise ConfigError(
                    f"--on {self.on}: the deployment protocol trains on synthetic drives "
                    "(it needs the truth offset of every attacked row); use --on synthetic"
                )
            if self.arch.startswith("snapshot-") and self.memory is not None:
                raise ConfigError(
                    f"--memory: {self.arch} classifies one frame and carries no memory"
                )
        elif self.memory not in (None, "window"):
            raise ConfigError(
                "--memory stream is the deployment protocol's; use --protocol deployment"
            )
        if self.memory is not None and self.memory not in MEMORIES:
            raise ConfigError(f"--memory {self.memory!r}: choose {' or '.join(MEMORIES)}")
        for name, value in PROTOCOL_DEFAULTS[self.protocol].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.on not in SOURCES:
            raise ConfigError(f"--on {self.on!r}: give one of {', '.join(SOURCES)}")
        get_input_spec(self.inputs)
        liquid_only = (self.tau_min, self.encoder, self.delta_l)
        if self.arch != "liquid-ho" and any(v is not None for v in liquid_only):
            raise ConfigError(
                f"--tau-min, --delta-l and --encoder apply to liquid-ho only, not {self.arch}"
            )
        if self.hidden is not None and self.arch not in WIDTH_PARAM:
            raise ConfigError(f"--hidden does not apply to {self.arch}")

    @property
    def spec(self) -> InputSpec:
        return get_input_spec(self.inputs)

    @property
    def snapshot(self) -> bool:
        """A scikit-learn snapshot classifier (trained on the fly, never persisted)."""
        return self.arch.startswith("snapshot-")

    def hparams(self) -> dict[str, Any]:
        """Constructor keywords of the model (only those the job sets)."""
        out: dict[str, Any] = {}
        if self.hidden is not None:
            out[WIDTH_PARAM[self.arch]] = self.hidden
        if self.tau_min is not None:
            out["tau_min"] = self.tau_min
        if self.delta_l is not None:
            out["delta_l"] = self.delta_l
        if self.encoder is not None:
            out["encoder"] = self.encoder
        if self.protocol == "deployment" and not self.snapshot:
            out["memory"] = self.memory or DEFAULT_MEMORY.get(self.arch, "window")
        return out

    def fit_options(self) -> dict[str, Any]:
        """The optimiser's options, as either protocol's fit takes them."""
        return {
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "patience": self.patience,
            "seed": self.seed,
        }

    def with_options(self, **changes: Any) -> TrainJob:
        return replace(self, **changes)


@dataclass
class TrainedModel:
    """A trained model with the statistics and provenance its checkpoint will hold."""

    job: TrainJob
    model: WindowModel | SnapshotClassifier
    normalizer: ResidualNormalizer
    scaler: FeatureScaler
    rate_hz: float
    result: TrainResult | DeploymentResult
    data_info: dict[str, Any]

    def save(self, path: str | Path) -> Path:
        """Write the checkpoint (torch models only; snapshot classifiers are retrained)."""
        provenance = {
            "job": asdict(self.job),
            "data": self.data_info,
            "train_command": command_line(self.job, path),
        }
        return save_checkpoint(
            path,
            self.model,
            scaler=self.scaler,
            normalizer=self.normalizer,
            rate_hz=self.rate_hz,
            provenance=provenance,
            train_result=self.result,
            protocol=self.job.protocol,
            calibration=None
            if not isinstance(self.result, DeploymentResult)
            else (self.result.calibration["scale"], self.result.calibration["shift"]),
        )


#: Job fields that only matter for synthetic data.
_SYNTHETIC_ONLY = ("env", "profile", "episodes", "val_episodes", "attacked_per_seed")


def command_line(job: TrainJob, out: str | Path | None = None) -> str:
    """The ``spoofbench train`` command that runs ``job`` (options at their default left
    out), so a checkpoint records a command that retrains it exactly."""
    words = ["spoofbench", "train", job.arch]
    defaults = TrainJob(job.arch, protocol=job.protocol)
    for name in (
        "on",
        "protocol",
        *_SYNTHETIC_ONLY,
        "inputs",
        "window",
        "hidden",
        "tau_min",
        "delta_l",
        "encoder",
        "memory",
        "epochs",
        "batch_size",
        "lr",
        "patience",
        "seed",
    ):
        value = getattr(job, name)
        if (
            value is None
            or (value == getattr(defaults, name) and name not in ("on", "protocol"))
            or (name in _SYNTHETIC_ONLY and job.on != "synthetic")
        ):
            continue
        words += [
            f"--{name.replace('_', '-')}",
            f"{value:g}" if isinstance(value, float) else str(value),
        ]
    if out is not None:
        words += ["--out", str(out)]
    return shlex.join(words)


def load_data(
    job: TrainJob,
    *,
    data_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> LabelledData | DeploymentData:
    """The labelled tables a job trains on (blind copies for a quality-blind input set);
    the deployment protocol's episodes (with their truth) for a deployment job."""
    blind = job.spec.quality_blind
    if job.on != "synthetic":
        return avgps_data(job.on, data_dir=data_dir, blind=blind, seed=job.seed)
    options = {
        "profile": job.profile,
        "episodes": job.episodes,
        "val_episodes": job.val_episodes,
        "seed": job.seed,
        "blind": blind,
        "cache_dir": cache_dir,
        "progress": progress,
    }
    if job.protocol == "deployment":  # synthetic only (TrainJob refuses another source)
        return deployment_data(job.env, **options)
    return synthetic_data(job.env, attacked_per_seed=job.attacked_per_seed, **options)


def train_model(
    job: TrainJob,
    data: LabelledData,
    *,
    windows: PreparedWindows | None = None,
    progress: bool = False,
    threads: int | None = 1,
) -> TrainedModel:
    """Train ``job``'s model on ``data`` (``windows``: already prepared for its spec and L)."""
    if isinstance(data, DeploymentData):
        return _train_deployment(job, data, progress=progress, threads=threads)
    prepared = windows or prepare_windows(data, job.spec, job.window)
    model = build_model(job.arch, job.spec, job.window, seed=job.seed, **job.hparams())
    result = fit(
        model,
        prepared.train,
        prepared.val,
        **job.fit_options(),
        progress=progress,
        threads=threads,
    )
    info = {**data.info, "windows": {"train": len(prepared.train), "val": len(prepared.val)}}
    return TrainedModel(
        job, model, prepared.normalizer, prepared.scaler, data.rate_hz, result, info
    )


def _train_deployment(
    job: TrainJob, data: DeploymentData, *, progress: bool, threads: int | None
) -> TrainedModel:
    """The deployment protocol's path (docs/learned.md, 'Deployment protocol')."""
    if job.protocol != "deployment":
        raise ConfigError(f"deployment data given to a {job.protocol} job")
    normalizer, scaler = fit_statistics(data, job.spec)
    model = build_model(job.arch, job.spec, job.window, seed=job.seed, **job.hparams())
    if isinstance(model, SnapshotClassifier):
        result = fit_deployment_snapshot(model, data, normalizer, scaler)
    else:
        result = fit_deployment(
            model, data, normalizer, scaler, **job.fit_options(), progress=progress, threads=threads
        )
    info = {
        **data.info,
        "windows": {"train": result.n_train_rows, "val": sum(map(len, data.val_attacked))},
    }
    return TrainedModel(job, model, normalizer, scaler, data.rate_hz, result, info)
