"""Small sweep suites for the sweep tests: written as TOML files, smoke-sized or smaller."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _value(value: Any) -> str:
    """A TOML value: strings, numbers, booleans and lists of them are JSON-spelled."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"no TOML spelling here for {value!r}")


def toml_text(table: Mapping[str, Any]) -> str:
    """``table`` as TOML: plain keys, then ``[params.NAME]`` tables, then ``[[attacks]]``."""
    lines = [f"{k} = {_value(v)}" for k, v in table.items() if k not in ("attacks", "params")]
    for name, params in table.get("params", {}).items():
        lines.append(f"[params.{name}]")
        lines += [f"{k} = {_value(v)}" for k, v in params.items()]
    for attack in table.get("attacks", []):
        lines.append("[[attacks]]")
        lines += [f"{k} = {_value(v)}" for k, v in attack.items()]
    return "\n".join(lines) + "\n"


def tiny_table(scenario: Path | str, **changes: Any) -> dict[str, Any]:
    """A grid of a few seconds: one short scenario, ramp at two rates, both velocity
    models, two episodes, cusum, residual and the bound, 3 minutes of calibration."""
    table: dict[str, Any] = {
        "description": "test grid",
        "scenarios": [str(scenario)],
        "velocities": ["consistent", "truthful"],
        "seeds": [0],
        "episodes": 2,
        "detectors": ["cusum", "residual", "bound"],
        "calibration_hours": 0.05,
        "target_far_per_hour": 20.0,  # resolvable on 3 minutes: one alarm
        "attacks": [{"attack": "ramp", "rates": [0.5, 2.0], "onset_fraction": [0.2, 0.4]}],
    }
    table.update(changes)
    return table


def write_suite(folder: Path, name: str, table: Mapping[str, Any]) -> Path:
    path = Path(folder) / f"{name}.toml"
    path.write_text(toml_text(table))
    return path
