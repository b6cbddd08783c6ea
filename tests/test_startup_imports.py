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
