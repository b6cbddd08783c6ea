"""Atomic file writes: write a temporary file beside the target, then rename.

A reader never sees half a file, and an interrupted write leaves the old file (or none)
in place. Every writer in spoofbench (caches, run folders, downloads, checkpoints) goes
through these helpers.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spoofbench.errors import ConfigError

if TYPE_CHECKING:
    import pandas as pd


@contextmanager
def atomic_path(target: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=suffix + ".tmp", dir=target.parent
        )
    except OSError as exc:
        raise ConfigError(
            f"{target.parent}: cannot write here ({exc.strerror}); choose a writable folder"
        ) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; publish like open()
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(target: str | Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_text(target: str | Path, text: str) -> None:
    write_bytes(target, text.encode("utf-8"))


def dumps_json(obj: Any) -> str:
    """Strict JSON (NaN and infinities become ``null``), numpy values as plain numbers."""
    return json.dumps(
        _finite(obj), indent=2, sort_keys=True, default=_json_default, allow_nan=False
    )


def write_json(target: str | Path, obj: Any) -> None:
    write_text(target, dumps_json(obj) + "\n")


def write_with(target: str | Path, writer: Callable[[Path], None], suffix: str = "") -> None:
    """Let ``writer`` fill a temporary path (e.g. ``df.to_csv``), then publish it."""
    with atomic_path(target, suffix=suffix) as tmp:
        writer(tmp)


def write_csv_gz(target: str | Path, frame: pd.DataFrame, *, header_name: str = "") -> None:
    """``frame`` as gzip-compressed CSV, atomically and reproducibly: the gzip header
    holds no timestamp and no file name but ``header_name`` (never the temporary one), so
    the same table and name always give the same bytes. A run folder's scores.csv.gz
    names its run there (:mod:`spoofbench.run_folder`), leaving the CSV itself as it was.
    Level 1: a third of the default level's time for nearly the same size."""

    def write(tmp: Path) -> None:
        with (
            open(tmp, "wb") as raw,
            gzip.GzipFile(
                filename=header_name, mode="wb", fileobj=raw, compresslevel=1, mtime=0
            ) as gz,
            io.TextIOWrapper(gz, encoding="utf-8", newline="") as text,
        ):
            frame.to_csv(text, index=False)

    write_with(target, write)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.floating):
        return _finite(float(obj))
    return obj


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
