"""The TOML catalogs: scenario specs (``envs/``), attack presets (``attacks/``) and sweep
suites (``suites/``).

The catalogs live at the top of the repository so users can read and extend them; a
wheel ships them inside the package as ``spoofbench/_catalog/``. A name resolves to the
packaged file; a path to a ``.toml`` file is loaded as given, so a user's own spec
needs no installation.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from spoofbench.errors import ConfigError

Kind = Literal["envs", "attacks", "suites"]

#: What one entry of each catalog is called in messages.
_LABELS: dict[str, str] = {"envs": "scenario", "attacks": "attack preset", "suites": "suite"}


def catalog_dir(kind: Kind) -> Path:
    """The folder holding the packaged catalog of ``kind`` (wheel or source checkout)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "_catalog" / kind, here.parent / kind):
        if candidate.is_dir():
            return candidate
    raise ConfigError(f"spoofbench's {kind}/ catalog is missing; reinstall spoofbench")


def catalog_names(kind: Kind) -> list[str]:
    return sorted(p.stem for p in catalog_dir(kind).glob("*.toml"))


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error, a file that is not UTF-8 (TOML must be) or one
    that cannot be read names the file and says how to fix it, in one line."""
    try:
        data = Path(path).read_bytes()
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a TOML file; give a .toml file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: line {line}: not UTF-8 (byte 0x{data[exc.start]:02x}); TOML files must "
            "be UTF-8, so re-save the file as UTF-8"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}; fix the file") from None


def resolve(kind: Kind, name_or_path: str | Path) -> tuple[str, dict[str, Any], Path]:
    """Return ``(name, table, path)`` for a catalog name or a path to a TOML file."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"{path}: no such {kind[:-1]} spec file")
        return path.stem, read_toml(path), path
    path = catalog_dir(kind) / f"{text}.toml"
    if not path.is_file():
        known = ", ".join(catalog_names(kind)) or "(none)"
        label = _LABELS[kind]
        raise ConfigError(f"unknown {label} {text!r}; known: {known} (or give a .toml path)")
    return text, read_toml(path), path
