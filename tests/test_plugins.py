"""The plugin contract a newcomer meets: the README's recipes run as written, scripts
given with --plugin and installed entry points are known to every command, and each bad
plugin is one line that names it, its package and the fix (the built-ins keep working)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from spoofbench.attacks import ATTACKS, Attack, make_attack, register_attack
from spoofbench.detectors import BUILTIN_DETECTORS, DETECTORS
from spoofbench.detectors.check import check_detector, quick_check
from spoofbench.errors import ConfigError
from spoofbench.provenance import plugin_versions
from spoofbench.registry import load_plugin

README = Path(__file__).resolve().parents[1] / "README.md"
CLI = str(Path(sys.executable).parent / "spoofbench")


def readme_blocks(heading: str) -> dict[str, list[str]]:
    """The fenced code blocks under ``### heading`` in README.md, by language."""
    text = README.read_text(encoding="utf-8")
    match = re.search(rf"^### {re.escape(heading)}\n(.*?)(?=^##)", text, re.S | re.M)
    assert match, f"README.md has no section '### {heading}'"
    blocks: dict[str, list[str]] = {}
    for lang, body in re.findall(r"^```(\w+)\n(.*?)^```", match.group(1), re.S | re.M):
        blocks.setdefault(lang, []).append(body)
    return blocks


def run_cli(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CLI, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
        timeout=300,
    )


@pytest.fixture
def own_registries(monkeypatch):
    """Private copies of both registries, so a test's plugins do not leak into others."""
    monkeypatch.setattr(DETECTORS, "_items", dict(DETECTORS._items))
    monkeypatch.setattr(ATTACKS, "_items", dict(ATTACKS._items))


def exec_block(code: str, module: str) -> dict:
    namespace = {"__name__": module}
    exec(compile(code, f"README.md ({module})", "exec"), namespace)
    return namespace


# -- the README recipes, as written ------------------------------------------------------
def test_readme_detector_recipe_passes_the_check(own_registries):
    (code,) = readme_blocks("Your own detector")["python"]
    exec_block(code, "readme_mine")
    report = check_detector("jump")
    assert report.passed, str(report)
    assert report["uses"].reason.startswith("other columns do not matter")
    assert quick_check("jump") is None
    cls = DETECTORS.get("jump")
    assert cls.name == "jump" and cls.description.startswith("GNSS jump")


def test_readme_detector_commands_run_as_written(tmp_path):
    blocks = readme_blocks("Your own detector")
    (tmp_path / "mine.py").write_text(blocks["python"][0])
    check_line, run_line = blocks["bash"][0].strip().splitlines()
    args = check_line.split()
    assert args[0] == "spoofbench"
    proc = run_cli(*args[1:], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.rstrip().endswith("PASSED")
    # the run line: parsed by the real parser into the RunConfig it would run
    probe = textwrap.dedent(f"""
        import json
        from dataclasses import asdict
        from spoofbench.cli import build_parser
        from spoofbench.commands.run import config_from_args
        from spoofbench.detectors import builtin_detectors
        args = build_parser().parse_args({run_line.split()[1:]!r})
        config, _ = config_from_args(args)
        print(json.dumps({{"config": asdict(config), "builtins": builtin_detectors()}}))
    """)
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["config"]["detectors"] == [*data["builtins"], "jump"]
    assert data["config"]["params"] == {"jump": {"slack": 2}}
    assert data["config"]["plugins"] == [str(tmp_path / "mine.py")]


def test_readme_attack_recipe_records_its_own_option(tmp_path, own_registries):
    blocks = readme_blocks("Your own attack")
    (code,) = blocks["python"]
    exec_block(code, "readme_zigzag")
    attack = make_attack("zigzag", rate=0.5, onset_s=20.0, period_s=5.0)
    assert attack.get_params()["period_s"] == 5.0
    assert attack.describe()["period_s"] == 5.0
    tau = np.array([0.0, 1.25, 2.5])
    assert np.allclose(attack.magnitude(tau), 0.5 * (1 - 4 * np.abs(tau / 5 % 1 - 0.5)))
    # the command line parses to that attack
    (tmp_path / "zigzag.py").write_text(code)
    (line,) = blocks["bash"][0].strip().splitlines()
    probe = textwrap.dedent(f"""
        from spoofbench.cli import build_parser
        from spoofbench.commands.run import config_from_args
        from spoofbench.attacks import make_attack
        config, _ = config_from_args(build_parser().parse_args({line.split()[1:]!r}))
        print(config.attack, sorted(config.attack_options.items()))
        print(make_attack(config.attack, **config.attack_options).describe()["period_s"])
    """)
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "zigzag [('onset_s', 20.0), ('period_s', 5), ('rate', 0.5)]",
        "5",
    ]


# -- plugins registered in code ------------------------------------------------------------
def test_an_attack_without_magnitude_is_one_line(own_registries):
    class Shapeless(Attack):
        """No magnitude."""

    with pytest.raises(ConfigError) as info:
        register_attack("shapeless", Shapeless)
    message = str(info.value)
    assert "\n" not in message and "'shapeless'" in message and "magnitude" in message
    assert "shapeless" not in ATTACKS


def test_a_minimal_plugin_with_undeclared_uses_passes_and_is_told_its_columns(own_registries):
    from spoofbench import Detector, register_detector

    class Speedy(Detector):
        """Speed above 30 m/s."""

        def update(self, frame):
            return max(0.0, frame["speed"] - 30.0) + 0.0 * frame["gnss_hdop"]

    # A name no other test module registers (tests/test_leaderboard.py's plugin is "speedy").
    register_detector("minimal-speedy", Speedy)
    report = check_detector("minimal-speedy")
    assert report.passed, str(report)
    reason = report["uses"].reason
    assert reason.startswith("undeclared")
    assert reason.endswith("depend on speed: declare uses = ('speed',)")


def test_load_plugin_errors_are_one_line(tmp_path):
    raising = tmp_path / "raises_here.py"
    raising.write_text("raise RuntimeError('boom')\n")
    bad_name = tmp_path / "not-a-name.py"
    bad_name.write_text("")
    cases = [
        (str(tmp_path / "missing.py"), "no such file"),
        ("no_such_module_xyz", "no module named 'no_such_module_xyz'"),
        (str(raising), "RuntimeError: boom"),
        (str(bad_name), "not an importable module name"),
        (str(tmp_path / "json.py"), "no such file"),
    ]
    for spec, needle in cases:
        with pytest.raises(ConfigError) as info:
            load_plugin(spec)
        assert "\n" not in str(info.value) and needle in str(info.value), spec
        assert str(info.value).startswith(f"--plugin {spec}")
    assert "raises_here" not in sys.modules
    clash = tmp_path / "json.py"
    clash.write_text("")
    with pytest.raises(ConfigError, match="a module named 'json' is already imported"):
        load_plugin(str(clash))


def test_plugin_versions_tell_built_in_script_and_package_apart():
    from importlib.metadata import version

    import pandas

    class Local:
        pass

    found = plugin_versions([BUILTIN_DETECTORS[0], pandas.DataFrame, Local])
    assert found == {
        f"{BUILTIN_DETECTORS[0].__module__}:{BUILTIN_DETECTORS[0].__qualname__}": "built-in",
        f"{pandas.DataFrame.__module__}:DataFrame": f"pandas {version('pandas')}",
        f"{__name__}:{Local.__qualname__}": "script",
    }


# -- installed entry points ---------------------------------------------------------------------
def make_dist(site: Path, name: str, version: str, entry_points: str) -> None:
    dist = site / f"{name}-{version}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (dist / "entry_points.txt").write_text(textwrap.dedent(entry_points))


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A folder on PYTHONPATH with three installed distributions: a good one that also
    declares a function as a detector, one whose module is missing, and attack plugins
    (one good, one without magnitude)."""
    site = tmp_path_factory.mktemp("site")
    (site / "goodplug.py").write_text(
        textwrap.dedent('''
        import numpy as np
        import spoofbench

        class Steady(spoofbench.Detector):
            """Always 0.25: a plugin from an installed package."""

            def update(self, frame):
                return 0.25

        def not_a_detector():
            return 1

        class Cubic(spoofbench.Attack):
            """d = rate * tau**3."""

            def __init__(self, rate, *, power: float = 3.0, **options):
                super().__init__(rate, **options)
                self.power = power

            def magnitude(self, tau):
                return self.rate * np.asarray(tau) ** self.power

        class Shapeless(spoofbench.Attack):
            """No magnitude."""
    ''')
    )
    make_dist(
        site,
        "goodplug",
        "1.2",
        """
        [spoofbench.detectors]
        steady = goodplug:Steady
        bogus = goodplug:not_a_detector
        [spoofbench.attacks]
        cubic = goodplug:Cubic
        shapeless = goodplug:Shapeless
        """,
    )
    make_dist(
        site,
        "brokenplug",
        "0.3",
        """
        [spoofbench.detectors]
        broken = brokenplug.missing:Thing
        """,
    )
    return site


def warnings_of(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("spoofbench: warning:")]


def test_broken_entry_points_are_skipped_with_one_line_each(site, tmp_path):
    env = {"PYTHONPATH": str(site)}
    listed = run_cli("detectors", cwd=tmp_path, env=env)
    assert listed.returncode == 0, listed.stderr
    names = [ln.split()[0] for ln in listed.stdout.splitlines()[1:]]
    assert "steady" in names and {c.name for c in BUILTIN_DETECTORS} <= set(names)
    assert "bogus" not in names and "broken" not in names
    lines = warnings_of(listed.stderr)
    assert len(lines) == 2 and len(listed.stderr.strip().splitlines()) == 2, listed.stderr
    bogus = next(ln for ln in lines if "'bogus'" in ln)
    assert "goodplug 1.2" in bogus and "subclass of spoofbench" in bogus
    assert "pip uninstall goodplug" in bogus
    broken = next(ln for ln in lines if "'broken'" in ln)
    assert "brokenplug 0.3" in broken and "does not import" in broken
    assert "No module named 'brokenplug'" in broken and "pip uninstall brokenplug" in broken

    asked = run_cli("check", "broken", cwd=tmp_path, env=env)
    assert asked.returncode == 2
    error = [ln for ln in asked.stderr.splitlines() if ln.startswith("spoofbench: error:")]
    assert len(error) == 1 and "brokenplug 0.3" in error[0] and "does not import" in error[0]

    good = run_cli("check", "steady", cwd=tmp_path, env=env)
    assert good.returncode == 0 and "PASSED" in good.stdout, good.stdout + good.stderr
    builtin = run_cli("check", "cusum", cwd=tmp_path, env=env)
    assert builtin.returncode == 0, builtin.stderr


def test_entry_point_attacks_work_and_a_bad_one_is_named(site, tmp_path):
    probe = textwrap.dedent("""
        import logging, json
        from spoofbench.attacks import ATTACKS, make_attack
        from spoofbench.errors import ConfigError
        from spoofbench.provenance import plugin_versions
        attack = make_attack("cubic", rate=0.01, onset_s=0.0, power=2.0)
        try:
            make_attack("shapeless", rate=1, onset_s=0)
        except ConfigError as exc:
            error = str(exc)
        print(json.dumps({
            "power": attack.describe()["power"],
            "magnitude": attack.magnitude(3.0).tolist(),
            "error": error,
            "versions": plugin_versions([type(attack), ATTACKS.get("ramp")]),
        }))
    """)
    out = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["power"] == 2.0 and data["magnitude"] == pytest.approx(0.09)
    assert "'shapeless'" in data["error"] and "magnitude" in data["error"]
    assert "goodplug 1.2" in data["error"] and "\n" not in data["error"]
    assert data["versions"] == {
        "goodplug:Cubic": "goodplug 1.2",
        "spoofbench.attacks:Ramp": "built-in",
    }
    (line,) = warnings_of(out.stderr)
    assert "'shapeless'" in line and "goodplug 1.2" in line
