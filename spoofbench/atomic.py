"""Atomic writes: write a temporary file (or folder) beside the target, then rename.

A reader never sees half a file, and an interrupted write leaves the old file (or none)
in place. Every writer in spoofbench (caches, run folders, downloads, checkpoints) goes
through these helpers.

Run folders are published the same way, whole (:class:`RunFolderWriter`): a run writes
``<target>.tmp-<pid>-<rand>`` beside its folder and renames it onto the target once every
file is in it. An existing result stays in place until then; during the swap it is
renamed aside to ``<target>.old-<pid>-<rand>`` and deleted once the new folder is in
place. A lock file beside the target, ``<target>.lock``, refuses a second writer. Every
file of a run records the run's id (``run_id`` in config.json and metrics.json, the last
line of table.txt, the name in scores.csv.gz's gzip header), so a reader can check that
the four files are from one run (:func:`run_ids`). What a crash leaves at each point, and
how the next run into the same folder tidies it: docs/ARCHITECTURE.md, 'Run folders'.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import re
import secrets
import shutil
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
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


def write_gz_text(
    target: str | Path, fill: Callable[[io.TextIOWrapper], None], *, header_name: str = ""
) -> None:
    """Text written by ``fill`` as gzip, atomically and reproducibly: the gzip header
    holds no timestamp and no file name but ``header_name`` (never the temporary one), so
    the same writes and name always give the same bytes. Level 1: a third of the default
    level's time for nearly the same size."""

    def write(tmp: Path) -> None:
        with (
            open(tmp, "wb") as raw,
            gzip.GzipFile(
                filename=header_name, mode="wb", fileobj=raw, compresslevel=1, mtime=0
            ) as gz,
            io.TextIOWrapper(gz, encoding="utf-8", newline="") as text,
        ):
            fill(text)

    write_with(target, write)


def write_csv_gz(target: str | Path, frame: pd.DataFrame, *, header_name: str = "") -> None:
    """``frame`` as gzip-compressed CSV by :func:`write_gz_text`. A run folder's
    scores.csv.gz names its run in the gzip header (:class:`RunFolderWriter`), leaving the
    CSV itself as it was."""
    write_gz_text(target, lambda text: frame.to_csv(text, index=False), header_name=header_name)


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


# == run folders =============================================================================

#: The files of a complete run folder.
RUN_FILES: tuple[str, ...] = ("config.json", "metrics.json", "table.txt", "scores.csv.gz")
#: The figures (and the CSV behind each) a run at several attack rates adds to its folder
#: (``spoofbench.runner.CURVE_FIGURES``): a run folder may hold them too.
CURVE_FILES: tuple[str, ...] = tuple(
    f"curve{part}.{ext}" for part in ("", "-detection", "-offset") for ext in ("png", "csv")
)

#: Prefix of the last line of table.txt, before the run id.
TABLE_ID_PREFIX = "run id: "

#: An empty lock file older than this is a writer that died between creating and filling it.
_EMPTY_LOCK_STALE_S = 5.0


class RunInterrupted(KeyboardInterrupt):  # noqa: N818 (it is a KeyboardInterrupt)
    """Ctrl-C during a run, with what it left: ``published`` tells whether the new run
    folder was already in place (complete) when the interrupt arrived."""

    def __init__(self, folder: Path, published: bool) -> None:
        super().__init__(str(folder))
        self.folder = folder
        self.published = published


def new_run_id() -> str:
    """A fresh id for one execution of a run (two runs of one config get different ids)."""
    return secrets.token_hex(8)


def lock_path(target: Path) -> Path:
    return target.with_name(target.name + ".lock")


# -- signals -----------------------------------------------------------------------------
@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, so a Ctrl-C cannot cut a rename pair
    or a lock's creation in half; the signal is delivered (as ``KeyboardInterrupt``) right
    after. A no-op outside the main thread or where the platform cannot block signals."""
    usable = hasattr(signal, "pthread_sigmask") and (
        threading.current_thread() is threading.main_thread()
    )
    if not usable:
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


# -- the lock ----------------------------------------------------------------------------
def _process_start(pid: int) -> str | None:
    """The kernel's start time of ``pid`` (Linux: /proc/PID/stat field 22), which tells a
    live holder from an unrelated process that reused its pid; None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()
    return fields[19] if len(fields) > 19 else None


def _holder_alive(holder: dict[str, Any]) -> bool:
    """Whether a lock's holder may still be running. A holder on another host is always
    taken to be alive (its pid cannot be checked from here)."""
    if holder.get("host") != socket.gethostname():
        return True
    pid = holder.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    started = holder.get("process_start")
    now = _process_start(pid)
    return started is None or now is None or started == now


def _describe(holder: dict[str, Any]) -> str:
    return f"pid {holder.get('pid')} on {holder.get('host')}, started {holder.get('started')}" + (
        f", writing {holder['purpose']}" if holder.get("purpose") else ""
    )


class RunLock:
    """``<target>.lock``: created exclusively (``O_EXCL``), holding the writer's pid, host
    and start time. A lock whose holder is dead on this host is taken over; any other is
    refused in one line naming its holder."""

    def __init__(self, target: Path, option: str = "--out") -> None:
        self.target = target
        self.path = lock_path(target)
        self.option = option
        self.token = secrets.token_hex(8)
        self.held = False

    def acquire(self) -> None:
        pid = os.getpid()
        content = json.dumps(
            {
                "pid": pid,
                "host": socket.gethostname(),
                "started": datetime.now(UTC).isoformat(timespec="seconds"),
                "process_start": _process_start(pid),
                "token": self.token,
            }
        ).encode()
        deadline = time.monotonic() + 2 * _EMPTY_LOCK_STALE_S
        while True:
            with signals_deferred():
                try:
                    fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
                except FileExistsError:
                    fd = None
                except OSError as exc:
                    raise ConfigError(
                        f"{self.option} {self.target}: cannot write there ({exc.strerror}); "
                        "choose a writable folder"
                    ) from None
                if fd is not None:
                    try:
                        os.write(fd, content)
                    finally:
                        os.close(fd)
                    self.held = True
                    return
            raw = _read(self.path)
            if raw is None:
                continue  # released meanwhile: try again
            holder = _parse(raw)
            if holder is None:
                age = _age(self.path)
                if age is not None and age < _EMPTY_LOCK_STALE_S and time.monotonic() < deadline:
                    time.sleep(0.05)  # a writer between creating and filling it
                    continue
            elif _holder_alive(holder):
                raise ConfigError(
                    f"{self.option} {self.target}: another spoofbench run is writing this "
                    f"folder ({_describe(holder)}); wait for it, or give another {self.option} "
                    f"(if that process is gone, delete {self.path})"
                )
            self._take_over(raw)

    def _take_over(self, raw: bytes) -> None:
        """Move a stale lock aside and delete it. Should another writer have replaced it
        meanwhile, its lock is put back (the next attempt then names it)."""
        aside = self.path.with_name(f"{self.path.name}.stale-{os.getpid()}-{secrets.token_hex(4)}")
        with signals_deferred():
            try:
                os.rename(self.path, aside)
            except FileNotFoundError:
                return
            if _read(aside) != raw:
                with suppress(OSError):
                    os.link(aside, self.path)
            aside.unlink(missing_ok=True)

    def release(self) -> None:
        if not self.held:
            return
        with signals_deferred():
            holder = _parse(_read(self.path) or b"")
            if holder is not None and holder.get("token") == self.token:
                self.path.unlink(missing_ok=True)
            self.held = False


def _read(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError:
        return b""


def _parse(raw: bytes) -> dict[str, Any] | None:
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _age(path: Path) -> float | None:
    try:
        return time.time() - path.stat().st_mtime
    except OSError:
        return None


# -- what is in a folder -------------------------------------------------------------------
def is_run_config(path: Path) -> bool:
    """Whether ``path`` is a run's config.json (a JSON table with an ``options`` table)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(data, dict) and isinstance(data.get("options"), dict)


def check_target(target: Path, option: str = "--out") -> None:
    """Refuse, in one line, a target that a run must not replace: a file, a folder holding
    anything but a run's files, or the working folder (or one holding it)."""
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{option} {target}: is a file, not a folder; give a folder path")
    if target.is_dir():
        entries = sorted(p.name for p in target.iterdir())
        foreign = [n for n in entries if n not in RUN_FILES + CURVE_FILES]
        if foreign:
            shown = ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
            raise ConfigError(
                f"{option} {target}: holds files that are not a spoofbench run ({shown}); "
                "a run replaces its folder whole, so give a new or empty folder"
            )
        if entries and not is_run_config(target / "config.json"):
            raise ConfigError(
                f"{option} {target}: holds {', '.join(entries)} but no run's config.json, so "
                "it is not a spoofbench run folder; give a new or empty folder"
            )
    cwd = Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise ConfigError(
            f"{option} {target}: is the working folder or holds it; a run replaces its "
            f"folder whole, so give a folder below it (e.g. {option} {target / 'run'})"
        )


_LEFTOVER = r"\.(tmp|old)-\d+-[0-9a-f]+"


def leftovers(target: Path) -> list[Path]:
    """Temporary and set-aside folders of earlier writers of ``target``, and locks moved
    aside while being taken over."""
    pattern = re.compile(re.escape(target.name) + rf"(?:{_LEFTOVER}|\.lock\.stale-\d+-[0-9a-f]+)$")
    try:
        return sorted(p for p in target.parent.iterdir() if pattern.fullmatch(p.name))
    except OSError:
        return []


def recover(target: Path) -> list[str]:
    """Tidy what dead writers of ``target`` left (call it holding the lock, so none of it
    belongs to a live writer). A swap cut between its two renames left no folder at the
    target and the previous result in ``.old-…``: that result is put back. Every other
    leftover is deleted. Returns one line per thing done."""
    done: list[str] = []
    found = leftovers(target)
    olds = [p for p in found if ".old-" in p.name[len(target.name) :]]
    if not target.exists() and olds:
        back = max(olds, key=lambda p: p.stat().st_mtime)
        os.rename(back, target)
        found.remove(back)
        done.append(f"restored {target} from {back.name}")
    for path in found:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        done.append(f"deleted {path.name}")
    return done


# -- writing a run folder --------------------------------------------------------------------
class RunFolderWriter:
    """Holds ``target``'s lock from entry to exit; :meth:`publish` yields a fresh temporary
    folder to fill and renames it onto the target only once the block completes.

    On entry (before any work): the target is checked (:func:`check_target`), locked, and
    left-overs of dead writers are tidied (:func:`recover`). On any exception nothing that
    looks like a result is left: the temporary folder is deleted and the previous result
    (if any) is untouched. A Ctrl-C in the block leaves as :class:`RunInterrupted`, which
    says whether the new folder was already in place.
    """

    def __init__(self, target: str | Path, option: str = "--out") -> None:
        self.shown = Path(target)
        self.target = Path(target).expanduser().resolve()
        self.option = option
        self.lock = RunLock(self.target, option)
        self.run_id = new_run_id()
        self.published = False

    def __enter__(self) -> RunFolderWriter:
        check_target(self.target, self.option)
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(
                f"{self.option} {self.target}: cannot write there ({exc.strerror}); choose a "
                "writable folder"
            ) from None
        try:
            self.lock.acquire()
            recover(self.target)
            check_target(self.target, self.option)  # as recovered
        except BaseException:
            self.lock.release()
            raise
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.lock.release()
        if isinstance(exc, KeyboardInterrupt) and not isinstance(exc, RunInterrupted):
            raise RunInterrupted(self.shown, self.published) from None

    @contextmanager
    def publish(self) -> Iterator[Path]:
        """Yield an empty temporary folder beside the target; when the block ends without
        an exception, put it in place of the target (the previous result moved aside,
        then deleted)."""
        tag = f"{os.getpid()}-{secrets.token_hex(4)}"
        tmp = self.target.with_name(f"{self.target.name}.tmp-{tag}")
        try:
            with signals_deferred():
                tmp.mkdir()
            yield tmp
            with signals_deferred():
                self._swap(tmp, self.target.with_name(f"{self.target.name}.old-{tag}"))
        except BaseException:
            with signals_deferred():
                shutil.rmtree(tmp, ignore_errors=True)
            raise

    def _swap(self, tmp: Path, old: Path) -> None:
        """The only moment the target changes: two renames (the previous folder aside, the
        new one in) and the deletion of the previous folder, with signals held."""
        if self.target.exists():
            os.rename(self.target, old)
            os.rename(tmp, self.target)
            self.published = True
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, self.target)
            self.published = True


# -- reading a run folder back ---------------------------------------------------------------
def gzip_name(path: Path) -> str | None:
    """The file name recorded in a gzip file's header (FNAME), or None."""
    with open(path, "rb") as f:
        head = f.read(10)
        if len(head) < 10 or head[:2] != b"\x1f\x8b":
            return None
        flags = head[3]
        if flags & 0x04:  # FEXTRA
            size = int.from_bytes(f.read(2), "little")
            f.read(size)
        if not flags & 0x08:  # FNAME
            return None
        name = bytearray()
        while (byte := f.read(1)) not in (b"", b"\x00"):
            name += byte
    return name.decode("latin-1")


def scores_header_name(run_id: str) -> str:
    """The name scores.csv.gz's gzip header records: it carries the run id."""
    return f"scores-{run_id}.csv"


def run_ids(folder: Path) -> dict[str, str | None]:
    """The run id each file of a run folder records (None where a file lacks one)."""
    ids: dict[str, str | None] = {}
    for name in ("config.json", "metrics.json"):
        try:
            data = json.loads((folder / name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = None
        ids[name] = data.get("run_id") if isinstance(data, dict) else None
    try:
        last = (folder / "table.txt").read_text(encoding="utf-8").rstrip("\n").rsplit("\n", 1)[-1]
    except OSError:
        last = ""
    ids["table.txt"] = last[len(TABLE_ID_PREFIX) :] if last.startswith(TABLE_ID_PREFIX) else None
    try:
        header = gzip_name(folder / "scores.csv.gz")
    except OSError:
        header = None
    match = re.fullmatch(r"scores-(.+)\.csv", header or "")
    ids["scores.csv.gz"] = match.group(1) if match else None
    return ids
