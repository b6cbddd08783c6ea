"""The paper's ablations of liquid-HO, one factor at a time, resumable cell by cell.

Three tables, as in the paper (tab:ablation_results, tab:temporal_evolution and
tab:sensitivity_analysis):

- ``inputs``: the nested input sets — auxiliary evidence only, residual level only,
  level + first order, and the full model (:data:`INPUT_VARIANTS`);
- ``encoder``: the three liquid encoders swapped for LSTM or GRU ones, everything else
  kept (:data:`ENCODER_VARIANTS`);
- ``sensitivity``: window length L, hidden width d_h and τ_min (:data:`SENSITIVITY`).

Every row is a *cell*: one :class:`~spoofbench.learned.jobs.TrainJob`, trained by
:func:`~spoofbench.learned.jobs.train_model` (the code path of ``spoofbench train``), then
scored on a held-out test split. Cells differ from the adopted configuration
(:data:`DEFAULTS`) in one factor only, so the adopted cell appears in every table and is
trained once. Windows are prepared once per (input set, L) and shared by the cells that
use them.

Test split (the paper scores held-out data, never the validation split that picks the
epoch): synthetic jobs are tested on traffic seeds 0…N−1 with sensor seeds from
4 000 000 (:func:`~spoofbench.learned.training_data.synthetic_split`, split ``test``), the
same attack mixture; ``av-gps-2`` jobs on the whole of AV-GPS Dataset 3; ``av-gps-1``
jobs on Dataset 1's test segments (the paper's 21/5/3 split). Scores are the endpoints of
full windows (t − L + 1 ≥ segment start, the paper's rule), alarms at γ = 0.5 on the
probability: no threshold is fitted, least of all on test labels.

Scores are measured by the evaluation core (:func:`spoofbench.evaluation.judge_scores`), and
a cell that fails to train or to score is reported by name and step while the others go
on (docs/evaluation.md, 'Failure isolation').

Resuming: each finished cell is written atomically to ``cells/<key>.json`` under the
output folder, where the key hashes the job, the test split, the scoring rule, the
spoofbench version and its code (:func:`~spoofbench.provenance.code_fingerprint`), so a
code change retrains cells instead of reusing stale ones. A rerun loads finished cells
instead of training them; a cell file that does not parse or does not match its job is
recomputed.

The modules, along the three jobs:

- :mod:`~spoofbench.learned.ablation.grid` — cell definitions: the tables, their rows,
  the job of each row;
- :mod:`~spoofbench.learned.ablation.cells` — running the cells: the test split,
  scoring, the cell store and resuming;
- :mod:`~spoofbench.learned.ablation.report` — the tables, README and results.json.
"""

from __future__ import annotations

from spoofbench.learned.ablation.cells import (
    CELL_RULE,
    SCHEMA,
    Ablation,
    CellStore,
    cell_key,
    load_test,
    run_ablation,
    score_cell,
    split_config,
)
from spoofbench.learned.ablation.grid import (
    ARCH,
    DEFAULTS,
    ENCODER_VARIANTS,
    INPUT_VARIANTS,
    SENSITIVITY,
    TABLES,
    TEST_EPISODES,
    Row,
    adopted_job,
    grid,
    parse_tables,
    unique_jobs,
)
from spoofbench.learned.ablation.report import (
    CAPTIONS,
    COLUMNS,
    command_text,
    dataset_label,
    protocol_text,
    render_cells,
    render_markdown,
    render_readme,
    render_table,
    results_json,
    write_outputs,
)

__all__ = [
    "ARCH",
    "CAPTIONS",
    "CELL_RULE",
    "COLUMNS",
    "DEFAULTS",
    "ENCODER_VARIANTS",
    "INPUT_VARIANTS",
    "SCHEMA",
    "SENSITIVITY",
    "TABLES",
    "TEST_EPISODES",
    "Ablation",
    "CellStore",
    "Row",
    "adopted_job",
    "cell_key",
    "command_text",
    "dataset_label",
    "grid",
    "load_test",
    "parse_tables",
    "protocol_text",
    "render_cells",
    "render_markdown",
    "render_readme",
    "render_table",
    "results_json",
    "run_ablation",
    "score_cell",
    "split_config",
    "unique_jobs",
    "write_outputs",
]
