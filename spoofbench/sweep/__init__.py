"""Sweeps: a suite's grid of scenarios × profiles × attacks × rates × velocity models ×
seed blocks × detectors, with frozen thresholds, one resumable file per cell, local or
Dask workers, and the curves, MDR and figures read from the cells (docs/sweeps.md).

- :mod:`~spoofbench.sweep.suite`: suite TOML loading, validation and the grid;
- :mod:`~spoofbench.sweep.cells`: what the workers compute (calibrations, cells);
- :mod:`~spoofbench.sweep.store`: the results folder (atomic records, resume, format);
- :mod:`~spoofbench.sweep.executors`: this process, local processes, Dask;
- :mod:`~spoofbench.sweep.report`: curves.csv, mdr.csv and the figures;
- :mod:`~spoofbench.sweep.driver`: :func:`run_sweep`, the phases in order.
"""

from spoofbench.sweep.driver import SweepResult, run_sweep
from spoofbench.sweep.suite import FORMAT, Plan, Suite, load_suite, suite_names

__all__ = ["FORMAT", "Plan", "Suite", "SweepResult", "load_suite", "run_sweep", "suite_names"]
