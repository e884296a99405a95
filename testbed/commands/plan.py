"""``testbed plan TOPOLOGY [--strategy S] [--json]``: run only the mission planner.

Prints the plan, its predicted metrics, whether it is proven optimal, the proven lower bound
beside it and the gap to it (agent.bound), and the times.
With ``--json`` exactly one JSON object (``MissionPlan.to_json()`` and its timings) goes to stdout. No plan
within the horizon: one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import json
import sys

from agent.errors import NoPlanError
from agent.planner import STRATEGIES, MissionPlan, plan_mission
from testbed.model import topology


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("topology", metavar="TOPOLOGY", help="scenario YAML file")
    p.add_argument("--strategy", choices=STRATEGIES, default="aware", help="planning strategy (default aware)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--time-limit", type=float, metavar="SECONDS", default=None,
                   help="solver budget (default: the scenario's planner.time_limit_s)")
    p.add_argument("--deterministic", action="store_true",
                   help="budget in solver conflicts, not seconds: the same plan on every machine (always on for "
                        "lockstep scenarios, which plan as their runs do)")


def run(args: argparse.Namespace) -> int:
    topo = topology.load(args.topology)
    try:
        deterministic = args.deterministic or topo.clock.mode == "lockstep"
        plan = plan_mission(topo, args.strategy, time_limit_s=args.time_limit, deterministic=deterministic)
    except NoPlanError as err:
        print(f"testbed plan: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({**plan.to_json(), **plan.timings()}))
    else:
        _print_tables(plan)
    return 0


def _bound_line(plan: MissionPlan) -> str:
    """The proven lower bound and the gaps to it, in words."""
    lb = plan.lower_bound
    if lb is None:
        return "lower bound: none (a plan not made by the planner)"
    staleness = "unknown" if lb.total_staleness is None else str(lb.total_staleness)
    line = (f"lower bound: mission length {lb.mission_length}, total staleness at that length {staleness}; "
            f"gap {plan.gap_pct:g} % on mission length")
    if plan.staleness_gap_pct is not None:
        line += f", {plan.staleness_gap_pct:g} % on staleness"
    return line


def _print_tables(plan: MissionPlan) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    proof = "proven optimal" if plan.optimal else "NOT proven optimal (time limit)"
    summary = (
        f"[bold]{plan.scenario}[/bold] ({plan.strategy}): mission length {plan.mission_length}, "
        f"total staleness {plan.total_staleness}, {proof}; "
        f"ground {plan.ground_seconds:.3f} s, solve {plan.solve_seconds:.3f} s"
    )
    console.print(summary, soft_wrap=True)
    console.print(_bound_line(plan), soft_wrap=True)
    targets = Table(title="predicted pictures")
    for col in ("target", "taken by", "taken", "received", "staleness"):
        targets.add_column(col, justify="left" if col in ("target", "taken by") else "right")
    for name, t in plan.targets.items():
        targets.add_row(name, t.taken_by, str(t.taken_step), str(t.received_step), str(t.received_step - t.taken_step))
    console.print(targets)
    paths = Table(title="positions per step")
    paths.add_column("step", justify="right")
    for uav in plan.paths:
        paths.add_column(uav)
    for step in range(plan.mission_length + 1):
        paths.add_row(str(step), *(f"{p[step][0]},{p[step][1]}" for p in plan.paths.values()))
    console.print(paths)
