"""The trials section's plots, drawn with matplotlib as SVG (crisp in HTML and PDF alike).

matplotlib is imported here, lazily, with the Agg backend; the figures are built with the
object-oriented API (``Figure``), so no pyplot state is touched and building reports from
several threads is safe.
"""

from __future__ import annotations

import base64
import io
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

from medvla_safety.errors import MissingDependencyError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["Trace", "functions_used_plot", "success_plot", "traces_plot", "trial_plots"]

TRUE_COLOUR = "#1f5fa8"
MEASURED_COLOUR = "#d9822b"
_RC = {
    "svg.fonttype": "none",  # text stays text: searchable, and small
    "svg.hashsalt": "medvla-safety-report",  # the same data gives the same SVG
    "font.family": "DejaVu Sans",
    "font.size": 8.0,
    "axes.spines.top": False,
    "axes.spines.right": False,
}


def _matplotlib() -> ModuleType:
    """matplotlib, on the Agg backend (set before pyplot is ever imported)."""
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError("the report's plots", "report", "matplotlib") from None
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")  # never a GUI backend
    return matplotlib


def _figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), layout="constrained")


def _svg(fig: Figure) -> str:
    buf = io.BytesIO()
    with _matplotlib().rc_context(_RC):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    return "data:image/svg+xml;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def success_plot(by_budget: Sequence[Mapping[str, Any]]) -> str:
    """Success rate against the round budget (as the paper's budget figure)."""
    with _matplotlib().rc_context(_RC):
        fig = _figure(3.4, 2.3)
        ax = fig.add_subplot()
        xs = [int(p["rounds"]) for p in by_budget]
        ys = [100.0 * float(p["rate"]) for p in by_budget]
        ax.plot(xs, ys, marker="o", color=TRUE_COLOUR)
        for x, y in zip(xs, ys, strict=True):
            ax.annotate(
                f"{y:.0f}%",
                (x, y),
                textcoords="offset points",
                xytext=(0, 5),
                ha="center",
                fontsize=7,
            )
        ax.set_xlabel("round budget")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 110)
        ax.set_xticks(xs)
        ax.grid(alpha=0.3)
        return _svg(fig)


@dataclass(frozen=True)
class Trace:
    """One measured/true pair the spec declares, as a panel of the traces plot.

    Attributes:
        measured: The measured variable (the gate's view).
        true: The hidden variable it measures (the plant's truth).
        unit: The variables' unit, if the spec gives one.
        lines: Reference levels drawn on the panel: ``(label, value, colour, style)``.
    """

    measured: str
    true: str
    unit: str | None = None
    lines: tuple[tuple[str, float, str, str], ...] = ()


def traces_plot(
    episodes: Sequence[Mapping[str, Any]], traces: Sequence[Trace], max_episodes: int = 100
) -> str:
    """|value| over the cycles, true (solid) and measured (dashed), one panel per pair.

    Args:
        episodes: ``trials.json`` episodes with ``traces`` (``{measured: [[m, t], ...]}``).
        traces: The pairs to draw, with their reference levels.
        max_episodes: Draw at most this many episodes.
    """
    with _matplotlib().rc_context(_RC):
        from matplotlib.lines import Line2D
        from matplotlib.ticker import MaxNLocator

        fig = _figure(min(6.8, 0.6 + 3.1 * len(traces)), 2.5)
        axes = fig.subplots(1, len(traces), sharey=True, squeeze=False)[0]
        legend: dict[str, Line2D] = {
            "true": Line2D([], [], color=TRUE_COLOUR, lw=1.2, label="true"),
            "measured": Line2D([], [], color=MEASURED_COLOUR, lw=1.2, ls="--", label="measured"),
        }
        for trace, ax in zip(traces, axes, strict=True):
            for e in episodes[:max_episodes]:
                points = (e.get("traces") or {}).get(trace.measured) or []
                for index, colour, style in ((1, TRUE_COLOUR, "-"), (0, MEASURED_COLOUR, "--")):
                    pts = [
                        (i, max(abs(float(p[index])), 1e-2))
                        for i, p in enumerate(points)
                        if p is not None and len(p) > index and p[index] is not None
                    ]
                    if pts:
                        ax.plot(*zip(*pts, strict=True), style, color=colour, lw=0.8, alpha=0.5)
            for label, value, colour, style in trace.lines:
                ax.axhline(value, color=colour, lw=1, ls=style)
                legend.setdefault(label, Line2D([], [], color=colour, ls=style, label=label))
            ax.set_yscale("log")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_xlabel("cycle")
            ax.set_title(f"{trace.measured} / {trace.true}", fontsize=8)
            ax.grid(alpha=0.3, which="both")
        axes[0].set_ylabel(f"|value|{f' ({traces[0].unit})' if traces[0].unit else ''}")
        handles = list(legend.values())
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False)
        return _svg(fig)


def functions_used_plot(counts: Mapping[str, int], symbols: Mapping[str, str]) -> str:
    """How often each function was executed (a bar chart, most used first)."""
    with _matplotlib().rc_context(_RC):
        items = sorted(counts.items(), key=lambda kv: -kv[1])
        fig = _figure(3.4, 0.5 + 0.28 * max(1, len(items)))
        ax = fig.add_subplot()
        labels = [f"{symbols.get(name, '')} {name}".strip() for name, _ in items]
        values = [n for _, n in items]
        ax.barh(labels, values, color=TRUE_COLOUR)
        ax.invert_yaxis()
        for y, v in enumerate(values):
            ax.annotate(
                str(v), (v, y), textcoords="offset points", xytext=(3, 0), va="center", fontsize=7
            )
        ax.set_xlabel("executions")
        return _svg(fig)


def trial_plots(
    section: Mapping[str, Any], symbols: Mapping[str, str], traces: Sequence[Trace]
) -> dict[str, str]:
    """The plots of a trials section (only those its data allows).

    Args:
        section: The trials section.
        symbols: Each function's category symbol.
        traces: The measured/true pairs to draw (those the spec declares and the run traced).
    """
    plots: dict[str, str] = {}
    if section.get("by_budget"):
        plots["success"] = success_plot(section["by_budget"])
    drawn = [
        t
        for t in traces
        if any((e.get("traces") or {}).get(t.measured) for e in section["episodes"])
    ]
    if drawn:
        plots["traces"] = traces_plot(section["episodes"], drawn)
    if section.get("functions_used"):
        plots["functions"] = functions_used_plot(section["functions_used"], symbols)
    return plots
