"""Validation of detector constructor options, so every bad value is one line that names
the detector and the option."""

from __future__ import annotations

import math
from typing import Any

from spoofbench.errors import ConfigError


def number_option(
    owner: str,
    option: str,
    value: Any,
    *,
    low: float = 0.0,
    inclusive: bool = False,
    integer: bool = False,
    none_means: str | None = None,
) -> Any:
    """Return ``value`` if it is a finite number above ``low`` (or ``>= low`` when
    ``inclusive``; whole when ``integer``), or None when ``none_means`` says what None
    does; else raise :class:`ConfigError`."""
    if value is None and none_means is not None:
        return value
    kinds = (int,) if integer else (int, float)
    ok = (
        not isinstance(value, bool)
        and isinstance(value, kinds)
        and math.isfinite(value)
        and (value >= low if inclusive else value > low)
    )
    if not ok:
        what = "an integer" if integer else "a number"
        extra = f" or None ({none_means})" if none_means is not None else ""
        raise ConfigError(
            f"{owner}: option {option} must be {what} "
            f"{'>=' if inclusive else '>'} {low:g}{extra}, got {value!r}"
        )
    return value
