"""``spoofbench detectors``: list every registered detector, plugins included."""

from __future__ import annotations

import argparse

from spoofbench.commands.common import add_plugin_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "detectors",
        help="list the registered detectors",
        description="List every registered detector (built-in and from packages declaring "
        "the 'spoofbench.detectors' entry-point group) with its score kind, "
        "whether it is a bound (reported, never ranked) and what it does. An entry point "
        "that does not import, or is not a Detector, is skipped with one warning line.",
    )
    add_plugin_option(parser)
    parser.set_defaults(func=run)


def detector_table() -> list[tuple[str, str, str, str]]:
    """Rows ``(name, kind, bound, description)`` of every registered detector."""
    from spoofbench.detectors import DETECTORS

    rows = []
    for name in DETECTORS.names():
        cls = DETECTORS.get(name)
        rows.append(
            (
                name,
                str(cls.score_kind),
                "bound" if cls.is_bound else "",
                str(cls.description).strip(),
            )
        )
    return rows


def run(args: argparse.Namespace) -> int:
    rows = [("detector", "kind", "bound", "description"), *detector_table()]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for row in rows:
        print(
            "  ".join(cell.ljust(w) for cell, w in zip(row[:3], widths, strict=True))
            + "  "
            + row[3]
        )
    return 0
