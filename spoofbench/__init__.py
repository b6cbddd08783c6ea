"""spoofbench: a benchmark for detectors of gradual GNSS spoofing on road vehicles.

The public API is listed in ``__all__``. Everything but the errors loads on first use
(the Episode schema too: it needs pandas, about 0.2 s), so ``import spoofbench`` costs
little more than gymnasium, and ``spoofbench --help`` stays quick. Importing the package
registers the gymnasium ids ``spoofbench/SpoofEnv-v0`` and ``spoofbench/SpoofEnvFlat-v0``
(string entry points: the env module loads on ``gym.make``).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from spoofbench.env_ids import ENV_ID, FLAT_ENV_ID, register_envs
from spoofbench.errors import ConfigError, DataError, DetectorError, SpoofbenchError

__version__ = "0.1.0"

#: Public name → the module that defines it (imported lazily).
_LAZY: dict[str, str] = {
    # the episode schema
    "Episode": "spoofbench.episode",
    "OBS_COLUMNS": "spoofbench.episode",
    "OPTIONAL_OBS_COLUMNS": "spoofbench.episode",
    "TRUTH_COLUMNS": "spoofbench.episode",
    # world, sensors, attacks, episodes
    "Scenario": "spoofbench.world",
    "load_scenario": "spoofbench.world",
    "scenario_names": "spoofbench.world",
    "Drive": "spoofbench.world",
    "simulate": "spoofbench.world",
    "load_trajectory": "spoofbench.world",
    "load_trajectories": "spoofbench.world",
    "SensorProfile": "spoofbench.sensors",
    "SensorSuite": "spoofbench.sensors",
    "PROFILES": "spoofbench.sensors",
    "get_profile": "spoofbench.sensors",
    "emulate": "spoofbench.sensors",
    "Attack": "spoofbench.attacks",
    "ATTACKS": "spoofbench.attacks",
    "make_attack": "spoofbench.attacks",
    "register_attack": "spoofbench.attacks",
    "make_episode": "spoofbench.recipes",
    "build_many": "spoofbench.recipes",
    "recipe": "spoofbench.recipes",
    # the gym environment
    "SpoofEnv": "spoofbench.env",
    # evidence and detectors
    "ResidualNormalizer": "spoofbench.evidence",
    "compute_evidence": "spoofbench.evidence",
    "EvidenceStream": "spoofbench.evidence",
    "Detector": "spoofbench.detectors",
    "DETECTORS": "spoofbench.detectors",
    "register_detector": "spoofbench.detectors",
    "make_detector": "spoofbench.detectors",
    "builtin_detectors": "spoofbench.detectors",
    "check_detector": "spoofbench.detectors.check",
    "CheckReport": "spoofbench.detectors.check",
    # scoring and the main job
    "step_metrics": "spoofbench.scoring",
    "event_metrics": "spoofbench.scoring",
    "calibrate_threshold": "spoofbench.scoring",
    "false_alarms_per_hour": "spoofbench.scoring",
    "RunConfig": "spoofbench.run_config",
    "run": "spoofbench.runner",
    # AV-GPS
    "load_avgps": "spoofbench.datasets.avgps",
    "fetch_avgps": "spoofbench.datasets.fetch",
    "audit_avgps": "spoofbench.datasets.audit",
    "blind_episode": "spoofbench.datasets.shortcuts",
    "evaluate_avgps": "spoofbench.datasets.protocol",
}

__all__ = [
    "ENV_ID",
    "FLAT_ENV_ID",
    "ConfigError",
    "DataError",
    "DetectorError",
    "SpoofbenchError",
    "__version__",
    *_LAZY,
]


register_envs()


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'spoofbench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
