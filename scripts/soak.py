#!/usr/bin/env python3
"""Soak test: N consecutive short missions in this one process; nothing may leak, memory stays flat.

Each mission is the small chain (base -- r1 -- u1, range 4.5, quick clock) with u1 flown
along a given path (``--paths`` mode, no agents): four steps, the picture of t1 taken and
brought home through r1 at the last step, about a second of wall time. Missions alternate
between process and netns isolation where namespaces are available (``--isolation``
chooses one). After every mission, measured with psutil:

* ``leaked_namespaces``: namespaces of any run of this soak still present (``tb-<run>-*``);
* ``leaked_processes``: children (recursive) of this process still running;
* ``leaked_fds``: open file descriptors above the count after the first mission (which
  pays for lazy imports and the logging set-up once);
* ``leaked_records``: entries left in this soak's private index of live runs;
* ``rss_growth_pct``: RSS of this process after the last mission against after mission 10.

Goals: zero of every leak after every mission, ``rss_growth_pct`` <= 10, every mission
completed. Prints a table (or ``--json``: one object); exit status 1 if any goal fails.

    python scripts/soak.py [--missions 100] [--isolation alternate|process|netns] [--json]

Traffic goes only to loopback and to the namespaces the missions create; run directories
go to a temporary directory, removed at the end (``--keep`` keeps it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
import yaml

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from testbed.emu import kernel
from testbed.run import (
    mission,
    registry,
)

RSS_GROWTH_GOAL_PCT = 10.0
RSS_FROM_MISSION = 10

SCENARIO: dict[str, Any] = {
    "name": "soak-chain",
    "seed": 7,
    "map": {"width": 8, "height": 2, "spacing": 2},
    "radio": {"range": 4.5},
    "home": {"name": "base", "pos": [0, 0]},
    "relays": [{"name": "r1", "pos": [4, 0]}],
    "uavs": [{"name": "u1", "start": [2, 0]}],
    "targets": [{"name": "t1", "pos": [8, 0]}],
    "images": {"size_kb": 8},
    "clock": {"step_seconds": 3.0, "time_scale": 12.0, "max_steps": 5},
}
PATHS = {"paths": {"u1": [[2, 0], [4, 0], [6, 0], [8, 0]]}}  # t1 taken and delivered at step 3


def _fds(proc: psutil.Process) -> dict[int, str]:
    """Open descriptors of this process and what they point to (for a readable leak report)."""
    found = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            found[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            pass  # the descriptor listdir itself used
    return found


def _our_namespaces(run_ids: set[str]) -> list[str]:
    if not run_ids:
        return []
    return sorted(n for n in kernel.list_namespaces() if n.startswith("tb-") and n.split("-")[1] in run_ids)


def _isolations(choice: str, n: int) -> list[str]:
    ok, _why = kernel.netns_available()
    if choice == "alternate":
        return [("process", "netns")[i % 2] if ok else "process" for i in range(n)]
    if choice == "netns" and not ok:
        raise SystemExit(f"soak: --isolation netns: namespaces unavailable here ({_why})")
    return [choice] * n


def soak(missions: int, isolation: str, work: Path, progress: bool) -> dict[str, Any]:
    me = psutil.Process()
    topo = work / "soak-chain.yaml"
    topo.write_text(yaml.safe_dump(SCENARIO, sort_keys=False))
    paths = work / "paths.json"
    paths.write_text(json.dumps(PATHS))
    state = work / "state"
    os.environ[registry.STATE_ENV] = str(state)  # a private index: leftovers are only ours
    plan = _isolations(isolation, missions)
    run_ids: set[str] = set()
    rows: list[dict[str, Any]] = []
    fd_baseline: dict[int, str] | None = None
    fds_before = me.num_fds()
    rss_before = me.memory_info().rss
    started = time.monotonic()
    for i, iso in enumerate(plan, start=1):
        out = work / f"run-{i:04d}"
        t0 = time.monotonic()
        error = None
        try:
            results = mission.run(topo, "aware", iso, out, paths)
            completed = not results["failed"]
        except Exception as err:  # noqa: BLE001 - a soak reports every failure and goes on
            completed, error = False, f"{type(err).__name__}: {err}"
        wall = time.monotonic() - t0
        try:
            run_ids.add(json.loads((out / "resources.json").read_text())["run_id"])
        except (OSError, ValueError, KeyError):
            pass
        children = [p for p in me.children(recursive=True) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        fds = _fds(me)
        if fd_baseline is None:
            fd_baseline = fds
        leaked_fds = sorted(set(fds.values()) - set(fd_baseline.values())) if len(fds) > len(fd_baseline) else []
        row = {
            "mission": i,
            "isolation": iso,
            "completed": completed,
            "error": error,
            "wall_s": round(wall, 3),
            "leaked_namespaces": _our_namespaces(run_ids),
            "leaked_processes": [(p.pid, p.name()) for p in children],
            "fds": len(fds),
            "leaked_fds": max(0, len(fds) - len(fd_baseline)),
            "leaked_fd_targets": leaked_fds[:5],
            "leaked_records": sorted(p.name for p in state.glob("*.json")) if state.exists() else [],
            "rss_mb": round(me.memory_info().rss / 2**20, 2),
        }
        rows.append(row)
        shutil.rmtree(out, ignore_errors=True)  # disk stays flat too; the checks are done
        if progress and (i % 10 == 0 or i == 1 or not completed or _leaks(row)):
            print(f"  mission {i:4d} {iso:7} {'ok' if completed else 'FAILED':6} {wall:6.2f} s  rss {row['rss_mb']:7.2f} MB"
                  f"  fds {row['fds']:3d}  leaks {_leaks(row) or '-'}" + (f"  {error}" if error else ""), flush=True)
    return _summary(rows, fds_before, rss_before, time.monotonic() - started)


def _leaks(row: dict[str, Any]) -> dict[str, Any]:
    keys = ("leaked_namespaces", "leaked_processes", "leaked_fds", "leaked_records")
    return {k: row[k] for k in keys if row[k]}


def _summary(rows: list[dict[str, Any]], fds_before: int, rss_before: int, wall: float) -> dict[str, Any]:
    n = len(rows)
    ref = rows[min(RSS_FROM_MISSION, n) - 1]
    last = rows[-1]
    growth = 100.0 * (last["rss_mb"] - ref["rss_mb"]) / ref["rss_mb"]
    failed = [r["mission"] for r in rows if not r["completed"]]
    walls = sorted(r["wall_s"] for r in rows)
    summary = {
        "missions": n,
        "isolations": {iso: sum(r["isolation"] == iso for r in rows) for iso in sorted({r["isolation"] for r in rows})},
        "completed": n - len(failed),
        "failed_missions": failed,
        "first_error": next((r["error"] for r in rows if r["error"]), None),
        "missions_with_leaked_namespaces": sum(bool(r["leaked_namespaces"]) for r in rows),
        "max_leaked_namespaces": max(len(r["leaked_namespaces"]) for r in rows),
        "missions_with_leaked_processes": sum(bool(r["leaked_processes"]) for r in rows),
        "max_leaked_processes": max(len(r["leaked_processes"]) for r in rows),
        "missions_with_leaked_fds": sum(bool(r["leaked_fds"]) for r in rows),
        "max_leaked_fds": max(r["leaked_fds"] for r in rows),
        "missions_with_leaked_records": sum(bool(r["leaked_records"]) for r in rows),
        "fds_before_first": fds_before,
        "fds_after_first": rows[0]["fds"],
        "fds_after_last": last["fds"],
        "rss_mb_before_first": round(rss_before / 2**20, 2),
        f"rss_mb_after_{ref['mission']}": ref["rss_mb"],
        "rss_mb_after_last": last["rss_mb"],
        "rss_mb_max": max(r["rss_mb"] for r in rows),
        "rss_growth_pct": round(growth, 2),
        "mission_wall_s_median": walls[n // 2],
        "mission_wall_s_max": walls[-1],
        "total_wall_s": round(wall, 1),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(),
    }
    leaks = [r for r in rows if _leaks(r)]
    if leaks:
        summary["first_leak"] = {"mission": leaks[0]["mission"], **_leaks(leaks[0]),
                                 "fd_targets": leaks[0]["leaked_fd_targets"]}
    summary["goals"] = {
        "every_mission_completed": not failed,
        "zero_leaked_namespaces": summary["missions_with_leaked_namespaces"] == 0,
        "zero_leaked_processes": summary["missions_with_leaked_processes"] == 0,
        "zero_leaked_fds": summary["missions_with_leaked_fds"] == 0,
        "zero_leaked_records": summary["missions_with_leaked_records"] == 0,
        f"rss_growth_pct <= {RSS_GROWTH_GOAL_PCT:g}": growth <= RSS_GROWTH_GOAL_PCT,
    }
    summary["ok"] = all(summary["goals"].values())
    return summary


def _print(s: dict[str, Any]) -> None:
    ref = next(k for k in s if k.startswith("rss_mb_after_") and k != "rss_mb_after_last")
    lines = [
        ("missions (isolation)", f"{s['missions']} ({', '.join(f'{k} {v}' for k, v in s['isolations'].items())})", ""),
        ("completed", f"{s['completed']}/{s['missions']}", f"{s['missions']}/{s['missions']}"),
        ("missions with leaked namespaces", s["missions_with_leaked_namespaces"], "0"),
        ("missions with leaked processes", s["missions_with_leaked_processes"], "0"),
        ("missions with leaked fds", s["missions_with_leaked_fds"], "0"),
        ("missions with leaked run records", s["missions_with_leaked_records"], "0"),
        ("fds before first / after first / last", f"{s['fds_before_first']} / {s['fds_after_first']} / {s['fds_after_last']}", ""),
        (f"RSS MB after mission {ref.rsplit('_', 1)[1]} / last / max", f"{s[ref]} / {s['rss_mb_after_last']} / {s['rss_mb_max']}", ""),
        ("RSS growth %", s["rss_growth_pct"], f"<= {RSS_GROWTH_GOAL_PCT:g}"),
        ("mission wall s median / max", f"{s['mission_wall_s_median']} / {s['mission_wall_s_max']}", ""),
        ("total wall s", s["total_wall_s"], ""),
        ("load average (1, 5, 15 min), cpus", f"{s['load_average']}, {s['cpus']}", ""),
    ]
    print(f"{'figure':42} {'value':>28}  goal")
    for name, value, goal in lines:
        print(f"{name:42} {str(value):>28}  {goal}")
    if s.get("first_error"):
        print(f"first error: {s['first_error']}")
    if s.get("first_leak"):
        print(f"first leak: {s['first_leak']}")
    print("goals:", ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in s["goals"].items()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=100, help="missions to run (default 100)")
    p.add_argument("--isolation", choices=("alternate", "process", "netns"), default="alternate",
                   help="alternate process/netns (process only where namespaces are unavailable), or one of them")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--keep", action="store_true", help="keep the work directory (its path is printed)")
    args = p.parse_args(argv)
    if args.missions < 1:
        p.error("--missions: expected a whole number >= 1")
    work = Path(tempfile.mkdtemp(prefix="tb-soak-"))
    try:
        summary = soak(args.missions, args.isolation, work, progress=not args.json)
    finally:
        if args.keep:
            print(f"work directory kept: {work}", file=sys.stderr)
        else:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(summary))
    else:
        _print(summary)
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
