"""User-facing errors.

Every error a user can cause by bad input is a :class:`SpoofbenchError` whose message is
one line that names the offending file, column, row or option and says how to fix it.
The CLI prints it without a traceback; library callers can catch the class.
"""

from __future__ import annotations


class SpoofbenchError(Exception):
    """Base class: a problem the user can fix, described in one line."""


class ConfigError(SpoofbenchError, ValueError):
    """A bad option, name or TOML spec."""


class DataError(SpoofbenchError, ValueError):
    """A bad episode table or data file (CSV, cache, checkpoint)."""


class DetectorError(SpoofbenchError, RuntimeError):
    """A detector raised or produced a non-finite score."""


def one_line(exc: BaseException) -> str:
    """``Type: message`` on one line (newlines folded), for errors that quote another."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
