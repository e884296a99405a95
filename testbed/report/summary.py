"""A batch's runs summarised per (scenario, strategy): counts and mean/min/max of each metric."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence


@dataclass(frozen=True)
class Stat:
    mean: float
    min: float
    max: float


def _stat(values: Iterable[float | int | None]) -> Stat | None:
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    return Stat(math.fsum(vals) / len(vals), min(vals), max(vals))


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (scenario, strategy), in the order they first appear: runs, failed,
    and Stat (mean/min/max over completed runs) of each metric, or None when none completed."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    modes = {row.get("replanning") for row in rows}
    for row in rows:
        # Several replanning modes side by side: each is a strategy of its own ("aware/joint").
        strategy = row["strategy"] if len(modes) < 2 else f"{row['strategy']}/{row.get('replanning')}"
        groups.setdefault((row["scenario"], strategy), []).append(row)
    summary = []
    for (scenario, strategy), rs in groups.items():
        ok = [r for r in rs if not r["failed"]]
        summary.append(
            {
                "scenario": scenario,
                "strategy": strategy,
                "runs": len(rs),
                "failed": len(rs) - len(ok),
                "mission_length": _stat(r["mission_length"] for r in ok),
                "total_staleness": _stat(r["total_staleness"] for r in ok),
                "planned_mission_length": next((r["planned_mission_length"] for r in rs if r["planned_mission_length"] is not None), None),
                "planned_total_staleness": next((r["planned_total_staleness"] for r in rs if r["planned_total_staleness"] is not None), None),
                "wall_seconds": _stat(r.get("wall_seconds") for r in rs),
                "identical": len({(r["failed"], r["mission_length"], r["total_staleness"]) for r in rs}) == 1,
                "errors": sorted({r["error"] for r in rs if r.get("error")}),
            }
        )
    return summary
