"""Helpers for the AV-GPS tests: where the real CSVs are, a loopback server, file builders.

The CSVs are never part of the repository: the tests read them from
``../shared/data/av-gps`` (relative to the repository root) or ``$SPOOFBENCH_AVGPS_DIR``,
and skip with a reason when they are absent.
"""

from __future__ import annotations

import functools
import hashlib
import http.server
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
AVGPS_DIR = Path(os.environ.get("SPOOFBENCH_AVGPS_DIR", REPO.parent / "shared" / "data" / "av-gps"))
D2 = AVGPS_DIR / "AV-GPS-Dataset-2.csv"
D3 = AVGPS_DIR / "AV-GPS-Dataset-3.csv"
#: Git blob ids, written out independently of the code (docs/avgps.md, 'Download').
BLOB = {
    "1": "a6662ac62caa82e122e11467e3bbee932115734b",
    "d1-normal": "d540df5fe790af80b4a2b50ab9a55e568eca89ce",
    "2": "93d9d0a084b75bcd967135301993bd6f0307af1d",
    "3": "612aebf07e3d170cb26e7a58c806282683087b4c",
}

needs_data = pytest.mark.skipif(
    not (D2.is_file() and D3.is_file()),
    reason=f"AV-GPS Datasets 2 and 3 are not in {AVGPS_DIR}; set $SPOOFBENCH_AVGPS_DIR to "
    "a folder holding AV-GPS-Dataset-2.csv and AV-GPS-Dataset-3.csv",
)


def git_blob(data: bytes) -> str:
    """Git's blob id, written out here independently of the code under test."""
    return hashlib.sha1(b"blob " + str(len(data)).encode() + b"\0" + data).hexdigest()


def flip_byte(data: bytes, at: int) -> bytes:
    """The same bytes with one digit changed (still valid UTF-8 and CSV)."""
    i = next(k for k in range(at, len(data)) if chr(data[k]).isdigit())
    return data[:i] + (b"1" if data[i : i + 1] != b"1" else b"2") + data[i + 1 :]


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (base signature)
        pass


class _HalfHandler(_QuietHandler):
    """Announces the whole file, sends half of it, then hangs up (a broken download)."""

    def do_GET(self) -> None:  # noqa: N802 (http.server naming)
        path = Path(self.translate_path(self.path))
        if not path.is_file():
            self.send_error(404)
            return
        data = path.read_bytes()
        self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data[: len(data) // 2])
        self.close_connection = True


@contextmanager
def serve(directory: Path, *, half: bool = False) -> Iterator[str]:
    """Serve ``directory`` over HTTP on 127.0.0.1 in a thread; yields the base URL."""
    handler = functools.partial(_HalfHandler if half else _QuietHandler, directory=str(directory))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def csv_lines(path: Path) -> list[str]:
    """The lines of a real AV-GPS file (without line breaks), header first."""
    return path.read_text(encoding="utf-8").splitlines()


def write_csv(path: Path, lines: list[str]) -> Path:
    """Write lines as an upstream-style CSV (CRLF line breaks, final line break)."""
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("utf-8"))
    return path


def set_field(line: str, header: str, column: str, value: str) -> str:
    """Replace one field of a CSV line (the AV-GPS files have no quoted fields)."""
    fields = line.split(",")
    fields[header.split(",").index(column)] = value
    return ",".join(fields)
