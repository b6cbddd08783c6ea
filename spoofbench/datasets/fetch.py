"""Verified download of the AV-GPS CSVs and the one rule for where spoofbench keeps data.

The files come from github mehrab-abrar/AV-GPS-Dataset at a pinned commit. Each one is
checked against its git blob id (``sha1(b"blob <size>\\0" + data)``, the id git itself
stores), so a download is verified against the exact upstream bytes without trusting the
server. A download streams into a temporary file beside the target and is renamed into
place only once verified (:mod:`spoofbench.atomic`): an interrupted, partial or corrupted
download never leaves a file that looks valid.

Data folder: ``data_dir`` argument (``--data-dir``), else ``$SPOOFBENCH_DATA``, else the
per-user data folder of platformdirs; AV-GPS files live in its ``av-gps/`` subfolder.
"""

from __future__ import annotations

import errno
import hashlib
import http.client
import os
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import platformdirs
from tqdm import tqdm

from spoofbench import atomic
from spoofbench.errors import ConfigError, DataError

#: Upstream repository and the commit every download is pinned to.
AVGPS_REPOSITORY = "mehrab-abrar/AV-GPS-Dataset"
AVGPS_COMMIT = "81fcce2b88509b2ac22a3ac5e5143af83cb0ca87"
DEFAULT_BASE_URL = f"https://raw.githubusercontent.com/{AVGPS_REPOSITORY}/{AVGPS_COMMIT}/"
#: Environment variables: the data folder, and a mirror of the upstream files.
DATA_ENV = "SPOOFBENCH_DATA"
BASE_URL_ENV = "SPOOFBENCH_AVGPS_URL"
#: Subfolder of the data folder that holds the AV-GPS CSVs.
AVGPS_SUBDIR = "av-gps"

_CHUNK = 1 << 16


@dataclass(frozen=True)
class AvgpsFile:
    """One upstream CSV: its short key, file name, git blob id and documented size."""

    key: str
    name: str
    blob: str
    rows: int | None
    description: str


#: The four AV-GPS CSVs by key, in download order (docs/avgps.md, 'Download').
AVGPS_FILES: dict[str, AvgpsFile] = {
    f.key: f
    for f in (
        AvgpsFile(
            "1",
            "AV-GPS-Dataset-1.csv",
            "a6662ac62caa82e122e11467e3bbee932115734b",
            62042,
            "Dataset 1: training/validation/test drives, normal and attack",
        ),
        AvgpsFile(
            "d1-normal",
            "AV-GPS-Dataset-1-Normal-Data.csv",
            "d540df5fe790af80b4a2b50ab9a55e568eca89ce",
            None,
            "Dataset 1, normal rows only",
        ),
        AvgpsFile(
            "2",
            "AV-GPS-Dataset-2.csv",
            "93d9d0a084b75bcd967135301993bd6f0307af1d",
            6890,
            "Dataset 2: cross-location stress test (attack rows first)",
        ),
        AvgpsFile(
            "3",
            "AV-GPS-Dataset-3.csv",
            "612aebf07e3d170cb26e7a58c806282683087b4c",
            636,
            "Dataset 3: one continuous drive with two onsets and the EKF flag",
        ),
    )
}


def resolve_data_dir(data_dir: str | Path | None = None) -> Path:
    """The spoofbench data folder: ``data_dir``, else ``$SPOOFBENCH_DATA``, else per-user."""
    if data_dir is not None and str(data_dir) != "":
        return Path(data_dir).expanduser()
    env = os.environ.get(DATA_ENV, "")
    if env:
        return Path(env).expanduser()
    return Path(platformdirs.user_data_dir("spoofbench"))


def avgps_dir(data_dir: str | Path | None = None) -> Path:
    """The folder that holds the AV-GPS CSVs (``<data folder>/av-gps``)."""
    return resolve_data_dir(data_dir) / AVGPS_SUBDIR


def avgps_file(key: str) -> AvgpsFile:
    """Look up a file by key (``1``, ``d1-normal``, ``2``, ``3``, or ``av-gps-3`` …)."""
    try:
        return AVGPS_FILES[str(key).strip().removeprefix("av-gps-")]
    except KeyError:
        raise ConfigError(
            f"unknown AV-GPS dataset {key!r}; known: {', '.join(AVGPS_FILES)}"
        ) from None


def blob_id(path: str | Path) -> str:
    """The git blob id of a file, streamed (git's ``sha1(b"blob <size>\\0" + data)``)."""
    path = Path(path)
    digest = hashlib.sha1(b"blob %d\0" % path.stat().st_size)
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def resolve_base_url(base_url: str | None = None) -> str:
    """The mirror to download from: argument, ``$SPOOFBENCH_AVGPS_URL``, else upstream.

    An ``http://``, ``https://`` or ``file://`` URL is used as given; anything else is a
    folder path and becomes a ``file://`` URL.
    """
    url = base_url or os.environ.get(BASE_URL_ENV, "") or DEFAULT_BASE_URL
    if urllib.parse.urlsplit(url).scheme not in ("http", "https", "file"):
        url = Path(url).expanduser().resolve().as_uri()
    return url if url.endswith("/") else url + "/"


@dataclass(frozen=True)
class FetchResult:
    """What happened to one file: ``downloaded``, ``present`` (verified, skipped), ``failed``."""

    file: AvgpsFile
    path: Path
    status: str
    detail: str

    def line(self) -> str:
        return f"{self.file.name}: {self.detail}"


class _Unreachable(Exception):
    """The mirror cannot be reached at all (offline, refused, DNS, timeout)."""


def _is_missing(reason: object) -> bool:
    return isinstance(reason, FileNotFoundError) or (
        isinstance(reason, OSError) and reason.errno == errno.ENOENT
    )


def _download(url: str, target: Path, expected: str, timeout: float, progress: bool) -> None:
    """Stream ``url`` to ``target`` through a temporary file; publish only if verified.

    Raises DataError (missing upstream, HTTP error, partial or corrupted data; the
    temporary file is gone) or _Unreachable.
    """
    try:
        response = urllib.request.urlopen(url, timeout=timeout)
    except urllib.error.HTTPError as exc:
        what = "not found upstream" if exc.code == 404 else "download refused"
        raise DataError(f"{what} at {url} (HTTP {exc.code} {exc.reason})") from None
    except urllib.error.URLError as exc:
        if _is_missing(exc.reason):
            raise DataError(f"not found upstream at {url}") from None
        raise _Unreachable(str(exc.reason)) from None
    except (TimeoutError, ConnectionError) as exc:
        raise _Unreachable(str(exc)) from None
    with response, atomic.atomic_path(target) as tmp:
        length = response.headers.get("Content-Length")
        total = int(length) if length and length.isdigit() else None
        received = 0
        try:
            with (
                tmp.open("wb") as out,
                tqdm(
                    total=total,
                    unit="B",
                    unit_scale=True,
                    desc=target.name,
                    leave=False,
                    disable=None if progress else True,
                ) as bar,
            ):
                while chunk := response.read(_CHUNK):
                    out.write(chunk)
                    received += len(chunk)
                    bar.update(len(chunk))
        except (OSError, http.client.HTTPException) as exc:
            raise DataError(
                f"download from {url} broke off after {received} bytes "
                f"({type(exc).__name__}); partial file deleted, try again"
            ) from None
        if total is not None and received != total:
            raise DataError(
                f"partial download from {url}: {received} of {total} bytes; "
                "partial file deleted, try again"
            )
        got = blob_id(tmp)
        if got != expected:
            raise DataError(
                f"corrupted download from {url}: git blob id {got}, expected "
                f"{expected}; file deleted, try again or check the mirror"
            )


def fetch_avgps(
    dest: str | Path | None = None,
    *,
    data_dir: str | Path | None = None,
    only: Iterable[str] | None = None,
    base_url: str | None = None,
    timeout: float = 60.0,
    progress: bool = True,
    echo: Callable[[str], None] | None = None,
) -> list[FetchResult]:
    """Download and verify the AV-GPS CSVs into ``dest`` (default: :func:`avgps_dir`).

    A file already present with the pinned blob id is skipped; a present file that does
    not verify is replaced (and deleted if the new download fails too). Every file is
    tried; ``echo`` receives one line per file. Raises DataError at the end if any file
    failed, and at once (with the URLs to fetch by hand) if the mirror is unreachable.
    """
    keys = (
        list(AVGPS_FILES) if only is None else list(dict.fromkeys(avgps_file(k).key for k in only))
    )
    if not keys:
        raise ConfigError("--only: no dataset given; pass keys such as 2,3")
    folder = Path(dest).expanduser() if dest is not None else avgps_dir(data_dir)
    base = resolve_base_url(base_url)
    results: list[FetchResult] = []
    for i, key in enumerate(keys):
        spec = AVGPS_FILES[key]
        target = folder / spec.name
        url = base + urllib.parse.quote(spec.name)
        note = ""
        if target.is_dir():
            results.append(
                FetchResult(
                    spec,
                    target,
                    "failed",
                    f"FAILED: {target} is a folder where the file goes; remove it (spoofbench "
                    "deletes no folder) or fetch into another folder (--dest or --data-dir)",
                )
            )
            _say(echo, results[-1])
            continue
        if target.is_file():
            if _verified(target, spec):
                results.append(
                    FetchResult(
                        spec, target, "present", f"already present and verified at {target}"
                    )
                )
                _say(echo, results[-1])
                continue
            note = " (replaced a file that failed verification)"
        try:
            _download(url, target, spec.blob, timeout, progress)
        except _Unreachable as exc:
            pending = [
                base + urllib.parse.quote(AVGPS_FILES[k].name)
                for k in keys[i:]
                if not _verified(folder / AVGPS_FILES[k].name, AVGPS_FILES[k])
            ]
            raise DataError(
                f"cannot reach {base} ({exc}); download {', '.join(pending)} "
                f"by hand into {folder} (they are checked on load), or pass "
                "--base-url with a reachable mirror"
            ) from None
        except DataError as exc:
            if note:
                target.unlink(missing_ok=True)
                note = " (the file that failed verification was deleted)"
            results.append(FetchResult(spec, target, "failed", f"FAILED: {exc}{note}"))
        else:
            results.append(
                FetchResult(
                    spec,
                    target,
                    "downloaded",
                    f"downloaded and verified (blob {spec.blob[:12]}) to {target}{note}",
                )
            )
        _say(echo, results[-1])
    failed = [r for r in results if r.status == "failed"]
    if failed:
        raise DataError(
            f"{len(failed)} of {len(results)} AV-GPS file(s) failed: "
            + "; ".join(r.line() for r in failed)
            + " (pass --only to fetch just the others)"
        )
    return results


def _verified(path: Path, spec: AvgpsFile) -> bool:
    return path.is_file() and blob_id(path) == spec.blob


def _say(echo: Callable[[str], None] | None, result: FetchResult) -> None:
    if echo is not None:
        echo(result.line())
