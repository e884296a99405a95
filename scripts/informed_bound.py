#!/usr/bin/env python3
"""The best a team could still do once a fault has happened, if it knew everything at once.

For a scenario whose faults all happen at one step k (Exp-4: r5, r6, r7 fail at step 6), fly
the mission plan M in the world model up to k, then plan for every UAV jointly from the true
state at k (positions, pictures held, the radios down), all moves free from k on: the
optimum of a team that learns every fault the moment it happens and shares everything,
which no team of agents can beat. For each mission length from the shortest feasible one to
``--extra`` steps above it, the least total staleness at that length. A clairvoyant team
(the faults known before step 0, ``testbed plan`` on a variant) is not a fair reference for
agents, which can only react to what has happened; this is.

    python scripts/informed_bound.py [TOPOLOGY] [--extra N] [--json]

The program is the agents' own replanning program (asp/replan.lp, with every UAV a member
choosing from step k on), minus its first objectives (contact with the members, mission
length): the length is fixed by the horizon, and only staleness is minimised.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import asp  # noqa: E402
from agent import facts as F  # noqa: E402
from agent.diagnosis import State, plan_paths  # noqa: E402
from agent.planner import plan_mission  # noqa: E402
from agent.replan import _facts, encodings  # noqa: E402
from agent.simulator import Simulation  # noqa: E402
from agent.solver import Solver  # noqa: E402
from testbed.errors import TopologyError  # noqa: E402
from testbed.model.topology import load  # noqa: E402

DROPPED = ("1@3,U : member(U)", "1@2,S : undone(S)")  # contact with members; mission length


def state_at(topo, plan, k: int) -> tuple[State, int]:
    """The world at step ``k`` when every UAV flies M (faults of steps <= k applied), and the
    staleness its pictures have gathered before k."""
    sim = Simulation(topo)
    while sim.step < k:
        s = sim.step
        sim.advance({u: tuple(p[s + 1]) if s + 1 < len(p) else None for u, p in plan.paths.items()})
    down = frozenset(r for r, up in sim.up.items() if not up)
    before = sum(min(sim.received.get(t, k), k) - taken for t, (taken, _) in sim.taken.items())
    return State({u: sim.pos[u] for u in topo.uav_names}, down, {n: frozenset(h) for n, h in sim.has.items()}), before


def least_staleness(topo, plan, state: State, k: int, length: int, program: Path) -> int | None:
    """The least total staleness of a joint plan from ``state`` at ``k`` done by ``length``."""
    uavs = sorted(topo.uav_names)
    me, members = uavs[0], frozenset(uavs[1:])
    facts = _facts(topo, me, plan_paths(plan), state, k, frozenset(), length - k, frozenset(), plan.strategy, members)
    # every member chooses its move of step 0 too (replan.lp leaves members' step 0 to them)
    facts = [f for f in facts if not any(f.startswith(f"planned(move({F.term(m)},") for m in members)]
    facts += [f"chooses({F.term(m)},0)" for m in members]
    encs = [Path(asp.path(e)) for e in encodings(plan.strategy)[:-1]] + [program]
    out = Solver(encs, facts, deterministic=True).solve(statistics=False)
    if out.status == "unsat":
        return None
    if out.status != "optimal":
        raise RuntimeError(f"length {length}: not solved to optimality ({out.status})")
    # The objective left is replan.lp's staleness: one per step a taken picture is not home yet.
    return out.cost[0] if out.cost else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("topology", nargs="?", type=Path, default=ROOT / "topologies" / "exp4-relay-failure.yaml")
    ap.add_argument("--extra", type=int, default=2, help="lengths above the shortest to report (default 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if not args.topology.is_file():
        print(f"informed_bound: {args.topology}: no such topology file", file=sys.stderr)
        return 2
    try:
        topo = load(args.topology)
    except TopologyError as err:
        print(f"informed_bound: {err}", file=sys.stderr)
        return 2
    steps = sorted({ev.step for ev in topo.events})
    if len(steps) != 1:
        print(f"informed_bound: {args.topology}: needs its faults at one step, has them at {steps or 'none'}",
              file=sys.stderr)
        return 2
    k = steps[0]
    plan = plan_mission(topo, deterministic=True)
    state, before = state_at(topo, plan, k)
    text = (ROOT / "asp" / "replan.lp").read_text()
    kept = "\n".join(line for line in text.splitlines() if not any(d in line for d in DROPPED))
    rows = []
    with tempfile.TemporaryDirectory(prefix="informed-") as tmp:
        program = Path(tmp) / "replan_staleness.lp"
        program.write_text(kept + "\n")
        length, shortest = k + 1, None
        while length <= topo.horizon and (shortest is None or length <= shortest + args.extra):
            staleness = least_staleness(topo, plan, state, k, length, program)
            if staleness is not None:
                staleness += before
                shortest = length if shortest is None else shortest
                rows.append({"mission_length": length, "total_staleness": staleness})
            length += 1
    result = {"scenario": topo.name, "fault_step": k, "state": {"positions": {u: list(p) for u, p in state.positions.items()},
              "down": sorted(state.down)}, "mission_plan": [plan.mission_length, plan.total_staleness], "best": rows}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{topo.name}: faults at step {k}; mission plan {plan.mission_length}/{plan.total_staleness}; "
          f"state at {k}: {result['state']}")
    for r in rows:
        print(f"  length {r['mission_length']:>3}: least total staleness {r['total_staleness']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
