"""The options of one ``spoofbench run``, validated on construction.

Kept apart from :mod:`spoofbench.runner` (which executes a run) so that the CLI, a rerun
from a recorded ``config.json`` and the sweep build and check the same object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spoofbench.errors import ConfigError

#: Calibration sensor seeds start here, far from any test seed.
CALIBRATION_SEED_BASE = 1_000_000

#: Names of the run's threshold rules (see :attr:`RunConfig.threshold_rule`).
THRESHOLD_RULES: tuple[str, ...] = ("far", "gamma")


@dataclass(frozen=True)
class RunConfig:
    """Every option of a run; recorded verbatim in the run folder's ``config.json``."""

    env: str = "highway"
    profile: str | None = None
    attack: str = "ramp"
    attack_options: dict[str, Any] = field(default_factory=dict)
    episodes: int = 20
    detectors: tuple[str, ...] = ()
    seed: int = 0
    target_far_per_hour: float = 1.0
    calibration_hours: float = 2.0
    out: str | None = None
    cache_dir: str | None = None
    stream: bool = False
    workers: int = 2
    #: How alarm thresholds are set (:data:`THRESHOLD_RULES`): ``"far"`` — every detector to
    #: ``target_far_per_hour`` on clean calibration data; ``"gamma"`` — the paper's rule:
    #: probabilities alarm at a fixed γ = 0.5, statistics are still calibrated.
    threshold_rule: str = "far"
    #: Parameter overrides by detector name: ``{"cusum": {"k": 0.5}}`` (``--param``).
    params: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if not (self.target_far_per_hour > 0 and math.isfinite(self.target_far_per_hour)):
            raise ConfigError(
                f"--target-far must be a positive number of false alarms per "
                f"hour, got {self.target_far_per_hour}"
            )
        if not (self.calibration_hours > 0 and math.isfinite(self.calibration_hours)):
            raise ConfigError(f"--calibration-hours must be > 0, got {self.calibration_hours}")
        if self.threshold_rule not in THRESHOLD_RULES:
            raise ConfigError(
                f"--threshold {self.threshold_rule!r}: give one of {', '.join(THRESHOLD_RULES)}"
            )
        if not (isinstance(self.workers, int) and self.workers >= 1):
            raise ConfigError(f"--workers must be a positive integer, got {self.workers!r}")

    @property
    def run_name(self) -> str:
        rate = self.attack_options.get("rate")
        rate_txt = f"-r{rate:g}" if rate is not None else ""
        return f"{Path(self.env).stem}-{Path(self.attack).stem}{rate_txt}-seed{self.seed}"
