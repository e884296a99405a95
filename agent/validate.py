"""Plan replay and validation: what a set of paths earns under a strategy, in Python (pure).

The planning semantics of shared/topology-format.md (every radio works, pictures shared
instantly along links, relays store and forward), written without ASP, for two callers
(with the capacity network model, where it binds, the replay is the world model's:
testbed.model.world, the same rule as asp/capacity.lp):
the fast planner's search, which scores candidate paths with a :class:`Replayer`, and
:func:`problems`, which checks a finished :class:`~agent.planner.MissionPlan`: moves legal,
every picture taken and received when the plan says, metrics as claimed, bounds consistent.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from testbed.model import capacity, geometry
from testbed.model.topology import Pos, Topology

if TYPE_CHECKING:
    from agent.planner import MissionPlan

STRATEGIES = ("aware", "unaware", "optimistic", "naive")  # naive: the aware model, another encoding


@dataclass(frozen=True)
class Replay:
    """What executing some paths gives: first steps a picture is held anywhere / at home."""

    taken: dict[str, int]
    received: dict[str, int]
    takers: dict[str, tuple[str, ...]]  # the UAVs at the target at its taken step
    complete: bool  # every picture reached home

    @property
    def mission_length(self) -> int | None:
        return max(self.received.values(), default=0) if self.complete else None

    @property
    def total_staleness(self) -> int | None:
        return sum(self.received[t] - self.taken[t] for t in self.received) if self.complete else None

    def cost(self) -> tuple[int, int] | None:
        """(mission length, total staleness), None if some picture never gets home."""
        return (self.mission_length, self.total_staleness) if self.complete else None  # type: ignore[return-value]


class Replayer:
    """A topology's static radio geometry, computed once, to replay many candidate plans fast.

    Fixed radios (home, relays) always work, so they form fixed components; a UAV at a
    waypoint is linked to the components it covers and to the UAVs within range.
    """

    def __init__(self, topo: Topology, strategy: str = "aware") -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
        self.topo, self.strategy = topo, strategy
        self.network = capacity.model(topo)  # "capacity" only where it binds
        self.r2 = topo.radio.range ** 2
        fixed = topo.fixed_positions
        names = list(fixed)
        parent = list(range(len(names)))

        def find(i: int) -> int:
            while parent[i] != i:
                i = parent[i]
            return i

        for i, a in enumerate(names):
            for j in range(i):
                if geometry.dist2(fixed[a], fixed[names[j]]) <= self.r2:
                    parent[find(i)] = find(j)
        roots = sorted({find(i) for i in range(len(names))})
        comp_of = {names[i]: roots.index(find(i)) for i in range(len(names))}
        self.components = len(roots)
        self.home_component = comp_of[topo.home.name]
        self._covers: dict[Pos, tuple[int, ...]] = {}
        for p in geometry.waypoints(topo.map):
            self._covers[p] = tuple(sorted({comp_of[r] for r, q in fixed.items() if geometry.dist2(p, q) <= self.r2}))
        self.target_index = {t: i for i, t in enumerate(topo.target_positions)}
        self._bits_at: dict[Pos, int] = {}
        for t, p in topo.target_positions.items():
            self._bits_at[tuple(p)] = self._bits_at.get(tuple(p), 0) | (1 << self.target_index[t])
        self.all_bits = (1 << len(self.target_index)) - 1

    def covers(self, p: Pos) -> tuple[int, ...]:
        """The fixed components a UAV at ``p`` is linked to."""
        return self._covers.get(p, ())

    def in_home_zone(self, p: Pos) -> bool:
        """A UAV at ``p`` is in contact with home through fixed radios alone."""
        return self.home_component in self._covers.get(p, ())

    def replay(self, paths: Mapping[str, Sequence[Pos]]) -> Replay:
        """Metrics of flying ``paths`` (positions at steps 0, 1, ...; a short path stays at its
        end). Moves are not checked here (:func:`problems` does)."""
        if self.network == "capacity":
            return self._capacity_replay(paths)
        uavs = sorted(paths)
        seqs = [[tuple(p) for p in paths[u]] for u in uavs]
        steps = max((len(s) for s in seqs), default=0)
        n, f = len(uavs), self.components
        held = [0] * (f + n)  # bitmask of pictures per fixed component, then per UAV
        names = list(self.target_index)
        taken: dict[str, int] = {}
        received: dict[str, int] = {}
        takers: dict[str, tuple[str, ...]] = {}
        taken_bits = received_bits = 0
        home = self.topo.home.pos
        for s in range(steps):
            pos = [seq[min(s, len(seq) - 1)] for seq in seqs]
            for i, p in enumerate(pos):
                bits = self._bits_at.get(p, 0)
                if bits:
                    held[f + i] |= bits
                    for t in _names_of(bits & ~taken_bits, names):
                        taken[t] = s
                        takers[t] = tuple(u for u, q in zip(uavs, pos) if q == p)
                    taken_bits |= bits
            if self.strategy == "optimistic":
                everything = 0
                for h in held:
                    everything |= h
                held = [everything] * (f + n)
            elif self.strategy == "unaware":
                for i, p in enumerate(pos):
                    if p == home:
                        held[self.home_component] |= held[f + i]
            else:
                self._flood(pos, held)
            at_home = held[self.home_component]
            for t in _names_of(at_home & ~received_bits, names):
                received[t] = s
            received_bits = at_home
            if at_home == self.all_bits:
                break
        return Replay(taken, received, takers, len(received) == len(names))

    def _capacity_replay(self, paths: Mapping[str, Sequence[Pos]]) -> Replay:
        """The world model's replay (the capacity rule), as a Replay."""
        from testbed.model import world

        tracks = {u: [tuple(p) for p in paths.get(u, [])] or [tuple(self.topo.uav_starts[u])]
                  for u in self.topo.uav_names}
        sharing = world.STRATEGY_SHARING.get(self.strategy, "network")
        m = world.replay(self.topo, tracks, sharing, events=False)
        taken = {t: r["taken_step"] for t, r in m.targets.items() if r["taken_step"] is not None}
        received = {t: r["received_step"] for t, r in m.targets.items() if r["received_step"] is not None}
        takers = {}
        for t, s in taken.items():
            at = tuple(self.topo.target_positions[t])
            takers[t] = tuple(u for u in sorted(tracks) if tracks[u][min(s, len(tracks[u]) - 1)] == at)
        return Replay(taken, received, takers, not m.failed)

    def _flood(self, pos: list[Pos], held: list[int]) -> None:
        """Share pictures within each connected group of radios at one step."""
        f = self.components
        parent = list(range(f + len(pos)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i, p in enumerate(pos):
            for c in self._covers.get(p, ()):
                parent[find(f + i)] = find(c)
            for j in range(i):
                q = pos[j]
                if (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 <= self.r2:
                    parent[find(f + i)] = find(f + j)
        union: dict[int, int] = {}
        for i in range(len(held)):
            r = find(i)
            union[r] = union.get(r, 0) | held[i]
        for i in range(len(held)):
            held[i] = union[find(i)]


def _names_of(bits: int, names: list[str]) -> list[str]:
    return [t for i, t in enumerate(names) if bits >> i & 1]


def replay(topo: Topology, strategy: str, paths: Mapping[str, Sequence[Pos]]) -> Replay:
    """One-off :meth:`Replayer.replay`."""
    return Replayer(topo, strategy).replay(paths)


def illegal_moves(topo: Topology, paths: Mapping[str, Sequence[Pos]]) -> list[str]:
    """Why ``paths`` cannot be flown: a UAV missing or not at its start, a move that is not to
    a neighbouring free waypoint. Empty when every move is legal."""
    nbrs = geometry.neighbours(topo.map)
    out = []
    for u, start in topo.uav_starts.items():
        path = [tuple(p) for p in paths.get(u, ())]
        if not path:
            out.append(f"{u}: no path")
            continue
        if path[0] != tuple(start):
            out.append(f"{u}: starts at {list(path[0])}, not at {list(start)}")
        for s, (a, b) in enumerate(zip(path, path[1:])):
            if a != b and b not in nbrs.get(a, ()):
                out.append(f"{u}: illegal move {list(a)} -> {list(b)} during step {s}")
    out += [f"{u}: not a UAV of {topo.name}" for u in paths if u not in topo.uav_starts]
    return out


def problems(topo: Topology, plan: MissionPlan) -> list[str]:
    """Everything wrong with ``plan`` for ``topo`` under its own strategy; empty if valid.

    Checks: legal moves, paths of mission_length + 1 positions, every picture home, each
    target's taken/received step and taker as replayed, the metrics, and a lower bound no
    higher than the plan (equal to it when the plan claims to be optimal).
    """
    out = illegal_moves(topo, plan.paths)
    if out:
        return out
    lengths = {len(p) for p in plan.paths.values()}
    if lengths != {plan.mission_length + 1}:
        out.append(f"paths have {sorted(lengths)} positions, mission length {plan.mission_length} needs "
                   f"{plan.mission_length + 1}")
    seen = replay(topo, plan.strategy, plan.paths)
    if not seen.complete:
        missing = sorted(set(topo.target_positions) - set(seen.received))
        return out + [f"pictures never reach home: {', '.join(missing)}"]
    if (seen.mission_length, seen.total_staleness) != (plan.mission_length, plan.total_staleness):
        out.append(f"claims {plan.mission_length}/{plan.total_staleness}, flies "
                   f"{seen.mission_length}/{seen.total_staleness}")
    for t, p in plan.targets.items():
        if (p.taken_step, p.received_step) != (seen.taken.get(t), seen.received.get(t)):
            out.append(f"{t}: claims taken {p.taken_step} received {p.received_step}, flies taken "
                       f"{seen.taken.get(t)} received {seen.received.get(t)}")
        elif p.taken_by not in seen.takers.get(t, ()):
            out.append(f"{t}: claims taken by {p.taken_by}, flies taken by {list(seen.takers.get(t, ()))}")
    if set(plan.targets) != set(topo.target_positions):
        out.append("the plan's targets are not the scenario's")
    out += bound_problems(plan)
    return out


def bound_problems(plan: MissionPlan) -> list[str]:
    """A lower bound above the plan, one below a plan claimed optimal, or a gap that does
    not follow from the bound (agent.bound)."""
    from agent.bound import gap_pct

    lb = plan.lower_bound
    if lb is None:
        return ["no lower bound"]
    out = []
    if lb.mission_length > plan.mission_length:
        out.append(f"lower bound {lb.mission_length} above the plan's length {plan.mission_length}")
    elif lb.mission_length == plan.mission_length and lb.total_staleness is not None \
            and lb.total_staleness > plan.total_staleness:
        out.append(f"staleness bound {lb.total_staleness} above the plan's {plan.total_staleness}")
    if plan.optimal and (lb.mission_length, lb.total_staleness) != (plan.mission_length, plan.total_staleness):
        out.append(f"claims optimal, but its bound {lb.mission_length}/{lb.total_staleness} is below it")
    if plan.gap_pct != gap_pct(plan.mission_length, lb):
        out.append(f"gap {plan.gap_pct} % does not follow from length {plan.mission_length} and bound "
                   f"{lb.mission_length}")
    if plan.optimal and (plan.gap_pct, plan.staleness_gap_pct) != (0.0, 0.0):
        out.append(f"claims optimal with gaps {plan.gap_pct} % / {plan.staleness_gap_pct} %")
    return out
