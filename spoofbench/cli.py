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
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from importlib import import_module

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
    """Run one command line; every way out is an exit status and at most one line."""
    if not debug():
        warnings.formatwarning = _one_line_warning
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
