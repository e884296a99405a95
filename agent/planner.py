"""The mission planner: a topology in, the optimal plan of every UAV out.

Strategies (see shared/design.md): ``aware`` plans with the radio network (asp/domain.lp),
``unaware`` counts a picture only when its UAV is home (asp/unaware.lp), ``optimistic``
assumes every radio is always in contact (asp/optimistic.lp). Predicted metrics always
follow the strategy's own model.

How it searches. Mission length is the first objective, so the planner grounds horizons
k = LB, LB+1, ... (LB: no picture is taken before its nearest UAV gets there) and the first
k with any plan is the minimal mission length, proven by the failures below it; at that k
it optimises staleness (the length objective is then constant). Each k is a fresh
one-shot grounding rather than clingo's incremental ``#program step(t)``: domain.lp is a
one-shot program shared with diagnosis and replanning, grounding is the smaller part of
the time, and a horizon equal to the optimum keeps every proof small (measured on an early
exp2 layout, optimum 18: proving it took 0.8 s at horizon 18, 1.6 s at 20, 2.5 s at 24).
When half the budget is gone before any plan, anytime solves follow, steered towards a
greedy plan (asp/hint.lp): at a horizon between k and the greedy plan's length, then at
that length; the best plan is reported as not proven optimal unless branch-and-bound
finishes. After a proof, a multi-shot step on the same control (asp/tidy.lp) removes
needless moves without changing the proven metrics.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import clingo

from agent import facts
from agent.budget import Budget
from agent.errors import NoPlanError
from agent.solver import Outcome, Solver
from testbed.model import capacity, geometry, world
from testbed.model.topology import Pos, Topology

logger = logging.getLogger(__name__)

STRATEGIES = ("aware", "unaware", "optimistic")
_ENCODINGS = {
    "aware": (("domain.lp", "capacity.lp", "planner.lp"), "geometry"),
    "unaware": (("domain.lp", "capacity.lp", "unaware.lp", "planner.lp"), "none"),
    "optimistic": (("domain.lp", "capacity.lp", "optimistic.lp", "planner.lp"), "none"),
    # the benchmark's deliberately naive encoding of the aware model
    "naive": (("naive_domain.lp", "planner.lp"), "naive"),
}
_SEARCH_SHARE = 0.5  # of the budget spent looking for the minimal length before falling back
_TIDY_CONFLICTS = 2_000  # effort spent removing needless moves from a proven plan


@dataclass(frozen=True)
class TargetPrediction:
    taken_step: int
    received_step: int
    taken_by: str


@dataclass(frozen=True)
class MissionPlan:
    scenario: str
    strategy: str
    optimal: bool
    mission_length: int
    total_staleness: int
    targets: Mapping[str, TargetPrediction]
    paths: Mapping[str, list[Pos]]
    ground_seconds: float
    solve_seconds: float
    stats: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def moves(self, uav: str) -> list[Pos | None]:
        """The move of ``uav`` during each step 0..mission_length-1 (None: stays)."""
        path = self.paths[uav]
        return [b if b != a else None for a, b in zip(path, path[1:])]

    def to_json(self) -> dict[str, Any]:
        """The plan itself: what travels to the UAVs (no wall-clock figures, which differ from
        one machine to the next; see :meth:`timings`)."""
        return {
            "scenario": self.scenario,
            "strategy": self.strategy,
            "optimal": self.optimal,
            "mission_length": self.mission_length,
            "total_staleness": self.total_staleness,
            "targets": {
                t: {"taken_step": p.taken_step, "received_step": p.received_step, "taken_by": p.taken_by}
                for t, p in self.targets.items()
            },
            "paths": {u: [list(p) for p in path] for u, path in self.paths.items()},
        }

    def timings(self) -> dict[str, float]:
        """How long planning took (wall clock): for plan.json and reports."""
        return {"ground_seconds": round(self.ground_seconds, 4), "solve_seconds": round(self.solve_seconds, 4)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MissionPlan:
        return cls(
            scenario=data["scenario"],
            strategy=data["strategy"],
            optimal=bool(data["optimal"]),
            mission_length=int(data["mission_length"]),
            total_staleness=int(data["total_staleness"]),
            targets={t: TargetPrediction(int(p["taken_step"]), int(p["received_step"]), p["taken_by"])
                     for t, p in data["targets"].items()},
            paths={u: [(int(x), int(y)) for x, y in path] for u, path in data["paths"].items()},
            ground_seconds=float(data.get("ground_seconds", 0.0)),
            solve_seconds=float(data.get("solve_seconds", 0.0)),
        )


def plan_mission(
    topo: Topology,
    strategy: str = "aware",
    time_limit_s: float | None = None,
    deterministic: bool = False,
) -> MissionPlan:
    """The optimal plan for ``topo`` under ``strategy``; raises NoPlanError if there is none.

    ``time_limit_s`` defaults to the scenario's ``planner.time_limit_s``. When it cuts the
    search short the best plan found is returned with ``optimal=False``.
    """
    if strategy not in _ENCODINGS:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    limit = topo.planner.time_limit_s if time_limit_s is None else time_limit_s
    spend = _Spending(Budget.of(limit, deterministic))
    lower, upper = bounds(topo, strategy)
    horizon = topo.horizon
    if lower > horizon:
        raise NoPlanError(f"{topo.name}: a target needs {lower} steps to reach, beyond the horizon of {horizon}")
    ground_s = solve_s = 0.0
    stats: dict[str, Any] = {"lengths_refuted": []}

    k = lower
    while k <= horizon:
        solver = _solver(topo, strategy, k, deterministic)
        ground_s += solver.ground()
        search = spend.left(_SEARCH_SHARE)
        if search.exhausted:
            break
        started = spend.elapsed()
        if deterministic:
            # Conflicts, not seconds: the search share is a hard limit; a model found within it
            # is then optimised with what is left of the whole budget.
            out = spend.charge(solver.solve(budget=Budget(spend.left().seconds, search.conflicts)))
            if out.status == "sat" and out.bound == "conflicts" and not spend.left().exhausted:
                out = spend.charge(solver.solve(budget=spend.left().budget))
        else:
            out = spend.charge(solver.solve(spend.left().seconds, first_model_limit_s=search.seconds))
        solve_s += out.solve_seconds
        if out.status == "unsat":
            stats["lengths_refuted"].append(k)
            k += 1
            continue
        if not out.has_model:
            break  # unknown: the budget for the exact search is spent
        _record_search(stats, out, started, spend.elapsed())
        optimal = out.status == "optimal"
        if optimal:
            before = solver.ground_seconds
            tidy = _tidy(solver, out, spend.left().seconds)
            ground_s += solver.ground_seconds - before
            if tidy is not None:
                solve_s += tidy.solve_seconds
                if tidy.has_model:
                    out = tidy
        return _plan(topo, strategy, out, ground_s, solve_s, optimal=optimal, stats=spend.record(stats))
    else:
        raise NoPlanError(f"{topo.name}: no plan brings every picture home within the horizon of {horizon} steps")

    # Fallback: anytime solves steered towards the greedy plan (asp/hint.lp), first at a
    # horizon a third of the way from k to the greedy plan's length (smaller, so faster to
    # improve; measured on the 3 UAV x 5 target 24 x 24 benchmark: a plan of length 16 at
    # horizon 20 where horizon 28 reached 18), then at the greedy length, which a plan meets.
    # Any plan found bounds the optimum by the horizon, so if branch-and-bound finishes the
    # plan is proven optimal.
    greedy = greedy_paths(topo)
    top = min(horizon, max(upper, k))
    for fallback in dict.fromkeys((min(top, k + max(1, (top - k) // 3)), top)):
        left = spend.left()
        if left.exhausted:
            break
        logger.info("%s: no plan at length %d yet; anytime search at horizon %d", topo.name, k, fallback)
        solver = _solver(topo, strategy, fallback, deterministic, hint=greedy)
        ground_s += solver.ground()
        started = spend.elapsed()
        last = fallback == top
        if deterministic:
            out = spend.charge(solver.solve(budget=left.budget if last else left.part(0.25)))
        else:
            out = spend.charge(solver.solve(left.seconds, first_model_limit_s=None if last else left.seconds / 4))
        solve_s += out.solve_seconds
        if out.has_model:
            stats["fallback_horizon"] = fallback
            _record_search(stats, out, started, spend.elapsed())
            return _plan(topo, strategy, out, ground_s, solve_s, optimal=out.status == "optimal",
                         stats=spend.record(stats))
        if out.status == "unsat" and fallback == horizon:
            raise NoPlanError(f"{topo.name}: no plan brings every picture home within the horizon of {horizon} steps")
    raise NoPlanError(f"{topo.name}: no plan found within the time limit of {limit:g} s")


@dataclass
class _Left:
    """What is left of a planning budget: wall seconds and (deterministic mode) conflicts."""

    seconds: float
    conflicts: int | None

    @property
    def exhausted(self) -> bool:
        return self.seconds <= 0 or (self.conflicts is not None and self.conflicts <= 0)

    @property
    def budget(self) -> Budget:
        return Budget(self.seconds, self.conflicts)

    def part(self, fraction: float) -> Budget:
        return Budget(self.seconds * fraction, None if self.conflicts is None else max(1, int(self.conflicts * fraction)))


class _Spending:
    """A planning call's budget and what its solves have used of it."""

    def __init__(self, budget: Budget) -> None:
        self.budget = budget
        self.t0 = time.perf_counter()
        self.conflicts = 0
        self.bounds: list[str] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self, fraction: float = 1.0) -> _Left:
        b = self.budget
        seconds = (b.seconds if b.seconds is not None else float("inf")) * fraction - self.elapsed()
        conflicts = None if b.conflicts is None else int(b.conflicts * fraction) - self.conflicts
        return _Left(seconds, conflicts)

    def charge(self, out: Outcome) -> Outcome:
        self.conflicts += int(out.stats.get("conflicts", 0))
        if out.bound is not None:
            self.bounds.append(out.bound)
        return out

    def record(self, stats: dict[str, Any]) -> dict[str, Any]:
        stats["conflicts_total"] = self.conflicts
        stats["budget_bound"] = sorted(set(self.bounds))  # which limits cut a search short
        return stats


def _record_search(stats: dict[str, Any], out: Outcome, started: float, ended: float) -> None:
    """Anytime figures of the search that produced the plan, in seconds from the call."""
    stats["search_seconds"] = round(ended, 4)  # to the proof, or to the end of the budget
    stats["trace"] = [(round(started + t, 4), list(c)) for t, c in out.trace]


def _tidy(solver: Solver, out: Outcome, budget_s: float) -> Outcome | None:
    """Among plans as good as ``out``, one with fewer moves (asp/tidy.lp, same control).

    Bounded by conflicts, not time, so that deterministic mode stays machine-independent;
    any model keeps the proven optimal length and staleness (checked). None: nothing better.
    """
    if budget_s <= 0:
        return None
    metrics = plan_metrics(out.symbols)
    solver.ground_part("tidy", *metrics)
    tidy = solver.solve(budget_s, conflict_limit=_TIDY_CONFLICTS)
    if tidy.has_model and plan_metrics(tidy.symbols) != metrics:
        logger.warning("tidy step changed the metrics (%s -> %s); keeping the proven plan", metrics,
                       plan_metrics(tidy.symbols))
        return None
    return tidy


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


def bounds(topo: Topology, strategy: str = "aware") -> tuple[int, int]:
    """(lower, upper) bounds on the mission length, from lattice distances alone.

    lower: the farthest target from its nearest UAV (for ``unaware``, plus the way back
    home, since its pictures travel only on their UAV), plus, in the capacity model, the
    further steps of work a picture needs after the step it is taken (``units - 1``).
    upper: the length of the greedy plan (:func:`greedy_paths`), a plan under every
    strategy, plus in the capacity model the steps home needs to receive every picture from
    one UAV. Raises NoPlanError if a target cannot be reached at all.
    """
    starts = topo.uav_starts
    dist = {u: facts.lattice_distances(topo, p) for u, p in starts.items()}
    back = facts.lattice_distances(topo, topo.home.pos)  # moves are reversible
    lower = 0
    for t, p in topo.target_positions.items():
        extra = back.get(p, 0) if strategy == "unaware" else 0
        reachable = [d[p] + extra for d in dist.values() if p in d]
        if not reachable:
            raise NoPlanError(f"{topo.name}: no UAV can reach target {t} at {list(p)}")
        lower = max(lower, min(reachable))
    paths = greedy_paths(topo)
    upper = len(next(iter(paths.values()))) - 1 if paths else topo.horizon
    if topo.planner.network == "capacity":
        cap = capacity.of(topo)
        lower += cap.units - 1
        upper += -(-len(topo.targets) // cap.slots) * cap.units
    return lower, max(lower, upper)


def greedy_paths(topo: Topology) -> dict[str, list[Pos]] | None:
    """A plan that works under every strategy: targets handed out one at a time to the
    UAV that would be home soonest with it, then every UAV flies home. None if some
    target or home is out of reach.
    """
    home = topo.home.pos
    paths = {u: [tuple(p)] for u, p in topo.uav_starts.items()}
    to_home = facts.lattice_distances(topo, home)
    todo = dict(sorted(topo.target_positions.items()))
    while todo:
        best = None
        for u, path in sorted(paths.items()):
            d = facts.lattice_distances(topo, path[-1])
            for t, p in todo.items():
                if p in d and p in to_home:
                    cost = (len(path) + d[p] + to_home[p], u, t)
                    best = cost if best is None or cost < best else best
        if best is None:
            return None
        _, u, t = best
        paths[u] += geometry.shortest_path(topo.map, paths[u][-1], todo.pop(t))[1:]
    for u, path in paths.items():
        if path[-1] not in to_home:
            return None
        path += geometry.shortest_path(topo.map, path[-1], home)[1:]
    n = max(len(p) for p in paths.values())
    paths = {u: p + [p[-1]] * (n - len(p)) for u, p in paths.items()}
    # Respect planner.lp's symmetry breaking: the first twin photographs the first target.
    first = topo.targets[0].pos
    for group in _twin_groups(topo):
        taker = next((u for u in group if first in paths[u]), None)
        if taker is not None and taker != group[0]:
            paths[taker], paths[group[0]] = paths[group[0]], paths[taker]
    return paths


def _solver(
    topo: Topology, strategy: str, horizon: int, deterministic: bool, hint: Mapping[str, list[Pos]] | None = None
) -> Solver:
    encodings, network = _ENCODINGS[strategy]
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


def _twin_groups(topo: Topology) -> list[list[str]]:
    """UAVs with the same start, sorted by name: interchangeable in a mission plan."""
    by_start: dict[Pos, list[str]] = {}
    for u, p in topo.uav_starts.items():
        by_start.setdefault(tuple(p), []).append(u)
    return [sorted(g) for g in by_start.values() if len(g) > 1]


def symmetry_facts(topo: Topology) -> list[str]:
    """twin/2 for interchangeable UAVs, first_target/1 (see planner.lp)."""
    out = [f"first_target({facts.term(topo.targets[0].name)})"]
    for group in _twin_groups(topo):
        out += [f"twin({facts.term(a)},{facts.term(b)})" for i, a in enumerate(group) for b in group[i + 1:]]
    return out


def _plan(
    topo: Topology, strategy: str, out: Outcome, ground_s: float, solve_s: float, *, optimal: bool,
    stats: dict[str, Any],
) -> MissionPlan:
    taken: dict[str, int] = {}
    received: dict[str, int] = {}
    takers: dict[str, list[str]] = {}
    at: dict[str, dict[int, Pos]] = {u: {} for u in topo.uav_names}
    for sym in out.symbols:
        args = sym.arguments
        if sym.name == "taken_step":
            taken[facts.name_of(args[0])] = args[1].number
        elif sym.name == "received_step":
            received[facts.name_of(args[0])] = args[1].number
        elif sym.name == "taken_by":
            takers.setdefault(facts.name_of(args[1]), []).append(facts.name_of(args[0]))
        elif sym.name == "h" and args[0].name == "at":
            u, p = args[0].arguments
            at[facts.name_of(u)][args[1].number] = facts.pos_of(p)
    length = max(received.values())
    targets = {
        t: TargetPrediction(taken[t], received[t], sorted(takers[t])[0]) for t in topo.target_positions
    }
    paths = {u: [at[u][s] for s in range(length + 1)] for u in topo.uav_names}
    staleness = sum(received[t] - taken[t] for t in targets)
    # The ASP model and the world model (testbed/model/world.py) must agree on what the
    # plan achieves; a disagreement is a bug in one of them, said loudly.
    check = world.replay(topo, paths, world.STRATEGY_SHARING.get(strategy, "network"), events=False)
    if (check.mission_length, check.total_staleness) != (length, staleness):
        logger.error("%s: the plan claims %d/%d but the world model replays it as %s/%s", topo.name, length,
                     staleness, check.mission_length, check.total_staleness)
    stats = {**stats, **out.stats, "cost": list(out.cost), "horizon": max(max(a) for a in at.values()),
             "moves": sum(a != b for path in paths.values() for a, b in zip(path, path[1:])),
             "world_replay": [check.mission_length, check.total_staleness]}
    return MissionPlan(
        scenario=topo.name,
        strategy=strategy,
        optimal=optimal,
        mission_length=length,
        total_staleness=staleness,
        targets=targets,
        paths=paths,
        ground_seconds=ground_s,
        solve_seconds=solve_s,
        stats=stats,
    )
