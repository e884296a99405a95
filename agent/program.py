"""The mission-planning program at one horizon: which encodings and facts a strategy grounds,
symmetry breaking between interchangeable UAVs, and reading a plan back from a model.

Shared by the planner's horizon search and its large-neighbourhood search (agent.planner,
agent.lns); no search decisions here.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any

import clingo

from agent import facts
from agent.bound import LowerBound, gap_pct
from agent.plan import MissionPlan, TargetPrediction
from agent.solver import Outcome, Solver
from agent.validate import Replay
from testbed.model import world
from testbed.model.topology import Pos, Topology

logger = logging.getLogger(__name__)

# strategy -> (encodings, agent.facts network)
ENCODINGS = {
    "aware": (("domain.lp", "capacity.lp", "planner.lp"), "geometry"),
    "unaware": (("domain.lp", "capacity.lp", "unaware.lp", "planner.lp"), "none"),
    "optimistic": (("domain.lp", "capacity.lp", "optimistic.lp", "planner.lp"), "none"),
    # the benchmark's deliberately naive encoding of the aware model
    "naive": (("naive_domain.lp", "planner.lp"), "naive"),
}
TIDY_CONFLICTS = 2_000  # effort spent removing needless moves from a proven plan


def solver_for(
    topo: Topology, strategy: str, horizon: int, deterministic: bool, hint: Mapping[str, list[Pos]] | None = None
) -> Solver:
    """The whole team's planning program at ``horizon``, steered towards ``hint`` if given."""
    encodings, network = ENCODINGS[strategy]
    # The plan never reads in_contact (pictures spread along links): do not ground it.
    program = [f for f in facts.mission_facts(topo, horizon, network) if not f.startswith("contact_source(")]
    program += symmetry_facts(topo)
    encodings = (*encodings, "tidy.lp")
    if hint is None:
        return Solver(encodings, sorted(program), deterministic=deterministic)
    program += [
        f"hint({facts.term(u)},{facts.loc(b)},{s})"
        for u, path in hint.items()
        for s, (a, b) in enumerate(zip(path, path[1:]))
        if a != b and s < horizon
    ]
    return Solver((*encodings, "hint.lp"), sorted(program), deterministic=deterministic, args=["--heuristic=Domain"])


def predicted_rules(topo: Topology, horizon: int, uavs: Iterable[str] | None = None) -> int:
    """About how many ground rules the planning program at ``horizon`` has, choices given
    only to ``uavs`` (default all), before grounding it: so that a search skips a grounding
    its budget cannot pay for. Fitted on exp2, exp3 and generated 4 and 8 UAV programs
    (rules per candidate position grow with the team: links between UAVs)."""
    chosen = set(topo.uav_names if uavs is None else uavs)
    cand = 0
    for u in sorted(chosen):
        d = facts.lattice_distances(topo, topo.uav_starts[u])
        cand += sum(horizon - v + 1 for v in d.values() if v <= horizon)
    return int(cand * (2 + 9 * len(topo.uav_names)))


def twin_groups(topo: Topology) -> list[list[str]]:
    """UAVs with the same start, sorted by name: interchangeable in a mission plan."""
    by_start: dict[Pos, list[str]] = {}
    for u, p in topo.uav_starts.items():
        by_start.setdefault(tuple(p), []).append(u)
    return [sorted(g) for g in by_start.values() if len(g) > 1]


def symmetry_facts(topo: Topology) -> list[str]:
    """twin/2 for interchangeable UAVs, first_target/1 (see planner.lp)."""
    out = [f"first_target({facts.term(topo.targets[0].name)})"]
    for group in twin_groups(topo):
        out += [f"twin({facts.term(a)},{facts.term(b)})" for i, a in enumerate(group) for b in group[i + 1:]]
    return out


def respect_twins(topo: Topology, paths: dict[str, list[Pos]]) -> dict[str, list[Pos]]:
    """``paths`` with twins swapped so that planner.lp's symmetry breaking admits them: the
    first twin photographs the first target. Same start, so the same plan and cost."""
    paths = dict(paths)
    first = tuple(topo.targets[0].pos)
    for group in twin_groups(topo):
        taker = next((u for u in group if first in map(tuple, paths[u])), None)
        if taker is not None and taker != group[0]:
            paths[taker], paths[group[0]] = paths[group[0]], paths[taker]
    return paths


def plan_metrics(symbols: Iterable[clingo.Symbol]) -> tuple[int, int]:
    """(mission length, total staleness) of a shown model, from its taken/received steps.

    From the model, not from the cost vector: clingo leaves out priority levels with no atoms.
    """
    taken: dict[clingo.Symbol, int] = {}
    received: dict[clingo.Symbol, int] = {}
    for sym in symbols:
        if sym.name in ("taken_step", "received_step"):
            (taken if sym.name == "taken_step" else received)[sym.arguments[0]] = sym.arguments[1].number
    return max(received.values()), sum(received[t] - taken[t] for t in received)


def tidy(solver: Solver, out: Outcome, budget_s: float) -> Outcome | None:
    """Among plans as good as ``out``, one with fewer moves (asp/tidy.lp, same control).

    Bounded by conflicts, not time, so that deterministic mode stays machine-independent;
    any model keeps the proven optimal length and staleness (checked). None: nothing better.
    """
    if budget_s <= 0:
        return None
    metrics = plan_metrics(out.symbols)
    solver.ground_part("tidy", *metrics)
    result = solver.solve(budget_s, conflict_limit=TIDY_CONFLICTS)
    if result.has_model and plan_metrics(result.symbols) != metrics:
        logger.warning("tidy step changed the metrics (%s -> %s); keeping the proven plan", metrics,
                       plan_metrics(result.symbols))
        return None
    return result


def paths_of(symbols: Iterable[clingo.Symbol], uavs: Iterable[str]) -> dict[str, list[Pos]]:
    """Every UAV's positions at steps 0..H from the shown h(at(U,L),S) of a model."""
    at: dict[str, dict[int, Pos]] = {u: {} for u in uavs}
    for sym in symbols:
        if sym.name == "h" and sym.arguments[0].name == "at":
            u, p = sym.arguments[0].arguments
            at[facts.name_of(u)][sym.arguments[1].number] = facts.pos_of(p)
    return {u: [a[s] for s in range(max(a) + 1)] for u, a in at.items()}


def plan_from_model(
    topo: Topology, strategy: str, out: Outcome, ground_s: float, solve_s: float, *, optimal: bool,
    bound: LowerBound, stats: dict[str, Any],
) -> MissionPlan:
    """The MissionPlan of a model: predictions from its taken/received steps."""
    taken: dict[str, int] = {}
    received: dict[str, int] = {}
    takers: dict[str, list[str]] = {}
    for sym in out.symbols:
        args = sym.arguments
        if sym.name == "taken_step":
            taken[facts.name_of(args[0])] = args[1].number
        elif sym.name == "received_step":
            received[facts.name_of(args[0])] = args[1].number
        elif sym.name == "taken_by":
            takers.setdefault(facts.name_of(args[1]), []).append(facts.name_of(args[0]))
    at = paths_of(out.symbols, topo.uav_names)
    length = max(received.values())
    targets = {t: TargetPrediction(taken[t], received[t], sorted(takers[t])[0]) for t in topo.target_positions}
    paths = {u: at[u][: length + 1] for u in topo.uav_names}
    stats = {**stats, **out.stats, "cost": list(out.cost), "horizon": max(len(a) for a in at.values()) - 1}
    return _assemble(topo, strategy, targets, paths, ground_s, solve_s, optimal, bound, stats)


def plan_from_replay(
    topo: Topology, strategy: str, paths: Mapping[str, list[Pos]], replay: Replay, ground_s: float, solve_s: float,
    *, optimal: bool, bound: LowerBound, stats: dict[str, Any],
) -> MissionPlan:
    """The MissionPlan of paths whose replay (agent.validate) brings every picture home."""
    length = replay.mission_length
    assert length is not None, "only a complete replay makes a plan"
    targets = {t: TargetPrediction(replay.taken[t], replay.received[t], min(replay.takers[t]))
               for t in topo.target_positions}
    full = {u: (list(p) + [p[-1]] * (length + 1 - len(p)))[: length + 1] for u, p in paths.items()}
    return _assemble(topo, strategy, targets, full, ground_s, solve_s, optimal, bound, stats)


def _assemble(
    topo: Topology, strategy: str, targets: dict[str, TargetPrediction], paths: dict[str, list[Pos]],
    ground_s: float, solve_s: float, optimal: bool, bound: LowerBound, stats: dict[str, Any],
) -> MissionPlan:
    length = max(t.received_step for t in targets.values())
    staleness = sum(t.received_step - t.taken_step for t in targets.values())
    if optimal:
        bound = LowerBound(length, staleness)
    bound = bound.for_plan(length)
    optimal = bound.meets(length, staleness)  # a bound the plan meets proves it optimal
    # The ASP model, the fast replay and the world model (testbed/model/world.py) must agree
    # on what the plan achieves; a disagreement is a bug in one of them, said loudly.
    check = world.replay(topo, paths, world.STRATEGY_SHARING.get(strategy, "network"), events=False)
    if (check.mission_length, check.total_staleness) != (length, staleness):
        logger.error("%s: the plan claims %d/%d but the world model replays it as %s/%s", topo.name, length,
                     staleness, check.mission_length, check.total_staleness)
    stats = {**stats, "moves": sum(a != b for p in paths.values() for a, b in zip(p, p[1:])),
             "world_replay": [check.mission_length, check.total_staleness]}
    return MissionPlan(
        scenario=topo.name, strategy=strategy, optimal=optimal, mission_length=length, total_staleness=staleness,
        targets=targets, paths=paths, ground_seconds=ground_s, solve_seconds=solve_s, lower_bound=bound,
        gap_pct=gap_pct(length, bound), stats=stats,
    )
