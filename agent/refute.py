"""Raise the lower bound on the mission length by showing horizons unsatisfiable on
sub-missions: the same team, map and radios, a subset of the targets.

Why a sub-mission's refutation bounds the whole mission. Take any plan of the whole mission
of length L, and keep only the targets in a subset Q: every picture of Q reaches home by
step L, so the same moves, cut at the step Q's last picture arrives (the UAVs then hover),
are a plan of the sub-mission that is done at every step from there to L (pictures persist,
so done/1 holds from then on, and planner.lp forbids only moves made after that). The
sub-mission is always posed under the instant network model: under the capacity model a
node holds a picture at step S only if it held it before or a path of that step's links
joins it to a node that could send it, and under the instant model every such node holds
it too (induction over the steps, same moves), so pictures arrive no later. Its program at
horizon k is a plain satisfiability question (objectives ignored; its symmetry breaking
between twin UAVs is its own, and swapping twins maps its plans to plans). So if it is
unsatisfiable at k, no plan of the whole mission has length <= k: k + 1 is a lower bound.

The subset grows counterexample-guided: it starts with the targets hardest to reach; when
the sub-mission has a plan at k, that plan is replayed on the whole mission, and if it
brings every picture home it is a plan of length k (k is then the optimal length, since
every shorter one is refuted); otherwise the hardest target it misses joins the subset.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import msgspec

from agent import facts
from agent.budget import Effort, ground_seconds
from agent.program import ENCODINGS, paths_of, predicted_rules, symmetry_facts
from agent.solver import Solver
from agent.validate import Replay, Replayer
from testbed.model.topology import Pos, Topology

logger = logging.getLogger(__name__)

FIRST_TARGETS = 3  # the sub-mission's first size
GROUND_MARGIN = 3.0  # a grounding must be predicted to take a third of what is left at most


@dataclass
class Refutation:
    bound: int  # every length below it is refuted (or was so before)
    refuted: list[tuple[int, int]] = field(default_factory=list)  # (length, targets in the sub-mission)
    plan: tuple[dict[str, list[Pos]], Replay] | None = None  # a whole-mission plan of length ``bound``
    solves: int = 0


def raise_bound(
    topo: Topology, strategy: str, bound: int, top: int, effort: Effort, share: float, replayer: Replayer,
) -> Refutation:
    """Refute lengths bound, bound + 1, ... (below ``top``, the best plan's length) on
    sub-missions within ``share`` of the budget; see the module docstring."""
    result = Refutation(bound)
    order = hardest_first(topo, strategy)
    subset = order[:FIRST_TARGETS]
    encodings, network = ENCODINGS[strategy]
    k = bound
    while k < top and not effort.exhausted(share):
        predicted = predicted_rules(topo, k)
        if not effort.ground_fits(predicted, effort.left(share), GROUND_MARGIN):
            break
        solver = Solver((*encodings, "refute.lp"), sub_mission(topo, network, subset, k),
                        deterministic=effort.deterministic, args=["--opt-mode=ignore"])
        solver.ground()
        effort.observe(solver.ground_seconds, ground_seconds(predicted))
        atoms = solver.size()
        out = solver.solve(budget=effort.solve_budget(effort.left(share), atoms))
        effort.charge_ground(int(out.stats.get("rules", 0)))
        effort.charge_solve(int(out.stats.get("conflicts", 0)), atoms)
        result.solves += 1
        logger.debug("refute %d with %d targets: %s", k, len(subset), out.status)
        if out.status == "unsat":
            result.refuted.append((k, len(subset)))
            k += 1
            result.bound = k
            continue
        if not out.has_model:
            break  # the share is spent
        paths = paths_of(out.symbols, topo.uav_names)
        replay = replayer.replay(paths)
        if replay.complete:
            if (replay.mission_length or 0) <= k:
                result.plan = (paths, replay)
            break  # the whole mission has a plan of length k: nothing left to refute below top
        missing = [t for t in order if t not in replay.received and t not in subset]
        if not missing:
            break
        subset = [*subset, missing[0]]  # ranked after the others: refute.lp's order
    return result


def sub_mission(topo: Topology, network: str, subset: list[str], horizon: int) -> list[str]:
    """The facts of the sub-mission of the targets ``subset`` (in rank order, the first one
    also planner.lp's first_target, as asp/refute.lp needs) at ``horizon``, instant model."""
    by_name = {t.name: t for t in topo.targets}
    sub = msgspec.structs.replace(topo, targets=tuple(by_name[t] for t in subset))
    program = [f for f in facts.static_facts(sub, network, model="instant") if not f.startswith("contact_source(")]
    program += facts.step_facts(horizon) + facts.initial_facts(sub) + facts.reach_facts(sub, horizon)
    program += symmetry_facts(sub) + [f"target_rank({facts.term(t)},{i})" for i, t in enumerate(subset)]
    return sorted(program)


def hardest_first(topo: Topology, strategy: str) -> list[str]:
    """Target names, the farthest from the nearest start first (plus the way home when only
    carrying delivers), ties by name."""
    near = [facts.lattice_distances(topo, p) for p in {tuple(p) for p in topo.uav_starts.values()}]
    back = facts.lattice_distances(topo, topo.home.pos) if strategy == "unaware" else {}
    far = 1 << 20

    def key(t: str) -> tuple[int, str]:
        p = tuple(topo.target_positions[t])
        return (-(min(d.get(p, far) for d in near) + back.get(p, 0)), t)

    return sorted(topo.target_positions, key=key)
