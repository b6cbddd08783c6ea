"""The results folder of a sweep: sweep.json, frozen calibrations and one file per cell.

Layout (docs/sweeps.md, 'The results folder')::

    <folder>/sweep.json                 format, the parsed suite, code fingerprint, versions
    <folder>/calibration/<key>.json     a frozen threshold and its evidence (commit marker)
    <folder>/calibration/<key>.pkl      the fitted detector it belongs to
    <folder>/cells/<key>.json           one finished cell
    <folder>/curves.csv, mdr.csv        written from the cells at the end

Every file is written atomically (:mod:`spoofbench.atomic`); a calibration's ``.pkl`` is
written before its ``.json``, so a ``.json`` always has its detector. A file is *finished*
when it parses, names its own key and was written by this code (its ``code_fingerprint``
is :func:`spoofbench.provenance.code_fingerprint`); any other is recomputed and replaced.
The folder is locked while a sweep writes it (``<folder>.lock``, as run folders are), and
a folder whose sweep.json has another ``format`` is refused.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from spoofbench import atomic
from spoofbench.errors import ConfigError
from spoofbench.sweep.suite import FORMAT

#: What a sweep's folder may hold (a folder holding anything else is not a sweep's).
SWEEP_NAMES: tuple[str, ...] = (
    "sweep.json",
    "cells",
    "calibration",
    "curves.csv",
    "mdr.csv",
    "figures",
)


class SweepStore:
    """One sweep's results folder (``lock()`` before writing)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.cells = self.folder / "cells"
        self.calibration = self.folder / "calibration"
        self._lock: atomic.RunLock | None = None

    # -- the folder --------------------------------------------------------------------
    def check_format(self) -> dict[str, Any] | None:
        """sweep.json as recorded, or None for a new folder; a folder of another format
        version, or one that is not a sweep's, is refused in one line."""
        path = self.folder / "sweep.json"
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"--out {self.folder}: is a file; give a folder for the sweep")
        if not path.is_file():
            others = [p.name for p in self.folder.iterdir()] if self.folder.is_dir() else []
            strays = sorted(set(others) - set(SWEEP_NAMES))
            if strays:
                raise ConfigError(
                    f"--out {self.folder}: holds files that are not a sweep's "
                    f"({', '.join(strays[:3])}); give a new or empty folder"
                )
            return None
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(
                f"{path}: not a readable sweep.json ({exc}); give a new folder with --out"
            ) from None
        found = data.get("format") if isinstance(data, dict) else None
        if found != FORMAT:
            raise ConfigError(
                f"{self.folder}: written by a spoofbench sweep of results format {found!r}, "
                f"this one writes format {FORMAT}; give a new folder with --out (or move "
                "this one aside)"
            )
        return data

    def lock(self) -> None:
        """Take ``<folder>.lock`` (a live holder refuses; a dead one is taken over) and
        tidy temporary files a killed writer left."""
        self.folder.parent.mkdir(parents=True, exist_ok=True)
        self._lock = atomic.RunLock(self.folder, option="--out")
        self._lock.acquire()
        for sub in (self.cells, self.calibration):
            if sub.is_dir():
                for tmp in sub.glob(".*.tmp"):
                    tmp.unlink(missing_ok=True)

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def write_header(self, suite_table: Mapping[str, Any], fingerprint: str) -> None:
        """sweep.json: format, the suite as parsed, the code fingerprint, package
        versions, when the folder was created and last run."""
        from spoofbench.provenance import package_versions

        previous = self.check_format() or {}
        now = datetime.now(UTC).isoformat(timespec="seconds")
        atomic.write_json(
            self.folder / "sweep.json",
            {
                "format": FORMAT,
                "suite": dict(suite_table),
                "code_fingerprint": fingerprint,
                "versions": package_versions(),
                "created": previous.get("created", now),
                "updated": now,
            },
        )

    # -- records -------------------------------------------------------------------------
    def cell_path(self, key: str) -> Path:
        return self.cells / f"{key}.json"

    def read_cell(self, key: str, fingerprint: str) -> dict[str, Any] | None:
        """The finished cell ``key``, or None (absent, unreadable, another key, another
        format or code fingerprint)."""
        return _read(self.cell_path(key), key, fingerprint)

    def write_cell(self, record: Mapping[str, Any]) -> None:
        atomic.write_json(self.cell_path(record["key"]), record)

    def read_calibration(self, key: str, fingerprint: str) -> dict[str, Any] | None:
        """``{"record", "blob"}`` of the finished calibration ``key``, or None."""
        record = _read(self.calibration / f"{key}.json", key, fingerprint)
        if record is None:
            return None
        blob = None
        if record.get("pickled"):
            try:
                blob = (self.calibration / f"{key}.pkl").read_bytes()
            except OSError:
                return None
        return {"record": record, "blob": blob}

    def write_calibration(self, record: Mapping[str, Any], blob: bytes | None) -> None:
        if blob is not None:
            atomic.write_bytes(self.calibration / f"{record['key']}.pkl", blob)
        atomic.write_json(self.calibration / f"{record['key']}.json", record)

    def cell_files(self) -> list[Path]:
        return sorted(self.cells.glob("*.json")) if self.cells.is_dir() else []


def _read(path: Path, key: str, fingerprint: str) -> dict[str, Any] | None:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if (
        not isinstance(record, dict)
        or record.get("format") != FORMAT
        or record.get("key") != key
        or record.get("code_fingerprint") != fingerprint
    ):
        return None
    return record
