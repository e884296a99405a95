"""Large-neighbourhood search over the mission-planning program: keep the plan of most UAVs,
re-solve the others' with clingo, keep what is better, repeat.

Each iteration grounds the strategy's encodings at the current mission length with choices
only for the freed UAVs (only they get reach/3 facts), the others flying on (keep/2,
asp/lns.lp), and the freed UAVs' current moves as hints (asp/hint.lp): the first model is
the current plan, and branch-and-bound improves on it within a conflict limit. A result
counts only once agent.validate has replayed it. Neighbourhoods are sets of UAVs, those
whose pictures arrive last first; after a round without improvement they grow, up to the
whole team, where a search that finishes proves the plan optimal.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from agent import facts
from agent.budget import Effort, ground_seconds
from agent.program import predicted_rules
from agent.solver import Solver
from agent.validate import Replay, Replayer
from testbed.model.topology import Pos, Topology

logger = logging.getLogger(__name__)

ITERATION_SHARE = 0.06  # of the whole budget, per iteration ...
ITERATION_SECONDS = (0.2, 3.0)  # ... within these bounds (budget seconds)
FIRST_SIZE = 2  # UAVs freed at first


@dataclass
class Result:
    paths: dict[str, list[Pos]]
    replay: Replay
    proven: bool = False  # a search over the whole team at this length finished
    iterations: int = 0
    improvements: int = 0
    shorten_tries: int = 0  # iterations that first looked for a plan one step shorter
    trace: list[tuple[float, list[int]]] = field(default_factory=list)  # (wall seconds from the call, cost)


class Search:
    """The LNS of one planning call: its program parts and its current plan."""

    def __init__(
        self, topo: Topology, encodings: Sequence[str], network: str, replayer: Replayer, effort: Effort,
        deterministic: bool,
    ) -> None:
        self.topo, self.encodings, self.replayer, self.effort = topo, tuple(encodings), replayer, effort
        self.deterministic = deterministic
        self.static = [f for f in facts.static_facts(topo, network) if not f.startswith("contact_source(")]
        self.initial = facts.initial_facts(topo)
        self.uavs = sorted(topo.uav_names)
        self.ground_seconds = self.solve_seconds = 0.0  # wall clock, over every iteration
        self.min_length = 0  # a proven lower bound on the mission length (the caller's)

    def improve(self, paths: Mapping[str, list[Pos]], replay: Replay, share: float = 1.0) -> Result:
        """Improve ``paths`` (their ``replay``) until ``share`` of the budget is spent or the
        search has nothing left to try.

        An iteration gets ITERATION_SHARE of the budget, or twice what its grounding is
        predicted to cost if that is more, up to ITERATION_SECONDS[1]; a neighbourhood whose
        grounding does not fit in that is passed over. The first size is the largest up to
        FIRST_SIZE that fits; when none of a size fits, the search ends."""
        best = Result({u: list(p) for u, p in paths.items()}, replay)
        best.trace.append((round(self.effort.wall(), 4), list(replay.cost() or ())))
        per_iteration = min(max(self.effort.seconds * ITERATION_SHARE, ITERATION_SECONDS[0]), ITERATION_SECONDS[1])
        size = min(FIRST_SIZE, len(self.uavs))
        while size > 1 and self._iteration_seconds(best, self._neighbourhoods(best, size)[0], per_iteration,
                                                   share) is None:
            size -= 1
        tried = skipped = 0
        while not self.effort.exhausted(share) and size <= len(self.uavs):
            order = self._neighbourhoods(best, size)
            free = order[tried % len(order)]
            whole = len(free) == len(self.uavs)
            seconds = self._iteration_seconds(best, free, per_iteration, share, whole)
            if seconds is None:
                tried, skipped = tried + 1, skipped + 1
                if tried >= len(order):
                    if skipped >= len(order):
                        break  # not one neighbourhood of this size fits: larger ones do not either
                    size, tried, skipped = size + 1, 0, 0
                continue
            found, finished = None, False
            length = best.replay.mission_length or 0
            if not whole and length - 1 >= self.min_length and self._late(best) <= set(free):
                # Every UAV whose picture arrives last is free: first look for a shorter plan
                # (a horizon one less, the kept UAVs cut to it), an easier question than
                # improving on the current plan at its own length.
                found, _ = self._solve(best, free, seconds / 2, horizon=length - 1)
                best.shorten_tries += 1
                seconds /= 2
            if found is None:
                found, finished = self._solve(best, free, seconds)
            best.iterations += 1
            if found is not None:
                best.paths, best.replay = found
                best.improvements += 1
                best.trace.append((round(self.effort.wall(), 4), list(found[1].cost() or ())))
                tried = skipped = 0
                continue
            if whole:
                best.proven = finished
                break
            tried += 1
            if tried >= len(order):
                size, tried, skipped = size + 1, 0, 0
        return best

    def _late(self, best: Result) -> set[str]:
        """The UAVs that photographed the pictures arriving at the last step."""
        rp = best.replay
        last = rp.mission_length
        return {min(rp.takers[t]) for t, r in rp.received.items() if r == last}

    def _iteration_seconds(
        self, best: Result, free: tuple[str, ...], per_iteration: float, share: float, whole: bool = False
    ) -> float | None:
        """Budget seconds for one iteration freeing ``free``; None if its grounding does not fit."""
        left = self.effort.left(share)
        rules = predicted_rules(self.topo, best.replay.mission_length or 0, free)
        ground = self.effort.ground_cost(rules)
        if whole:
            return left if self.effort.ground_fits(rules, left, 2.0) else None
        seconds = min(max(per_iteration, 2 * ground), ITERATION_SECONDS[1], left)
        # (wall clock: also within the seconds at the slowdown seen before any grounding)
        return seconds if self.effort.ground_fits(rules, seconds, 2.0) else None

    def _neighbourhoods(self, best: Result, size: int) -> list[tuple[str, ...]]:
        """UAV sets of ``size``, those whose pictures arrive latest and stalest first."""
        rp = best.replay
        late = {u: (0, 0) for u in self.uavs}
        for t, takers in rp.takers.items():
            u = min(takers)
            r, s = rp.received[t], rp.received[t] - rp.taken[t]
            late[u] = (max(late[u][0], r), late[u][1] + s)
        return sorted(itertools.combinations(self.uavs, size),
                      key=lambda c: (tuple(sorted((-late[u][0], -late[u][1]) for u in c)), c))

    def _solve(
        self, best: Result, free: tuple[str, ...], seconds: float, horizon: int | None = None
    ) -> tuple[tuple[dict[str, list[Pos]], Replay] | None, bool]:
        """One iteration at ``horizon`` (default: the current length): (better paths and their
        replay, or None; whether the search finished)."""
        length = (best.replay.mission_length or 0) if horizon is None else horizon
        program = self.static + facts.step_facts(length) + self.initial
        for u in free:
            program += facts.reach_facts(self.topo, length, {u: self.topo.uav_starts[u]})
        for u in self.uavs:
            path = best.paths[u]
            for s in range(length):
                if path[s + 1] != path[s]:
                    move = f"{facts.term(u)},{facts.loc(path[s + 1])}"
                    program.append(f"hint({move},{s})" if u in free else f"keep(move({move}),{s})")
        solver = Solver((*self.encodings, "lns.lp", "hint.lp"), sorted(program), deterministic=self.deterministic,
                        args=["--heuristic=Domain"])
        solver.ground()
        atoms = solver.size()
        predicted = predicted_rules(self.topo, length, free)
        self.effort.observe(solver.ground_seconds, ground_seconds(predicted))
        ground = self.effort.ground_cost(predicted)
        out = solver.solve(budget=self.effort.solve_budget(max(seconds - ground, 0.0), atoms))
        self.effort.charge_ground(int(out.stats.get("rules", 0)))
        self.effort.charge_solve(int(out.stats.get("conflicts", 0)), atoms)
        self.ground_seconds += solver.ground_seconds
        self.solve_seconds += out.solve_seconds
        # Only an optimum proves anything. At the current length the current plan is a model
        # of this program, so an "unsat" would be a disagreement between the encodings and
        # agent.validate; a shorter horizon may well have none.
        finished = out.status == "optimal"
        if out.status == "unsat" and horizon is None:
            logger.error("lns %s: the current plan's program is unsatisfiable", free)
        if not out.has_model:
            return None, finished
        paths = _paths(out.symbols, self.uavs, length)
        replay = self.replayer.replay(paths)
        cost, now = replay.cost(), best.replay.cost()
        logger.debug("lns %s: %s -> %s (%s, %d conflicts)", free, now, cost, out.status, out.stats.get("conflicts", 0))
        if cost is None or now is None or cost >= now:
            return None, finished
        return ({u: p[: cost[0] + 1] for u, p in paths.items()}, replay), finished


def _paths(symbols, uavs: Sequence[str], length: int) -> dict[str, list[Pos]]:
    at: dict[str, dict[int, Pos]] = {u: {} for u in uavs}
    for sym in symbols:
        if sym.name == "h" and sym.arguments[0].name == "at":
            u, p = sym.arguments[0].arguments
            at[facts.name_of(u)][sym.arguments[1].number] = facts.pos_of(p)
    return {u: [at[u][s] for s in range(length + 1)] for u in uavs}
