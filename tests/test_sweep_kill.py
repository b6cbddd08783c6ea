"""A real ``spoofbench sweep`` (local worker processes) SIGKILLed part-way resumes with no
lost and no duplicated cell: after the rerun its cell files are byte for byte those of a
sweep that was never interrupted, and the killed sweep's workers did not outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sweep_support import tiny_table, write_suite

REPO = Path(__file__).resolve().parents[1]


def _command(suite: Path, out: Path, cache_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-c",
        "import sys; from spoofbench.cli import main; sys.exit(main(sys.argv[1:]))",
        "sweep",
        "--suite",
        str(suite),
        "--out",
        str(out),
        "--cache-dir",
        str(cache_dir),
        "--workers",
        "2",
        "--no-progress",
        "--no-figures",
    ]


def _cells(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (out / "cells").glob("*.json")}


def _in_session(sid: int) -> list[int]:
    """Processes still alive in session ``sid`` (the killed sweep's workers, if any)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields[3]: the session id
            alive.append(int(stat.parent.name))
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux's /proc")
def test_a_sigkilled_sweep_resumes_to_the_uninterrupted_cells(tmp_path, highway_short, cache_dir):
    table = tiny_table(highway_short, episodes=3, detectors=["cusum", "residual", "nis"])
    table["attacks"].append({"attack": "drift", "rates": [0.05, 0.2]})
    suite = write_suite(tmp_path, "killme", table)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    whole = tmp_path / "whole"
    subprocess.run(
        _command(suite, whole, cache_dir), env=env, check=True, capture_output=True, timeout=600
    )
    reference = _cells(whole)
    assert len(reference) == 2 * 2 * 2 * 3  # attacks x rates x velocities x detectors

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _command(suite, killed, cache_dir),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if (killed / "cells").is_dir() and any((killed / "cells").glob("*.json")):
            break
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)  # the sweep alone: its workers must follow it
    proc.wait(timeout=30)
    partial = _cells(killed)
    assert 0 < len(partial) < len(reference), f"killed after {len(partial)} cells"
    for name, data in partial.items():  # what was written is whole and right
        assert data == reference[name]
    for _ in range(100):
        if not _in_session(proc.pid):
            break
        time.sleep(0.05)
    assert _in_session(proc.pid) == [], "the killed sweep's workers outlived it"

    rerun = subprocess.run(
        _command(suite, killed, cache_dir), env=env, capture_output=True, text=True, timeout=600
    )
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(reference) - len(partial)} cell(s) computed, {len(partial)} reused" in (
        rerun.stdout
    )
    assert _cells(killed) == reference
    assert not list((killed / "cells").glob(".*")) and not Path(f"{killed}.lock").exists()
