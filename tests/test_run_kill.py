"""A real ``spoofbench run`` killed (SIGKILL) and interrupted (SIGINT) at random points, 10
times over one run folder: it always holds one complete run, old or new, nothing left
blocks the next run, and a rerun gives byte-identical metrics (issue 11, item 8)."""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from spoofbench.atomic import RUN_FILES, dumps_json, leftovers, lock_path, run_ids

#: Fields of metrics.json that differ between two executions of one config by design.
PER_EXECUTION = ("run_id", "timings_s")


class Run:
    """One ``spoofbench run`` process in its own session (a Ctrl-C at a terminal signals
    the whole process group, workers included), its stderr read as it comes."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "spoofbench.cli", *args],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.lines: list[tuple[float, str]] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.monotonic() - self.started, line.rstrip("\n")))

    def signal_at(self, delay: float, sig: int) -> bool:
        """Send ``sig`` to the process group ``delay`` s after the start, unless it has
        ended by then; True if it was sent."""
        try:
            self.proc.wait(timeout=max(0.0, delay - (time.monotonic() - self.started)))
            return False
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, sig)
            return True

    def finish(self) -> int:
        try:
            rc = self.proc.wait(timeout=60)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.reader.join(timeout=10)
        if self.proc.poll() is not None:  # reap the rest of the group
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        return rc

    @property
    def stderr(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def seen(self, start: str) -> float | None:
        return next((t for t, line in self.lines if line.startswith(start)), None)


def _one_run(folder: Path) -> str:
    """The run id the folder holds: exactly a run's four files, each from that run."""
    assert sorted(p.name for p in folder.iterdir()) == sorted(RUN_FILES)
    ids = run_ids(folder)
    assert len(set(ids.values())) == 1 and None not in ids.values(), ids
    return next(iter(ids.values()))


def _measured(folder: Path) -> bytes:
    data = json.loads((folder / "metrics.json").read_text())
    return dumps_json({k: v for k, v in data.items() if k not in PER_EXECUTION}).encode()


@pytest.mark.alone  # the signals' moments follow a measured run: no other test beside it
@pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")
@pytest.mark.usefixtures("interruptible")
def test_killed_and_interrupted_runs_leave_one_complete_result(tmp_path, highway_short, cache_dir):
    out = tmp_path / "run"
    args = ["run", "--env", str(highway_short), "--episodes", "4", "--calibration-hours", "0.1"]
    args += ["--detector", "cusum", "--detector", "nis", "--no-progress", "--out", str(out)]
    env = {**os.environ, "SPOOFBENCH_CACHE": str(cache_dir)}
    env.pop("SPOOFBENCH_DEBUG", None)

    first = Run(args, env)  # also warms the cache (its time is not counted below)
    assert first.finish() == 0, first.stderr
    timed = Run(args, env)  # warm: how long a run and its phases take
    assert timed.finish() == 0, timed.stderr
    total = time.monotonic() - timed.started
    writing = timed.seen("writing the run folder")
    assert writing is not None, timed.stderr
    reference = _measured(out)
    current = _one_run(out)

    # 10 trials, SIGKILL and SIGINT alternating, each at a seeded random moment: 7 spread
    # over start-up and the work, 3 over the write phase and the end of the run.
    rng = random.Random(11)
    delays = [writing * (i + rng.random()) / 7 for i in range(7)]
    delays += [writing + (total - writing + 0.3) * (i + rng.random()) / 3 for i in range(3)]
    rng.shuffle(delays)
    seen_ids = {current}
    outcomes = []
    for trial, delay in enumerate(delays):
        sig = (signal.SIGKILL, signal.SIGINT)[trial % 2]
        run = Run(args, env)
        sent = run.signal_at(delay, sig)
        rc = run.finish()
        what = f"trial {trial}: {sig.name} at {delay:.2f} s (sent: {sent}), rc {rc}: {run.stderr}"
        assert "another spoofbench run is writing" not in run.stderr, what  # nothing blocks
        assert "finished work is kept" not in run.stderr, what
        held, before = _one_run(out), current
        if held != current:  # the new run, complete, replaced the old one
            assert held not in seen_ids, what
            seen_ids.add(held)
            current = held
        if not sent or rc == 0:  # ended before the signal, or as it came: complete
            assert rc == 0 and held != before, what
        elif sig == signal.SIGINT:
            assert rc in (130, -signal.SIGINT), what
            # what the command says it left is what it left
            if "the run was not written" in run.stderr:
                assert held == before, what
            if "after the run was complete" in run.stderr:
                assert held != before, what
            # Ctrl-C leaves nothing of its own: no temporary or set-aside folder, no lock
            # (what an earlier SIGKILL left stays until a later run gets that far)
            assert not any(f"-{run.proc.pid}-" in p.name for p in leftovers(out)), what
            lock = lock_path(out)
            assert not lock.exists() or json.loads(lock.read_text())["pid"] != run.proc.pid
        else:
            assert rc == -signal.SIGKILL, what
        outcomes.append((sig.name, round(delay, 2), sent, held != before, rc))

    # the next run completes over whatever the last kill left, and leaves nothing beside
    rerun = Run(args, env)
    assert rerun.finish() == 0, rerun.stderr
    assert leftovers(out) == [] and not lock_path(out).exists()
    assert _one_run(out) not in seen_ids
    # byte-identical metrics.json, apart from the run id and the timings (PER_EXECUTION)
    assert _measured(out) == reference
    # the trials cut real work: most were signalled before they ended, each signal at least
    # once before the write phase (delays follow the measured run, so a slower machine
    # still cuts most of them)
    cut = [o for o in outcomes if o[2]]
    assert len(cut) >= 6 and {o[0] for o in cut if o[1] < writing} == {"SIGKILL", "SIGINT"}, (
        total,
        writing,
        outcomes,
    )
