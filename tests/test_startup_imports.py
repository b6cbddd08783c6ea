"""Import only what a command needs: the detector registry and the CLI's dispatch load no
heavy library, and a command line that names its command imports that command alone.

Each check runs in a fresh interpreter, since this test session has imported everything.
"""

from __future__ import annotations

import json
import subprocess
import sys

#: Libraries that cost a second or more to import and that only some paths need.
HEAVY = ("torch", "sklearn", "highway_env", "filterpy", "scipy", "matplotlib", "pygame")


def loaded_after(code: str) -> dict[str, list[str]]:
    """Run ``code`` in a fresh interpreter; the heavy libraries and spoofbench command
    modules it left imported."""
    probe = (
        f"{code}\nimport json, sys\n"
        f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))\n"
        "commands = sorted(m for m in sys.modules if m.startswith('spoofbench.commands.'))\n"
        "print(json.dumps({'heavy': heavy, 'commands': commands}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    )
    return json.loads(out.stdout.splitlines()[-1])


def test_the_detector_registry_loads_no_heavy_library():
    loaded = loaded_after(
        "import spoofbench.detectors as d; d.builtin_detectors(); "
        # (the bound is left out: it builds its attack shape, and the attacks import scipy)
        "[d.make_detector(n) for n in d.builtin_detectors() if n != 'bound']; "
        "d.Nis.default_threshold"
    )
    # The χ² threshold read last is scipy.special's, on first use.
    assert loaded["heavy"] == ["scipy"], loaded
    assert loaded_after("import spoofbench.detectors, spoofbench.cli")["heavy"] == []


def test_a_named_command_imports_that_command_only():
    loaded = loaded_after("from spoofbench.cli import build_parser; build_parser(['detectors'])")
    assert loaded["commands"] == ["spoofbench.commands.common", "spoofbench.commands.detectors"]
    every = loaded_after("from spoofbench.cli import build_parser; build_parser()")["commands"]
    assert "spoofbench.commands.train" in every and "spoofbench.commands.run" in every


def test_named_command_reads_only_a_leading_command_name():
    from spoofbench.cli import COMMANDS, named_command

    assert named_command(["detectors", "--plugin", "x"]) == "detectors"
    assert named_command(["--version"]) is None
    assert named_command(["nonsense"]) is None
    assert named_command([]) is None
    assert all(named_command([c, "--help"]) == c for c in COMMANDS)


def probe_json(code: str) -> object:
    """Run ``code`` in a fresh interpreter; the JSON of its last printed line."""
    out = subprocess.run(
        [sys.executable, "-c", f"import json, sys\n{code}"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(out.stdout.splitlines()[-1])


def test_import_spoofbench_and_the_full_help_load_no_pandas():
    """``--help`` costs what gymnasium costs (the registration needs it), not pandas too:
    the Episode schema is a lazy name of the package."""
    assert (
        probe_json(
            "import spoofbench\n"
            "from spoofbench.cli import build_parser\n"
            "build_parser().format_help()\n"
            "print(json.dumps(sorted(m for m in ('pandas', 'spoofbench.episode', "
            "'spoofbench.attacks') if m in sys.modules)))"
        )
        == []
    )
    assert probe_json(
        "from spoofbench import Episode, OBS_COLUMNS\n"
        "print(json.dumps([Episode.__module__, 'pandas' in sys.modules, len(OBS_COLUMNS)]))"
    ) == ["spoofbench.episode", True, 13]


def test_a_scenario_check_leaves_pyplot_unloaded_until_it_is_used():
    """highway-env imports pyplot at module level; the command defers it, and a caller
    that does use pyplot gets the real module on first use."""
    got = probe_json(
        "from spoofbench.cli import defer_pyplot\n"
        "defer_pyplot()\n"
        "from spoofbench.world import load_scenario\n"
        "load_scenario('highway')\n"
        "checked = ['highway_env' in sys.modules, 'matplotlib.figure' in sys.modules]\n"
        "import matplotlib.pyplot as plt\n"
        "fig = plt.figure()\n"
        "print(json.dumps([*checked, type(fig).__name__, type(plt).__name__]))"
    )
    assert got == [True, False, "Figure", "module"]


def test_only_the_process_s_own_command_defers_pyplot_and_freezes_the_collector():
    """``main(argv)`` (a test, a script) leaves its process as it was; ``main()``, the
    console script's call, defers pyplot and freezes the collector before the exit."""
    got = probe_json(
        "import gc\n"
        "from spoofbench import cli\n"
        "def state():\n"
        "    lazy = any(isinstance(f, cli._LazyPyplot) for f in sys.meta_path)\n"
        "    return [lazy, gc.get_freeze_count() > 0]\n"
        "cli.main(['detectors'])\n"
        "given = state()\n"
        "sys.argv = ['spoofbench', 'detectors']\n"
        "cli.main()\n"
        "print(json.dumps([given, state()]))"
    )
    assert got == [[False, False], [True, True]]
