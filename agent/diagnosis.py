"""Execution monitoring and diagnosis: Goal_Achieved, Unexpected_Observations and
Explain_Observations, each one clingo call over the agent's whole history.

``monitor`` runs every step: the history, its current explanation and "everyone else
follows the mission plan" determine one course of events; the observations it contradicts
are unexpected. ``explain`` finds the simplest exogenous actions that make the *whole*
history consistent again, so a hypothesis contradicted by later observations is withdrawn
simply because the new minimal explanation no longer contains it.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import clingo

from agent import facts as F
from agent.budget import Budget
from agent.errors import OutOfBudget
from agent.history import History
from agent.senses import Pos
from agent.solver import Outcome, Solver
from agent.teammates import Heard, planned_facts
from testbed.model.topology import Topology

if TYPE_CHECKING:
    from agent.planner import MissionPlan

logger = logging.getLogger(__name__)

Paths = tuple[tuple[str, tuple[Pos, ...]], ...]  # a mission plan's paths, hashable

WORLD = ("domain.lp", "capacity.lp", "observable.lp", "behaviour.lp", "goal.lp")
MONITOR = (*WORLD, "monitor.lp")
DIAGNOSIS = (*WORLD, "reality_check.lp", "diagnosis.lp")
DIAGNOSIS_OPTIONS = ("--opt-strategy=usc",)


@dataclass(frozen=True)
class Timing:
    ground_seconds: float
    solve_seconds: float

    @classmethod
    def of(cls, solver: Solver, out: Outcome) -> "Timing":
        return cls(solver.ground_seconds, out.solve_seconds)

    @property
    def seconds(self) -> float:
        return self.ground_seconds + self.solve_seconds


@dataclass(frozen=True)
class Check:
    """Unexpected_Observations and Goal_Achieved for the current history."""

    unexpected: tuple[str, ...]  # obs/3 atoms the expected course of events contradicts
    goal_achieved: bool
    timing: Timing


@dataclass(frozen=True)
class State:
    """The world at the current step, as the explanation has it."""

    positions: Mapping[str, Pos]
    down: frozenset[str]
    has: Mapping[str, frozenset[str]]


@dataclass(frozen=True)
class Explanation:
    """Explain_Observations: the exogenous actions (and inferred moves) of a history."""

    exogenous: tuple[str, ...]  # e.g. ("hpd(break(r5),5)",), sorted
    moves: tuple[str, ...]  # moves of unpredictable UAVs, hpd(move(U,L),S)
    state: State
    goal_achieved: bool
    optimal: bool
    timing: Timing
    off_plan: frozenset[str] = field(default=frozenset())  # UAVs that left their expected plan, now
    bound: str | None = None  # the budget that cut the search short (not proven minimal), if any

    @property
    def atoms(self) -> list[str]:
        return [*self.exogenous, *self.moves]


# --- facts ----------------------------------------------------------------------------------
@lru_cache(maxsize=16)
def _static(topo: Topology, me: str) -> tuple[str, ...]:
    # Only this agent's contacts are ever observed: in_contact from any other source would
    # be grounded for nothing (pictures spread along links, not along in_contact).
    statics = [f for f in F.static_facts(topo) if not f.startswith("contact_source(")]
    return tuple(sorted([*statics, f"contact_source({F.term(me)})", *F.initial_facts(topo), f"me({F.term(me)})"]))


@lru_cache(maxsize=64)
def _planned(me: str, paths: Paths, heard: Heard) -> tuple[str, ...]:
    """The other UAVs' expected moves: M's, replaced from each plan heard from them on."""
    return tuple(planned_facts(me, paths, heard))


def plan_paths(plan: MissionPlan) -> Paths:
    """A MissionPlan's paths as a hashable value."""
    return tuple(sorted((u, tuple((int(p[0]), int(p[1])) for p in path)) for u, path in plan.paths.items()))


def _history_facts(topo: Topology, me: str, paths: Paths, h: History, with_explanation: bool, since: int = 0) -> list[str]:
    planned = _planned(me, paths, tuple(h.heard))
    # The heard positions are observations too: within the steps explained, like the others.
    planned = tuple(a for a in planned if not a.startswith("obs(") or since <= int(a[a.rindex(",") + 1:-1]) <= h.step)
    dynamic = [*F.step_facts(h.step), f"now({h.step})", *planned, *h.facts(with_explanation, since)]
    return [*_static(topo, me), *sorted(dynamic)]


# --- the reasoning calls ----------------------------------------------------------------------
def monitor(topo: Topology, me: str, paths: Paths, h: History, deterministic: bool = True) -> Check:
    """Unexpected_Observations(H) and Goal_Achieved(H, G) in one call."""
    solver = Solver(MONITOR, _history_facts(topo, me, paths, h, True), deterministic=deterministic)
    out = solver.solve(statistics=False)
    if not out.has_model:  # the domain's move constraints only; a malformed history
        return Check(("inconsistent",), False, Timing.of(solver, out))
    unexpected = tuple(sorted(_obs_text(s) for s in out.symbols if s.name == "unexpected"))
    goal = any(s.name == "goal_achieved" for s in out.symbols)
    return Check(unexpected, goal, Timing.of(solver, out))


def _obs_text(s: clingo.Symbol) -> str:
    f, v, step = s.arguments
    return f"obs({f},{v},{step})"


def explain(
    topo: Topology,
    me: str,
    paths: Paths,
    h: History,
    deterministic: bool = True,
    time_limit_s: float | None = None,
    extra: Sequence[str] = (),
    since: int = 0,
) -> Explanation | None:
    """Explain_Observations(H): a minimal explanation of the whole history, or None.

    None means that no course of events explains H. A budget that runs out before any
    explanation is not that: it raises :class:`~agent.errors.OutOfBudget`; one that runs out
    after some explanation returns the best so far (``optimal`` False, ``bound`` set).

    ``extra``: further rules (without the final dot), e.g. a constraint a test uses to ask
    for the best explanation of another kind. ``since``: explain only the observations of
    steps since then (the loop's fallback when nothing explains the whole history).
    """
    program = [*_history_facts(topo, me, paths, h, False, since), *extra]
    # Core-guided optimisation: a minimal explanation is a few exogenous actions among many
    # candidates, which unsatisfiable cores find from below faster than branch-and-bound
    # improves from above (Exp-4, u1 at step 14: 101 ms -> 14 ms of solving).
    solver = Solver(DIAGNOSIS, program, deterministic=deterministic, args=DIAGNOSIS_OPTIONS)
    out = solver.solve(budget=Budget.of(time_limit_s, deterministic), statistics=False)
    if out.status == "unknown":
        raise OutOfBudget(f"{me}: diagnosis at step {h.step} found no explanation within its budget", out.bound)
    if not out.has_model:
        return None
    exo, moves, off = [], [], set()
    positions: dict[str, Pos] = {}
    down: set[str] = set()
    has: dict[str, set[str]] = {r: set() for r in topo.radios}
    goal = False
    for s in out.symbols:
        if s.name == "hpd":
            action = s.arguments[0]
            if action.name == "move":
                moves.append(str(s))
            else:
                exo.append(str(s))
        elif s.name == "off_plan":
            off.add(F.name_of(s.arguments[0]))
        elif s.name == "h":
            fl = s.arguments[0]
            if fl.name == "at":
                positions[F.name_of(fl.arguments[0])] = F.pos_of(fl.arguments[1])
            elif fl.name == "down":
                down.add(F.name_of(fl.arguments[0]))
            elif fl.name == "has":
                has[F.name_of(fl.arguments[0])].add(F.name_of(fl.arguments[1]))
        elif s.name == "goal_achieved":
            goal = True
    state = State(positions, frozenset(down), {k: frozenset(v) for k, v in has.items()})
    return Explanation(
        tuple(sorted(exo)),
        tuple(sorted(moves)),
        state,
        goal,
        out.status == "optimal",
        Timing.of(solver, out),
        frozenset(off),
        out.bound if out.status != "optimal" else None,
    )
