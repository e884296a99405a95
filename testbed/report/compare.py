"""Did a run execute its plan? The deviations of a fault-free run from its mission plan.

A fault-free lockstep run with agents should do exactly what its plan said: the same mission
length and total staleness, every UAV on its planned path, and no agent explaining anything
(nothing unexpected happened). :func:`deviations` lists what differs, in words; an empty list
means the plan held.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from testbed import files
from testbed.emu.eventlog import read


def deviations(run_dir: str | Path) -> list[str]:
    """What the run in ``run_dir`` did otherwise than its plan.json said."""
    run_dir = Path(run_dir)
    results: dict[str, Any] = files.read_json(run_dir / "results.json", "run's results")
    plan: dict[str, Any] = files.read_json(run_dir / "plan.json", "mission plan")
    out: list[str] = []
    if results.get("failed"):
        out.append(f"the mission failed: {results.get('error') or 'a picture never reached home'}")
    executed = (results.get("mission_length"), results.get("total_staleness"))
    planned = (plan["mission_length"], plan["total_staleness"])
    if executed != planned:
        out.append(f"executed {executed[0]}/{executed[1]} (length/staleness), planned {planned[0]}/{planned[1]}")
    for uav, track in results.get("tracks", {}).items():
        path = [list(p) for p in plan["paths"].get(uav, [])]
        want = (path + [path[-1]] * len(track))[: len(track)] if path else []
        if track != want:
            step = next(i for i, (a, b) in enumerate(zip(track, want)) if a != b) if want else 0
            out.append(f"{uav} left its planned path at step {step}")
    for name in results.get("no_plan_at_start", []):
        out.append(f"{name} had no plan at step 0")
    for r in results.get("restarts", []):
        if r.get("error") or r.get("holds_plan") is False or r.get("briefed") is False:
            out.append(f"{r['uav']} had no plan after its restart at step {r['step']}")
    for log in sorted((run_dir / "nodes").glob("*.jsonl")):
        n = sum(1 for e in read(log) if e["event"] == "diagnosis")
        if n:
            out.append(f"{log.stem} explained unexpected observations {n} times")
    return out
