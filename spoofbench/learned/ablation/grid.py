"""Cell definitions of the ablations: the tables, their rows, and the job behind each row.

Every row of every table is one :class:`Row`: a :class:`~spoofbench.learned.jobs.TrainJob`
that differs from the adopted configuration (:data:`DEFAULTS`) in one factor only
(:func:`grid`), so the adopted cell appears in every table and is trained once
(:func:`unique_jobs`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from spoofbench.errors import ConfigError
from spoofbench.learned.jobs import TrainJob

#: The architecture every cell trains.
ARCH = "liquid-ho"
#: Table names, in the order they are run and rendered.
TABLES: tuple[str, ...] = ("inputs", "encoder", "sensitivity")
#: The adopted configuration (the paper's, and liquid-HO's constructor defaults).
DEFAULTS: dict[str, Any] = {
    "inputs": "full",
    "encoder": "liquid",
    "window": 10,
    "hidden": 64,
    "tau_min": 0.1,
}
#: tab:ablation_results: input set → row label.
INPUT_VARIANTS: tuple[tuple[str, str], ...] = (
    ("full", "Proposed"),
    ("aux-only", "Auxiliary Evidence Only"),
    ("level-only", "Residual Level Only"),
    ("level+first", "Level + First Order"),
)
#: tab:temporal_evolution: encoder → row label.
ENCODER_VARIANTS: tuple[tuple[str, str], ...] = (
    ("lstm", "LSTM Replacement"),
    ("gru", "GRU Replacement"),
    ("liquid", "Adaptive Liquid Encoder"),
)
#: tab:sensitivity_analysis: job field, parameter label, values.
SENSITIVITY: tuple[tuple[str, str, tuple[float, ...]], ...] = (
    ("window", "Window length L", (5, 10, 20, 30)),
    ("hidden", "Hidden dimension d_h", (32, 64, 128)),
    ("tau_min", "τ_min", (0.05, 0.1, 0.5, 1.0)),
)
#: Default number of synthetic test traffic seeds.
TEST_EPISODES = 10


@dataclass(frozen=True)
class Row:
    """One row of one table: the job behind it and whether it is the adopted setting."""

    table: str
    group: str
    label: str
    job: TrainJob
    adopted: bool


def parse_tables(names: Sequence[str] | None) -> tuple[str, ...]:
    """``--table`` values (repeatable; ``all`` or none means every table), in table order."""
    chosen = set()
    for name in names or ["all"]:
        if name == "all":
            chosen.update(TABLES)
        elif name in TABLES:
            chosen.add(name)
        else:
            raise ConfigError(f"--table {name!r}: give one of {', '.join(TABLES)} or all")
    return tuple(t for t in TABLES if t in chosen)


def _inputs(name: str, blind: bool) -> str:
    """The input set ``name`` on the requested track (``full`` blind is ``blind``)."""
    if not blind:
        return name
    return "blind" if name == "full" else f"{name}-blind"


def adopted_job(base: TrainJob, *, blind: bool = False) -> TrainJob:
    """``base`` (data and training options) at the adopted model configuration."""
    if base.arch != ARCH:
        raise ConfigError(f"the ablations train {ARCH}, not {base.arch}")
    return base.with_options(**{**DEFAULTS, "inputs": _inputs(DEFAULTS["inputs"], blind)})


def grid(base: TrainJob, tables: Iterable[str], *, blind: bool = False) -> list[Row]:
    """Every row of ``tables``: one factor changed at a time around :data:`DEFAULTS`."""
    center = adopted_job(base, blind=blind)
    rows: list[Row] = []
    for table in parse_tables(list(tables)):
        if table == "inputs":
            rows += [
                Row(
                    table,
                    "",
                    label,
                    center.with_options(inputs=_inputs(name, blind)),
                    name == DEFAULTS["inputs"],
                )
                for name, label in INPUT_VARIANTS
            ]
        elif table == "encoder":
            rows += [
                Row(
                    table, "", label, center.with_options(encoder=name), name == DEFAULTS["encoder"]
                )
                for name, label in ENCODER_VARIANTS
            ]
        else:
            rows += [
                Row(
                    table,
                    label,
                    _value_text(param, value),
                    center.with_options(**{param: value}),
                    value == DEFAULTS[param],
                )
                for param, label, values in SENSITIVITY
                for value in values
            ]
    return rows


def _value_text(param: str, value: float) -> str:
    return f"{value:.2f}" if param == "tau_min" else f"{value:g}"


def unique_jobs(rows: Iterable[Row]) -> list[TrainJob]:
    """The distinct jobs of ``rows`` in first-use order (the adopted one appears once)."""
    return list(dict.fromkeys(r.job for r in rows))
