"""The hostile-input table (issue 11, item 7): every case a hostile user tries, and its outcome.

    python benchmarks/hostile_inputs.py --out docs/hostile-inputs.md

runs each case as a real ``spoofbench`` subprocess (or a library call) in its own temp
folder, with one warm trajectory cache shared by all, and writes the markdown table of
docs/hostile-inputs.md: the case, the command or input, the expected behaviour, the
observed outcome (exit status and the error line, or "result"), the verdict and whether
an earlier result was lost. Before the cases run, a baseline run is written into the
workspace's ``results/runs/``; after every case the script checks that folder is intact,
and cases that write into an existing run folder check it holds the complete old result
or the complete new one, never a mix.

``CASES`` lists every case id; ``ISSUE_11`` maps each bullet of issue 11 to the cases that
cover it (tests/test_hostile_table.py holds both to the committed page). Failures are
expected while the fixes land: the table is a measurement, not a test.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from spoofbench import atomic  # noqa: E402

CLI = str(Path(sys.executable).parent / "spoofbench")
RUN_FILES = ("config.json", "metrics.json", "table.txt", "scores.csv.gz")
AVGPS_DIR = Path(os.environ.get("SPOOFBENCH_AVGPS_DIR", REPO.parent / "shared" / "data"))


# -- running things ---------------------------------------------------------------------------


@dataclass
class Proc:
    """What one subprocess did."""

    rc: int | None
    stdout: str
    stderr: str
    seconds: float
    hung: bool = False

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr

    @property
    def line(self) -> str:
        """The line that says what happened: the error line, else the first of stderr.

        Progress lines ("building …") and Python warnings (and the source line a warning
        quotes) are skipped; a traceback is shown by its last line."""
        lines = [ln.strip() for ln in self.stderr.splitlines() if ln.strip()]
        if self.traceback:
            return f"Traceback … {lines[-1]}" if lines else "Traceback"
        for ln in lines:
            if re.search(r"error|refus|interrupt|timed out|failed|lock", ln, re.I):
                return ln
        noise = re.compile(r"^(building |\S+\.py:\d+: \w*Warning|warnings\.warn|cal = |  )")
        kept = [ln for ln in lines if not noise.match(ln)]
        return kept[0] if kept else ""

    def summary(self) -> str:
        if self.hung:
            return f"hung: killed after {self.seconds:.0f} s"
        status = "killed" if self.rc is not None and self.rc < 0 else f"exit {self.rc}"
        if self.rc == 0 and not self.traceback:
            return f"{status}: result" + (f" ({self.line})" if self.line else "")
        return f"{status}: {self.line}" if self.line else status


@dataclass
class Ctx:
    """The shared workspace: a warm cache, a short scenario, a baseline run folder."""

    root: Path
    cache: Path
    spec: Path
    baseline: Path  # results/runs/<name> inside ``workspace``
    workspace: Path
    snapshot: dict[str, Any] = field(default_factory=dict)

    def env(self, **extra: str) -> dict[str, str]:
        env = {**os.environ, "SPOOFBENCH_CACHE": str(self.cache), "PYTHONWARNINGS": "ignore"}
        env.pop("SPOOFBENCH_DEBUG", None)
        env.update(extra)
        return env


def cli(
    ctx: Ctx,
    args: list[str],
    cwd: Path,
    *,
    timeout: float = 90,
    env: dict[str, str] | None = None,
    signal_after: tuple[float, int] | None = None,
    signal_when: tuple[Callable[[], bool], float, int] | None = None,
) -> Proc:
    """Run ``spoofbench ARGS`` in ``cwd``; optionally send a signal after some seconds, or
    ``offset`` seconds after ``ready()`` first holds (e.g. once the run starts writing)."""
    start = time.monotonic()
    proc = subprocess.Popen(
        [CLI, *args],
        cwd=cwd,
        env=env or ctx.env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    if signal_after is not None:
        delay, sig = signal_after
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
    if signal_when is not None:
        ready, offset, sig = signal_when
        while proc.poll() is None and time.monotonic() - start < timeout and not ready():
            time.sleep(0.005)
        time.sleep(offset)
        if proc.poll() is None:
            proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
        hung = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        hung = True
    return Proc(proc.returncode, out, err, time.monotonic() - start, hung)


#: The small run every case builds on: two episodes of a 20 s highway, one detector.
def base_args(ctx: Ctx, *extra: str, detectors: tuple[str, ...] = ("cusum",)) -> list[str]:
    args = ["run", "--env", str(ctx.spec), "--episodes", "2", "--calibration-hours", "0.02"]
    for d in detectors:
        args += ["--detector", d]
    return [*args, "--no-progress", *extra]


def python_call(ctx: Ctx, code: str, cwd: Path, timeout: float = 90) -> Proc:
    """A library call in a fresh interpreter: prints RESULT or the one-line error."""
    script = textwrap.dedent(
        """
        import sys, warnings
        warnings.simplefilter("ignore")
        from spoofbench.errors import SpoofbenchError
        try:
        {body}
        except SpoofbenchError as exc:
            print(f"{{type(exc).__name__}}: {{exc}}", file=sys.stderr)
            sys.exit(2)
        print("RESULT")
        """
    ).format(body=textwrap.indent(textwrap.dedent(code), "    "))
    path = cwd / "call.py"
    path.write_text(script)
    start = time.monotonic()
    try:
        done = subprocess.run(
            [sys.executable, str(path)],
            cwd=cwd,
            env=ctx.env(),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired as exc:
        return Proc(None, "", str(exc.stderr or ""), time.monotonic() - start, hung=True)
    return Proc(done.returncode, done.stdout, done.stderr, time.monotonic() - start)


# -- run folders: intact, old, new or mixed --------------------------------------------------


def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def snapshot(folder: Path) -> dict[str, str | None]:
    return {name: _digest(folder / name) for name in RUN_FILES}


def _result_json(folder: Path) -> Any:
    """metrics.json without what legitimately differs between equal runs (timings)."""
    try:
        data = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    data.pop("timings_s", None)
    data.pop("folder", None)
    for det in data.get("detectors", []):
        det.pop("step", None)
    return data


def folder_state(folder: Path, old: dict[str, str | None], old_result: Any) -> str:
    """'intact', 'replaced' (a complete new result), 'absent', or 'MIXED/INCOMPLETE: …'."""
    now = snapshot(folder)
    if now == old:
        return "intact"
    missing = [n for n, d in now.items() if d is None]
    if len(missing) == len(RUN_FILES):
        return "absent"
    if missing:
        return f"INCOMPLETE: {', '.join(missing)} missing"
    same = [n for n in RUN_FILES if now[n] == old[n]]
    if same and "config.json" not in same:
        return f"MIXED: new config.json with the old {', '.join(same)}"
    if "config.json" in same and _result_json(folder) != old_result:
        return "MIXED: old config.json with new metrics"
    return "replaced"


# -- the cases ---------------------------------------------------------------------------------


@dataclass
class Outcome:
    observed: str
    ok: bool
    lost: str = "no"


@dataclass
class Case:
    id: str
    title: str
    command: str
    expect: str
    run: Callable[[Ctx, Path], Outcome]
    serial: bool = False  # timing-sensitive: run alone, after the parallel cases


CASES: list[Case] = []


def case(id: str, title: str, command: str, expect: str, *, serial: bool = False) -> Callable:
    def register(fn: Callable[[Ctx, Path], Outcome]) -> Callable[[Ctx, Path], Outcome]:
        CASES.append(Case(id, title, command, expect, fn, serial))
        return fn

    return register


def one_line(p: Proc, needle: str | None = None, codes: tuple[int, ...] = (1, 2)) -> bool:
    """A refused input: a non-zero exit, one error line, no traceback, naming ``needle``."""
    if p.hung or p.traceback or p.rc not in codes:
        return False
    return needle is None or needle.lower() in p.line.lower()


def refused(p: Proc, needle: str | None = None, codes: tuple[int, ...] = (1, 2)) -> Outcome:
    return Outcome(p.summary(), one_line(p, needle, codes))


def result(p: Proc) -> Outcome:
    return Outcome(p.summary(), p.rc == 0 and not p.traceback and not p.hung)


# Bad run options: each is refused in one line that names the option.
BAD_OPTIONS: list[tuple[str, list[str], str]] = [
    ("episodes-zero", ["--episodes", "0"], "--episodes"),
    ("episodes-negative", ["--episodes", "-3"], "--episodes"),
    ("episodes-text", ["--episodes", "many"], "--episodes"),
    ("episodes-huge", ["--episodes", "1000000000"], "--episodes"),
    ("seed-negative", ["--seed", "-1"], "--seed"),
    ("seed-text", ["--seed", "abc"], "--seed"),
    ("seed-huge", ["--seed", str(2**70)], "?--seed"),
    ("workers-zero", ["--workers", "0"], "--workers"),
    ("workers-negative", ["--workers", "-2"], "--workers"),
    ("workers-huge", ["--workers", "100000"], "?--workers"),
    ("target-far-zero", ["--target-far", "0"], "--target-far"),
    ("target-far-nan", ["--target-far", "nan"], "--target-far"),
    ("target-far-inf", ["--target-far", "inf"], "--target-far"),
    ("calibration-hours-zero", ["--calibration-hours", "0"], "--calibration-hours"),
    ("calibration-hours-nan", ["--calibration-hours", "nan"], "--calibration-hours"),
    ("calibration-hours-huge", ["--calibration-hours", "1e7"], "--calibration-hours"),
    ("rate-zero", ["--rate", "0"], "rate"),
    ("rate-negative", ["--rate", "-1"], "rate"),
    ("rate-nan", ["--rate", "nan"], "rate"),
    ("rate-inf", ["--rate", "inf"], "rate"),
    ("rate-text", ["--rate", "fast"], "rate"),
    ("rate-huge", ["--rate", "1e300"], "rate"),
    ("onset-negative", ["--onset", "-5"], "onset"),
    ("onset-range-reversed", ["--onset", "20,10"], "onset"),
    ("onset-range-text", ["--onset", "a,b"], "onset"),
    ("onset-after-episode", ["--onset", "1000"], "onset"),
    ("onset-fraction-one", ["--onset-fraction", "1.0"], "onset"),
    ("onset-fraction-negative", ["--onset-fraction", "-0.1"], "onset"),
    ("onset-both", ["--onset", "5", "--onset-fraction", "0.3"], "onset"),
    ("direction-unknown", ["--direction", "up"], "direction"),
    ("bearing-implies-direction", ["--bearing", "45"], "+"),
    ("bearing-nan", ["--direction", "bearing", "--bearing", "nan"], "bearing"),
    ("cap-negative", ["--cap", "-1"], "cap"),
    ("duration-zero", ["--duration", "0"], "duration"),
    ("duration-no-frame", ["--onset", "10.05", "--duration", "0.01"], "frame"),
    ("quality-unknown", ["--quality", "perfect"], "--quality"),
    ("velocity-unknown", ["--velocity", "fake"], "--velocity"),
    ("threshold-unknown", ["--threshold", "magic"], "--threshold"),
    ("profile-unknown", ["--profile", "military"], "profile"),
    ("env-unknown", ["--env", "moon"], "moon"),
    ("env-missing-file", ["--env", "nowhere/spec.toml"], "spec.toml"),
    ("attack-unknown", ["--attack", "laser"], "laser"),
    ("attack-missing-file", ["--attack", "nowhere/preset.toml"], "preset.toml"),
    ("detector-unknown", ["--detector", "telepathy"], "telepathy"),
    ("param-unknown-key", ["--param", "cusum.nosuch=1"], "nosuch"),
    ("param-wrong-type", ["--param", "cusum.k=abc"], "cusum"),
    ("param-no-dot", ["--param", "k=0.3"], "--param"),
    ("param-unknown-detector", ["--param", "ghost.k=1"], "ghost"),
    ("param-nan", ["--param", "cusum.k=NaN"], "cusum"),
    ("plugin-missing-file", ["--plugin", "nowhere.py"], "nowhere.py"),
    ("plugin-missing-module", ["--plugin", "no_such_module_xyz"], "no_such_module_xyz"),
    ("config-missing", ["--config", "nowhere/config.json"], "config.json"),
]


def _bad_option(flag_args: list[str], needle: str) -> Callable[[Ctx, Path], Outcome]:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        args = base_args(ctx, *flag_args)
        if "--detector" in flag_args:  # replace the default detector, not add to it
            args = [a for a in base_args(ctx, detectors=()) if a != "--no-progress"]
            args += [*flag_args, "--no-progress"]
        p = cli(ctx, [*args, "--out", str(tmp / "run")], tmp, timeout=60)
        if needle == "+":  # documented as accepted
            return result(p)
        if needle.startswith("?"):  # refused, or run within a stated limit
            return Outcome(p.summary(), one_line(p, needle[1:]) or result(p).ok)
        return refused(p, needle)

    return run


def _option_expect(needle: str) -> str:
    if needle == "+":
        return "accepted (documented: --bearing implies --direction bearing)"
    if needle.startswith("?"):
        return f"refused in one line naming {needle[1:]}, or run within a stated limit"
    return f"refused in one line naming {needle}"


for _id, _args, _needle in BAD_OPTIONS:
    case(
        f"option-{_id}",
        f"run {' '.join(_args)}",
        f"spoofbench run … {' '.join(_args)}",
        _option_expect(_needle),
    )(_bad_option(_args, _needle))


# -- broken files ---------------------------------------------------------------------------

SPEC_DAMAGE: list[tuple[str, str, bytes | None, str]] = [
    ("scenario-not-utf8", "scenario TOML that is not UTF-8", b"duration_s = 20 # \xff\xfe\n", ""),
    ("scenario-syntax", "scenario TOML with a syntax error", b"duration_s = = 20\n", ""),
    ("scenario-empty", "empty scenario TOML", b"", ""),
    ("scenario-unknown-key", "scenario TOML with an unknown key", b"wheels = 4\n", "wheels"),
    ("scenario-negative-duration", "scenario with duration_s = -5", None, "duration_s"),
    ("scenario-folder", "a folder named spec.toml", None, "folder"),
]


def _spec_case(kind: str, payload: bytes | None, needle: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        path = tmp / "spec.toml"
        text = ctx.spec.read_bytes()
        if kind == "scenario-folder":
            path.mkdir()
        elif kind == "scenario-negative-duration":
            path.write_bytes(re.sub(rb"(?m)^duration_s\s*=.*$", b"duration_s = -5", text))
        elif kind in ("scenario-empty",):
            path.write_bytes(b"")
        elif kind == "scenario-unknown-key":
            path.write_bytes(payload + text)
        else:
            path.write_bytes(text + payload)
        args = ["run", "--env", str(path), "--episodes", "2", "--calibration-hours", "0.02"]
        return refused(cli(ctx, [*args, "--detector", "cusum"], tmp), needle or "spec.toml")

    return run


for _id, _title, _payload, _needle in SPEC_DAMAGE:
    case(
        f"file-{_id}",
        _title,
        "spoofbench run --env spec.toml",
        "one line naming the file",
    )(_spec_case(_id, _payload, _needle))

PRESET_DAMAGE: list[tuple[str, str, str]] = [
    ("preset-not-utf8", "attack preset that is not UTF-8", 'family = "ramp"\nrate = 0.5 # \xff\n'),
    ("preset-syntax", "attack preset with a syntax error", 'family = "ramp\n'),
    ("preset-no-family", "attack preset without family", "rate = 0.5\nonset_fraction = 0.3\n"),
    ("preset-unknown-family", "attack preset of an unknown family", 'family = "laser"\n'),
    (
        "preset-unknown-key",
        "attack preset with an unknown key",
        'family = "ramp"\nrate = 0.5\nonset_fraction = 0.3\nwobble = 2\n',
    ),
    (
        "preset-rate-string",
        'attack preset with rate = "fast"',
        'family = "ramp"\nrate = "fast"\nonset_fraction = 0.3\n',
    ),
    (
        "preset-retired-option",
        "attack preset with the retired consistent_velocity",
        'family = "ramp"\nrate = 0.5\nonset_fraction = 0.3\nconsistent_velocity = true\n',
    ),
]


def _preset_case(text: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        path = tmp / "preset.toml"
        data = text.encode("utf-8")
        if "\xff" in text:
            data = text.replace("\xff", "").encode("utf-8").replace(b"# ", b"# \xff")
        path.write_bytes(data)
        return refused(cli(ctx, base_args(ctx, "--attack", str(path)), tmp), "preset.toml")

    return run


for _id, _title, _text in PRESET_DAMAGE:
    case(
        f"file-{_id}",
        _title,
        "spoofbench run --attack preset.toml",
        "one line naming the file",
    )(_preset_case(_text))


@case(
    "file-config-broken-json",
    "--config at a file that is not JSON",
    "spoofbench run --config config.json",
    "one line naming the file",
)
def _config_broken(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "config.json").write_text("{not json")
    return refused(cli(ctx, ["run", "--config", str(tmp / "config.json")], tmp), "config.json")


@case(
    "file-config-foreign-json",
    "--config at valid JSON that is not a run's config",
    "spoofbench run --config config.json",
    "one line naming the file",
)
def _config_foreign(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "config.json").write_text('{"name": "my package", "version": 3}')
    return refused(cli(ctx, ["run", "--config", str(tmp / "config.json")], tmp), "config.json")


@case(
    "file-cache-dir-is-file",
    "--cache-dir at a file",
    "spoofbench run --cache-dir FILE",
    "one line naming the cache folder",
)
def _cache_is_file(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "cache").write_text("not a folder")
    p = cli(ctx, base_args(ctx, "--cache-dir", str(tmp / "cache")), tmp)
    return refused(p, "cache")


@case(
    "file-folder-at-cache-file",
    "a folder where a trajectory cache file belongs",
    "spoofbench run --cache-dir C (C/trajectories/<file>.npz is a folder)",
    "one line naming the file, or the trajectory rebuilt",
)
def _folder_at_cache(ctx: Ctx, tmp: Path) -> Outcome:
    cache = tmp / "cache"
    shutil.copytree(ctx.cache, cache)
    for f in sorted((cache / "trajectories").glob("*.npz")):
        f.unlink()
        f.mkdir()
    p = cli(ctx, base_args(ctx, "--cache-dir", str(cache), "--out", str(tmp / "run")), tmp)
    ok = (p.rc == 0 and not p.traceback) or one_line(p, "trajector")
    return Outcome(p.summary(), ok)


@case(
    "file-corrupt-cache",
    "every trajectory cache file overwritten with garbage",
    "spoofbench run --cache-dir C (files damaged)",
    "a warning and the trajectories rebuilt; the result",
)
def _corrupt_cache(ctx: Ctx, tmp: Path) -> Outcome:
    cache = tmp / "cache"
    shutil.copytree(ctx.cache, cache)
    for f in (cache / "trajectories").glob("*.npz"):
        f.write_bytes(b"garbage" * 10)
    p = cli(ctx, base_args(ctx, "--cache-dir", str(cache), "--out", str(tmp / "run")), tmp)
    return result(p)


@case(
    "episode-out-existing-folder",
    "episode --out at an existing folder",
    "spoofbench episode --out DIR",
    "one line naming the path",
)
def _episode_out_dir(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "ep").mkdir()
    p = cli(ctx, ["episode", "--env", str(ctx.spec), "--out", str(tmp / "ep")], tmp)
    return refused(p, "ep")


@case(
    "episode-out-missing-parent",
    "episode --out in a folder that does not exist",
    "spoofbench episode --out new/dir/ep.csv",
    "the CSV written (parents made) or one line",
)
def _episode_out_parent(ctx: Ctx, tmp: Path) -> Outcome:
    out = tmp / "new" / "dir" / "ep.csv"
    p = cli(ctx, ["episode", "--env", str(ctx.spec), "--out", str(out)], tmp)
    return Outcome(p.summary(), (p.rc == 0 and out.is_file()) or one_line(p, "ep.csv"))


@case(
    "episode-seed-text",
    "episode --seed abc",
    "spoofbench episode --seed abc --out ep.csv",
    "refused in one line naming --seed",
)
def _episode_seed(ctx: Ctx, tmp: Path) -> Outcome:
    p = cli(ctx, ["episode", "--env", str(ctx.spec), "--seed", "abc", "--out", "ep.csv"], tmp)
    return refused(p, "--seed")


@case(
    "episode-good",
    "a normal episode",
    "spoofbench episode --attack ramp --out ep.csv",
    "the CSV and its .json written",
)
def _episode_good(ctx: Ctx, tmp: Path) -> Outcome:
    p = cli(ctx, ["episode", "--env", str(ctx.spec), "--attack", "ramp", "--out", "ep.csv"], tmp)
    ok = p.rc == 0 and (tmp / "ep.csv").is_file() and (tmp / "ep.csv.json").is_file()
    return Outcome(p.summary(), ok)


# -- AV-GPS files (library and CLI) ---------------------------------------------------------

AVGPS_D3 = AVGPS_DIR / "av-gps" / "AV-GPS-Dataset-3.csv"


def _avgps_lines() -> list[str]:
    return AVGPS_D3.read_text(encoding="utf-8").splitlines()[:41]


def _avgps_write(path: Path, lines: list[str]) -> Path:
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("utf-8"))
    return path


def _avgps_set(lines: list[str], rows: range, column: str, value: str) -> list[str]:
    header = lines[0].split(",")
    out = list(lines)
    for r in rows:
        fields = out[r + 1].split(",")
        fields[header.index(column)] = value
        out[r + 1] = ",".join(fields)
    return out


def _joined(lines: list[str]) -> bytes:
    return ("\r\n".join(lines) + "\r\n").encode("utf-8")


def _edited(edits: list[tuple[range, str, str]]) -> Callable[[list[str]], bytes]:
    """A file builder that sets ``column`` to ``value`` on ``rows``, for each edit."""

    def build(lines: list[str]) -> bytes:
        for rows, column, value in edits:
            lines = _avgps_set(lines, rows, column, value)
        return _joined(lines)

    return build


def _not_utf8(lines: list[str]) -> bytes:
    data = _joined(lines)
    return data[:-40] + b"\xff" + data[-39:]


AVGPS_DAMAGE: dict[str, tuple[str, Callable[[list[str]], bytes]]] = {
    "truncated": ("cut inside the last row", lambda ls: _joined(ls)[:-25]),
    "semicolons": ("split by ';'", lambda ls: _joined(ls).replace(b",", b";")),
    "not-utf8": ("a byte that is not UTF-8", _not_utf8),
    "empty": ("an empty file", lambda ls: b""),
    "header-only": ("only the header", lambda ls: _joined(ls[:1])),
    "latitude-degrees-out": (
        "latitude 123 (out of range)",
        _edited([(range(5, 6), "GPS Latitude", "123")]),
    ),
    "latitude-zero-with-fix": (
        "rows at latitude 0, longitude 0 with a fix (a 3,382 km jump)",
        _edited([(range(10, 13), "GPS Latitude", "0"), (range(10, 13), "GPS Longitude", "0")]),
    ),
    "label-two": ("Data Type = 2", _edited([(range(3, 4), "Data Type", "2")])),
    "clock-garbage": ("Clock Time 99:99:99", _edited([(range(4, 5), "Clock Time", "99:99:99")])),
}


def _avgps_case(kind: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        if not AVGPS_D3.is_file():
            return Outcome(f"skipped: {AVGPS_D3} absent", True)
        path = tmp / "bad.csv"
        path.write_bytes(AVGPS_DAMAGE[kind][1](_avgps_lines()))
        code = f"from spoofbench.datasets.avgps import load_avgps\nep = load_avgps({str(path)!r})"
        if kind == "latitude-zero-with-fix":  # refused, or read as rows without a position
            code += (
                "\nif ep.frame['gnss_valid'].iloc[10:13].any():"
                "\n    raise SystemExit('accepted: rows 10-12 keep a fix at 0, 0')"
            )
            p = python_call(ctx, code, tmp)
            return Outcome(p.summary(), result(p).ok or one_line(p, "bad.csv"))
        return refused(python_call(ctx, code, tmp), "bad.csv")

    return run


for _kind, (_title, _fn) in AVGPS_DAMAGE.items():
    case(
        f"avgps-{_kind}",
        f"AV-GPS CSV: {_title}",
        "load_avgps('bad.csv')",
        "the rows read without a position (a warning), or one line"
        if _kind == "latitude-zero-with-fix"
        else "DataError in one line naming the file",
    )(_avgps_case(_kind))


@case(
    "avgps-eval-bad-dataset",
    "eval av-gps --dataset 9",
    "spoofbench eval av-gps --dataset 9",
    "refused in one line naming the dataset",
)
def _eval_bad_dataset(ctx: Ctx, tmp: Path) -> Outcome:
    p = cli(ctx, ["eval", "av-gps", "--dataset", "9", "--data-dir", str(AVGPS_DIR)], tmp)
    return refused(p, "9")


@case(
    "avgps-eval-missing-dir",
    "eval av-gps with a data folder that holds nothing",
    "spoofbench eval av-gps --data-dir EMPTY",
    "one line saying how to fetch the data",
)
def _eval_missing(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "empty").mkdir()
    p = cli(ctx, ["eval", "av-gps", "--dataset", "3", "--data-dir", str(tmp / "empty")], tmp)
    return refused(p, "fetch")


@case(
    "data-fetch-unknown",
    "data fetch av-gps --only 7",
    "spoofbench data fetch av-gps --only 7",
    "refused in one line naming the dataset",
)
def _fetch_unknown(ctx: Ctx, tmp: Path) -> Outcome:
    p = cli(ctx, ["data", "fetch", "av-gps", "--only", "7", "--data-dir", str(tmp)], tmp)
    return refused(p, "7")


# -- library calls (the documented one-line errors) -----------------------------------------

API_CASES: list[tuple[str, str, str, str]] = [
    (
        "env-reset-episode-text",
        'SpoofEnv.reset(options={"episode": "x"})',
        """
        from spoofbench.env import SpoofEnv
        env = SpoofEnv(scenario=SPEC, seed=0)
        env.reset(options={"episode": "x"})
        """,
        "episode",
    ),
    (
        "env-step-before-reset",
        "SpoofEnv(...).step() before reset",
        """
        from spoofbench.env import SpoofEnv
        import gymnasium
        env = SpoofEnv(scenario=SPEC, seed=0)
        try:
            env.step(None)
        except gymnasium.error.ResetNeeded as exc:  # gymnasium's own contract, one line
            print(f"ResetNeeded: {exc}", file=sys.stderr)
            sys.exit(2)
        """,
        "reset",
    ),
    (
        "env-reset-seed-bool",
        "SpoofEnv.reset(seed=True)",
        """
        from spoofbench.env import SpoofEnv
        env = SpoofEnv(scenario=SPEC, seed=0)
        env.reset(seed=True)
        """,
        "seed",
    ),
    (
        "env-unknown-mode",
        'SpoofEnv(mode="warp")',
        """
        from spoofbench.env import SpoofEnv
        SpoofEnv(scenario=SPEC, seed=0, mode="warp")
        """,
        "mode",
    ),
    (
        "episode-sidecar-broken",
        "Episode.read_csv with a broken .json sidecar",
        """
        import numpy as np, pandas as pd
        from spoofbench.episode import OBS_COLUMNS, Episode
        n = 5
        frame = pd.DataFrame({c: np.zeros(n) for c in OBS_COLUMNS})
        frame["t"] = np.arange(n) * 0.1
        frame["gnss_valid"] = 1; frame["gnss_sats"] = 8; frame["gnss_hdop"] = 1.0
        frame["label"] = 0
        frame.to_csv("ep.csv", index=False)
        open("ep.csv.json", "w").write("{broken")
        Episode.read_csv("ep.csv")
        """,
        "ep.csv",
    ),
    (
        "episode-degrees-heading",
        "an Episode with the heading in degrees",
        """
        import numpy as np, pandas as pd
        from spoofbench.episode import OBS_COLUMNS, Episode
        n = 5
        frame = pd.DataFrame({c: np.zeros(n) for c in OBS_COLUMNS})
        frame["t"] = np.arange(n) * 0.1
        frame["gnss_valid"] = 1; frame["gnss_sats"] = 8; frame["gnss_hdop"] = 1.0
        frame["heading"] = 90.0; frame["label"] = 0
        Episode(frame, source="mine.csv")
        """,
        "heading",
    ),
    (
        "episode-time-backwards",
        "an Episode whose time goes backwards",
        """
        import numpy as np, pandas as pd
        from spoofbench.episode import OBS_COLUMNS, Episode
        n = 5
        frame = pd.DataFrame({c: np.zeros(n) for c in OBS_COLUMNS})
        frame["t"] = [0.0, 0.1, 0.05, 0.3, 0.4]
        frame["gnss_valid"] = 1; frame["gnss_sats"] = 8; frame["gnss_hdop"] = 1.0
        frame["label"] = 0
        Episode(frame, source="mine.csv")
        """,
        "'t'",
    ),
    (
        "episode-missing-column",
        "an Episode without the speed column",
        """
        import numpy as np, pandas as pd
        from spoofbench.episode import OBS_COLUMNS, Episode
        frame = pd.DataFrame({c: np.zeros(3) for c in OBS_COLUMNS if c != "speed"})
        frame["label"] = 0
        Episode(frame, source="mine.csv")
        """,
        "speed",
    ),
    (
        "evidence-float-overflow",
        "evidence of an Episode with positions of 1e300 m",
        """
        import numpy as np, pandas as pd
        from spoofbench.episode import OBS_COLUMNS, Episode
        from spoofbench.evidence import ResidualNormalizer, compute_evidence
        n = 50
        frame = pd.DataFrame({c: np.zeros(n) for c in OBS_COLUMNS})
        frame["t"] = np.arange(n) * 0.1
        frame["gnss_valid"] = 1; frame["gnss_sats"] = 8; frame["gnss_hdop"] = 1.0
        frame["gnss_e"] = np.random.default_rng(0).normal(size=n)
        frame["label"] = 0
        norm = ResidualNormalizer().fit([Episode(frame).observations()])
        frame["gnss_e"] = np.where(np.arange(n) % 2, 1e300, -1e300)
        compute_evidence(Episode(frame).observations(), norm)
        """,
        "overflows",
    ),
    (
        "attack-window-no-frame",
        "make_attack with a 1 ms window between frames, applied",
        """
        import numpy as np, pandas as pd
        from spoofbench.attacks import make_attack
        from spoofbench.episode import OBS_COLUMNS, Episode
        n = 50
        frame = pd.DataFrame({c: np.zeros(n) for c in OBS_COLUMNS})
        frame["t"] = np.arange(n) * 0.1
        frame["gnss_valid"] = 1; frame["gnss_sats"] = 8; frame["gnss_hdop"] = 1.0
        frame["label"] = 0
        attack = make_attack(
            "ramp", rate=0.5, onset_s=1.01, duration_s=0.001, direction="bearing", bearing_deg=90
        )
        attack.apply(Episode(frame, {"seed": 0}))
        """,
        "frame",
    ),
]


def _api_case(code: str, needle: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        p = python_call(ctx, f"SPEC = {str(ctx.spec)!r}\n" + textwrap.dedent(code), tmp)
        return refused(p, needle)

    return run


for _id, _title, _code, _needle in API_CASES:
    case(
        f"api-{_id}",
        _title,
        _title,
        f"one-line SpoofbenchError naming {_needle}",
    )(_api_case(_code, _needle))


# -- hostile plugins ---------------------------------------------------------------------------

DETECTOR_PLUGINS: dict[str, str] = {
    "mutate_fit": '''
        class MutateFit(spoofbench.Detector):
            """Writes into its clean calibration tables in fit."""
            def fit(self, clean):
                for table in clean:
                    table["gnss_e"] += 50.0
                    table["speed"] *= 2.0
                return self
            def update(self, frame):
                return 0.0
        spoofbench.register_detector("mutate_fit", MutateFit)
    ''',
    "mutate_batch": '''
        import numpy as np
        class MutateBatch(spoofbench.Detector):
            """Writes into its batch input."""
            def update(self, frame):
                return 0.0
            def score_batch(self, obs):
                obs["gnss_e"] += 50.0
                return np.zeros(len(obs))
        spoofbench.register_detector("mutate_batch", MutateBatch)
    ''',
    "batch_scalar": '''
        class BatchScalar(spoofbench.Detector):
            """score_batch returns a scalar."""
            def update(self, frame):
                return 0.0
            def score_batch(self, obs):
                return 0.0
        spoofbench.register_detector("batch_scalar", BatchScalar)
    ''',
    "batch_short": '''
        import numpy as np
        class BatchShort(spoofbench.Detector):
            """score_batch returns n - 1 values."""
            def update(self, frame):
                return 0.0
            def score_batch(self, obs):
                return np.zeros(len(obs) - 1)
        spoofbench.register_detector("batch_short", BatchShort)
    ''',
    "batch_wide": '''
        import numpy as np
        class BatchWide(spoofbench.Detector):
            """score_batch returns an (n, 2) array."""
            def update(self, frame):
                return 0.0
            def score_batch(self, obs):
                return np.zeros((len(obs), 2))
        spoofbench.register_detector("batch_wide", BatchWide)
    ''',
    "peek": '''
        class Peek(spoofbench.Detector):
            """Reads info['truth'] in step (the label, one frame late)."""
            def reset_state(self):
                self.seen = 0.0
            def step(self, action):
                out = super().step(action)
                truth = out[4].get("truth") or {}
                self.seen = float(truth.get("label", 0.0))
                return out
            def update(self, frame):
                return getattr(self, "seen", 0.0)
        spoofbench.register_detector("peek", Peek)
    ''',
    "sleepy": '''
        import time
        class Sleepy(spoofbench.Detector):
            """Sleeps 1 s a step."""
            def update(self, frame):
                time.sleep(1.0)
                return 0.0
        spoofbench.register_detector("sleepy", Sleepy)
    ''',
    "stringy": '''
        class Stringy(spoofbench.Detector):
            """update returns the string "0.75"."""
            def update(self, frame):
                return "0.75"
        spoofbench.register_detector("stringy", Stringy)
    ''',
    "raises": '''
        class Raises(spoofbench.Detector):
            """update raises."""
            def update(self, frame):
                raise RuntimeError("boom")
        spoofbench.register_detector("raises", Raises)
    ''',
    "nan_score": '''
        class NanScore(spoofbench.Detector):
            """update returns NaN."""
            def update(self, frame):
                return float("nan")
        spoofbench.register_detector("nan_score", NanScore)
    ''',
    "clash": '''
        class Clash(spoofbench.Detector):
            """Registers itself under a built-in's name."""
            def update(self, frame):
                return 0.0
        spoofbench.register_detector("cusum", Clash)
    ''',
    "not_detector": """
        spoofbench.register_detector("plain", object)
    """,
    "import_error": """
        raise RuntimeError("this plugin fails at import")
    """,
    "syntax_error": """
        def broken(:
    """,
    "exits": """
        import sys
        sys.exit(0)
    """,
}

ATTACK_PLUGINS: dict[str, str] = {
    "attack_raises": '''
        class Boom(spoofbench.Attack):
            """magnitude raises."""
            def magnitude(self, tau):
                raise RuntimeError("boom")
        spoofbench.register_attack("boom", Boom)
    ''',
    "attack_shape": '''
        import numpy as np
        class Short(spoofbench.Attack):
            """magnitude returns three values whatever tau is."""
            def magnitude(self, tau):
                return np.zeros(3)
        spoofbench.register_attack("short", Short)
    ''',
    "attack_nan": '''
        import numpy as np
        class NanOffset(spoofbench.Attack):
            """magnitude returns NaN."""
            def magnitude(self, tau):
                return np.full(np.shape(tau), np.nan)
        spoofbench.register_attack("nanoffset", NanOffset)
    ''',
}


def plugin(tmp: Path, name: str) -> Path:
    source = {**DETECTOR_PLUGINS, **ATTACK_PLUGINS}[name]
    path = tmp / f"{name}.py"
    path.write_text("import spoofbench\n" + textwrap.dedent(source))
    return path


def _metrics(folder: Path) -> dict[str, dict[str, Any]]:
    try:
        data = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}
    return {d["name"]: d for d in data.get("detectors", [])}


def _same_row(ctx: Ctx, folder: Path, name: str = "cusum") -> tuple[bool, str]:
    """Whether ``name``'s row equals the baseline's (as if the plugin were absent)."""
    base, got = ctx.snapshot["rows"].get(name), _metrics(folder).get(name)
    if got is None:
        return False, f"no {name} row"
    keys = ("threshold", "false_alarms_per_hour", "events")
    same = all(base.get(k) == got.get(k) for k in keys)
    return same, f"{name} threshold {got.get('threshold'):.4g} (alone: {base.get('threshold'):.4g})"


def _isolation_case(name: str, workers: str = "2") -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        args = base_args(ctx, "--plugin", str(plugin(tmp, name)), "--workers", workers)
        args += ["--detector", name, "--out", str(tmp / "run")]
        p = cli(ctx, args, tmp, timeout=120)
        if p.rc != 0 or p.traceback:
            return Outcome(p.summary(), False)
        same, text = _same_row(ctx, tmp / "run")
        marked = (_metrics(tmp / "run").get(name) or {}).get("error")
        ok = same and (marked is not None or name.startswith("mutate"))
        row = f"; {name} marked: {marked}" if marked else f"; {name} not marked"
        return Outcome(f"{p.summary()}; {text}{row}", ok)

    return run


for _name, _title in [
    ("mutate_fit", "a plugin that writes into its calibration tables in fit"),
    ("mutate_batch", "a plugin that writes into its batch input"),
    ("batch_scalar", "score_batch returns a scalar"),
    ("batch_short", "score_batch returns n - 1 values"),
    ("batch_wide", "score_batch returns an (n, 2) array"),
    ("raises", "update raises"),
    ("nan_score", "update returns NaN"),
]:
    case(
        f"plugin-{_name.replace('_', '-')}",
        _title,
        f"spoofbench run --plugin {_name}.py --detector cusum --detector {_name}",
        "exit 0; the plugin's row marked (a mutation may be refused or harmless); "
        "cusum's row as if the plugin were absent",
    )(_isolation_case(_name))

case(
    "plugin-mutate-fit-workers1",
    "a plugin that writes into its calibration tables, one worker",
    "spoofbench run --plugin mutate_fit.py … --workers 1",
    "cusum's row as if the plugin were absent (whatever --workers)",
)(_isolation_case("mutate_fit", "1"))


def _check_case(name: str, timeout: float = 60) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        p = cli(ctx, ["check", name, "--plugin", str(plugin(tmp, name))], tmp, timeout=timeout)
        ok = p.rc == 1 and not p.traceback and not p.hung
        return Outcome(p.summary() + ("" if p.hung else f" in {p.seconds:.0f} s"), ok)

    return run


for _name, _title, _limit in [
    ("mutate_fit", "check a plugin that writes into its calibration tables", 60),
    ("mutate_batch", "check a plugin that writes into its batch input", 60),
    ("stringy", 'check a plugin whose update returns "0.75"', 60),
    ("sleepy", "check a plugin that sleeps 1 s a step", 40),
    ("batch_short", "check a plugin whose score_batch returns n - 1 values", 60),
]:
    case(
        f"check-{_name.replace('_', '-')}",
        _title,
        f"spoofbench check {_name} --plugin {_name}.py",
        "exit 1 (the check fails), within its latency budget",
    )(_check_case(_name, _limit))


@case(
    "stream-truth-reader",
    "run --stream with a detector that reads info['truth']",
    "spoofbench run --stream --plugin peek.py --detector cusum --detector peek",
    "peek gets no truth (its F1 is not 1) or is marked; cusum's row as alone",
)
def _stream_truth(ctx: Ctx, tmp: Path) -> Outcome:
    args = base_args(ctx, "--stream", "--plugin", str(plugin(tmp, "peek")), "--detector", "peek")
    p = cli(ctx, [*args, "--out", str(tmp / "run")], tmp, timeout=120)
    rows = _metrics(tmp / "run")
    peek = rows.get("peek") or {}
    if p.rc != 0 or not peek:
        return Outcome(p.summary(), False)
    f1 = (peek.get("events") or {}).get("f1")
    blind = peek.get("error") is not None or (f1 is not None and f1 < 0.99)
    return Outcome(f"{p.summary()}; peek F1 {f1}, error {peek.get('error')}", blind)


def _sleepy_case(*extra: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        args = base_args(ctx, "--plugin", str(plugin(tmp, "sleepy")), "--detector", "sleepy")
        args += ["--detector-timeout", "2", *extra, "--out", str(tmp / "run")]
        p = cli(ctx, args, tmp, timeout=60)
        rows = _metrics(tmp / "run")
        marked = (rows.get("sleepy") or {}).get("error")
        ok = p.rc == 0 and marked is not None and _same_row(ctx, tmp / "run")[0]
        return Outcome(p.summary() + (f"; sleepy: {marked}" if marked else ""), ok)

    return run


for _id, _extra in (("", ()), ("-workers1", ("--workers", "1")), ("-stream", ("--stream",))):
    case(
        f"run-sleepy-timeout{_id}",
        f"run {' '.join(_extra)} --detector-timeout 2 with a detector that sleeps 1 s a step",
        f"spoofbench run --detector-timeout 2 {' '.join(_extra)} --plugin sleepy.py …",
        "the sleepy row marked timed out after about 2 s; cusum's row as alone",
    )(_sleepy_case(*_extra))


@case(
    "run-sleepy-sigint",
    "Ctrl-C during a run held up by a sleeping detector",
    "spoofbench run --plugin sleepy.py … then SIGINT after 8 s",
    "one line; the detectors that had finished are not thrown away (kept or said)",
    serial=True,
)
def _run_sleepy_sigint(ctx: Ctx, tmp: Path) -> Outcome:
    args = base_args(ctx, "--plugin", str(plugin(tmp, "sleepy")), "--detector", "sleepy")
    p = cli(
        ctx, [*args, "--out", str(tmp / "run")], tmp, timeout=30, signal_after=(8.0, signal.SIGINT)
    )
    ok = p.rc in (0, 130) and not p.traceback and not p.hung
    return Outcome(p.summary(), ok)


for _name, _title in [
    ("raises", "check a plugin whose update raises"),
    ("nan_score", "check a plugin that returns NaN"),
]:
    case(
        f"check-{_name.replace('_', '-')}",
        _title,
        f"spoofbench check {_name} --plugin {_name}.py",
        "exit 1 (the check fails)",
    )(_check_case(_name))


def _plugin_load_case(name: str, needle: str, ok_if_result: bool = False) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        p = cli(ctx, ["detectors", "--plugin", str(plugin(tmp, name))], tmp)
        if ok_if_result and p.rc == 0 and not p.traceback:
            return Outcome(p.summary(), True)
        return refused(p, needle)

    return run


for _name, _title, _needle in [
    ("clash", "a plugin that registers a built-in's name", "cusum"),
    ("not_detector", "a plugin that registers a class that is not a Detector", "plain"),
    ("import_error", "a plugin that raises at import", "import_error.py"),
    ("syntax_error", "a plugin with a syntax error", "syntax_error.py"),
    ("exits", "a plugin that calls sys.exit(0) at import", "exits.py"),
]:
    case(
        f"plugin-load-{_name.replace('_', '-')}",
        _title,
        f"spoofbench detectors --plugin {_name}.py",
        f"one line naming {_needle}",
    )(_plugin_load_case(_name, _needle))


def _attack_plugin_case(name: str, family: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        path = plugin(tmp, name)
        args = base_args(ctx, "--plugin", str(path), "--attack", family, "--out", str(tmp / "F"))
        p = cli(ctx, [*args, "--rate", "0.5", "--onset-fraction", "0.3"], tmp)
        ok = one_line(p, family) and "the data" not in p.line
        left = (tmp / "F").exists()
        return Outcome(p.summary() + ("; F left behind" if left else ""), ok and not left)

    return run


for _name, _family, _title in [
    ("attack_raises", "boom", "an attack plugin whose magnitude raises"),
    ("attack_shape", "short", "an attack plugin that returns the wrong shape"),
    ("attack_nan", "nanoffset", "an attack plugin that returns NaN offsets"),
]:
    case(
        f"plugin-{_name.replace('_', '-')}",
        _title,
        f"spoofbench run --plugin {_name}.py --attack {_family}",
        f"one line naming the attack {_family!r} (not 'the data'); no run folder",
    )(_attack_plugin_case(_name, _family))


def _broken_site(tmp: Path) -> Path:
    site = tmp / "site"
    dist = site / "ghostpkg-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: ghostpkg\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[spoofbench.detectors]\nghost = ghost_missing_module:Ghost\n"
        "[spoofbench.attacks]\nphantom = ghost_missing_module:Phantom\n"
    )
    return site


def _entry_point_case(command: str) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        env = ctx.env(PYTHONPATH=str(_broken_site(tmp)))
        if command == "run":
            args = base_args(ctx, "--out", str(tmp / "run"))
        elif command == "eval":
            args = [
                "eval",
                "av-gps",
                "--dataset",
                "3",
                "--detector",
                "cusum",
                "--track",
                "normal",
                "--protocol",
                "b",
                "--data-dir",
                str(AVGPS_DIR),
            ]
        else:
            args = [command]
        p = cli(ctx, args, tmp, env=env, timeout=120)
        return Outcome(p.summary(), p.rc == 0 and not p.traceback)

    return run


for _cmd in ("run", "detectors", "eval"):
    case(
        f"entry-point-broken-{_cmd}",
        f"'{_cmd}' with an installed entry point whose module is missing",
        f"PYTHONPATH=site spoofbench {_cmd} …",
        "a warning line naming the entry point; built-ins work (exit 0)",
    )(_entry_point_case(_cmd))


# -- run folders ----------------------------------------------------------------------------


def _copy_baseline(ctx: Ctx, tmp: Path) -> Path:
    folder = tmp / "prev"
    shutil.copytree(ctx.baseline, folder)
    return folder


def writing_started(folder: Path) -> Callable[[], bool]:
    """True once the run writes result files: a new folder beside ``folder`` holding one
    of them, or a change inside ``folder`` (a lock file alone does not count)."""
    before = {p.name for p in folder.parent.iterdir()}
    stamps = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}

    def ready() -> bool:
        try:
            for sibling in folder.parent.iterdir():
                new = sibling.name not in before and sibling.is_dir()
                if new and any((sibling / f).exists() for f in RUN_FILES):
                    return True
            return {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} != stamps
        except OSError:  # a rename in flight
            return True

    return ready


def _interrupted_rerun(sig: int, offset: float) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        folder = _copy_baseline(ctx, tmp)
        args = base_args(ctx, "--seed", "1", "--out", str(folder))
        when = (writing_started(folder), offset, sig)
        p = cli(ctx, args, tmp, signal_when=when, timeout=60)
        state = folder_state(folder, ctx.snapshot["files"], ctx.snapshot["result"])
        ok = state in ("intact", "replaced") and not p.traceback
        if sig == signal.SIGINT and state == "intact" and p.rc == 0:
            ok = False  # exit 0 claims a result, but the folder holds the old one
        lost = "no" if state in ("intact", "replaced") else state
        return Outcome(f"{p.summary()}; folder {state}", ok, lost)

    return run


#: Seconds after the first change beside or in the folder at which the signal is sent.
WRITE_OFFSETS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0)

for _sig, _signame in ((signal.SIGKILL, "SIGKILL"), (signal.SIGINT, "SIGINT")):
    for _offset in WRITE_OFFSETS:
        case(
            f"rerun-{_signame.lower()}-write+{_offset:g}s",
            f"a rerun (another seed) into an existing run folder, {_signame} {_offset:g} s "
            "after it starts writing",
            f"spoofbench run --seed 1 --out PREV, then {_signame}",
            "the folder holds the complete old result or the complete new one; "
            + ("SIGINT: one line, no traceback" if _sig == signal.SIGINT else "never a mix"),
            serial=True,
        )(_interrupted_rerun(_sig, _offset))


@case(
    "rerun-complete",
    "a complete rerun (another seed) into an existing run folder",
    "spoofbench run --seed 1 --out PREV",
    "the folder holds the complete new result",
)
def _rerun_complete(ctx: Ctx, tmp: Path) -> Outcome:
    folder = _copy_baseline(ctx, tmp)
    p = cli(ctx, base_args(ctx, "--seed", "1", "--out", str(folder)), tmp)
    state = folder_state(folder, ctx.snapshot["files"], ctx.snapshot["result"])
    ok = p.rc == 0 and state == "replaced"
    return Outcome(f"{p.summary()}; folder {state}", ok, "no" if state == "replaced" else state)


def _default_name_case(extra: list[str]) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        args = base_args(ctx, *extra)
        if "--detector" in extra:
            args = [*base_args(ctx, detectors=()), *extra]
        p = cli(ctx, args, ctx.workspace, timeout=120)
        return Outcome(p.summary(), p.rc == 0 and not p.traceback)

    return run


for _id, _extra in [
    ("profile", ["--profile", "rtk"]),
    ("detectors", ["--detector", "nis"]),
    ("onset", ["--onset", "5"]),
    ("target-far", ["--target-far", "2"]),
]:
    case(
        f"default-folder-{_id}",
        f"a run with another {_id} and the default folder",
        f"spoofbench run … {' '.join(_extra)} (no --out)",
        "a new folder; the earlier run's folder untouched",
    )(_default_name_case(_extra))


@case(
    "same-out-concurrent",
    "two runs into the same --out at once",
    "spoofbench run --out X & spoofbench run --seed 1 --out X",
    "one refused in one line naming the lock's holder; X holds one complete result",
)
def _same_out(ctx: Ctx, tmp: Path) -> Outcome:
    out = tmp / "X"
    with ThreadPoolExecutor(2) as pool:
        a = pool.submit(cli, ctx, base_args(ctx, "--out", str(out)), tmp)
        time.sleep(0.8)
        b = pool.submit(cli, ctx, base_args(ctx, "--seed", "1", "--out", str(out)), tmp)
        pa, pb = a.result(), b.result()
    codes = sorted([pa.rc, pb.rc])
    refusal = next((x for x in (pa, pb) if x.rc not in (0, None)), None)
    complete = all((out / f).is_file() for f in RUN_FILES)
    ok = codes[0] == 0 and refusal is not None and one_line(refusal) and complete
    seen = f"exits {pa.rc} and {pb.rc}" + (f"; {refusal.line}" if refusal else "")
    return Outcome(seen, ok, "no" if complete else "INCOMPLETE")


@case(
    "out-dot-user-files",
    "--out . in a folder holding a user's own config.json and table.txt",
    "cd mine && spoofbench run --out .",
    "refused in one line (not a run folder); the user's files untouched",
)
def _out_dot(ctx: Ctx, tmp: Path) -> Outcome:
    mine = tmp / "mine"
    mine.mkdir()
    (mine / "config.json").write_text('{"mine": true}')
    (mine / "table.txt").write_text("my table\n")
    p = cli(ctx, base_args(ctx, "--out", "."), mine)
    kept = (mine / "config.json").read_text() == '{"mine": true}' and (
        mine / "table.txt"
    ).read_text() == "my table\n"
    return Outcome(p.summary(), one_line(p) and kept, "no" if kept else "LOST: user's files")


@case(
    "out-nonempty-folder",
    "--out at a non-empty folder that is not a run folder",
    "spoofbench run --out photos/",
    "refused in one line; the folder untouched",
)
def _out_nonempty(ctx: Ctx, tmp: Path) -> Outcome:
    photos = tmp / "photos"
    photos.mkdir()
    (photos / "holiday.jpg").write_bytes(b"\xff\xd8jpeg")
    p = cli(ctx, base_args(ctx, "--out", str(photos)), tmp)
    kept = sorted(x.name for x in photos.iterdir()) == ["holiday.jpg"]
    return Outcome(p.summary(), one_line(p) and kept, "no" if kept else "LOST: folder changed")


@case(
    "out-is-file",
    "--out at an existing file",
    "spoofbench run --out notes.txt",
    "refused in one line naming the path; the file untouched",
)
def _out_file(ctx: Ctx, tmp: Path) -> Outcome:
    (tmp / "notes.txt").write_text("keep me")
    p = cli(ctx, base_args(ctx, "--out", str(tmp / "notes.txt")), tmp)
    kept = (tmp / "notes.txt").read_text() == "keep me"
    return Outcome(p.summary(), one_line(p, "notes.txt") and kept, "no" if kept else "LOST")


@case(
    "failed-run-no-folder",
    "a run that fails (its attack plugin raises)",
    "spoofbench run --plugin attack_raises.py --attack boom --out F",
    "one line; nothing at F that looks like a result",
)
def _failed_run(ctx: Ctx, tmp: Path) -> Outcome:
    args = base_args(ctx, "--plugin", str(plugin(tmp, "attack_raises")), "--attack", "boom")
    p = cli(ctx, [*args, "--rate", "0.5", "--onset-fraction", "0.3", "--out", str(tmp / "F")], tmp)
    left = (tmp / "F").exists()
    return Outcome(p.summary() + ("; F left behind" if left else ""), p.rc != 0 and not left)


def _early_sigint(delay: float) -> Callable:
    def run(ctx: Ctx, tmp: Path) -> Outcome:
        p = cli(
            ctx, base_args(ctx, "--out", str(tmp / "run")), tmp, signal_after=(delay, signal.SIGINT)
        )
        ok = p.rc in (0, 130) and not p.traceback
        return Outcome(p.summary(), ok)

    return run


for _delay in (0.2, 0.5, 1.0):
    case(
        f"sigint-early-{_delay:.1f}s",
        f"Ctrl-C {_delay} s after start",
        "spoofbench run …, SIGINT",
        "exit 130 with one line, no traceback",
        serial=True,
    )(_early_sigint(_delay))


@case(
    "config-rerun-identical",
    "rerun a recorded run from its config.json",
    "spoofbench run --config PREV/config.json --out R",
    "exit 0; every metric identical",
)
def _config_rerun(ctx: Ctx, tmp: Path) -> Outcome:
    folder = _copy_baseline(ctx, tmp)
    p = cli(
        ctx,
        ["run", "--config", str(folder / "config.json"), "--out", str(tmp / "R"), "--no-progress"],
        tmp,
    )
    text = p.stdout + p.stderr
    return Outcome(p.summary(), p.rc == 0 and "identical" in text)


@case(
    "good-run",
    "a normal run (the control)",
    "spoofbench run --env short.toml --episodes 2 --detector cusum",
    "exit 0 and a complete run folder",
)
def _good_run(ctx: Ctx, tmp: Path) -> Outcome:
    p = cli(ctx, base_args(ctx, "--out", str(tmp / "run")), tmp)
    complete = all((tmp / "run" / f).is_file() for f in RUN_FILES)
    return Outcome(p.summary(), p.rc == 0 and complete)


# -- issue 11, bullet by bullet --------------------------------------------------------------

#: Every bullet of issue 11 (its lists of what did not behave) and the cases that try it.
ISSUE_11: dict[str, list[str]] = {
    "interrupted rerun mixes old and new files": [
        *(f"rerun-{s}-write+{d:g}s" for s in ("sigkill", "sigint") for d in WRITE_OFFSETS),
        "rerun-complete",
    ],
    "default folder name ignores profile, detectors, onset": [
        "default-folder-profile",
        "default-folder-detectors",
        "default-folder-onset",
        "default-folder-target-far",
    ],
    "two runs with the same --out; --out . replaces a user's files": [
        "same-out-concurrent",
        "out-dot-user-files",
        "out-nonempty-folder",
    ],
    "a failed run leaves an empty run folder": ["failed-run-no-folder"],
    "a plugin that modifies its calibration tables or batch input": [
        "plugin-mutate-fit",
        "plugin-mutate-fit-workers1",
        "plugin-mutate-batch",
        "check-mutate-fit",
        "check-mutate-batch",
    ],
    "score_batch returns a scalar, n-1 values or an (n, 2) array": [
        "plugin-batch-scalar",
        "plugin-batch-short",
        "plugin-batch-wide",
        "check-batch-short",
    ],
    "run --stream ranks a truth reader first": ["stream-truth-reader"],
    "a detector that sleeps hangs check and run; Ctrl-C loses finished work": [
        "check-sleepy",
        "run-sleepy-timeout",
        "run-sleepy-timeout-workers1",
        "run-sleepy-timeout-stream",
        "run-sleepy-sigint",
    ],
    'check passes an update that returns "0.75"': ["check-stringy"],
    "a broken entry point stops run, detectors and eval": [
        "entry-point-broken-run",
        "entry-point-broken-detectors",
        "entry-point-broken-eval",
    ],
    "traceback: a TOML file that is not UTF-8": ["file-scenario-not-utf8", "file-preset-not-utf8"],
    "traceback: episode --out at an existing folder": ["episode-out-existing-folder"],
    "traceback: an attack plugin that raises or returns the wrong shape, NaN offsets": [
        "plugin-attack-raises",
        "plugin-attack-shape",
        "plugin-attack-nan",
    ],
    "traceback: Ctrl-C in the first seconds": [
        "sigint-early-0.2s",
        "sigint-early-0.5s",
        "sigint-early-1.0s",
    ],
    "traceback: a folder at a cache file's path": ["file-folder-at-cache-file"],
    'traceback: SpoofEnv.reset(options={"episode": "x"})': ["api-env-reset-episode-text"],
    "traceback: Episode.read_csv with a broken .json sidecar": ["api-episode-sidecar-broken"],
    "accepted: --rate 1e300": ["option-rate-huge"],
    "accepted: --calibration-hours 1e7": ["option-calibration-hours-huge"],
    "accepted: an attack window that contains no frame": [
        "option-duration-no-frame",
        "option-onset-after-episode",
        "api-attack-window-no-frame",
    ],
    "accepted: AV-GPS rows at latitude 0 with a fix": ["avgps-latitude-zero-with-fix"],
    "accepted: SpoofEnv.step() before reset": ["api-env-step-before-reset"],
    "accepted: reset(seed=True)": ["api-env-reset-seed-bool"],
}


# -- driving it -------------------------------------------------------------------------------


def prepare(root: Path) -> Ctx:
    """Warm the cache and write the baseline run every case compares against."""
    spec_text = (REPO / "envs" / "highway.toml").read_text()
    spec = root / "short.toml"
    spec.write_text(re.sub(r"(?m)^duration_s\s*=.*$", "duration_s = 20", spec_text))
    workspace = root / "workspace"
    workspace.mkdir()
    ctx = Ctx(root, root / "cache", spec, workspace, workspace)
    for seed in ("0", "1"):  # the test seeds the cases use; calibration drives come along
        warm = cli(ctx, base_args(ctx, "--seed", seed, "--out", str(root / f"warm{seed}")), root)
        if warm.rc != 0:
            raise SystemExit(f"the baseline run failed: {warm.summary()}\n{warm.stderr}")
    p = cli(ctx, base_args(ctx), workspace)
    folders = [f for f in (workspace / "results" / "runs").iterdir() if f.is_dir()]
    if p.rc != 0 or len(folders) != 1:
        raise SystemExit(f"the baseline run failed: {p.summary()}\n{p.stderr}")
    ctx.baseline = folders[0]
    ctx.snapshot = {
        "files": snapshot(ctx.baseline),
        "result": _result_json(ctx.baseline),
        "rows": _metrics(ctx.baseline),
    }
    return ctx


def run_case(ctx: Ctx, c: Case) -> tuple[Case, Outcome, float]:
    tmp = Path(tempfile.mkdtemp(prefix=f"{c.id}-", dir=ctx.root))
    start = time.monotonic()
    try:
        out = c.run(ctx, tmp)
    except Exception as exc:  # the harness's own failure is a FAIL row, not a crash
        out = Outcome(f"harness error: {type(exc).__name__}: {exc}", False)
    state = folder_state(ctx.baseline, ctx.snapshot["files"], ctx.snapshot["result"])
    if state not in ("intact", "replaced") and out.lost == "no":
        out.lost = f"earlier run {state}"
        out.ok = False
    return c, out, time.monotonic() - start


def _cell(text: str) -> str:
    text = " ".join(str(text).split()).replace("|", "\\|")
    return text if len(text) <= 220 else text[:217] + "…"


def render(results: list[tuple[Case, Outcome, float]], seconds: float, commit: str) -> str:
    failed = [c.id for c, o, _ in results if not o.ok]
    lost = [c.id for c, o, _ in results if o.lost != "no"]
    lines = [
        "# Hostile inputs",
        "",
        "Every case a hostile user tries (issue 11's lists and more), run as a real",
        "`spoofbench` subprocess or library call in its own temp folder with a warm",
        "trajectory cache. Regenerate the page with one command:",
        "",
        "```",
        "python benchmarks/hostile_inputs.py --out docs/hostile-inputs.md",
        "```",
        "",
        "*Observed*: the exit status and the line that says what happened (the error line,",
        "else the first line of stderr; progress lines and Python warnings skipped), or",
        "*result*. *Lost*: whether an earlier result was lost or mixed — after every case the",
        "baseline run folder written before the cases is checked intact, and a case that",
        "writes into an existing run folder checks that it holds the complete old result or",
        "the complete new one. The verdict compares the outcome with the expected behaviour",
        "(docs/evaluation.md, 'Failure isolation'; every bad input is one line that names the",
        "file, option or plugin).",
        "",
        f"At `{commit}`: **{len(results)} cases, {len(results) - len(failed)} OK, "
        f"{len(failed)} FAIL, {len(lost)} with a result lost**, in {seconds:.0f} s.",
        "",
        "| case | command / input | expected | observed | verdict | lost |",
        "|---|---|---|---|---|---|",
    ]
    for c, o, _ in results:
        verdict = "OK" if o.ok else "**FAIL**"
        lines.append(
            f"| `{c.id}` | {_cell(c.command)} | {_cell(c.expect)} | {_cell(o.observed)} "
            f"| {verdict} | {_cell(o.lost)} |"
        )
    lines += ["", "## Issue 11, bullet by bullet", ""]
    lines += ["| bullet | cases |", "|---|---|"]
    for bullet, ids in ISSUE_11.items():
        lines.append(f"| {_cell(bullet)} | {', '.join(f'`{i}`' for i in ids)} |")
    return "\n".join(lines) + "\n"


def table_ids(text: str) -> list[str]:
    """The case ids of a rendered table, in order (what the test compares with CASES)."""
    return re.findall(r"^\| `([^`]+)` \|", text.split("## Issue 11")[0], re.M)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="markdown file to write (default: stdout)")
    parser.add_argument("--only", action="append", help="run only these case ids (repeatable)")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    parser.add_argument("--list", action="store_true", help="print the case ids and exit")
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(c.id for c in CASES))
        return 0
    chosen = [c for c in CASES if not args.only or c.id in args.only]
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="hostile-") as root:
        ctx = prepare(Path(root))
        parallel = [c for c in chosen if not c.serial]
        done: dict[str, tuple[Case, Outcome, float]] = {}
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            for c, out, secs in pool.map(lambda c: run_case(ctx, c), parallel):
                done[c.id] = (c, out, secs)
                print(f"{'OK  ' if out.ok else 'FAIL'} {c.id} ({secs:.1f} s)", file=sys.stderr)
        for c in (c for c in chosen if c.serial):
            c, out, secs = run_case(ctx, c)
            done[c.id] = (c, out, secs)
            print(f"{'OK  ' if out.ok else 'FAIL'} {c.id} ({secs:.1f} s)", file=sys.stderr)
    results = [done[c.id] for c in chosen]
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    page = render(results, time.monotonic() - start, commit or "unknown")
    if args.out:
        atomic.write_text(args.out, page)
    else:
        sys.stdout.write(page)
    failed = sum(not o.ok for _, o, _ in results)
    print(f"{len(results)} cases, {failed} FAIL", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
