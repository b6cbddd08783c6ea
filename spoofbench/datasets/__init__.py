"""Real recordings: the AV-GPS rover datasets as Episodes (``docs/avgps.md``).

- :mod:`~spoofbench.datasets.fetch`: verified download and where data live;
- :mod:`~spoofbench.datasets.avgps`: strict CSV reading, segmentation, column mapping;
- :mod:`~spoofbench.datasets.shortcuts`: the shortcut columns and the quality-blind track;
- :mod:`~spoofbench.datasets.audit`: how well each column alone detects the attack;
- :mod:`~spoofbench.datasets.selection`: data selection for the protocol (segment split,
  clean stretches, calibration data), knowing no detector;
- :mod:`~spoofbench.datasets.tables`: one table of the paper's protocol, every detector
  judged by the evaluation core (:mod:`spoofbench.evaluation`);
- :mod:`~spoofbench.datasets.protocol`: the protocol's configuration and whole
  evaluations (``evaluate_avgps``), imported on their own (they need the detectors).
"""

from spoofbench.datasets.audit import AuditReport, audit_avgps
from spoofbench.datasets.avgps import (
    PAPER_GAMMA,
    PAPER_WINDOW,
    SegmentRules,
    endpoint_mask,
    load_avgps,
    load_avgps_raw,
)
from spoofbench.datasets.fetch import AVGPS_FILES, avgps_dir, fetch_avgps, resolve_data_dir
from spoofbench.datasets.shortcuts import SHORTCUT_COLUMNS, blind_episode

__all__ = [
    "AVGPS_FILES",
    "PAPER_GAMMA",
    "PAPER_WINDOW",
    "SHORTCUT_COLUMNS",
    "AuditReport",
    "SegmentRules",
    "audit_avgps",
    "avgps_dir",
    "blind_episode",
    "endpoint_mask",
    "fetch_avgps",
    "load_avgps",
    "load_avgps_raw",
    "resolve_data_dir",
]
