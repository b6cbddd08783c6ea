"""Render a ranked board: ``results/leaderboard.md`` and one static HTML page.

Both show the same table (docs/leaderboard.md, 'The page'): the bound first, in its own
row and never ranked; the honest entries in rank order; the flagged ones after them. The
page is one self-contained file (inline style and a few lines of script that sort the
table when a header is clicked, the bound's row staying put and the flagged rows staying
below the honest ones) and shows the sweep's figures as relative ``<img>`` links. Nothing
in either depends on the time it was written, so the same entries give the same bytes.
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spoofbench import atomic
from spoofbench.leaderboard.entries import entry_path
from spoofbench.leaderboard.rank import Board, FamilyScore, Row

__all__ = ["BoardInfo", "Cell", "FIGURE_KINDS", "figures", "render_html", "render_markdown"]

#: The figures of one family and velocity, in the order the page shows them.
FIGURE_KINDS = ("delay", "detection", "offset")


@dataclass(frozen=True)
class BoardInfo:
    """What the board states besides its rows: the suite, the tracks, the MDR's horizon
    and probability, the target false-alarm rate and the command that regenerates it."""

    suite: str
    velocity: str
    av_gps_track: str
    horizon_s: float | None
    p: float | None
    target_far_per_hour: float | None
    command: str
    #: Each family's rate unit (families not listed: their attack family's unit).
    units: dict[str, str] = field(default_factory=dict)
    #: ``scenario-profile`` folders of the figures, where the sweep has several pairs.
    figure_folders: tuple[str, ...] = ()


@dataclass(frozen=True)
class Cell:
    """One table cell: the text shown and the value the page sorts by (None: missing,
    sorted last either way)."""

    text: str
    value: float | str | None


def _unit(family: str, units: dict[str, str] | None = None) -> str:
    if units and family in units:
        return units[family]
    from spoofbench.attacks import attack_class

    try:
        return attack_class(family).rate_unit
    except Exception:  # a custom attack name the suite did not map: no unit shown
        return ""


def _g(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _mdr_cell(score: FamilyScore, grid: Sequence[float]) -> Cell:
    if score.mdr is None:
        # Beyond the grid: sorts after every MDR, before a family the entry lacks.
        return Cell(f"> {_g(max(grid))}" if grid else "–", math.inf if grid else None)
    return Cell(_g(score.mdr), score.mdr)


def _delay_cell(score: FamilyScore) -> Cell:
    if score.delay_s is None:
        return Cell("–", None)
    return Cell(f"{score.delay_s:.1f} @{_g(score.delay_rate)}", score.delay_s)


def _harm_cell(score: FamilyScore) -> Cell:
    """The share alarmed before harm at the delay's rate, and the median margin."""
    if score.before_harm is None:
        return Cell("–", None)
    margin = "" if score.harm_margin_s is None else f" (+{score.harm_margin_s:.1f} s)"
    return Cell(f"{100 * score.before_harm:.0f} %{margin}", score.before_harm)


def _av_gps_cell(entry: dict[str, Any], dataset: str) -> Cell:
    metrics = (entry["av_gps"] or {}).get(dataset)
    f1 = None if metrics is None else metrics.get("f1")
    return Cell("–", None) if f1 is None else Cell(f"{f1:.3f}", f1)


def _datasets(board: Board) -> list[str]:
    rows = [*board.bounds, *board.ranked, *board.flagged]
    return sorted({d for r in rows for d in (r.entry["av_gps"] or {})})


def columns(board: Board, units: dict[str, str] | None = None) -> list[str]:
    """The table's header, in order."""
    head = ["rank", "detector"]
    for family in board.families:
        unit = _unit(family, units)
        head += [
            f"{family} MDR ({unit})" if unit else f"{family} MDR",
            f"{family} delay (s)",
            f"{family} before harm",
        ]
    head += ["grid missed", "FA/h", "step µs", "check"]
    head += [f"AV-GPS {d} F1" for d in _datasets(board)]
    return [*head, "flags"]


def cells(board: Board, row: Row) -> list[Cell]:
    """One row's cells, in :func:`columns` order."""
    entry = row.entry
    rank = Cell("bound (not ranked)", None) if row.rank is None else Cell(str(row.rank), row.rank)
    out = [rank, Cell(entry["name"], entry["name"])]
    for family in board.families:
        score = row.families[family]
        mdr = _mdr_cell(score, board.grids[family])
        if (entry["synthetic"].get(family) or {}).get("reference"):
            # The bound's model cannot represent this family's cells: shown, labelled.
            mdr = Cell(f"{mdr.text} (reference)", mdr.value)
        out += [mdr, _delay_cell(score), _harm_cell(score)]
    out.append(Cell(f"{100 * row.missed_share:.0f} %", row.missed_share))
    fa = entry["false_alarms_per_h"]
    out.append(Cell("–" if fa is None else f"{fa:.2g}" if fa < 10 else f"{fa:.0f}", fa))
    latency = entry["step_latency_us"]
    out.append(Cell("–" if latency is None else f"{latency:.1f}", latency))
    passed = entry["check"]["passed"]
    out.append(Cell("pass" if passed else "FAIL", 1.0 if passed else 0.0))
    out += [_av_gps_cell(entry, d) for d in _datasets(board)]
    out.append(Cell("; ".join(row.flags), "; ".join(row.flags)))
    return out


def _figure_folders(figures_dir: Path, folders: Sequence[str]) -> list[tuple[str, Path]]:
    """(caption prefix, folder): the figures folder itself, and a ``scenario-profile``
    folder per pair where the sweep drew one per pair."""
    return [("", figures_dir)] + [(f"{f}: ", figures_dir / f) for f in folders]


def figures(
    figures_dir: Path, families: Sequence[str], velocity: str, folders: Sequence[str] = ()
) -> list[tuple[str, Path]]:
    """The sweep's figures for the board's track that exist: (caption, path)."""
    found = []
    for prefix, base in _figure_folders(figures_dir, folders):
        for family in families:
            for what in FIGURE_KINDS:
                path = base / f"{family}-{velocity}-{what}.png"
                if path.is_file():
                    found.append((f"{prefix}{family}, {velocity} velocity: {what}", path))
    return found


def detector_figures(
    figures_dir: Path, name: str, velocity: str, folders: Sequence[str] = ()
) -> list[tuple[str, Path]]:
    """One detector's own figures (it and the bound) for the board's track."""
    found = []
    for prefix, base in _figure_folders(figures_dir, folders):
        folder = base / name
        paths = sorted(folder.glob(f"*-{velocity}-*.png")) if folder.is_dir() else []
        found += [(f"{prefix}{p.stem}", p) for p in paths]
    return found


def _link(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def _notes(board: Board, info: BoardInfo) -> list[str]:
    far = info.target_far_per_hour
    horizon = "the sweep's horizon" if info.horizon_s is None else f"{info.horizon_s:g} s"
    share = "90 %" if info.p is None else f"{100 * info.p:g} %"
    grids = "; ".join(
        f"{f}: {', '.join(_g(r) for r in board.grids[f])} {_unit(f, info.units)}".rstrip()
        for f in board.families
    )
    return [
        f"Suite `{info.suite}`; track: {info.velocity} GNSS velocity, AV-GPS "
        f"{info.av_gps_track}. Rates: {grids}.",
        "Thresholds frozen on clean calibration drives before any test cell, every detector "
        + (f"at {far:g} false alarm(s) per hour" if far else "at the suite's target FA/h")
        + " (matched FAR); FA/h is measured on the held-out clean twins.",
        f"MDR: the lowest rate detected with at least {share} probability within {horizon} "
        "of onset, at that rate and at every faster one; `> r`: not even at the fastest "
        "rate r.",
        "Ranking (docs/leaderboard.md, 'Ranking'): per family MDR (lower is better), then "
        "the median delay at the MDR (`delay @rate`; at the fastest rate without an MDR); "
        "across families the share of the rate grid below the MDRs (`grid missed`), then "
        "the delays.",
        "The bound is told the true attack and sensor models: shown, never ranked. Flagged "
        "entries (failed `spoofbench check`, or beat the bound beyond the sampling error) "
        "rank after every honest entry.",
        "`step µs`: median time of one `env.step` with the detector as the only wrapper "
        "(the bare environment's cost included); a timing, so it varies between machines.",
    ]


# -- markdown --------------------------------------------------------------------------------
def _md(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(board: Board, info: BoardInfo, figures_dir: Path, out: Path) -> str:
    """``results/leaderboard.md`` for ``board``; ``out`` is the folder it is written to
    (the links are relative to it)."""
    head = columns(board, info.units)
    lines = [
        f"# Robustness leaderboard · suite `{info.suite}`",
        "",
        "Generated by `spoofbench leaderboard`; do not edit by hand. Regenerate with",
        "",
        "```bash",
        info.command,
        "```",
        "",
        *[f"- {note}" for note in _notes(board, info)],
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for row in [*board.bounds, *board.ranked, *board.flagged]:
        shown = [c.text for c in cells(board, row)]
        link = _link(entry_path(out / "leaderboard" / "entries", row.name), out)
        shown[1] = f"[{_md(shown[1])}]({link})"
        lines.append("| " + " | ".join(_md(t) for t in shown) + " |")
    if not board.ranked and not board.flagged:
        lines += ["", "No entries to rank."]
    shown_figures = figures(figures_dir, board.families, info.velocity, info.figure_folders)
    lines += ["", "## Figures", ""]
    if not shown_figures:
        lines.append(f"No figures under `{_link(figures_dir, out)}` for this track.")
    for caption, path in shown_figures:
        lines.append(f"- [{caption}]({_link(path, out)})")
    return "\n".join(lines) + "\n"


# -- HTML ------------------------------------------------------------------------------------
_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; background: #fff; }
table { border-collapse: collapse; font-size: 14px; }
th, td { border: 1px solid #ccc; padding: 4px 8px; text-align: right; white-space: nowrap; }
th { background: #eee; cursor: pointer; user-select: none; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td:nth-child(2), th:nth-child(2), td:last-child, th:last-child { text-align: left; }
tbody.bound td { background: #f4f4f4; font-style: italic; }
tbody.flagged td { background: #fff3e0; }
td.flag { color: #b00020; font-weight: bold; }
figure { display: inline-block; margin: 1em; }
figure img { max-width: 640px; border: 1px solid #ccc; }
"""

#: Sorts every tbody marked "sortable" by the clicked column; the bound's tbody stays
#: first and the flagged tbody last, so sorting never lifts a flagged row above an
#: honest one. Missing values sort last in either direction.
_SCRIPT = """
document.querySelectorAll("#board thead th").forEach(function (th, col) {
  th.addEventListener("click", function () {
    var asc = th.getAttribute("aria-sort") !== "ascending";
    document.querySelectorAll("#board thead th").forEach(function (other) {
      other.removeAttribute("aria-sort");
    });
    th.setAttribute("aria-sort", asc ? "ascending" : "descending");
    document.querySelectorAll("#board tbody.sortable").forEach(function (tb) {
      var rows = Array.prototype.slice.call(tb.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].dataset.value, y = b.cells[col].dataset.value;
        if (x === "" || y === "") { return (x === "") - (y === ""); }
        var nx = Number(x), ny = Number(y);
        var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : (nx > ny) - (nx < ny);
        return asc ? c : -c;
      });
      rows.forEach(function (r) { tb.appendChild(r); });
    });
  });
});
"""


def _value(value: float | str | None) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return html.escape(value, quote=True)
    return "Infinity" if value == math.inf else repr(float(value))


def _html_row(board: Board, row: Row, entries_link: str) -> str:
    out = []
    for i, cell in enumerate(cells(board, row)):
        text = html.escape(cell.text)
        if i == 1:
            version = html.escape(row.entry["version"])
            text = f'<a href="{html.escape(entries_link)}" title="{version}">{text}</a>'
        cls = ' class="flag"' if i == len(cells(board, row)) - 1 and row.flags else ""
        out.append(f'<td data-value="{_value(cell.value)}"{cls}>{text}</td>')
    return f'<tr data-name="{html.escape(row.name, quote=True)}">' + "".join(out) + "</tr>"


def render_html(board: Board, info: BoardInfo, figures_dir: Path, page_dir: Path) -> str:
    """The static page for ``board``; ``page_dir`` is the folder it is written to (the
    figure and entry links are relative to it)."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns(board, info.units))

    def body(rows: list[Row], cls: str) -> str:
        if not rows:
            return ""
        inner = "\n".join(
            _html_row(board, r, _link(entry_path(page_dir / "entries", r.name), page_dir))
            for r in rows
        )
        return f'<tbody class="{cls}">\n{inner}\n</tbody>'

    notes = "\n".join(f"<li>{_inline(n)}</li>" for n in _notes(board, info))
    figs = (
        "\n".join(
            f'<figure><img src="{html.escape(_link(p, page_dir))}" alt="{html.escape(c)}">'
            f"<figcaption>{html.escape(c)}</figcaption></figure>"
            for c, p in figures(figures_dir, board.families, info.velocity, info.figure_folders)
        )
        or f"<p>No figures under {html.escape(_link(figures_dir, page_dir))} for this track.</p>"
    )
    per_detector = []
    for row in [*board.bounds, *board.ranked, *board.flagged]:
        links = ", ".join(
            f'<a href="{html.escape(_link(p, page_dir))}">{html.escape(c)}</a>'
            for c, p in detector_figures(figures_dir, row.name, info.velocity, info.figure_folders)
        )
        if links:
            per_detector.append(f"<li>{html.escape(row.name)}: {links}</li>")
    detector_list = f"<ul>{''.join(per_detector)}</ul>" if per_detector else ""
    title = f"spoofbench robustness leaderboard · suite {info.suite}"
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>{_STYLE}</style>
</head>
<body>
<h1>{html.escape(title)}</h1>
<p>Generated by <code>spoofbench leaderboard</code>; regenerate with
<code>{html.escape(info.command)}</code>. Click a column header to sort.</p>
<ul>
{notes}
</ul>
<table id="board">
<thead><tr>{head}</tr></thead>
{body(board.bounds, "bound")}
{body(board.ranked, "ranked sortable")}
{body(board.flagged, "flagged sortable")}
</table>
<h2>Figures</h2>
<section id="figures">
{figs}
</section>
{detector_list}
<script>{_SCRIPT}</script>
</body>
</html>
"""


def _inline(text: str) -> str:
    """Markdown backticks as <code>, the rest escaped."""
    parts = text.split("`")
    return "".join(
        f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts)
    )


def write_board(board: Board, info: BoardInfo, figures_dir: Path, out: Path) -> tuple[Path, Path]:
    """Write ``<out>/leaderboard.md`` and ``<out>/leaderboard/index.html`` (atomically)."""
    page_dir = out / "leaderboard"
    page_dir.mkdir(parents=True, exist_ok=True)
    md, page = out / "leaderboard.md", page_dir / "index.html"
    atomic.write_text(md, render_markdown(board, info, figures_dir, out))
    atomic.write_text(page, render_html(board, info, figures_dir, page_dir))
    return md, page
