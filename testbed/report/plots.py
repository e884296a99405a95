"""The paper's "Performance comparison" figure, from the rows of a batch.

One panel per metric (mission length, total staleness); in each, a group of bars per
experiment (scenario) and a bar per strategy: the mean over the completed repeats, with
whiskers from the minimum to the maximum. A group whose runs all failed gets no bar but a
red cross and "failed"; a bar with some failed repeats is labelled "k/n failed".

Matplotlib's object API on the Agg canvas only (no pyplot, no display, no global state),
written atomically as PNG. :func:`performance` returns a description of what it drew
(bars, failure marks), so tests can check the content and not only the pixels.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from testbed import files
from testbed.report.summary import summarize

METRICS = ("mission_length", "total_staleness")
LABELS = {"mission_length": "Mission length (steps)", "total_staleness": "Total staleness (steps)"}
COLOURS = {"aware": "#2c7bb6", "unaware": "#d7191c", "optimistic": "#fdae61"}
PANEL_SIZE_IN = (5.0, 4.5)
DPI = 100


def performance(rows: Sequence[dict[str, Any]], path: str | Path, metrics: Sequence[str] = METRICS) -> dict[str, Any]:
    """Draw the figure for ``rows`` (batch rows) into ``path`` (PNG); return what was drawn.

    The image is ``len(metrics) * 500`` x 450 pixels, whatever the data.
    """
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"unknown metric {m!r}, expected one of {METRICS}")
    summary = summarize(rows)
    scenarios = list(dict.fromkeys(s["scenario"] for s in summary))
    strategies = list(dict.fromkeys(s["strategy"] for s in summary))
    cell = {(s["scenario"], s["strategy"]): s for s in summary}

    fig = Figure(figsize=(PANEL_SIZE_IN[0] * len(metrics), PANEL_SIZE_IN[1]), dpi=DPI)
    FigureCanvasAgg(fig)
    drawn: dict[str, Any] = {"bars": [], "failed": [], "size": None}
    width = 0.8 / max(1, len(strategies))
    for k, metric in enumerate(metrics):
        ax = fig.add_subplot(1, len(metrics), k + 1)
        top = 1.0
        for j, strategy in enumerate(strategies):
            colour = COLOURS.get(strategy, f"C{j}")
            for i, scenario in enumerate(scenarios):
                s = cell.get((scenario, strategy))
                if s is None:
                    continue
                x = i + (j - (len(strategies) - 1) / 2) * width
                stat = s[metric]
                if stat is None:  # every repeat failed: no number to draw
                    ax.plot([x], [0], marker="x", color="red", markersize=12, mew=2.5, zorder=3, clip_on=False)
                    ax.annotate("failed", (x, 0), xytext=(0, 9), textcoords="offset points", ha="center",
                                color="red", fontsize=8, rotation=90, va="bottom")
                    drawn["failed"].append({"metric": metric, "scenario": scenario, "strategy": strategy, "runs": s["runs"]})
                    continue
                lo, hi = stat.mean - stat.min, stat.max - stat.mean
                ax.bar([x], [stat.mean], width=width * 0.95, color=colour, edgecolor="black", linewidth=0.6,
                       yerr=[[lo], [hi]], capsize=3, error_kw={"elinewidth": 1})
                ax.annotate(_num(stat.mean), (x, stat.max), xytext=(0, 2), textcoords="offset points",
                            ha="center", va="bottom", fontsize=7)
                top = max(top, stat.max)
                bar = {"metric": metric, "scenario": scenario, "strategy": strategy, "mean": stat.mean,
                       "min": stat.min, "max": stat.max, "runs": s["runs"], "failed_runs": s["failed"]}
                drawn["bars"].append(bar)
                if s["failed"]:
                    ax.annotate(f"{s['failed']}/{s['runs']} failed", (x, stat.max), xytext=(0, 12),
                                textcoords="offset points", ha="center", color="red", fontsize=7)
                    drawn["failed"].append({"metric": metric, "scenario": scenario, "strategy": strategy, "runs": s["runs"],
                                            "failed_runs": s["failed"]})
        ax.set_xticks(range(len(scenarios)))
        ax.set_xticklabels(scenarios, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(LABELS[metric])
        ax.set_ylim(0, top * 1.25 + 0.5)
        ax.set_xlim(-0.6, len(scenarios) - 0.4)
        ax.set_title(LABELS[metric].split(" (")[0])
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        handles = [_patch(COLOURS.get(st, f"C{j}"), st) for j, st in enumerate(strategies)]
        if handles:
            ax.legend(handles=handles, fontsize=8, loc="upper left")
    fig.suptitle("Performance comparison", fontsize=12)
    fig.subplots_adjust(left=0.08 if len(metrics) > 1 else 0.14, right=0.98, bottom=0.15, top=0.86, wspace=0.25)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    files.write_bytes(path, buf.getvalue())
    drawn["size"] = (int(round(fig.get_figwidth() * DPI)), int(round(fig.get_figheight() * DPI)))
    drawn["path"] = str(path)
    return drawn


def _patch(colour: str, label: str) -> Any:
    from matplotlib.patches import Patch

    return Patch(facecolor=colour, edgecolor="black", label=label)


def _num(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"
