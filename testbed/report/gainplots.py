"""Figures of a sweep: paired-gain box plots per size class, aware against unaware staleness.

:func:`gain_boxes`: one panel per metric; per group (size class) a box of the per-scenario
gains ``baseline - aware`` (above zero: aware better), the scenarios as dots on it. Pairs
whose plans were not all proven optimal are drawn apart, as hollow diamonds beside the box,
and left out of it. :func:`staleness_scatter`: one dot per scenario, unaware's total
staleness across, aware's up, the diagonal where they are equal (below it: aware better);
hollow for pairs not proven optimal. Both use the object API on the Agg canvas, write a PNG
atomically and return what they drew, so tests check the content and not only pixels.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from testbed import files
from testbed.report.statistics import METRICS, Pair, pairs

LABELS = {"mission_length": "mission length", "total_staleness": "total staleness"}
DPI = 100


def _save(fig: Figure, path: str | Path) -> tuple[int, int]:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    files.write_bytes(path, buf.getvalue())
    return int(round(fig.get_figwidth() * DPI)), int(round(fig.get_figheight() * DPI))


def gain_boxes(rows: Sequence[dict[str, Any]], path: str | Path, baseline: str = "unaware") -> dict[str, Any]:
    """Box plots of aware's paired gains over ``baseline``, per group; returns what was drawn."""
    ps = [p for p in pairs(rows, baseline) if p.complete]
    groups = list(dict.fromkeys(p.group for p in ps))
    fig = Figure(figsize=(max(5.0, 1.3 * len(groups) + 2) * len(METRICS) / 1.6, 4.2), dpi=DPI)
    FigureCanvasAgg(fig)
    drawn: dict[str, Any] = {"boxes": [], "apart": [], "baseline": baseline}
    for k, metric in enumerate(METRICS):
        ax = fig.add_subplot(1, len(METRICS), k + 1)
        data, where = [], []
        for i, group in enumerate(groups):
            mine = [p for p in ps if p.group == group]
            proven = [p.gain(metric) for p in mine if p.proven]
            apart = [p.gain(metric) for p in mine if not p.proven]
            if proven:
                data.append(proven)
                where.append(i)
                drawn["boxes"].append({"metric": metric, "group": group, "n": len(proven), "values": proven})
                ax.plot([i + _jitter(j) for j in range(len(proven))], proven, "o", ms=3, alpha=0.5, color="#2c7bb6")
            if apart:
                ax.plot([i + 0.32] * len(apart), apart, "D", ms=5, mfc="none", color="#d95f02")
                drawn["apart"].append({"metric": metric, "group": group, "n": len(apart), "values": apart})
        if data:
            ax.boxplot(data, positions=where, widths=0.5, showfliers=False, medianprops={"color": "black"})
        ax.axhline(0, color="grey", lw=0.8, ls="--")
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels(groups, rotation=25, ha="right", fontsize=7)
        ax.set_xlim(-0.6, max(0.6, len(groups) - 0.4))
        ax.set_ylabel(f"{baseline} - aware ({LABELS[metric]}, steps)")
        ax.set_title(f"gain in {LABELS[metric]}", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Paired gains of aware over {baseline} per scenario (> 0: aware better; "
                 f"hollow: plan not proven optimal)", fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.22, top=0.86, wspace=0.3)
    drawn["size"] = _save(fig, path)
    drawn["path"] = str(path)
    return drawn


def _jitter(j: int) -> float:
    return ((j * 0.618) % 1.0 - 0.5) * 0.3  # deterministic spread, so dots do not hide each other


def staleness_scatter(rows: Sequence[dict[str, Any]], path: str | Path, baseline: str = "unaware") -> dict[str, Any]:
    """Aware's total staleness against ``baseline``'s, one dot per scenario."""
    ps: list[Pair] = [p for p in pairs(rows, baseline) if p.complete]
    groups = list(dict.fromkeys(p.group for p in ps))
    fig = Figure(figsize=(6.0, 5.4), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    drawn: dict[str, Any] = {"points": [], "baseline": baseline}
    top = 1.0
    for j, group in enumerate(groups):
        for proven in (True, False):
            mine = [p for p in ps if p.group == group and p.proven is proven]
            if not mine:
                continue
            xs = [p.other["total_staleness"] for p in mine]  # type: ignore[index]
            ys = [p.aware["total_staleness"] for p in mine]  # type: ignore[index]
            top = max(top, *xs, *ys)
            style = {"color": f"C{j}"} if proven else {"mfc": "none", "color": f"C{j}"}
            ax.plot(xs, ys, "o" if proven else "D", ms=5, alpha=0.7, ls="none",
                    label=group if proven else f"{group} (not proven)", **style)
            drawn["points"] += [{"group": group, "scenario": p.scenario, "x": x, "y": y, "proven": proven}
                                for p, x, y in zip(mine, xs, ys)]
    ax.plot([0, top * 1.05], [0, top * 1.05], color="grey", lw=0.8, ls="--")
    ax.set_xlim(-0.5, top * 1.05 + 0.5)
    ax.set_ylim(-0.5, top * 1.05 + 0.5)
    ax.set_xlabel(f"{baseline}: total staleness (steps)")
    ax.set_ylabel("aware: total staleness (steps)")
    ax.set_title("Total staleness per scenario (below the diagonal: aware better)", fontsize=10)
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=7, loc="upper left")
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.1, top=0.92)
    drawn["size"] = _save(fig, path)
    drawn["path"] = str(path)
    return drawn


def write(rows: Sequence[dict[str, Any]], out: str | Path) -> list[dict[str, Any]]:
    """Per strategy other than aware: ``gains-<baseline>.png``; ``staleness-aware-<baseline>.png``."""
    out = Path(out)
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    drawn = []
    if "aware" not in strategies:
        return drawn
    for baseline in (s for s in strategies if s != "aware"):
        drawn.append(gain_boxes(rows, out / f"gains-{baseline}.png", baseline))
        drawn.append(staleness_scatter(rows, out / f"staleness-aware-{baseline}.png", baseline))
    return drawn
