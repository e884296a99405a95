"""Compute_Plan(G, H, P): this UAV's moves from the explained state, in one clingo call.

The program starts at the current step (relative step 0, the explained state as init/1),
so its grounding covers only the future. The other UAVs follow the mission plan, shifted to
the same time origin, except those the explanation says left it (aborted: they stay;
unpredictable: assumed to stay where last explained). Same objective as the planner:
mission length first, then total staleness.

``mode`` is the loop's fallback when the network has not delivered what this model said it
would (agent.loop, "stalled"): ``alone`` plans as if this UAV were the only one (no other
UAV is credited with a move, a link or a picture), ``carry`` moreover counts a picture as
delivered only when this UAV brings it to home's waypoint (the unaware model), which needs
nothing of the network at all.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

from agent import facts as F
from agent.budget import CONFLICTS_PER_SECOND, Budget, conflict_rate
from agent.diagnosis import Paths, State, Timing, plan_paths
from agent.errors import NoPlanError
from agent.program import predicted_rules
from agent.senses import Pos
from agent.solver import Outcome, Solver
from testbed.model.topology import Topology

if TYPE_CHECKING:
    from agent.planner import MissionPlan

logger = logging.getLogger(__name__)

ENCODINGS = ("domain.lp", "capacity.lp", "behaviour.lp", "replan.lp")
# A baseline's agents replan with the baseline's own model of the network, as its planner
# did (otherwise an "unaware" team would repair its plans with network-aware reasoning).
_BASELINES = {"unaware": "unaware.lp", "optimistic": "optimistic.lp"}
MODES = ("normal", "alone", "carry")
# A joint plan's first horizon: the steps M had left plus this many (then as an own plan's).
JOINT_SLACK = 4
# Above this many predicted ground rules (agent.program.predicted_rules) a replan is large:
# 4x the largest of the paper's scenarios at their whole horizon (exp4: 61k).
LARGE_RULES = 250_000


def encodings(strategy: str) -> tuple[str, ...]:
    extra = _BASELINES.get(strategy)
    return ENCODINGS if extra is None else ("domain.lp", "capacity.lp", extra, "behaviour.lp", "replan.lp")


@dataclass(frozen=True)
class OwnPlan:
    """This UAV's plan from step ``start``: its position at start, start+1, ..."""

    me: str
    start: int
    path: tuple[Pos, ...]
    received: dict[str, int]  # predicted received steps (absolute) of pictures still missing
    optimal: bool
    timing: Timing
    bound: str | None = None  # the budget that cut the search short (the best plan so far), if any
    joint: tuple[tuple[str, tuple[Pos, ...]], ...] = ()  # a joint plan: every member's path, from start

    def next_waypoint(self, step: int) -> Pos | None:
        """Next_Action: the waypoint to move to at ``step`` (None: stay)."""
        i = step - self.start
        if i < 0 or i + 1 >= len(self.path) or self.path[i + 1] == self.path[i]:
            return None
        return self.path[i + 1]

    def atoms(self) -> list[str]:
        return [
            f"o(move({F.term(self.me)},{F.loc(self.path[i + 1])}),{self.start + i})"
            for i in range(len(self.path) - 1)
            if self.path[i + 1] != self.path[i]
        ]


def _init_facts(topo: Topology, state: State) -> list[str]:
    out = [f"init(at({F.term(u)},{F.loc(p)}))" for u, p in state.positions.items()]
    out += [f"init(down({F.term(r)}))" for r in state.down]
    out += [f"init(has({F.term(n)},{F.term(t)}))" for n, ts in state.has.items() for t in ts]
    return out


def _shifted_plan(
    me: str, paths: Paths, now: int, off_plan: frozenset[str], state: State | None = None,
    resuming: frozenset[str] = frozenset(),
) -> list[str]:
    """planned/2 for the others, in the replan's relative time.

    A UAV that follows M goes on with M from ``now``. One explained as unpredictable
    (``resuming``) but now standing on its own M path -- typically M delayed by a few steps,
    or a detour it has come back from -- is assumed to go on with M from that point of its
    path (the one nearest ``now``): it is then doing its job, and planning as if it hovered
    would make this UAV do that job too. Any other UAV off M stays where it was explained.
    """
    out = []
    for u, path in paths:
        if u == me:
            continue
        start = now
        if u in off_plan:
            pos = state.positions.get(u) if state is not None and u in resuming else None
            on_path = [i for i, p in enumerate(path) if p == pos]
            if not on_path:
                continue
            start = min(on_path, key=lambda i: (abs(i - now), -i))
        for s in range(max(start, 0), len(path) - 1):
            if path[s + 1] != path[s]:
                out.append(f"planned(move({F.term(u)},{F.loc(path[s + 1])}),{s - start})")
    return out


def compute_plan(
    topo: Topology,
    me: str,
    plan: MissionPlan,
    state: State,
    now: int,
    off_plan: frozenset[str] = frozenset(),
    deterministic: bool = True,
    time_limit_s: float | None = None,
    horizon: int | None = None,
    previous: OwnPlan | None = None,
    resuming: frozenset[str] = frozenset(),
    mode: str = "normal",
    paths: Paths | None = None,
    members: frozenset[str] = frozenset(),
) -> OwnPlan:
    """The best own plan from ``state`` at step ``now``; raise NoPlanError if there is none.

    One optimising solve at a horizon of about twice what the mission plan had left, then,
    only if nothing fits there, one at the whole remaining horizon (a joint plan first tries
    what M had left plus JOINT_SLACK). Mission length is the
    first objective, so an optimum within the shorter horizon is the optimum overall (a
    longer plan could only be worse). Measured on the example topologies this is several
    times faster than searching the shortest horizon with feasibility solves.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    remaining = (topo.horizon if horizon is None else horizon) - now
    if remaining < 1:
        raise NoPlanError(f"{me}: no steps left at step {now} (horizon {topo.horizon})")
    paths = plan_paths(plan) if paths is None else paths  # the others' expected paths (default M)
    strategy = plan.strategy
    if mode != "normal":
        state = _alone(topo, me, state)
        paths = tuple((u, p) for u, p in paths if u == me)
        members = frozenset()
        if mode == "carry":
            strategy = "unaware"
    members = frozenset(m for m in members if m != me and m in state.positions and m not in off_plan)
    left = max(1, int(plan.mission_length) - now)
    ground_s = solve_s = 0.0
    horizons = {min(remaining, 2 * left + 4), remaining}
    if members:
        # A joint plan chooses every member's moves too: its search grows much faster with the
        # horizon (Exp-4 from step 0, 2 UAVs: 9.7 s of CPU, cut by the budget, at 30 steps;
        # 2.1 s, proven optimal, at 17). Try what M had left plus a little first.
        horizons.add(min(remaining, left + JOINT_SLACK))
    for k in sorted(horizons):
        facts = _facts(topo, me, paths, state, now, off_plan, k, resuming, strategy, members) + _previous(previous, now, k)
        large = predicted_rules(topo, k, [me, *sorted(members)]) > LARGE_RULES
        extra = ("replan_hint.lp",) if large and previous is not None else ()
        solver = Solver((*encodings(strategy), *extra), facts, deterministic=deterministic,
                        args=["--heuristic=Domain"] if extra else ())
        out = solver.solve(budget=_budget(solver, time_limit_s, deterministic, large))
        ground_s += solver.ground_seconds
        solve_s += out.solve_seconds
        if out.has_model:
            plan = _own_plan(me, now, state.positions[me], out, out.status == "optimal", Timing(ground_s, solve_s))
            if members:
                plan = replace(plan, joint=tuple(
                    (u, _path_of(u, now, state.positions[u], out, paths)) for u in sorted(members | {me})))
            return replace(plan, bound=out.bound) if out.status != "optimal" else plan
        if out.status == "unknown":
            err = NoPlanError(f"{me}: no plan found within {time_limit_s} s")
            err.timed_out = True
            err.bound = out.bound
            raise err
    raise NoPlanError(f"{me}: no plan delivers every picture by step {now + remaining}")


def _budget(solver: Solver, time_limit_s: float | None, deterministic: bool, large: bool) -> Budget:
    """The solve's limits. On a large program a conflict costs more (agent.budget), so the
    conflict limit of a deterministic budget falls with the program's size there; below
    LARGE_RULES the limits are those of the paper's budgets."""
    budget = Budget.of(time_limit_s, deterministic)
    if not large or budget.conflicts is None:
        return budget
    scale = conflict_rate(solver.size()) / CONFLICTS_PER_SECOND
    return Budget(budget.seconds, max(1, int(budget.conflicts * scale)))


def _alone(topo: Topology, me: str, state: State) -> State:
    """``state`` without the other UAVs: no position (so no link) and no picture of theirs."""
    others = set(topo.uav_names) - {me}
    return State(
        {u: p for u, p in state.positions.items() if u not in others},
        state.down,
        {n: ts for n, ts in state.has.items() if n not in others},
    )


def _facts(
    topo: Topology, me: str, paths: Paths, state: State, now: int, off_plan: frozenset[str], k: int,
    resuming: frozenset[str] = frozenset(), strategy: str = "aware", members: frozenset[str] = frozenset(),
) -> list[str]:
    planned = _shifted_plan(me, paths, now, off_plan, state, resuming)
    # A member's moves are chosen from relative step 1 on; of its planned moves only step 0's stay.
    keep = [a for a in planned if not any(a.startswith(f"planned(move({F.term(m)},") for m in members)
            or a.endswith(",0)")]
    dynamic = [
        *F.step_facts(k),
        f"me({F.term(me)})",
        *(f"member({F.term(m)})" for m in sorted(members)),
        *_init_facts(topo, state),
        *F.reach_facts(topo, k, {u: state.positions[u] for u in {me} | members}),
        *keep,
    ]
    return [*_static(topo, "geometry" if strategy not in _BASELINES else "none"), *sorted(dynamic)]


def _previous(previous: OwnPlan | None, now: int, k: int) -> list[str]:
    """prev_at(L,S): where the given plan (the loop passes M) puts this UAV, in the replan's relative time."""
    if previous is None or not previous.path:
        return []
    out = []
    for s in range(k + 1):
        i = min(max(now + s - previous.start, 0), len(previous.path) - 1)
        out.append(f"prev_at({F.loc(previous.path[i])},{s})")
    return out


@lru_cache(maxsize=16)
def _static(topo: Topology, network: str = "geometry") -> tuple[str, ...]:
    return tuple(F.static_facts(topo, network=network))


def _path_of(u: str, now: int, pos: Pos, out: Outcome, paths: Paths) -> tuple[Pos, ...]:
    """A member's path in a joint plan, from ``now``: its planned move of step 0, then the chosen ones."""
    moves: dict[int, Pos] = {}
    for s in out.symbols:
        if s.name == "o" and F.name_of(s.arguments[0].arguments[0]) == u:
            moves[s.arguments[1].number] = F.pos_of(s.arguments[0].arguments[1])
    given = dict(paths).get(u, ())
    if 0 not in moves and now + 1 < len(given) and given[now + 1] != given[now] and given[now] == pos:
        moves[0] = given[now + 1]
    path = [pos]
    for i in range(max(moves, default=-1) + 1):
        path.append(moves.get(i, path[-1]))
    return tuple(path)


def _own_plan(me: str, now: int, pos: Pos, out: Outcome, optimal: bool, timing: Timing) -> OwnPlan:
    moves: dict[int, Pos] = {}
    received: dict[str, int] = {}
    for s in out.symbols:
        if s.name == "o" and F.name_of(s.arguments[0].arguments[0]) == me:
            moves[s.arguments[1].number] = F.pos_of(s.arguments[0].arguments[1])
        elif s.name == "received_step" and s.arguments[1].number > 0:
            received[F.name_of(s.arguments[0])] = now + s.arguments[1].number
    path = [pos]
    for i in range(max(moves, default=-1) + 1):
        path.append(moves.get(i, path[-1]))
    return OwnPlan(me, now, tuple(path), received, optimal, timing)
