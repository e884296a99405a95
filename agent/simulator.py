"""The agents of a mission in the pure world model: the reference semantics of a run.

No sockets, no processes, no clocks: a :class:`Simulation` is the world of
:mod:`testbed.model.world` (positions, faults, links, instant sharing, metrics, as
``topology-format.md`` describes them) plus what each UAV observes of it. ``simulate`` runs
every UAV's control loop in it; the emulator's runs are held against it. A radio that fails
at step k does not work at k (the reasoner writes that ``hpd(break(r5), k-1)``); an aborted
UAV is where it was at k and makes no more moves (``hpd(aborted(u1), k)``); aborted and
diverted UAVs no longer follow their agents, and a UAV whose radio is down is not asked (it
hovers), as in the emulator; a restarted UAV gets a new agent that resumes with an empty
history.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import msgspec

from agent.world import Observation, Pos
from testbed.constants import DEFAULT_REPLANNING, REPLANNING
from testbed.model.topology import RestartEvent, Topology
from testbed.model.world import World


@dataclass(frozen=True)
class TargetOutcome:
    taken_step: int | None
    received_step: int | None
    taken_by: str | None


@dataclass(frozen=True)
class SimResult:
    scenario: str
    strategy: str
    targets: dict[str, TargetOutcome]
    mission_length: int | None  # None when the mission failed
    total_staleness: int | None
    failed: bool
    steps: int  # the last step simulated
    paths: dict[str, list[Pos]]  # each UAV's position at steps 0..steps
    logs: dict[str, list[dict[str, Any]]]  # each agent's events, with their step
    plan: Any = None  # the MissionPlan the agents started from


class Simulation(World):
    """The world at step ``step`` (:class:`testbed.model.world.World`, the network model of
    the aware strategy) and what each UAV observes of it."""

    def __init__(self, topo: Topology) -> None:
        super().__init__(topo, "network")

    def observe(self, uav: str) -> Observation:
        comp = self.component(uav)
        home = self.topo.home.name
        heard = {v: self.pos[v] for v in self.topo.uav_names if self.linked(uav, v)}
        return Observation(
            step=self.step,
            pos=self.pos[uav],
            reachable=frozenset(comp - {uav}),
            uav_positions=heard,
            own_pictures=frozenset(self.has[uav]),
            home_received=frozenset(self.has[home]) if home in comp else None,
        )


@dataclass
class _Logs:
    """Collects every agent's log events, stamped with the simulation step."""

    sim: Simulation
    events: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def for_uav(self, uav: str) -> Callable[..., None]:
        out = self.events.setdefault(uav, [])

        def log(event: str, **fields: Any) -> None:
            out.append({"step": self.sim.step, "event": event, **fields})

        return log


def outcome(topo: Topology, sim: Simulation, strategy: str, logs: dict, plan: Any) -> SimResult:
    """The metrics of ``topology-format.md`` from what home actually received."""
    targets = {}
    for t in sorted(topo.target_positions):
        step, by = sim.taken.get(t, (None, None))
        targets[t] = TargetOutcome(step, sim.received.get(t), by)
    failed = not sim.complete()
    length = None if failed else max(o.received_step for o in targets.values())
    staleness = None if failed else sum(o.received_step - o.taken_step for o in targets.values())
    return SimResult(
        scenario=topo.name,
        strategy=strategy,
        targets=targets,
        mission_length=length,
        total_staleness=staleness,
        failed=failed,
        steps=sim.step,
        paths={u: list(p) for u, p in sim.paths.items()},
        logs=logs,
        plan=plan,
    )




def exchange_plans(sim: Simulation, agents: Mapping[str, Any], logs: "_Logs") -> None:
    """Every UAV tells each UAV in contact with it (over any number of hops) its current plan.

    The emulator's plan exchange (testbed/emu/node/plan_exchange_service.py) carries the same
    plans over the air during the data phase; here they arrive at once, before the step's
    observations, as there they arrive before the step's end.
    """
    for u in sorted(agents):
        plan = agents[u].shared_plan()
        if plan is None:
            continue
        for v in sorted((sim.component(u) & set(agents)) - {u}):
            if agents[v].hear(plan):
                logs.for_uav(u)("plan_shared", to=v)


def simulate(
    topo: Topology,
    strategy: str = "aware",
    deterministic: bool = True,
    plan: Any = None,
    max_steps: int | None = None,
    replanning: str = DEFAULT_REPLANNING,
) -> SimResult:
    """Plan the mission (unless ``plan`` is given) and run every UAV's agent to the end.

    The run ends when home holds every picture or at ``clock.max_steps``. ``replanning``:
    ``isolated`` (every agent replans alone and tells nobody), ``share`` (UAVs in contact
    exchange their plans), ``joint`` (moreover, in contact the smallest name plans for all).
    """
    if replanning not in REPLANNING:
        raise ValueError(f"replanning must be one of {REPLANNING}, got {replanning!r}")
    from agent.loop import Agent  # the loop imports the reasoning; keep this module light

    if plan is None:
        from agent.planner import plan_mission

        plan = plan_mission(topo, strategy=strategy, deterministic=deterministic)
    sim = Simulation(topo)
    logs = _Logs(sim)
    agents = {
        u: Agent(topo, u, plan, log=logs.for_uav(u), deterministic=deterministic, replanning=replanning)
        for u in topo.uav_names
    }
    limit = topo.clock.max_steps if max_steps is None else max_steps
    restarts = sorted((ev.step, ev.restart) for ev in topo.events if isinstance(ev, RestartEvent))
    while not sim.complete() and sim.step < limit:
        for u in [u for s, u in restarts if s == sim.step]:
            # Restarted: a new agent, briefed with the plan again, resumes with an empty history.
            agents[u] = Agent(topo, u, plan, log=logs.for_uav(u), deterministic=deterministic,
                              replanning=replanning, resume_at=sim.step)
        if replanning != "isolated":
            exchange_plans(sim, agents, logs)
        moves = {u: a.decide(sim.observe(u)) for u, a in agents.items() if sim.controlled(u)}
        sim.advance(moves)
    return outcome(topo, sim, strategy, logs.events, plan)


def scripted_history(topo: Topology, paths: Mapping[str, list[Pos]], me: str, until: int):
    """The history ``me`` records when every UAV flies ``paths`` (events still apply).

    No reasoning: tests and benchmarks use it to give the diagnosis real observations.
    """
    from agent.history import History

    sim, h = Simulation(topo), History(topo, me)
    while True:
        h.record_observation(sim.observe(me))
        if sim.step >= until:
            return h
        s = sim.step
        moves = {u: tuple(p[s + 1]) if s + 1 < len(p) else None for u, p in paths.items()}
        h.record_action(moves[me] if sim.controlled(me) else None, s)
        sim.advance(moves)


def plan_from_paths(topo: Topology, paths: Mapping[str, list[Pos]], strategy: str = "scripted"):
    """A MissionPlan for given paths, its predictions taken from a fault-free simulation.

    Lets tests and the emulator's scripted runs use hand-made plans; raises ValueError when
    the paths do not bring every picture home.
    """
    from agent.planner import MissionPlan, TargetPrediction

    sim = Simulation(msgspec.structs.replace(topo, events=()))
    length = max(len(p) for p in paths.values()) - 1
    for s in range(length):
        sim.advance({u: tuple(p[s + 1]) if s + 1 < len(p) else None for u, p in paths.items()})
    if not sim.complete():
        raise ValueError(f"{topo.name}: these paths do not bring every picture home")
    targets = {t: TargetPrediction(sim.taken[t][0], sim.received[t], sim.taken[t][1]) for t in sorted(sim.received)}
    full = {u: [tuple(p) for p in sim.paths[u]] for u in topo.uav_names}
    return MissionPlan(
        scenario=topo.name,
        strategy=strategy,
        optimal=False,
        mission_length=max(sim.received.values()),
        total_staleness=sum(p.received_step - p.taken_step for p in targets.values()),
        targets=targets,
        paths=full,
        ground_seconds=0.0,
        solve_seconds=0.0,
    )
