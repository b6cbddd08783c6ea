"""Detectors: the wrapper API, the registry, the classical baselines and the learned ones.

Importing this package registers every built-in detector; third-party packages add theirs
through :func:`register_detector` or the entry-point group ``spoofbench.detectors``.
"""

from spoofbench.detectors.base import (
    ALARM_KEY,
    DETECTORS,
    ERROR_KEY,
    SCORE_KEY,
    Detector,
    make_detector,
    register_detector,
)
from spoofbench.detectors.baselines import Null, Quality, Random
from spoofbench.detectors.bound import Bound
from spoofbench.detectors.doppler import Doppler
from spoofbench.detectors.kalman import EkfGate, Nis, NisWindow
from spoofbench.detectors.lane import LANE_DETECTORS, LaneConsistency, MapMatch
from spoofbench.detectors.learned import LEARNED_DETECTORS, LiquidHODetector
from spoofbench.detectors.residual import Cusum, Residual

#: The detectors ``spoofbench run`` scores by default, in the order tables list them: the
#: classical ones and liquid-HO (its shipped checkpoint for the data's rate).
BUILTIN_DETECTORS: tuple[type[Detector], ...] = (
    Null,
    Random,
    Quality,
    Residual,
    Cusum,
    Nis,
    NisWindow,
    EkfGate,
    Doppler,
    LiquidHODetector,
    Bound,
)

#: Registered by name but not in the default run set: ``lane`` and ``map-match`` need the
#: road map (and ``lane`` the lane camera), which most data do not have.
for _cls in (*BUILTIN_DETECTORS, *LEARNED_DETECTORS, *LANE_DETECTORS):
    register_detector(_cls.name, _cls)


def builtin_detectors() -> list[str]:
    """Names of the built-in detectors (what ``spoofbench run`` scores by default)."""
    return [cls.name for cls in BUILTIN_DETECTORS]


__all__ = [
    "ALARM_KEY",
    "BUILTIN_DETECTORS",
    "DETECTORS",
    "ERROR_KEY",
    "SCORE_KEY",
    "Cusum",
    "Detector",
    "Doppler",
    "EkfGate",
    "LaneConsistency",
    "LiquidHODetector",
    "MapMatch",
    "Nis",
    "NisWindow",
    "Null",
    "Bound",
    "Quality",
    "Random",
    "Residual",
    "builtin_detectors",
    "make_detector",
    "register_detector",
]
