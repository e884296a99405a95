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

Times are wall-clock seconds around each call (fact building, grounding and solving), on a
single solver thread, as the agents run in tests. Figures: median, 95th percentile, max.
The same figures in CPU time of this process (``*_cpu``) are printed too: on a machine
shared with other work the wall figures include waiting for a core, the CPU ones do not.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.diagnosis import explain, monitor, plan_paths
from agent.errors import NoPlanError
from agent.planner import plan_mission
from agent.replan import compute_plan
from agent.simulator import scripted_history
from testbed.model.topology import load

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
    leader = min(topo.uav_names)
    explained = unexpected_steps = 0
    for uav in topo.uav_names:
        for step in range(plan.mission_length + 1):
            h = scripted_history(topo, flown, uav, step)
            t0, c0 = time.perf_counter(), time.process_time()
            c = monitor(topo, uav, paths, h, deterministic=True)
            t1, c1 = time.perf_counter(), time.process_time()
            e = explain(topo, uav, paths, h, deterministic=True)
            t2, c2 = time.perf_counter(), time.process_time()
            times["monitor"].append(t1 - t0)
            times["diagnosis"].append(t2 - t1)
            cpu["monitor"].append(c1 - c0)
            cpu["diagnosis"].append(c2 - c1)
            unexpected_steps += bool(c.unexpected)
            explained += bool(e is not None and e.exogenous)
            if e is None or e.goal_achieved:
                continue
            try:
                compute_plan(topo, uav, plan, e.state, step, e.off_plan, deterministic=True)
            except NoPlanError:
                continue
            t3, c3 = time.perf_counter(), time.process_time()
            times["cycle"].append(t3 - t0)
            cpu["cycle"].append(c3 - c0)
            if uav != leader or len(topo.uav_names) < 2:
                continue
            try:
                compute_plan(topo, uav, plan, e.state, step, e.off_plan, deterministic=True,
                             members=frozenset(topo.uav_names) - {uav})
            except NoPlanError:
                continue
            times["joint"].append(t2 - t0 + time.perf_counter() - t3)
            cpu["joint"].append(c2 - c0 + time.process_time() - c3)
    out = {k: _stats(v) for k, v in times.items()}
    out.update({f"{k}_cpu": _stats(v) for k, v in cpu.items()})
    out["unexpected_steps"] = unexpected_steps
    out["steps_with_exogenous_explanation"] = explained
    out["plan_mission_length"] = plan.mission_length
    for k, goal in GOALS_MS.items():
        out[k]["goal_ms"] = goal
        out[k]["meets_goal"] = out[k].get("max_ms", 0.0) <= goal
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("topologies", nargs="*", type=Path, help="default: every topologies/*.yaml")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    files = args.topologies or sorted((ROOT / "topologies").glob("*.yaml"))
    results = {f.stem: bench_topology(f) for f in files}
    if args.json:
        print(json.dumps({"agent": results}, indent=2))
        return 0
    head = (f"{'topology':<22}{'calls':>6}{'monitor med/max':>18}{'diagnosis med/p95/max':>24}{'cycle med/p95/max':>22}"
            f"{'joint med/p95/max':>22}")
    print(head)
    print("-" * len(head))
    for name, r in results.items():
        for suffix in ("", "_cpu"):
            m, d, c, j = r["monitor" + suffix], r["diagnosis" + suffix], r["cycle" + suffix], r["joint" + suffix]
            print(
                f"{name + (' (cpu)' if suffix else ''):<22}{d['calls']:>6}"
                f"{m['median_ms']:>9.1f}/{m['max_ms']:<8.1f}"
                f"{d['median_ms']:>10.1f}/{d['p95_ms']:.1f}/{d['max_ms']:<8.1f}"
                f"{c.get('median_ms', 0):>9.1f}/{c.get('p95_ms', 0):.1f}/{c.get('max_ms', 0):<8.1f}"
                f"{j.get('median_ms', 0):>9.1f}/{j.get('p95_ms', 0):.1f}/{j.get('max_ms', 0):<8.1f}"
            )
    print("milliseconds per call, wall clock and (cpu) process time; goals: diagnosis <= 50 ms, full cycle"
          " (alone or joint) <= 1000 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
