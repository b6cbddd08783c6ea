"""Curve figures: a PNG of one curve measure against attack rate, with the CSV behind it.

Every figure a run or a sweep writes comes from here, so every one draws the same way:
rate on a log axis, one line per detector in the curve's order, the bound dashed black
and labelled as never ranked, and the data written beside the picture
(``path.with_suffix(".csv")``) so that no number exists only as pixels. The bytes depend
on the curve and the matplotlib version alone: matplotlib's default style (not the
user's matplotlibrc), a fixed size and dpi, no software or time stamp in the PNG.
What each figure shows: docs/scoring.md, 'Curves'.
"""

from __future__ import annotations

import io
import itertools
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from spoofbench import atomic
from spoofbench.curves import CURVE_COLUMNS, MDR_PROBABILITY
from spoofbench.errors import ConfigError
from spoofbench.harm import OFF_ROAD_M

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["DPI", "FIGURE_SIZE_IN", "WHAT", "bound_label", "curve_figure", "plot_curve"]

#: Dots per inch and size (inches) of every curve PNG: fixed, so the bytes are too.
DPI = 100
FIGURE_SIZE_IN = (8.0, 4.8)
#: Characters per line of a figure's title (longer titles wrap).
TITLE_WIDTH = 72

#: What each figure plots: (line column, band low column, band high column, y label).
WHAT: dict[str, tuple[str, str, str, str]] = {
    "delay": (
        "median_delay_s",
        "delay_q25_s",
        "delay_q75_s",
        "median detection delay (s); band: IQR of detected events",
    ),
    "detection": (
        "detected_within_horizon",
        "detected_within_horizon_low",
        "detected_within_horizon_high",
        "share detected within the horizon; band: 95 % Wilson",
    ),
    "offset": (
        "median_offset_m",
        "offset_q25_m",
        "offset_q75_m",
        "median offset at detection (m); band: IQR",
    ),
}


def bound_label(name: str, status: str) -> str:
    """A bound's legend entry: never ranked, and a reference where its model is not exact."""
    kind = "" if (status or "bound") == "bound" else "reference, "
    return f"{name} ({kind}not ranked)"


def curve_figure(curve: pd.DataFrame, what: str, title: str) -> Figure:
    """The figure :func:`plot_curve` saves (for a caller that wants to inspect or embed
    it). Built on an Agg canvas of its own, never through pyplot's global state."""
    if what not in WHAT:
        raise ConfigError(f"figure {what!r}: give one of {', '.join(WHAT)}")
    missing = [c for c in CURVE_COLUMNS if c not in curve]
    if missing:
        raise ConfigError(
            f"figure {what!r}: the curve lacks column(s) {', '.join(missing)}; pass the "
            "output of spoofbench.curves.curve_rows"
        )
    if curve.empty:
        raise ConfigError(f"figure {what!r}: the curve has no rows; nothing to plot")
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator

    column, low, high, ylabel = WHAT[what]
    with matplotlib.style.context("default"):
        fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        colours, markers = itertools.cycle(_COLOURS), itertools.cycle(_MARKERS)
        for name in dict.fromkeys(curve["detector"]):
            rows = curve[curve["detector"] == name].sort_values("rate", kind="stable")
            x = rows["rate"].to_numpy(dtype=float)
            y = rows[column].to_numpy(dtype=float)
            bound = bool(rows["is_bound"].iloc[0])
            style: dict[str, Any]
            if bound:
                label = bound_label(str(name), str(rows["bound_status"].iloc[0]))
                style = {"color": "black", "linestyle": "--", "marker": "x", "zorder": 3}
            else:
                label = str(name)
                style = {"color": next(colours), "linestyle": "-", "marker": next(markers)}
            if rows["error"].astype(bool).any():
                label += " (failed)"
            elif not np.isfinite(y).any():
                label += " (no detection)"
            ax.plot(x, y, label=label, linewidth=1.6, markersize=5, **style)
            ax.fill_between(
                x,
                rows[low].to_numpy(dtype=float),
                rows[high].to_numpy(dtype=float),
                color=style["color"],
                alpha=0.08 if bound else 0.15,
                linewidth=0,
            )
        if what == "detection":
            ax.axhline(
                MDR_PROBABILITY,
                color="grey",
                linestyle=":",
                linewidth=1,
                label=f"MDR level p = {MDR_PROBABILITY:g}",
            )
            ax.set_ylim(-0.02, 1.02)
        elif what == "offset":
            ax.axhline(
                OFF_ROAD_M,
                color="red",
                linestyle=":",
                linewidth=1.2,
                label=f"harm threshold ({OFF_ROAD_M:g} m: off the road)",
            )
        rates = sorted(set(curve["rate"].astype(float)))
        ax.set_xscale("log")
        ax.set_xticks(rates, labels=[f"{r:g}" for r in rates])
        ax.xaxis.set_minor_locator(NullLocator())
        if len(rates) == 1:
            ax.set_xlim(rates[0] / 2, rates[0] * 2)
        ax.set_xlabel("attack rate (log scale)")
        ax.set_ylabel(ylabel, fontsize=9)
        # Wrapped, so that a long title is never cut off at the figure's edge.
        ax.set_title("\n".join(textwrap.wrap(title, TITLE_WIDTH)), fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def plot_curve(curve: pd.DataFrame, what: str, path: Path, title: str) -> Path:
    """Write ``path`` (PNG) of ``what`` (:data:`WHAT`: ``delay``, ``detection`` or
    ``offset``) against rate, and the curve behind it at ``path.with_suffix(".csv")``,
    each atomically; the same curve gives the same bytes. Returns ``path``."""
    path = Path(path)
    fig = curve_figure(curve, what, title)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    atomic.write_bytes(path, buffer.getvalue())
    atomic.write_text(path.with_suffix(".csv"), curve.to_csv(index=False))
    return path


#: Line colours (matplotlib's default cycle, which has no black: that is the bound's) and
#: markers, cycled so that lines sharing a colour still differ by marker.
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
            "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")  # fmt: skip
_MARKERS = ("o", "s", "^", "v", "D", "P", "*", "<", ">", "h", "p")
