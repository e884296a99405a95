#!/usr/bin/env python3
"""Benchmarks of the agent's reasoning calls; prints a table, or one JSON object with --json.

For every topology in ``topologies/`` (or those given): plan the mission (deterministic),
fly it in the simulator *without* replanning (so the topology's faults stay in the
history), and at every step of every UAV run a full cycle on that UAV's history, forced
even when nothing is unexpected so that every step yields a measurement:

* ``monitor``: Unexpected_Observations + Goal_Achieved (one clingo call);
* ``diagnosis``: Explain_Observations over the whole history (goal <= 50 ms);
* ``cycle``: monitor + diagnosis + Compute_Plan from the explained state, i.e. the full
  observe-explain-replan cycle (goal <= 1 s). Steps at which the goal is already achieved
  have no replanning and are left out of the cycle figures.
* ``joint``: the same cycle with a joint plan for every UAV (``--replanning joint``, the
  leader's cycle when the whole team is in contact), for the smallest-named UAV.

Every call gets the budget the control loop gives it (``agent.loop.DIAGNOSIS_LIMIT_S``,
``REPLAN_LIMIT_S``, deterministic: a conflict limit) and the replans the loop's ``previous``
(this UAV's part of M), so the figures are those of the loop's calls; a call the budget cut
short is counted in ``*_bound``.

Times are wall-clock seconds around each call (fact building, grounding and solving), on a
single solver thread, as the agents run in tests. Figures: median, 95th percentile, max.
The same figures in CPU time of this process (``*_cpu``) are printed too: on a machine
shared with other work the wall figures include waiting for a core, the CPU ones do not.

``--old PATH``: the same measurements with the code of another checkout (e.g. a worktree of
main), in a subprocess, topology by topology alternating with this one, so that both see the
same load: side by side in one run. A checkout without joint plans has no joint column.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# BENCH_TREE: the checkout whose code is measured (--old runs this script again with it set).
TREE = Path(os.environ.get("BENCH_TREE", ROOT))
sys.path.insert(0, str(TREE))

from agent import loop
from agent.diagnosis import Timing, explain, monitor, plan_paths
from agent.errors import NoPlanError
from agent.planner import plan_mission
from agent.replan import OwnPlan, compute_plan
from agent.simulator import scripted_history
from testbed.errors import TopologyError
from testbed.model.topology import load

DIAGNOSIS_LIMIT_S = getattr(loop, "DIAGNOSIS_LIMIT_S", 2.0)
REPLAN_LIMIT_S = getattr(loop, "REPLAN_LIMIT_S", 5.0)
JOINT = "members" in inspect.signature(compute_plan).parameters

GOALS_MS = {"diagnosis": 50.0, "cycle": 1000.0, "joint": 1000.0}


def _stats(values: list[float]) -> dict[str, float | int]:
    if not values:
        return {"calls": 0}
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, int(round(0.95 * (len(ordered) - 1))))]
    return {
        "calls": len(values),
        "median_ms": round(1000 * statistics.median(values), 1),
        "p95_ms": round(1000 * p95, 1),
        "max_ms": round(1000 * max(values), 1),
    }


def bench_topology(path: Path) -> dict:
    topo = load(path)
    plan = plan_mission(topo, deterministic=True)
    paths = plan_paths(plan)
    flown = {u: list(p) for u, p in plan.paths.items()}
    kinds = ("monitor", "diagnosis", "cycle", "joint")
    times: dict[str, list[float]] = {k: [] for k in kinds}
    cpu: dict[str, list[float]] = {k: [] for k in kinds}
    bound = {k: 0 for k in kinds}
    leader = min(topo.uav_names)
    explained = unexpected_steps = 0
    for uav in topo.uav_names:
        # The loop's Compute_Plan prefers, among equally good plans, the one closest to M.
        own = OwnPlan(uav, 0, tuple((int(x), int(y)) for x, y in plan.paths[uav]), {}, bool(plan.optimal),
                      Timing(0.0, 0.0))
        for step in range(plan.mission_length + 1):
            h = scripted_history(topo, flown, uav, step)
            t0, c0 = time.perf_counter(), time.process_time()
            c = monitor(topo, uav, paths, h, deterministic=True)
            t1, c1 = time.perf_counter(), time.process_time()
            e = explain(topo, uav, paths, h, deterministic=True, time_limit_s=DIAGNOSIS_LIMIT_S)
            t2, c2 = time.perf_counter(), time.process_time()
            times["monitor"].append(t1 - t0)
            times["diagnosis"].append(t2 - t1)
            cpu["monitor"].append(c1 - c0)
            cpu["diagnosis"].append(c2 - c1)
            bound["diagnosis"] += getattr(e, "bound", None) is not None
            unexpected_steps += bool(c.unexpected)
            explained += bool(e is not None and e.exogenous)
            if e is None or e.goal_achieved:
                continue
            replan = dict(deterministic=True, time_limit_s=REPLAN_LIMIT_S, previous=own)
            try:
                p = compute_plan(topo, uav, plan, e.state, step, e.off_plan, **replan)
            except NoPlanError:
                continue
            t3, c3 = time.perf_counter(), time.process_time()
            times["cycle"].append(t3 - t0)
            cpu["cycle"].append(c3 - c0)
            bound["cycle"] += getattr(p, "bound", None) is not None
            if uav != leader or len(topo.uav_names) < 2 or not JOINT:
                continue
            try:
                p = compute_plan(topo, uav, plan, e.state, step, e.off_plan, **replan,
                                 members=frozenset(topo.uav_names) - {uav})
            except NoPlanError:
                continue
            times["joint"].append(t2 - t0 + time.perf_counter() - t3)
            cpu["joint"].append(c2 - c0 + time.process_time() - c3)
            bound["joint"] += p.bound is not None
    out = {k: _stats(v) for k, v in times.items()}
    out.update({f"{k}_cpu": _stats(v) for k, v in cpu.items()})
    out.update({f"{k}_bound": bound[k] for k in ("diagnosis", "cycle", "joint")})
    out["unexpected_steps"] = unexpected_steps
    out["steps_with_exogenous_explanation"] = explained
    out["plan_mission_length"] = plan.mission_length
    for k, goal in GOALS_MS.items():
        # The goals are on CPU time: the wall figures of a shared machine include waiting for a core.
        for suffix in ("", "_cpu"):
            out[k + suffix]["goal_ms"] = goal
            out[k + suffix]["meets_goal"] = out[k + suffix].get("max_ms", 0.0) <= goal
    return out


def bench_old(old: Path, path: Path) -> dict:
    """``bench_topology(path)`` with the code of the checkout ``old``, in a subprocess."""
    env = {**os.environ, "BENCH_TREE": str(old), "PYTHONPATH": str(old)}
    done = subprocess.run([sys.executable, __file__, "--json", str(path.resolve())], env=env, cwd=old,
                          capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{old}: {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}")
    return json.loads(done.stdout)["agent"][path.stem]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("topologies", nargs="*", type=Path, help="default: every topologies/*.yaml")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--old", type=Path, help="another checkout measured beside this one (e.g. a worktree of main)")
    args = ap.parse_args(argv)
    files = args.topologies or sorted((ROOT / "topologies").glob("*.yaml"))
    for f in files:
        if not f.is_file():
            print(f"bench_agent: {f}: no such topology file", file=sys.stderr)
            return 2
        try:
            load(f)
        except TopologyError as err:
            print(f"bench_agent: {err}", file=sys.stderr)
            return 2
    if args.old is not None and not (args.old / "agent" / "diagnosis.py").is_file():
        print(f"bench_agent: --old {args.old}: not a checkout with agent/ in it", file=sys.stderr)
        return 2
    results: dict[str, dict] = {}
    for f in files:  # alternating, so that both see the same load
        results[f.stem] = bench_topology(f)
        if args.old is not None:
            results[f"{f.stem} (old)"] = bench_old(args.old, f)
    if args.json:
        print(json.dumps({"agent": results, "tree": str(TREE), "old": str(args.old) if args.old else None},
                         indent=2))
        return 0
    head = (f"{'topology':<32}{'calls':>6}{'monitor med/max':>18}{'diagnosis med/p95/max':>24}{'cycle med/p95/max':>22}"
            f"{'joint med/p95/max':>22}")
    print(head)
    print("-" * len(head))
    for name, r in results.items():
        for suffix in ("", "_cpu"):
            m, d, c, j = r["monitor" + suffix], r["diagnosis" + suffix], r["cycle" + suffix], r["joint" + suffix]
            print(
                f"{name + (' (cpu)' if suffix else ''):<32}{d['calls']:>6}"
                f"{m['median_ms']:>9.1f}/{m['max_ms']:<8.1f}"
                f"{d['median_ms']:>10.1f}/{d['p95_ms']:.1f}/{d['max_ms']:<8.1f}"
                f"{c.get('median_ms', 0):>9.1f}/{c.get('p95_ms', 0):.1f}/{c.get('max_ms', 0):<8.1f}"
                f"{j.get('median_ms', 0):>9.1f}/{j.get('p95_ms', 0):.1f}/{j.get('max_ms', 0):<8.1f}"
            )
    print("milliseconds per call, wall clock and (cpu) process time; goals (cpu): diagnosis <= 50 ms, full cycle"
          " (alone or joint) <= 1000 ms; calls cut short by the loop's budget (diagnosis/cycle/joint): "
          + ", ".join(f"{n} {r['diagnosis_bound']}/{r['cycle_bound']}/{r['joint_bound']}" for n, r in results.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
