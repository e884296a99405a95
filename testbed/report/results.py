"""Mission metrics from what home actually received (never from the plan), and results.json.

staleness(t) = received_step(t) - taken_step(t); total staleness is their sum; mission length
is the largest received_step; a mission with a picture missing at ``max_steps`` failed and
has neither number (they are None, reported as failed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from testbed import files


@dataclass(frozen=True)
class Metrics:
    failed: bool
    mission_length: int | None
    total_staleness: int | None
    targets: dict[str, dict[str, Any]]


def metrics(target_names: list[str], taken: Mapping[str, dict[str, Any]], received: Mapping[str, dict[str, Any]]) -> Metrics:
    """Per-target and total figures.

    ``taken``: target -> {taken_step, taken_by}; ``received``: target -> home's record
    ({received_step, taken_step, taken_by, sha256, file}).
    """
    rows: dict[str, dict[str, Any]] = {}
    for name in sorted(target_names):
        got = received.get(name)
        seen = taken.get(name, {})
        taken_step = got["taken_step"] if got else seen.get("taken_step")
        row = {
            "taken_step": taken_step,
            "taken_by": got["taken_by"] if got else seen.get("taken_by"),
            "received_step": got["received_step"] if got else None,
            "staleness": got["received_step"] - got["taken_step"] if got else None,
            "sha256": got.get("sha256") if got else None,
            "file": got.get("file") if got else None,
        }
        rows[name] = row
    failed = any(r["received_step"] is None for r in rows.values())
    if failed:
        return Metrics(True, None, None, rows)
    return Metrics(
        False,
        max(r["received_step"] for r in rows.values()),
        sum(r["staleness"] for r in rows.values()),
        rows,
    )


def write(path: str | Path, results: dict[str, Any]) -> None:
    files.write_json(path, results)
