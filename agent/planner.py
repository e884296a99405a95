"""The mission planner: a topology in, every UAV's plan out, with a proven lower bound beside it.

Strategies (see shared/design.md): ``aware`` plans with the radio network (asp/domain.lp),
``unaware`` counts a picture only when its UAV is home (asp/unaware.lp), ``optimistic``
assumes every radio is always in contact (asp/optimistic.lp). Predicted metrics always
follow the strategy's own model. Every plan carries a lower bound (agent.bound) made only of
what was proven, and the gap to it.

Method ``exact``, the reference: mission length is the first objective, so it grounds
horizons k = LB, LB+1, ... (LB: no picture is taken before its nearest UAV gets there) and
the first k with any plan is the minimal mission length, proven by the failures below it; at
that k it optimises staleness. Each k is a fresh one-shot grounding: a horizon equal to the
optimum keeps every proof small (measured on an early exp2 layout, optimum 18: 0.8 s at
horizon 18, 1.6 s at 20, 2.5 s at 24). When half the budget is gone before any plan, anytime
solves steered to a greedy plan (asp/hint.lp) follow. A proven plan is tidied (asp/tidy.lp).

Method ``auto``, the default, keeps that search for what it does well (proofs on the paper's
sizes) and adds what scales: the visiting relaxation's bound (agent.relaxation), which lets
the horizons start higher; a first plan in milliseconds from target assignment and routing
in Python (agent.routes); the horizon search exactly as ``exact`` runs it (so the paper's
scenarios get exact's very plan), from the bound up to that plan's length, within a share of
the budget and only where its grounding is predicted to fit; then large-neighbourhood search
(agent.lns) for the rest of the budget. Deterministic mode counts work seconds
(agent.budget.Effort), never the clock.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from agent import facts
from agent.bound import LowerBound
from agent.budget import Budget, Effort, ground_seconds
from agent.errors import NoPlanError
from agent.lns import Search
from agent.plan import MissionPlan, TargetPrediction
from agent.program import (
    ENCODINGS,
    paths_of,
    plan_from_model,
    plan_from_replay,
    plan_metrics,
    predicted_rules,
    respect_twins,
    solver_for,
    symmetry_facts,
    tidy,
)
from agent.routes import Router, equal_length, plan_routes
from agent.solver import Outcome
from agent.validate import Replay, Replayer
from testbed.model import capacity, geometry
from testbed.model.topology import Pos, Topology

__all__ = ["METHODS", "STRATEGIES", "MissionPlan", "TargetPrediction", "bounds", "greedy_paths", "plan_metrics",
           "plan_mission", "symmetry_facts"]

logger = logging.getLogger(__name__)

STRATEGIES = ("aware", "unaware", "optimistic")
METHODS = ("auto", "exact")
_ENCODINGS = ENCODINGS
_SEARCH_SHARE = 0.5  # exact: of the budget spent looking for the minimal length before falling back
EXACT_SHARE = 0.3  # auto: of the budget for the horizon search before the neighbourhood search
GROUND_MARGIN = 3.0  # auto: a reference grounding must be predicted to take a third of its share at most
REFUTE_SHARE = 0.45  # auto: of the budget (cumulative) by which refuting lengths on sub-missions stops
LARGE_RULES = 40_000  # auto: above this many predicted rules at the bound (exp2-exp4: 16k-17k; 3x5: 24k), refute before the reference search
ROUTE_EVALUATIONS = 20_000  # auto: local-search evaluations of the first plan
BRIDGE_SHARE = 0.15  # auto: of the budget left, for bridged first plans (4 x 10 on 10 s: all 57 candidates)
# Work seconds charged for the Python parts in deterministic mode (measured on this machine).
_ROUTE_SECONDS_PER_EVALUATION = 3e-5
_RELAX_SECONDS_PER_OP = 1.5e-8  # per subset x target^2 of Held-Karp
_REPLAY_SECONDS = 1.5e-3  # per replay of a 4 x 10 plan (agent.validate)


def plan_mission(
    topo: Topology,
    strategy: str = "aware",
    time_limit_s: float | None = None,
    deterministic: bool = False,
    method: str = "auto",
) -> MissionPlan:
    """The best plan for ``topo`` under ``strategy`` within the budget; raises NoPlanError
    if there is none.

    ``time_limit_s`` defaults to the scenario's ``planner.time_limit_s``. The plan says
    whether it is proven optimal, and carries its lower bound and gap either way.
    """
    if strategy not in _ENCODINGS:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    limit = topo.planner.time_limit_s if time_limit_s is None else time_limit_s
    if method == "exact":
        return _plan_exact(topo, strategy, limit, deterministic)
    return _plan_auto(topo, strategy, limit, deterministic)


# --- auto ----------------------------------------------------------------------------------
@dataclass
class _Best:
    paths: dict[str, list[Pos]]
    replay: Replay

    @property
    def length(self) -> int:
        return self.replay.mission_length  # type: ignore[return-value]


def _plan_auto(topo: Topology, strategy: str, limit: float, deterministic: bool) -> MissionPlan:
    effort = Effort(limit, deterministic)
    t0 = effort.t0  # the trace's origin, also in agent.lns
    from agent import relaxation  # numpy, only where a mission is planned: not in every UAV node

    lower, _ = bounds(topo, strategy)
    horizon = topo.horizon
    visiting = relaxation.visiting_bound(topo, strategy)  # where the reference search starts, as before
    delays = relaxation.delivery_delays(topo) if strategy == "aware" else None
    relaxed = relaxation.lower_bound(topo, strategy, delays)  # with delivery (aware): at least as strong
    m = min(len(topo.targets), relaxation.MAX_EXACT_TARGETS)
    passes = 1 + relaxation.deadline_rounds(delays)
    effort.charge(passes * (1 << m) * m * m * len(set(topo.uav_starts.values())) * _RELAX_SECONDS_PER_OP)
    floor = relaxed.total_staleness  # holds at every length (agent.relaxation)
    bound = LowerBound(max(lower, relaxed.mission_length), floor)
    stats: dict[str, Any] = {"method": "auto", "lengths_refuted": [], "distance_bound": lower,
                             "relaxation_bound": relaxed.mission_length, "visiting_bound": visiting}
    trace: list[tuple[float, list[int]]] = []
    if bound.mission_length > horizon:
        raise NoPlanError(f"{topo.name}: a target needs {bound.mission_length} steps to reach, beyond the horizon "
                          f"of {horizon}")
    replayer = Replayer(topo, strategy)
    best = _first_plan(topo, strategy, replayer, effort, horizon)
    if best is not None:
        trace.append((round(time.perf_counter() - t0, 4), list(best.replay.cost() or ())))
        stats["first_plan"] = list(best.replay.cost() or ())
    ground_s = solve_s = 0.0

    # The reference search (as method "exact"), from the bound up to the first plan's length,
    # within a share of the budget and only where the grounding fits in it: on the paper's
    # sizes it proves the optimum and gives the very plan "exact" gives.
    # The reference search starts where it always did (the paper's scenarios keep their very
    # search); lengths the delivery relaxation rules out stay in the reported bound.
    k = max(lower, visiting)
    top = horizon if best is None else min(horizon, best.length)
    refuted = False
    if best is not None and predicted_rules(topo, k) > LARGE_RULES:
        # Too large for the reference search to prove anything at the bound: first try plans
        # with bridges (agent.bridges), then raise the bound on sub-missions (agent.refute)
        # below the best plan's length, then the reference search starts there.
        if strategy == "aware":
            best = _bridged(topo, replayer, effort, best, stats, trace)
        best, bound = _refute(topo, strategy, replayer, effort, bound, best, stats, trace)
        k, refuted = max(k, bound.mission_length), True
    while k <= top and not effort.exhausted(EXACT_SHARE):
        predicted = predicted_rules(topo, k)
        if not effort.ground_fits(predicted, effort.left(EXACT_SHARE), GROUND_MARGIN):
            stats["exact_skipped_at"] = k  # its grounding alone would spend the share
            break
        solver = solver_for(topo, strategy, k, deterministic)
        ground_s += solver.ground()
        effort.observe(solver.ground_seconds, ground_seconds(predicted))
        atoms = solver.size()
        started = time.perf_counter() - t0
        out = solver.solve(budget=effort.solve_budget(effort.left(EXACT_SHARE), atoms))
        _charge(effort, out, atoms)
        solve_s += out.solve_seconds
        if out.status == "unsat":
            stats["lengths_refuted"].append(k)
            k += 1
            bound = bound.at_least(LowerBound(k, floor))
            continue
        if not out.has_model:
            break  # the share for the reference search is spent
        trace += [(round(started + t, 4), list(c)) for t, c in out.trace]
        if out.status == "optimal":  # length k (k - 1 refuted, or k the bound), staleness proven
            stats["search_seconds"] = round(time.perf_counter() - t0, 4)
            done = tidy(solver, out, effort.solve_budget(effort.left(), atoms).seconds or 0.0)
            if done is not None:
                solve_s += done.solve_seconds
                if done.has_model:
                    out = done
            stats.update(trace=trace, **_effort_stats(effort))
            return plan_from_model(topo, strategy, out, ground_s, solve_s, optimal=True, bound=bound, stats=stats)
        found = _replayed(replayer, paths_of(out.symbols, topo.uav_names))
        if found is not None and (best is None or found.replay.cost() < best.replay.cost()):  # type: ignore[operator]
            best = found
        break
    if best is None and k > horizon:
        raise NoPlanError(f"{topo.name}: no plan brings every picture home within the horizon of {horizon} steps")
    if best is None:
        best = _anytime(topo, strategy, replayer, effort, horizon, stats)
        if best is None:
            raise NoPlanError(f"{topo.name}: no plan found within the time limit of {limit:g} s")
    if not refuted and bound.mission_length < best.length:
        best, bound = _refute(topo, strategy, replayer, effort, bound, best, stats, trace)
    if bound.for_plan(best.length).meets(*best.replay.cost()):  # type: ignore[misc]
        stats.update(trace=trace, search_seconds=round(time.perf_counter() - t0, 4), **_effort_stats(effort))
        return plan_from_replay(topo, strategy, best.paths, best.replay, ground_s, solve_s, optimal=True,
                                bound=bound, stats=stats)

    # Large-neighbourhood search with the rest of the budget.
    encodings, network = _ENCODINGS[strategy]
    search = Search(topo, encodings, network, replayer, effort, deterministic)
    search.min_length = bound.mission_length
    result = search.improve(best.paths, best.replay)
    trace += result.trace[1:]
    ground_s += search.ground_seconds
    solve_s += search.solve_seconds
    stats.update(lns_iterations=result.iterations, lns_improvements=result.improvements,
                 lns_shorten_tries=result.shorten_tries,
                 search_seconds=round(time.perf_counter() - t0, 4), trace=trace, **_effort_stats(effort))
    return plan_from_replay(topo, strategy, result.paths, result.replay, ground_s, solve_s, optimal=result.proven,
                            bound=bound, stats=stats)


def _refute(
    topo: Topology, strategy: str, replayer: Replayer, effort: Effort, bound: LowerBound, best: _Best,
    stats: dict[str, Any], trace: list[tuple[float, list[int]]],
) -> tuple[_Best, LowerBound]:
    """Raise the bound by refuting lengths on sub-missions (agent.refute) within REFUTE_SHARE;
    a whole-mission plan found on the way replaces ``best`` if it is better."""
    from agent import refute

    done = refute.raise_bound(topo, strategy, bound.mission_length, best.length, effort, REFUTE_SHARE, replayer)
    stats["sub_refuted"] = stats.get("sub_refuted", []) + [list(r) for r in done.refuted]
    bound = bound.at_least(LowerBound(done.bound, bound.total_staleness))
    if done.plan is not None:
        found = _replayed(replayer, done.plan[0])
        if found is not None and found.replay.cost() < best.replay.cost():  # type: ignore[operator]
            best = found
            trace.append((round(effort.wall(), 4), list(found.replay.cost() or ())))
    return best, bound


def _bridged(
    topo: Topology, replayer: Replayer, effort: Effort, best: _Best, stats: dict[str, Any],
    trace: list[tuple[float, list[int]]],
) -> _Best:
    """``best``, or the bridged first plan (agent.bridges) where it is better."""
    from agent import bridges

    cap = int(max(effort.left(), 0.0) * BRIDGE_SHARE / _ROUTE_SECONDS_PER_EVALUATION)
    paths, replay, evaluations, replays = bridges.bridged_paths(topo, replayer, cap)
    effort.charge(evaluations * _ROUTE_SECONDS_PER_EVALUATION + replays * _REPLAY_SECONDS)
    stats["bridged_first_plan"] = list(replay.cost() or ()) if replay is not None else None
    if paths is None or replay is None or not replay.cost() < best.replay.cost():  # type: ignore[operator]
        return best
    trace.append((round(effort.wall(), 4), list(replay.cost() or ())))
    return _Best(equal_length(paths, replay.mission_length), replay)  # type: ignore[arg-type]


def _first_plan(topo: Topology, strategy: str, replayer: Replayer, effort: Effort, horizon: int) -> _Best | None:
    """The better of the routed plan (agent.routes) and the greedy one, if within the horizon."""
    router = Router(topo, strategy, replayer)
    started = time.perf_counter()
    routes, used = plan_routes(router, ROUTE_EVALUATIONS)
    effort.charge(used * _ROUTE_SECONDS_PER_EVALUATION)
    # Wall-clock mode: how much slower than the reference rates the machine runs now (this
    # Python work against its charge), known before the first whole-team grounding, which
    # clingo cannot interrupt: one predicted not to fit what is left is skipped.
    effort.observe_python(time.perf_counter() - started, used * _ROUTE_SECONDS_PER_EVALUATION)
    candidates = [router.paths(routes)]
    greedy = greedy_paths(topo)
    if greedy is not None:
        candidates.append(greedy)
    found = [b for b in (_replayed(replayer, p, horizon) for p in candidates) if b is not None and b.length <= horizon]
    return min(found, key=lambda b: b.replay.cost(), default=None)


def _replayed(replayer: Replayer, paths: Mapping[str, list[Pos]], hover_to: int | None = None) -> _Best | None:
    replay = replayer.replay(paths)
    if not replay.complete and hover_to is not None:
        # Under the capacity rule pictures may still be on their way when the last UAV
        # stops (a slow radio): the UAVs hover where they ended, up to ``hover_to`` steps.
        replay = replayer.replay(equal_length(paths, hover_to))
    if not replay.complete:
        return None
    return _Best(equal_length(paths, replay.mission_length), replay)  # type: ignore[arg-type]


def _anytime(
    topo: Topology, strategy: str, replayer: Replayer, effort: Effort, horizon: int, stats: dict[str, Any]
) -> _Best | None:
    """No plan yet (none within the horizon from Python, no model in the exact share): one
    anytime solve of the whole team at ``horizon`` with what is left."""
    solver = solver_for(topo, strategy, horizon, effort.deterministic)
    solver.ground()
    atoms = solver.size()
    out = solver.solve(budget=effort.solve_budget(effort.left(), atoms))
    _charge(effort, out, atoms)
    stats["fallback_horizon"] = horizon
    return _replayed(replayer, paths_of(out.symbols, topo.uav_names)) if out.has_model else None


def _charge(effort: Effort, out: Outcome, atoms: int) -> None:
    effort.charge_ground(int(out.stats.get("rules", 0)))
    effort.charge_solve(int(out.stats.get("conflicts", 0)), atoms)


def _effort_stats(effort: Effort) -> dict[str, Any]:
    return {"conflicts_total": effort.conflicts, "work_seconds": round(effort.work, 4),
            "wall_seconds": round(effort.wall(), 4)}


# --- exact (the reference) -----------------------------------------------------------------
def _plan_exact(topo: Topology, strategy: str, limit: float, deterministic: bool) -> MissionPlan:
    spend = _Spending(Budget.of(limit, deterministic))
    lower, upper = bounds(topo, strategy)
    horizon = topo.horizon
    if lower > horizon:
        raise NoPlanError(f"{topo.name}: a target needs {lower} steps to reach, beyond the horizon of {horizon}")
    ground_s = solve_s = 0.0
    stats: dict[str, Any] = {"method": "exact", "lengths_refuted": []}

    k = lower
    while k <= horizon:
        solver = solver_for(topo, strategy, k, deterministic)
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
            done = tidy(solver, out, spend.left().seconds)
            ground_s += solver.ground_seconds - before
            if done is not None:
                solve_s += done.solve_seconds
                if done.has_model:
                    out = done
        return plan_from_model(topo, strategy, out, ground_s, solve_s, optimal=optimal, bound=LowerBound(k),
                               stats=spend.record(stats))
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
        solver = solver_for(topo, strategy, fallback, deterministic, hint=greedy)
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
            return plan_from_model(topo, strategy, out, ground_s, solve_s, optimal=out.status == "optimal",
                                   bound=LowerBound(k), stats=spend.record(stats))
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


def bounds(topo: Topology, strategy: str = "aware") -> tuple[int, int]:
    """(lower, upper) bounds on the mission length, from lattice distances alone.

    lower: the farthest target from its nearest UAV (for ``unaware``, plus the way back
    home, since its pictures travel only on their UAV). upper: the length of the greedy
    plan (:func:`greedy_paths`), a plan under every strategy. Raises NoPlanError if a
    target cannot be reached at all.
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
    if capacity.model(topo) == "capacity":
        cap = capacity.of(topo)
        if cap.quanta:
            # a picture needs need quanta, a step gives at most quanta: ceil(need/quanta)-1
            # more steps after it is taken; one after another, each over several hops from
            # a new contact, they take at most ceil((need_relayed+setup)/quanta) each
            lower += -(-cap.need // cap.quanta) - 1
            upper += len(topo.targets) * -(-(cap.need_relayed + cap.setup_quanta) // cap.quanta)
        else:
            # home takes every picture from one UAV at slots a step
            upper += -(-len(topo.targets) // cap.slots)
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
    # Respect planner.lp's symmetry breaking: the first twin photographs the first target.
    return respect_twins(topo, {u: p + [p[-1]] * (n - len(p)) for u, p in paths.items()})
