"""The ``spoofbench`` command line.

Each subcommand lives in :mod:`spoofbench.commands` as a module with
``add_parser(subparsers)``; the parser it adds sets ``func``. Errors a user can fix are
printed as one line (``spoofbench: error: …``) with exit status 2, never a traceback;
Ctrl-C at any point of a command (its imports included) is one line and exit status 130.
``SPOOFBENCH_DEBUG=1`` shows the full traceback instead, for developers
(README.md, 'Folders and environment variables').

A command line that names its command imports that command's module only (``spoofbench
detectors`` never loads the simulator, torch or the training code); ``spoofbench --help``
and a bad command name import them all, to list them.

When :func:`main` is the process's command (called without ``argv``, as the console
script and ``python -m spoofbench.cli`` do), two costs that buy the command nothing are
skipped: matplotlib.pyplot, which highway-env imports at module level, loads only if
something uses it (:func:`defer_pyplot`), and the interpreter's exit does not sweep every
object for garbage (:func:`gc.freeze`).
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.machinery import ModuleSpec
    from types import ModuleType

from spoofbench.errors import SpoofbenchError

#: Subcommand modules, in the order ``spoofbench --help`` lists them.
COMMANDS = (
    "run",
    "adaptive",
    "episode",
    "detectors",
    "check",
    "data",
    "eval",
    "train",
    "ablate",
    "sweep",
    "leaderboard",
)
#: Set to 1 to see the full traceback of a one-line error or an interrupt.
DEBUG_ENV = "SPOOFBENCH_DEBUG"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a single line that points at ``--help``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(commands: Sequence[str] = COMMANDS) -> argparse.ArgumentParser:
    """The parser with the subcommands ``commands`` (by default every one)."""
    parser = OneLineParser(
        prog="spoofbench",
        description="Benchmark detectors of gradual GNSS spoofing on road vehicles.",
    )
    from spoofbench import __version__

    parser.add_argument("--version", action="version", version=f"spoofbench {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=OneLineParser)
    for name in commands:
        try:
            module = import_module(f"spoofbench.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"spoofbench.commands.{name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def named_command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` starts with, if it is one of :data:`COMMANDS`."""
    return argv[0] if argv and argv[0] in COMMANDS else None


def debug() -> bool:
    """Whether ``$SPOOFBENCH_DEBUG`` asks for tracebacks (any value but empty, 0, false, no)."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command line; every way out is an exit status and at most one line.

    Without ``argv`` (``sys.argv`` is read) this is the process's command, so it also
    defers pyplot and freezes the garbage collector's objects before returning (see the
    module docstring); a caller that passes ``argv`` (a test, a script) keeps its process
    as it was."""
    if not debug():
        warnings.formatwarning = _one_line_warning
    whole_process = argv is None
    if whole_process:
        defer_pyplot()
    try:
        return _main_guarded(argv)
    finally:
        if whole_process:
            # What is left is torn down at exit anyway; sweeping it for cycles first costs
            # 0.2-0.8 s once torch, pandas and scikit-learn are loaded.
            gc.freeze()


def _main_guarded(argv: Sequence[str] | None) -> int:
    """:func:`_main` with every error, broken pipe and Ctrl-C turned into an exit status."""
    try:
        return _main(argv)
    except SpoofbenchError as exc:
        _show_traceback()
        print(f"spoofbench: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `spoofbench detectors | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt as exc:
        _show_traceback()
        print(f"spoofbench: {interrupted(exc)}", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = named_command(argv)
    parser = build_parser([command] if command else COMMANDS)
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


class _LazyPyplot:
    """A ``sys.meta_path`` finder (not an :class:`importlib.abc.MetaPathFinder`, whose
    import costs --help 20 ms) that finds ``matplotlib.pyplot`` once, with a loader that
    runs the module on its first attribute use (:class:`importlib.util.LazyLoader`), and
    then leaves ``sys.meta_path``."""

    def find_spec(
        self, name: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if name != "matplotlib.pyplot":
            return None
        import importlib.util

        sys.meta_path.remove(self)
        for finder in sys.meta_path:
            spec = finder.find_spec(name, path, target) if hasattr(finder, "find_spec") else None
            if spec is not None:
                break
        else:
            return None
        if spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = importlib.util.LazyLoader(spec.loader)
        return spec


def defer_pyplot() -> None:
    """Make a later ``import matplotlib.pyplot`` cheap until pyplot is used.

    highway-env imports pyplot at module level (``highway_env/vehicle/dynamics.py``, for a
    plotting helper no command calls), which costs about 0.4 s of every command that
    checks a scenario; spoofbench's figures draw on their own Agg canvas
    (:mod:`spoofbench.figures`), never through pyplot. A lazy module loads in full as soon
    as anything reads one of its attributes, so a user of pyplot sees no difference.
    Nothing happens if pyplot is loaded already or the finder is installed."""
    if "matplotlib.pyplot" in sys.modules or any(isinstance(f, _LazyPyplot) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _LazyPyplot())


def interrupted(exc: KeyboardInterrupt) -> str:
    """The line for Ctrl-C: a run's interrupt says what its folder holds."""
    folder, published = getattr(exc, "folder", None), getattr(exc, "published", None)
    if folder is None or published is None:
        return "interrupted"
    if published:
        return f"interrupted after the run was complete; its result is in {folder}"
    return f"interrupted; the run was not written and {folder} holds what it held before"


def _one_line_warning(message, category, filename, lineno, line=None) -> str:  # noqa: ANN001
    """A warning as the CLI prints it: one line, no source location (that is for
    ``SPOOFBENCH_DEBUG=1``)."""
    return f"spoofbench: warning: {' '.join(str(message).split())}\n"


def _show_traceback() -> None:
    if debug():
        traceback.print_exc()


if __name__ == "__main__":
    sys.exit(main())
