"""Shared fixtures: short scenario specs and a private trajectory cache per test session."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from spoofbench.catalog import catalog_dir


def short_spec(folder: Path, name: str, duration_s: float) -> Path:
    """A copy of a catalog scenario with a shorter duration (fast simulation in tests)."""
    text = (catalog_dir("envs") / f"{name}.toml").read_text()
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s}", text)
    assert n == 1, f"{name}.toml has no top-level duration_s"
    path = folder / f"{name}-short.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("trajectory-cache")


@pytest.fixture(scope="session")
def highway_short(tmp_path_factory) -> Path:
    return short_spec(tmp_path_factory.mktemp("specs"), "highway", 20)
