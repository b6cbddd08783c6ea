"""Closed loop: the ego steers by a fused estimate, so a GNSS spoofer moves the real car.

- :mod:`~spoofbench.closed_loop.estimator`: :class:`FusedEstimator`, the filterpy EKF
  fusing GNSS, odometry/IMU and the lane camera against the road map (never truth);
- :mod:`~spoofbench.closed_loop.loop`: :class:`ClosedLoop` (one frame per step, for the
  environment) and :func:`run_closed_loop` (a whole drive, with its harm).

docs/closed-loop.md is the reference: the model, harm, mitigation, limits.
"""

from spoofbench.closed_loop.estimator import Estimate, FusedEstimator, NoiseModel, noise_model
from spoofbench.closed_loop.loop import (
    ESTIMATE_COLUMNS,
    LOOP_TRUTH_COLUMNS,
    ClosedLoop,
    ClosedLoopRun,
    DetectorMonitor,
    Monitor,
    run_closed_loop,
)

__all__ = [
    "ESTIMATE_COLUMNS",
    "LOOP_TRUTH_COLUMNS",
    "ClosedLoop",
    "ClosedLoopRun",
    "DetectorMonitor",
    "Estimate",
    "FusedEstimator",
    "Monitor",
    "NoiseModel",
    "noise_model",
    "run_closed_loop",
]
