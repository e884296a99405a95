"""A pure, deterministic in-process world: the reference semantics of a mission run.

No sockets, no processes, no clocks. It keeps positions, working radios and pictures,
applies the topology's ``events:`` and builds every UAV's :class:`Observation` from that
state, exactly as ``topology-format.md`` ("Semantics") describes:

- a step's links join two working radios within ``radio.range``; contact is connectivity;
- a UAV at a target's position takes its picture in that step;
- pictures are shared instantly among radio nodes in contact (relays store and forward);
- events are applied at the start of their step k, as the emulator's ``testbed.model.faults``
  does: a radio that fails at k does not work at k (the reasoner writes that
  ``hpd(break(r5), k-1)``); an aborted UAV is where it was at k and makes no more moves
  (``hpd(aborted(u1), k)``); a diverted UAV's move from k to k+1 is the first of a shortest
  path (``testbed.model.geometry.shortest_path``) to its point, where it then hovers. Aborted
  and diverted UAVs no longer follow their agents, and a UAV whose radio is down is not
  asked (it hovers), as in the emulator.

``simulate`` runs the agents of a mission (the paper's control loop) in this world; the
emulator uses it as the reference for what a run should produce.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import msgspec

from agent.world import Observation, Pos
from testbed.model.geometry import neighbours, shortest_path, within_range
from testbed.model.topology import AbortEvent, DivertEvent, FailEvent, RecoverEvent, Topology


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


class Simulation:
    """The state of the world at step ``step``; ``advance`` moves it to the next step."""

    def __init__(self, topo: Topology) -> None:
        self.topo = topo
        self.step = 0
        self.pos: dict[str, Pos] = {u: tuple(p) for u, p in topo.uav_starts.items()}
        self.pos.update({n: tuple(p) for n, p in topo.fixed_positions.items()})
        self.up: dict[str, bool] = {r: True for r in topo.radios}
        self.has: dict[str, set[str]] = {r: set() for r in topo.radios}
        self.taken: dict[str, tuple[int, str]] = {}
        self.received: dict[str, int] = {}
        self.stopped: set[str] = set()  # aborted or diverted: their agents no longer fly them
        self._divert: dict[str, Pos] = {}  # diverted UAVs: where they fly to
        self.paths: dict[str, list[Pos]] = {u: [self.pos[u]] for u in topo.uav_names}
        self._apply_events(0)
        self._settle()

    # -- the state of one step ---------------------------------------------------------
    def linked(self, a: str, b: str) -> bool:
        return (
            a != b
            and self.up[a]
            and self.up[b]
            and within_range(self.pos[a], self.pos[b], self.topo.radio.range)
        )

    def component(self, node: str) -> set[str]:
        """The radios in contact with ``node`` (itself included when it works)."""
        if not self.up[node]:
            return set()
        seen, todo = {node}, [node]
        while todo:
            a = todo.pop()
            for b in self.topo.radios:
                if b not in seen and self.linked(a, b):
                    seen.add(b)
                    todo.append(b)
        return seen

    def _settle(self) -> None:
        """Pictures of this step: taken at targets, then shared within each component."""
        for u in self.topo.uav_names:
            for t, p in self.topo.target_positions.items():
                if self.pos[u] == tuple(p):
                    self.has[u].add(t)
                    self.taken.setdefault(t, (self.step, u))
        done: set[str] = set()
        for r in self.topo.radios:
            if r in done or not self.up[r]:
                continue
            comp = self.component(r)
            union = set().union(*(self.has[n] for n in comp))
            for n in comp:
                self.has[n] |= union
            done |= comp
        for t in self.has[self.topo.home.name]:
            self.received.setdefault(t, self.step)

    def _apply_events(self, step: int) -> None:
        for ev in self.topo.events:
            if ev.step != step:
                continue
            if isinstance(ev, FailEvent):
                self.up.update({r: False for r in ev.fail})
            elif isinstance(ev, RecoverEvent):
                self.up.update({r: True for r in ev.recover})
            elif isinstance(ev, AbortEvent):
                self.stopped.add(ev.abort)
                self._divert.pop(ev.abort, None)
            elif isinstance(ev, DivertEvent):
                self.stopped.add(ev.divert)
                self._divert[ev.divert] = (int(ev.to[0]), int(ev.to[1]))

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

    def controlled(self, uav: str) -> bool:
        """True when the UAV's own agent decides its next move."""
        return uav not in self.stopped and self.up[uav]

    def advance(self, moves: Mapping[str, Pos | None]) -> None:
        """Go to the next step: the UAVs' moves, then its events, then its pictures."""
        nxt = self.step + 1
        nbrs = neighbours(self.topo.map)
        for u in self.topo.uav_names:
            if u in self._divert:
                path = shortest_path(self.topo.map, self.pos[u], self._divert[u])
                target = path[1] if len(path) > 1 else None
            elif self.controlled(u):
                target = moves.get(u)
            else:
                target = None
            if target is not None:
                target = (int(target[0]), int(target[1]))
                if target != self.pos[u] and target not in nbrs[self.pos[u]]:
                    raise ValueError(f"step {nxt}: {u} cannot move from {self.pos[u]} to {target}")
                self.pos[u] = target
            self.paths[u].append(self.pos[u])
        self.step = nxt
        self._apply_events(nxt)
        self._settle()

    def complete(self) -> bool:
        return len(self.received) == len(self.topo.targets)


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


def simulate(
    topo: Topology,
    strategy: str = "aware",
    deterministic: bool = True,
    plan: Any = None,
    max_steps: int | None = None,
) -> SimResult:
    """Plan the mission (unless ``plan`` is given) and run every UAV's agent to the end.

    The run ends when home holds every picture or at ``clock.max_steps``.
    """
    from agent.loop import Agent  # the loop imports the reasoning; keep this module light

    if plan is None:
        from agent.planner import plan_mission

        plan = plan_mission(topo, strategy=strategy, deterministic=deterministic)
    sim = Simulation(topo)
    logs = _Logs(sim)
    agents = {
        u: Agent(topo, u, plan, log=logs.for_uav(u), deterministic=deterministic) for u in topo.uav_names
    }
    limit = topo.clock.max_steps if max_steps is None else max_steps
    while not sim.complete() and sim.step < limit:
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
