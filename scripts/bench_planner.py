"""Benchmark of the mission planner: every scenario in topologies/, then a scaling table.

    python scripts/bench_planner.py [--time-limit S] [--quick] [--json] [--old PATH] [--scenarios-only]
    python scripts/bench_planner.py --scale [--time-limit S] [--seeds N] [--json] [--old PATH]

For each scenario (variant ``efficient``: the default planner, method ``auto``; ``exact``:
the reference search alone, as the planner was before its scale methods): grounding time (all groundings of the call), time to the first plan
and its cost, time to the proven optimum ("proof s", or the end of the budget when the
status is "best so far") and the total including the move-tidying step; for the efficient
encoding (asp/domain.lp) with the scenario's network model (``planner.network``, by default
``capacity``, asp/capacity.lp), the same with ``instant`` (``efficient-instant``, the
paper's model), ``--old PATH``: the planner of another checkout (e.g. /tmp/wt-old) on the
same scenarios in a subprocess, and, side by side in the same run, two baselines of the
instant model:
``naive-domain`` (asp/naive_domain.lp: per-step all-pairs closure and distance checks, in
the same search pipeline) and ``naive-all`` (the naive domain in one
shot at the greedy plan's horizon, without the reachability bound or symmetry breaking).
The scaling tables use generated scenarios (2-4 UAVs x 3-8 targets, on exp2's map and on
a larger one) and show the anytime behaviour where the proof is out of reach: first and
best plan, and whether it is proven.

``--scale`` runs only the planner-at-scale table: scenarios from testbed.model.generate
(2-8 UAVs, 3-16 targets, 49-225 waypoints, a relay backbone, 5 % blocked cells), each
planned with a wall-clock budget of ``--time-limit`` seconds (default 10) by the default
planner (method ``auto``: reference search, routed first plan, LNS) and, side by side in
the same run, by today's search (method ``exact``, the planner before this table). Per
run: plan found, proven optimal, the proven lower bound and ``gap_pct``, mission length and
staleness, seconds to the first plan, total seconds and how far they overran the budget
(``over_budget_s``: a grounding cannot be interrupted), and whether the plan is valid
(agent.validate and the world model's replay agree with what it claims). ``--old PATH``
adds, per instance right after the others, the default planner of another checkout.

Other benchmarks (diagnosis, control-loop cycles) can add their sections with
:func:`register_section`.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent import facts
from agent.errors import NoPlanError
from agent.planner import bounds, plan_metrics, plan_mission
from agent.solver import Solver
from testbed.model import (
    geometry,
    topology,
)
from testbed.model.topology import Topology, parse

Row = dict[str, object]
_SECTIONS: list[Callable[[float], tuple[str, list[Row]]]] = []


def register_section(fn: Callable[[float], tuple[str, list[Row]]]) -> None:
    """Add a section: ``fn(time_limit_s)`` returns (title, rows); rows are flat dicts."""
    _SECTIONS.append(fn)


# --- one measurement -------------------------------------------------------------------
def measure(topo: Topology, variant: str, limit: float) -> Row:
    """Plan ``topo`` with one encoding variant; time, outcome and size of the last grounding."""
    t0 = time.perf_counter()
    try:
        if variant == "naive-all":
            return _naive_all(topo, limit)
        if variant == "efficient-instant":
            from msgspec.structs import replace

            topo = replace(topo, planner=replace(topo.planner, network="instant"))
        method = "exact" if variant in ("exact", "naive-domain") else "auto"
        plan = plan_mission(topo, "naive" if variant == "naive-domain" else "aware", limit, deterministic=True,
                            method=method)
    except NoPlanError as err:
        return {"variant": variant, "status": "no plan", "error": str(err), "total_s": _r(time.perf_counter() - t0)}
    trace = plan.stats.get("trace") or []
    return {
        "variant": variant,
        "status": "optimal" if plan.optimal else "best so far",
        "mission_length": plan.mission_length,
        "total_staleness": plan.total_staleness,
        "ground_s": _r(plan.ground_seconds),
        "first_s": trace[0][0] if trace else None,
        "first_cost": trace[0][1][:2] if trace else None,
        "proof_s": plan.stats.get("search_seconds"),
        "total_s": _r(time.perf_counter() - t0),
        "rules": int(plan.stats.get("rules", 0)),
        "conflicts": plan.stats.get("conflicts_total"),  # the search's work, the same on any machine
    }


def _naive_all(topo: Topology, limit: float) -> Row:
    """The naive domain, one grounding at the greedy horizon, no pruning, no symmetry."""
    t0 = time.perf_counter()
    _, horizon = bounds(topo)
    horizon = min(horizon, topo.horizon)
    everywhere = [
        f"reach({facts.term(u)},{facts.loc(w)},0)" for u in topo.uav_names for w in geometry.waypoints(topo.map)
    ]
    program = facts.static_facts(topo, "naive") + facts.step_facts(horizon) + facts.initial_facts(topo) + everywhere
    solver = Solver(("naive_domain.lp", "planner.lp"), sorted(program), deterministic=True)
    ground_s = solver.ground()
    started = time.perf_counter() - t0
    out = solver.solve(max(limit - started, 0.01))
    ended = time.perf_counter() - t0
    row: Row = {"variant": "naive-all", "ground_s": _r(ground_s)}
    if not out.has_model:
        return {**row, "status": "no plan" if out.status == "unsat" else "no plan in time", "total_s": _r(ended)}
    length, staleness = plan_metrics(out.symbols)
    return {
        **row,
        "status": "optimal" if out.status == "optimal" else "best so far",
        "mission_length": length,
        "total_staleness": staleness,
        "first_s": _r(started + out.trace[0][0]) if out.trace else None,
        "first_cost": list(out.trace[0][1]) if out.trace else None,
        "proof_s": _r(ended),
        "total_s": _r(ended),
        "rules": int(out.stats.get("rules", 0)),
    }


def _r(x: float) -> float:
    return round(x, 3)


# --- scenarios -------------------------------------------------------------------------
def scenario_rows(limit: float, variants: list[str], old: Path | None = None) -> list[Row]:
    rows = []
    paths = sorted((ROOT / "topologies").glob("*.yaml"))
    before = old_rows(old, limit, paths) if old is not None else {}
    for path in paths:
        topo = topology.load(path)
        for variant in variants:
            rows.append({"scenario": topo.name, **measure(topo, variant, limit)})
        if path.name in before:
            rows.append({"scenario": topo.name, **before[path.name]})
    return rows


_OLD = """
import json, sys, time
try:
    from testbed.model import topology
except ImportError:
    from testbed import topology
from agent.planner import plan_mission
out = {}
for path in sys.argv[2:]:
    t0 = time.perf_counter()
    p = plan_mission(topology.load(path), "aware", float(sys.argv[1]), deterministic=True)
    trace = p.stats.get("trace") or []
    out[path.rsplit("/", 1)[-1]] = {"status": "optimal" if p.optimal else "best so far",
        "mission_length": p.mission_length, "total_staleness": p.total_staleness,
        "ground_s": round(p.ground_seconds, 3), "first_s": trace[0][0] if trace else None,
        "first_cost": trace[0][1][:2] if trace else None, "proof_s": p.stats.get("search_seconds"),
        "total_s": round(time.perf_counter() - t0, 3), "rules": int(p.stats.get("rules", 0)),
        "conflicts": p.stats.get("conflicts_total")}
print(json.dumps(out))
"""


def old_rows(old: Path, limit: float, paths: list[Path]) -> dict[str, Row]:
    """The planner of the checkout at ``old`` on ``paths`` (its own code, in a subprocess)."""
    env = {**os.environ, "PYTHONPATH": str(old)}
    done = subprocess.run([sys.executable, "-c", _OLD, str(limit), *map(str, paths)], env=env, cwd=old,
                          capture_output=True, text=True, check=True)
    rows = json.loads(done.stdout)
    return {name: {"variant": f"old ({old})", **row} for name, row in rows.items()}


def generated(uavs: int, targets: int, seed: int = 1, size: int = 18) -> Topology:
    """Exp-2's layout (relay mesh around home, spacing 3) on a size x size map, random
    targets in its far half."""
    rnd = random.Random(seed * 1000 + uavs * 10 + targets)
    cells = [(x, y) for x in range(0, size + 1, 3) for y in range(0, size + 1, 3) if x + y >= size - 3]
    return parse({
        "name": f"gen-{uavs}u-{targets}t" + ("" if size == 18 else f"-{size}"),
        "map": {"width": size, "height": size, "spacing": 3},
        "radio": {"range": 7.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [6, 0]}, {"name": "r2", "pos": [0, 6]}, {"name": "r3", "pos": [6, 6]}],
        "uavs": [{"name": f"u{i}"} for i in range(1, uavs + 1)],
        "targets": [{"name": f"t{i}", "pos": list(p)} for i, p in enumerate(rnd.sample(cells, targets), 1)],
    })


def scaling_rows(limit: float, variants: list[str], quick: bool, size: int = 18) -> list[Row]:
    sizes = [(2, 3), (2, 5)] if quick else [(u, t) for u in (2, 3, 4) for t in (3, 5, 8)]
    rows = []
    for u, t in sizes:
        topo = generated(u, t, size=size)
        for variant in variants:
            rows.append({"uavs": u, "targets": t, **measure(topo, variant, limit)})
    return rows


# --- output ----------------------------------------------------------------------------
def _print_table(title: str, rows: list[Row]) -> None:
    from rich.console import Console
    from rich.table import Table

    if not rows:
        return
    columns = list(dict.fromkeys(k for row in rows for k in row if k != "error"))
    table = Table(title=title)
    for c in columns:
        table.add_column(_HEADERS.get(c, c), justify="left" if c in ("scenario", "variant", "status") else "right")
    for row in rows:
        table.add_row(*(_cell(row.get(c)) for c in columns))
    Console(width=200).print(table)


_HEADERS = {"mission_length": "length", "gap_pct": "gap %", "total_staleness": "staleness", "ground_s": "ground s",
            "first_s": "first plan s", "first_cost": "first plan", "proof_s": "proof s",
            "total_s": "total s"}


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, list):
        return "/".join(str(v) for v in value)
    return str(value)


# --- at scale ------------------------------------------------------------------------
# (uavs, targets, relays, map side): spacing 3, so 7x7 = 49 ... 15x15 = 225 waypoints
SCALE_SIZES = [(2, 3, 2, 18), (3, 5, 3, 24), (4, 8, 5, 30), (4, 10, 6, 30), (6, 12, 7, 36), (8, 16, 8, 42)]
SCALE_METHODS = ("auto", "exact")


def scale_instance(uavs: int, targets: int, relays: int, side: int, seed: int) -> Topology:
    from testbed.model import generate

    p = generate.Params(uavs=uavs, targets=targets, relays=relays, width=side, height=side, spacing=3,
                        blocked=0.05)
    data, _ = generate.generate(p, 1, seed)
    return parse(data[0])


def scale_row(topo: Topology, method: str, limit: float) -> Row:
    from agent import validate
    from testbed.model import world

    t0 = time.perf_counter()
    try:
        plan = plan_mission(topo, "aware", limit, deterministic=False, method=method)
    except NoPlanError as err:
        return {"method": method, "found": False, "error": str(err), "total_s": _r(time.perf_counter() - t0)}
    total = time.perf_counter() - t0
    replay = world.replay(topo, plan.paths, "network", events=False)
    problems = validate.problems(topo, plan)
    if (replay.mission_length, replay.total_staleness) != (plan.mission_length, plan.total_staleness):
        problems.append("the world model disagrees")
    trace = plan.stats.get("trace") or []
    lb = plan.lower_bound
    return {
        "method": method,
        "found": True,
        "proven": plan.optimal,
        "mission_length": plan.mission_length,
        "total_staleness": plan.total_staleness,
        "bound": [lb.mission_length, lb.total_staleness] if lb else None,
        "gap_pct": plan.gap_pct,
        "first_s": trace[0][0] if trace else None,
        "total_s": _r(total),
        "valid": not problems,
        "problems": problems[:3],
    }


_OLD_SCALE = """
import json, sys
sys.path[:0] = [sys.argv[1], sys.argv[1] + "/scripts"]
import bench_planner as b
u, t, r, side, seed = map(int, sys.argv[3:8])
print(json.dumps(b.scale_row(b.scale_instance(u, t, r, side, seed), "auto", float(sys.argv[2]))))
"""


def old_scale_row(old: Path, limit: float, size: tuple[int, int, int, int], seed: int) -> Row:
    """The default planner of the checkout at ``old`` on one scale instance (its own code and
    its own validation, in a subprocess, so the same instance from the same generator)."""
    env = {**os.environ, "PYTHONPATH": str(old)}
    done = subprocess.run([sys.executable, "-c", _OLD_SCALE, str(old), str(limit), *map(str, (*size, seed))],
                          env=env, cwd=old, capture_output=True, text=True, check=True)
    return {**json.loads(done.stdout), "method": f"old auto ({old})"}


def scale_rows(limit: float, seeds: int, methods: tuple[str, ...] = SCALE_METHODS, old: Path | None = None) -> list[Row]:
    """Per instance: each of ``methods`` and, with ``old``, the old checkout's default, one
    after the other (so they share the machine's load of that moment)."""
    rows = []
    for uavs, targets, relays, side in SCALE_SIZES:
        for seed in range(1, seeds + 1):
            topo = scale_instance(uavs, targets, relays, side, seed)
            head = {"uavs": uavs, "targets": targets, "waypoints": (side // 3 + 1) ** 2,
                    "blocked": len(topo.map.blocked), "relays": relays, "seed": seed}
            for method in methods:
                rows.append({**head, **scale_row(topo, method, limit)})
            if old is not None:
                rows.append({**head, **old_scale_row(old, limit, (uavs, targets, relays, side), seed)})
    for row in rows:  # a call that overran its wall budget says so (the bench measures, never hides)
        row["over_budget_s"] = _r(max(0.0, row["total_s"] - limit))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-limit", type=float, default=10.0, help="budget per planning call, seconds (default 10)")
    ap.add_argument("--quick", action="store_true", help="scaling table with 2 UAVs only")
    ap.add_argument("--no-naive", action="store_true", help="leave out the naive baselines")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--scale", action="store_true", help="only the planner-at-scale table (generated, 2-8 UAVs)")
    ap.add_argument("--seeds", type=int, default=1, help="--scale: instances per size (default 1)")
    ap.add_argument("--old", type=Path, help="another checkout whose planner runs beside (e.g. /tmp/wt-old)")
    ap.add_argument("--scenarios-only", action="store_true", help="only the topologies/ table")
    args = ap.parse_args(argv)
    if args.scale:
        return _scale_main(args)
    variants = ["efficient", "efficient-instant", "exact"]
    if not args.no_naive:
        variants += ["naive-domain", "naive-all"]
    started = time.perf_counter()
    sections = [("planner on topologies/ (deterministic, -t1)", scenario_rows(args.time_limit, variants, args.old))]
    if not args.scenarios_only:
        sections.append((f"scaling, generated scenarios on exp2's 18 x 18 map, budget {args.time_limit:g} s",
                         scaling_rows(args.time_limit, variants, args.quick)))
    if not args.quick and not args.scenarios_only:
        sections.append((f"scaling on a 24 x 24 map (81 waypoints), budget {args.time_limit:g} s",
                         scaling_rows(args.time_limit, variants, False, size=24)))
    sections += [fn(args.time_limit) for fn in _SECTIONS]
    if args.json:
        print(json.dumps({
            "time_limit_s": args.time_limit,
            "sections": [{"title": t, "rows": r} for t, r in sections],
            "wall_s": _r(time.perf_counter() - started),
        }))
    else:
        for title, rows in sections:
            _print_table(title, rows)
        print(f"total wall time {time.perf_counter() - started:.1f} s")
    return 0


def _scale_main(args: argparse.Namespace) -> int:
    import os

    started = time.perf_counter()
    rows = scale_rows(args.time_limit, args.seeds, old=args.old)
    title = (f"planner at scale: generated scenarios, wall-clock budget {args.time_limit:g} s each, auto beside "
             f"exact (the reference search alone)" + (f" and {args.old}'s auto" if args.old else ""))
    if args.json:
        print(json.dumps({"time_limit_s": args.time_limit, "load_average": os.getloadavg(),
                          "sections": [{"title": title, "rows": rows}], "wall_s": _r(time.perf_counter() - started)}))
    else:
        _print_table(title, [{k: v for k, v in r.items() if k != "problems"} for r in rows])
        print(f"load average {os.getloadavg()[0]:.1f}; total wall time {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
