"""The agent control loop of the paper, one UAV:

    P := M;  H := observations
    while not Goal_Achieved(H, G):
        if Unexpected_Observations(H):
            H := Explain_Observations(H)
            P := Compute_Plan(G, H, P)
        execute the next action of P;  record it and the new observations in H

Goal_Achieved, Unexpected_Observations, Explain_Observations and Compute_Plan are ASP
(:mod:`agent.diagnosis`, :mod:`agent.replan`); New_Observations, Next_Action, Tail, Execute
and Record_Execution are the Python below (P is indexed by step, so its tail is simply what
lies after the current step: ``OwnPlan.next_waypoint``). ``decide`` is one iteration, for a world that
hands the loop one observation per step (the emulator's node); ``run`` is the whole loop
over a :class:`~agent.world.World`. The history is this agent's alone.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import clingo

from agent import facts as F
from agent.diagnosis import Explanation, Timing, explain, monitor, plan_paths
from agent.errors import NoPlanError, OutOfBudget
from agent.history import History
from agent.replan import OwnPlan, compute_plan
from agent.teammates import HeardPlan, believed_paths, latest, told_down
from agent.world import Observation, Pos, World
from testbed.model import geometry
from testbed.model.topology import Topology

if TYPE_CHECKING:
    from agent.planner import MissionPlan

logger = logging.getLogger(__name__)

# Safety nets, far above what the calls take (diagnosis ~20-50 ms, a whole cycle ~0.2 s of
# CPU on the example topologies, scripts/bench_agent.py): a call cut short still yields its
# best explanation or plan so far (a replan with none keeps P), so that a cycle stays within
# seconds even on a machine loaded many times over.
DIAGNOSIS_LIMIT_S = 2.0
REPLAN_LIMIT_S = 5.0

# Stalled: this UAV has nothing left to do (its plan has no next move), the mission plan's
# last step has passed, and home has not been seen to receive a picture for this many steps
# although some are still missing. The model said they would arrive (over links, or by
# another UAV); the network or the other UAVs have not delivered, so the agent stops relying
# on them, one level at a time: plan as if alone, then carry the pictures home itself.
STALL_STEPS = 6
FALLBACKS = ("normal", "alone", "carry")


class Agent:
    """One UAV's observe-explain-replan loop; ``log(event, **fields)`` receives its events."""

    def __init__(
        self,
        topo: Topology,
        name: str,
        plan: MissionPlan,
        log: Callable[..., None] | None = None,
        deterministic: bool = False,
        replanning: str = "share",
        resume_at: int = 0,
    ) -> None:
        if name not in topo.uav_names:
            raise ValueError(f"{name!r} is not a UAV of {topo.name}")
        self.joint = replanning == "joint"  # in contact, the smallest name plans for the component
        self.topo, self.name, self.mission = topo, name, plan
        self.deterministic = deterministic
        self.history = History(topo, name)
        self._paths = plan_paths(plan)
        own = tuple((int(x), int(y)) for x, y in plan.paths[name])
        self.plan = OwnPlan(name, 0, own, {}, bool(plan.optimal), Timing(0.0, 0.0))  # P := M
        # Among equally good new plans, the one closest to this UAV's part of M: M is what the
        # others expect of it (until they see it leave M), not its own last replan.
        self._mission_own = self.plan
        self.explanation: Explanation | None = None
        self._log = log if log is not None else (lambda event, **fields: None)
        self._goal = False
        self._latest: list[str] = []  # the observation atoms of the newest step
        self._home_seen: frozenset[str] | None = None  # home's list at the newest step, if seen
        self._mode = 0  # index into FALLBACKS: how little the replans rely on the others
        self._idle = 0  # consecutive stalled steps (see STALL_STEPS)
        self._home_count = 0  # how many pictures home was seen to hold, when _idle last reset
        self._heard_change = False  # a teammate told a plan this UAV did not give it (joint)
        self._assigned: dict[str, tuple[int, tuple[Pos, ...]]] = {}  # the last joint plan, per member
        self._offer: HeardPlan | None = None  # a joint plan that gives this UAV a part
        self._reachable: frozenset[str] = frozenset()  # the radios seen at the newest step
        # A restarted UAV's agent starts at this step with an empty history (see _resume).
        self._resume_at: int | None = resume_at if resume_at > 0 else None

    @property
    def goal_achieved(self) -> bool:
        return self._goal

    # -- teammates ---------------------------------------------------------------------------
    def hear(self, plan: HeardPlan) -> bool:
        """A teammate's plan arrived: from its start on, it is the model of that UAV.

        Returns True when it is news (another plan than the last one heard from that UAV).
        """
        if plan.sender == self.name or plan.sender not in self.topo.uav_names:
            return False
        last = latest(self.history.heard).get(plan.sender)
        if last and (last[-1].start, last[-1].path) == (plan.start, plan.path):
            return False
        self.history.heard.append(plan)
        given = self._assigned.get(plan.sender)
        if given is None or (plan.start > given[0] and (plan.start, plan.path) != given):
            # News to a leader: not its own joint plan echoed, nor one made no later than it
            # (which the joint plan supersedes once its member adopts it).
            self._heard_change = True
        if plan.joint and self.name in dict(plan.joint) and plan.sender < self.name:
            self._offer = plan
        self._log("plan_heard", **{"from": plan.sender}, plan_step=plan.start, steps=len(plan.path) - 1,
                  plan=plan.atoms(), path=[list(p) for p in plan.path], explanation=list(plan.explanation))
        return True

    def shared_plan(self) -> HeardPlan | None:
        """This UAV's current plan as it tells its teammates (None while it is M, known to all)."""
        if self.plan is self._mission_own:
            return None
        exo = tuple(self.explanation.exogenous) if self.explanation is not None else ()
        return HeardPlan(self.name, self.plan.start, tuple(self.plan.path), exo, self.plan.joint)

    def _members(self, obs: Observation) -> frozenset[str]:
        """The teammates in contact when this UAV leads a joint plan (it has the smallest name)."""
        if not self.joint or self._mode:
            return frozenset()
        team = (obs.reachable & set(self.topo.uav_names)) - {self.name}
        return frozenset(team) if team and self.name < min(team) else frozenset()

    def _adopt(self, step: int, pos: Pos) -> None:
        """Fly the part a joint plan gives this UAV, if it stands where that plan has it now."""
        offer, self._offer = self._offer, None
        if offer is None or not step - 1 <= offer.start <= step:
            return  # made for a step long past (it was heard late): its leader has moved on
        mine = dict(offer.joint)[self.name]
        if mine[min(step - offer.start, len(mine) - 1)] != pos:
            return  # it moved otherwise meanwhile: the leader plans again once it hears so
        for u, path in offer.joint:  # the other members' parts are what they will fly
            if u not in (self.name, offer.sender):
                self.history.heard.append(HeardPlan(u, offer.start, path))
        self.plan = OwnPlan(self.name, offer.start, mine, {}, False, Timing(0.0, 0.0))
        self._log("plan", plan=self.plan.atoms(), seconds=0.0, optimal=False, joint=offer.sender)

    # -- one iteration -----------------------------------------------------------------------
    def decide(self, obs: Observation) -> Pos | None:
        """Record the observations of ``obs.step`` and choose the move for that step."""
        if self._resume_at is not None:
            self._resume(obs)
        self._latest = self.history.record_observation(obs)  # New_Observations
        self._reachable = obs.reachable
        self._log("obs", obs=self._latest)
        check = monitor(self.topo, self.name, self._paths, self.history, self.deterministic)
        self._solver("monitor", check.timing)
        goal = check.goal_achieved and not check.unexpected
        self._home_seen = obs.home_received
        members = self._members(obs)
        if check.unexpected:
            self._log("unexpected", atoms=list(check.unexpected))
            goal = self._explain_and_replan(obs.step, members)
        elif members and self._heard_change:
            # A teammate in contact flies a plan this UAV did not give it: plan for them all.
            goal = self._explain_and_replan(obs.step, members)
        self._heard_change = False
        if self._offer is not None:
            self._adopt(obs.step, obs.pos)
        if not set(self.topo.target_positions) <= self.history.home_known:
            # Home's own list (the last one this UAV heard, pictures once home stay) says a
            # picture is missing: the model's word that it is home is not enough.
            goal = False
        if goal and not self._goal:
            self._log("goal")
        self._goal = goal
        move = None if goal else self.plan.next_waypoint(obs.step)  # Next_Action
        if not goal and move is None and self._stalled(obs.step):
            self._mode += 1
            self._idle = 0
            self._log("stalled", mode=FALLBACKS[self._mode], missing=sorted(
                set(self.topo.target_positions) - self.history.home_known))
            self._explain_and_replan(obs.step)
            move = self.plan.next_waypoint(obs.step)
        elif move is not None:
            self._idle = 0
        self.history.record_action(move, obs.step)  # Record_Execution
        self._log("action", action=self.history.action_atom(obs.step) if move is not None else None)
        return move

    def _resume(self, obs: Observation) -> None:
        """A restarted agent knows M, the step and where it is, and remembers nothing else.

        Its own moves before this step are not in H, and the domain moves a UAV only by its
        recorded moves. It takes the simplest past that puts it where it is: its part of M,
        when M has it here now (it was flying M, as every UAV normally does); otherwise a
        shortest path from its start, as late as can be. Observations start at this step.
        """
        step, self._resume_at = self._resume_at, None
        if step is None or self.history.step >= 0 or obs.step < step:
            return
        here = (int(obs.pos[0]), int(obs.pos[1]))
        own = self.mission.paths.get(self.name) or []
        path = [(int(p[0]), int(p[1])) for p in own]
        at = path[min(obs.step, len(path) - 1)] if path else None
        if at == here:
            past, kind = path[: obs.step + 1] + [path[-1]] * max(0, obs.step + 1 - len(path)), "mission plan"
        else:
            start = self.topo.uav_starts[self.name]
            way = [(int(x), int(y)) for x, y in geometry.shortest_path(self.topo.map, start, here)] or [here]
            past, kind = [way[0]] * max(0, obs.step + 1 - len(way)) + way[-(obs.step + 1):], "shortest path"
        for s in range(obs.step):
            if past[s + 1] != past[s]:
                self.history.moves[s] = past[s + 1]
        self._log("resumed", pos=list(here), past=kind, moves=len(self.history.moves))

    def run(self, world: World) -> None:
        """The whole loop: until the goal is achieved, or the mission's last step."""
        while True:
            obs = world.observe()
            move = self.decide(obs)
            if self._goal or obs.step >= self.topo.clock.max_steps:
                return
            world.execute(move)  # Execute

    def _stalled(self, step: int) -> bool:
        """Idle at ``step`` with pictures missing at home, and no progress for STALL_STEPS steps."""
        known = len(self.history.home_known)
        if known != self._home_count or step < self.mission.mission_length:
            self._home_count, self._idle = known, 0
            return False
        if self._mode + 1 >= len(FALLBACKS) or set(self.topo.target_positions) <= self.history.home_known:
            return False
        self._idle += 1
        return self._idle >= STALL_STEPS

    # -- the reasoning calls -----------------------------------------------------------------
    def _explain_and_replan(self, step: int, members: frozenset[str] = frozenset()) -> bool:
        """H := Explain_Observations(H); P := Compute_Plan(G, H, P). Returns Goal_Achieved.

        ``members``: teammates in contact to plan for as well (a joint plan, this UAV leading).
        """
        try:
            e, discarded, since = self._explain(step)
        except OutOfBudget as err:
            # Out of budget before any explanation: that says nothing about the world. Keep the
            # previous explanation (stale) and P, and every observation: the next diagnosis
            # explains them all again.
            previous = self.explanation
            self._log(
                "diagnosis", explanation=list(previous.exogenous) if previous else None,
                moves=list(previous.moves) if previous else [], seconds=0.0, optimal=False, since=0,
                stale=True, bound=err.bound,
            )
            return False
        if e is None:
            self._log("diagnosis", explanation=None, seconds=0.0, since=since)
            return False
        self._solver("diagnosis", e.timing)
        self.explanation = e
        self.history.explanation = e.atoms
        fields: dict[str, object] = {"discarded": discarded} if discarded else {}
        if e.bound is not None:
            fields["bound"] = e.bound  # the best explanation found before the budget ran out
        self._log(
            "diagnosis", explanation=list(e.exogenous), moves=list(e.moves), seconds=round(e.timing.seconds, 4),
            optimal=e.optimal, since=since, **fields,
        )
        targets = set(self.topo.target_positions)
        seen = self.history.home_known if self._mode else self._home_seen
        if e.goal_achieved and (seen is None or targets <= seen):
            return True
        state = e.state
        home = self._home_seen if not self._mode else frozenset(self.history.home_known)
        if home is not None:
            # What home holds is observed: a picture the model has already shared may still
            # be on its way there, so plan from home's own list (the model shares it again
            # from whoever holds it). Once stalled, from what home was last seen to hold even
            # when it is out of reach now: the model's flooding is what stalled.
            has = dict(state.has)
            has[self.topo.home.name] = frozenset(home)
            state = replace(state, has=has)
        told = told_down(tuple(self.history.heard)) - self._reachable - {self.name}
        if told - state.down:
            # What the teammates found broken (and this UAV does not see working) is down for
            # the plan too: their explanations rest on observations this UAV did not make.
            state = replace(state, down=state.down | told)
        if self.topo.home.name in state.down:
            # No picture reaches a home that stays down: plan for the one world in which the
            # mission can still succeed, home working again, rather than hover for want of a plan.
            state = replace(state, down=state.down - {self.topo.home.name})
        try:
            p = compute_plan(
                self.topo, self.name, self.mission, state, step, e.off_plan, self.deterministic, REPLAN_LIMIT_S,
                previous=self._mission_own, mode=FALLBACKS[self._mode],
                resuming=frozenset(F.name_of(clingo.parse_term(a).arguments[0].arguments[0])
                                   for a in e.exogenous if a.startswith("hpd(unpredictable(")),
                paths=believed_paths(self._paths, tuple(self.history.heard), self.name), members=members,
            )
        except NoPlanError as err:
            if getattr(err, "timed_out", False):
                # Out of budget before any plan: not "no plan exists". Keep flying P (stale).
                self._log("plan", plan=self.plan.atoms(), seconds=0.0, optimal=False, reason=str(err),
                          stale=True, bound=getattr(err, "bound", None))
                return False
            # No way to the goal from here: hover (an empty plan) rather than fly the old one.
            self.plan = OwnPlan(self.name, step, (e.state.positions[self.name],), {}, False, Timing(0.0, 0.0))
            self._log("plan", plan=[], seconds=0.0, optimal=False, reason=str(err))
            return False
        self._solver("replan", p.timing)
        self.plan = p
        if p.joint:
            self._assigned = {u: (p.start, path) for u, path in p.joint}
            # The members fly their parts (they adopt them on hearing): that is the model of them now.
            self.history.heard.extend(HeardPlan(u, p.start, path) for u, path in p.joint if u != self.name)
            self._log("joint_plan", members=[u for u, _ in p.joint], plan=sorted(
                a for u, path in p.joint for a in HeardPlan(u, p.start, path).atoms()))
        fields = {"bound": p.bound} if p.bound is not None else {}
        self._log("plan", plan=p.atoms(), seconds=round(p.timing.seconds, 4), optimal=p.optimal, **fields)
        return False

    def _explain(self, step: int) -> tuple[Explanation | None, list[str], int]:
        """The explanation of H, the observations set aside for it, and the step it explains from.

        Raises OutOfBudget when a call runs out of budget before any answer: only a call that
        proves that nothing explains the observations leads to setting any aside.
        """
        e = explain(self.topo, self.name, self._paths, self.history, self.deterministic, DIAGNOSIS_LIMIT_S)
        if e is not None:
            return e, [], 0
        e, discarded = self._explain_without_noise()
        if e is not None:
            return e, discarded, 0
        # Last resort, not expected: nothing the model can assume explains H even without the
        # newest step. Explain what is seen now, the past left to the plan.
        e = explain(self.topo, self.name, self._paths, self.history, self.deterministic, DIAGNOSIS_LIMIT_S, since=step)
        return e, [], step

    def _explain_without_noise(self) -> tuple[Explanation | None, list[str]]:
        """Explain the whole history without the newest observations no course of events fits.

        The history up to the previous step was explained; when the newest observations make
        it unexplainable, they are the network's view lagging the model (a route that has
        not converged yet at the end of a data phase, or one kept a little after its link
        went), not the world. They are set aside -- the lost contacts first, then the whole
        step -- and removed from H, so that later diagnoses explain the rest. Only a proof
        that nothing explains them sets them aside (a call out of budget raises OutOfBudget).
        """
        latest = set(self._latest)
        lost = {a for a in latest if a.startswith(("obs(in_contact(", "obs(linked(")) and ",false," in a}
        for drop in (lost, latest):
            if not drop:
                continue
            kept = [a for a in self.history.observations if a not in drop]
            trial = replace(self.history, observations=kept)
            e = explain(self.topo, self.name, self._paths, trial, self.deterministic, DIAGNOSIS_LIMIT_S)
            if e is not None:
                self.history.observations = kept
                return e, sorted(drop)
        return None, []

    def _solver(self, call: str, t: Timing) -> None:
        self._log("solver", call=call, ground_seconds=round(t.ground_seconds, 4), solve_seconds=round(t.solve_seconds, 4))
