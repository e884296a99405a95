"""The world's rules, written once: moves, faults, links, pictures and the mission metrics.

Pure (no I/O, no processes). Every part of the testbed that needs one of these rules calls
this module: the simulator (``agent/simulator.py``) steps a :class:`World`, the step clock
applies the scenario's events with :class:`Faults`, the middleware's plan window comes from
:func:`transfer_steps`, ``--paths`` files are checked with :func:`path_problem`, results
come from :func:`metrics`, and the planner checks its plans with :func:`replay`.

The semantics are ``topology-format.md``'s. A step's links join two working radios within
``radio.range`` (:func:`testbed.model.links.link_graph`); a UAV at a target's position
takes its picture in that step. How pictures cross the links is the network model
(``planner.network``): ``instant`` (the paper's) shares them at once among radio nodes in
contact (relays store and forward); ``capacity`` (:mod:`testbed.model.capacity`) lets a
sender work on at most ``slots`` pictures a step, oldest first, end to end over the step's
links, where a step carries whole pictures (asp/capacity.lp, the same rule), and where a
picture spans steps spends every radio's airtime quanta along each picture's route home,
oldest picture first, or over one hop where no holder is in home's component
(asp/airtime.lp, the same rule); the receiver keeps what it got, and nothing is sent once
home holds it. The baselines' links:
``sharing="home"`` (unaware: only a UAV at home's waypoint is linked, with home) and
``sharing="everywhere"`` (optimistic: every working radio is linked with every other).
Events apply at the start of their step: ``fail``/``recover`` switch radios off and on,
``abort`` makes a UAV hover from that step on, ``divert`` makes it fly a shortest lattice
path to a point, and hover there; ``restart`` changes nothing in the world (the UAV's
process starts again, empty, and is briefed anew: the emulator's part).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx

from testbed.model import capacity, geometry
from testbed.model.links import LinkParams, link_graph
from testbed.model.topology import AbortEvent, DivertEvent, FailEvent, Pos, RecoverEvent, RestartEvent, Topology

SHARING = ("network", "home", "everywhere")
STRATEGY_SHARING = {"aware": "network", "unaware": "home", "optimistic": "everywhere"}
NETWORKS = ("capacity", "instant")


def asp_order(name: str) -> tuple[int, str]:
    """The order clingo gives names as ASP terms (asp/capacity.lp breaks ties with it):
    constants, by name, before quoted strings (names with '-')."""
    return (0 if "-" not in name else 1, name)


# -- moves ---------------------------------------------------------------------------------
def legal_move(topo: Topology, a: Pos, b: Pos) -> bool:
    """A hover, or a move to a neighbouring free waypoint (the map's 4 or 8 neighbours)."""
    a, b = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
    return a == b or b in geometry.neighbours(topo.map).get(a, ())


def path_problem(topo: Topology, points: Sequence[Pos]) -> tuple[int, str] | None:
    """The first point of ``points`` a UAV could not be at, and why; None for a flyable path."""
    free = set(geometry.waypoints(topo.map))
    for i, p in enumerate(points):
        p = (int(p[0]), int(p[1]))
        if p not in free:
            return i, f"{list(p)} is not a free waypoint of the map"
        if i and not legal_move(topo, points[i - 1], p):
            return i, f"{list(points[i - 1])} -> {list(p)} is not one move"
    return None


# -- faults --------------------------------------------------------------------------------
@dataclass
class Faults:
    """Radio states and UAV overrides, advanced one step at a time by :meth:`apply`."""

    topo: Topology
    up: dict[str, bool] = field(init=False)
    aborted: set[str] = field(default_factory=set)
    diverted: dict[str, Pos] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.up = {name: True for name in self.topo.radios}

    def apply(self, step: int) -> list[dict[str, Any]]:
        """Apply the events of ``step``; return them as log records (kind, node, ...)."""
        applied: list[dict[str, Any]] = []
        for ev in self.topo.events:
            if ev.step != step:
                continue
            if isinstance(ev, FailEvent):
                for name in ev.fail:
                    self.up[name] = False
                    applied.append({"kind": "fail", "node": name})
            elif isinstance(ev, RecoverEvent):
                for name in ev.recover:
                    self.up[name] = True
                    applied.append({"kind": "recover", "node": name})
            elif isinstance(ev, AbortEvent):
                self.aborted.add(ev.abort)
                self.diverted.pop(ev.abort, None)
                applied.append({"kind": "abort", "node": ev.abort})
            elif isinstance(ev, DivertEvent):
                self.diverted[ev.divert] = (int(ev.to[0]), int(ev.to[1]))
                self.aborted.discard(ev.divert)
                applied.append({"kind": "divert", "node": ev.divert, "to": list(ev.to)})
            elif isinstance(ev, RestartEvent):
                # The UAV's computer restarts between two steps: where it is, its radio and its
                # stored pictures stay as they were; only what its process held is lost (the
                # emulator's concern, not the world's).
                applied.append({"kind": "restart", "node": ev.restart})
        return applied

    def overridden(self, uav: str) -> bool:
        """True when the UAV no longer follows its own decisions."""
        return uav in self.aborted or uav in self.diverted

    def next_position(self, uav: str, pos: Pos, chosen: Pos | None) -> Pos:
        """Where ``uav`` is at the next step, given where it is and the move it chose;
        ValueError when ``chosen`` is not one move away."""
        pos = (int(pos[0]), int(pos[1]))
        if uav in self.aborted:
            return pos
        if uav in self.diverted:
            path = geometry.shortest_path(self.topo.map, pos, self.diverted[uav])
            return path[1] if len(path) > 1 else pos
        if chosen is None:
            return pos
        chosen = (int(chosen[0]), int(chosen[1]))
        if legal_move(self.topo, pos, chosen):
            return chosen
        raise ValueError(f"{uav} cannot move from {list(pos)} to {list(chosen)} in one step")


# -- links ---------------------------------------------------------------------------------
def links(topo: Topology, positions: Mapping[str, Pos], up: Mapping[str, bool]) -> nx.Graph:
    """The links of one step between the radios at ``positions`` (edge attribute ``loss``)."""
    return link_graph(positions, up, LinkParams.from_spec(topo.radio))


# -- metrics -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Metrics:
    failed: bool
    mission_length: int | None
    total_staleness: int | None
    targets: dict[str, dict[str, Any]]


def metrics(target_names: Iterable[str], taken: Mapping[str, Mapping[str, Any]],
            received: Mapping[str, Mapping[str, Any]]) -> Metrics:
    """Per-target and total figures, from what home actually holds (never from a plan).

    ``taken``: target -> {taken_step, taken_by}; ``received``: target -> home's record
    ({received_step, taken_step, taken_by, and optionally sha256, file}). staleness =
    received_step - taken_step; mission length = the largest received_step; a mission with a
    picture missing failed and has neither number.
    """
    rows: dict[str, dict[str, Any]] = {}
    for name in sorted(target_names):
        got = received.get(name)
        seen = taken.get(name, {})
        rows[name] = {
            "taken_step": got["taken_step"] if got else seen.get("taken_step"),
            "taken_by": got["taken_by"] if got else seen.get("taken_by"),
            "received_step": got["received_step"] if got else None,
            "staleness": got["received_step"] - got["taken_step"] if got else None,
            "sha256": got.get("sha256") if got else None,
            "file": got.get("file") if got else None,
        }
    if any(r["received_step"] is None for r in rows.values()):
        return Metrics(True, None, None, rows)
    return Metrics(False, max(r["received_step"] for r in rows.values()), sum(r["staleness"] for r in rows.values()),
                   rows)


# -- the world, step by step ---------------------------------------------------------------
class World:
    """Positions, working radios and pictures at step ``step``; :meth:`advance` goes on."""

    def __init__(self, topo: Topology, sharing: str = "network", network: str | None = None,
                 forced_down: Callable[[int], Iterable[str]] | None = None) -> None:
        if sharing not in SHARING:
            raise ValueError(f"sharing must be one of {SHARING}, got {sharing!r}")
        if network is not None and network not in NETWORKS:
            raise ValueError(f"network must be one of {NETWORKS}, got {network!r}")
        # As the reasoning does: a capacity that never binds is the instant model.
        network = capacity.model(topo) if network in (None, "capacity") else network
        self.topo, self.sharing, self.network = topo, sharing, network
        self.capacity = capacity.of(topo)
        self._forced_down = forced_down  # step -> radios down besides the events (transfer_steps)
        self.step = 0
        self.faults = Faults(topo)
        self.pos: dict[str, Pos] = {n: (int(p[0]), int(p[1])) for n, p in topo.fixed_positions.items()}
        self.pos.update({u: (int(p[0]), int(p[1])) for u, p in topo.uav_starts.items()})
        self.has: dict[str, set[str]] = {r: set() for r in topo.radios}
        self.taken: dict[str, tuple[int, str]] = {}  # target -> (step, by)
        self.received: dict[str, int] = {}  # target -> step home first held it
        self.paths: dict[str, list[Pos]] = {u: [self.pos[u]] for u in topo.uav_names}
        self.progress: dict[str, dict[str, int]] = {r: {} for r in topo.radios}  # steps or quanta held (capacity)
        self.into_home: dict[str, set[str]] = {}  # this step: picture -> who sent home work on it
        self._prev_home_comp: frozenset[str] = frozenset()  # quanta rule: last step's contacts
        self._prev_links: set[frozenset[str]] = set()
        self._graph: nx.Graph | None = None
        self.faults.apply(0)
        self._settle()

    @property
    def up(self) -> dict[str, bool]:
        if self._forced_down is None:
            return self.faults.up
        dead = set(self._forced_down(self.step))
        return {n: v and n not in dead for n, v in self.faults.up.items()}

    def graph(self) -> nx.Graph:
        """This step's links (cached until the step changes)."""
        if self._graph is None:
            self._graph = links(self.topo, self.pos, self.up)
        return self._graph

    def share_graph(self) -> nx.Graph:
        """The links pictures cross in this step: the radio links, or the baseline's."""
        if self.sharing == "network":
            return self.graph()
        up = self.up
        g = nx.Graph()
        g.add_nodes_from(self.topo.radios)
        live = [r for r in self.topo.radios if up[r]]
        if self.sharing == "everywhere":
            g.add_edges_from((a, b) for i, a in enumerate(live) for b in live[i + 1:])
        else:
            home = self.topo.home.name
            if up[home]:
                g.add_edges_from((home, u) for u in self.topo.uav_names if up[u] and self.pos[u] == self.pos[home])
        return g

    def linked(self, a: str, b: str) -> bool:
        return a != b and self.graph().has_edge(a, b)

    def component(self, node: str) -> set[str]:
        """The radios in contact with ``node`` (itself included when it works)."""
        if not self.up[node]:
            return set()
        if self.sharing == "everywhere":
            return {r for r in self.topo.radios if self.up[r]}
        if self.sharing == "home":
            return {node}
        return set(nx.node_connected_component(self.graph(), node))

    def controlled(self, uav: str) -> bool:
        """True when the UAV's own agent decides its next move (working radio, not overridden)."""
        return not self.faults.overridden(uav) and self.up[uav]

    def advance(self, moves: Mapping[str, Pos | None]) -> None:
        """Go to the next step: the UAVs' moves (an uncontrolled UAV's choice is ignored),
        then the step's events, then its pictures."""
        for u in self.topo.uav_names:
            chosen = moves.get(u) if self.controlled(u) else None
            self.pos[u] = self.faults.next_position(u, self.pos[u], chosen)
            self.paths[u].append(self.pos[u])
        self.step += 1
        self.faults.apply(self.step)
        self._graph = None
        self._settle()

    def place(self, positions: Mapping[str, Pos]) -> None:
        """Go to the next step with the UAVs where ``positions`` says (a replay of tracks)."""
        for u in self.topo.uav_names:
            self.pos[u] = (int(positions[u][0]), int(positions[u][1]))
            self.paths[u].append(self.pos[u])
        self.step += 1
        self.faults.apply(self.step)
        self._graph = None
        self._settle()

    def complete(self) -> bool:
        return len(self.received) == len(self.topo.targets)

    def metrics(self) -> Metrics:
        taken = {t: {"taken_step": s, "taken_by": by} for t, (s, by) in self.taken.items()}
        received = {t: {"received_step": r, "taken_step": self.taken[t][0], "taken_by": self.taken[t][1]}
                    for t, r in self.received.items()}
        return metrics(self.topo.target_positions, taken, received)

    def _settle(self) -> None:
        """Pictures of this step: taken at targets, then shared as the model says."""
        before = {n: set(h) for n, h in self.has.items()}  # whole copies at the previous step
        shot: dict[str, set[str]] = {}
        for u in self.topo.uav_names:
            for t, p in self.topo.target_positions.items():
                if self.pos[u] == (int(p[0]), int(p[1])):
                    self.has[u].add(t)
                    shot.setdefault(t, set()).add(u)
                    self.taken.setdefault(t, (self.step, u))
        home = self.topo.home.name
        self.into_home = {}
        if self.network == "capacity":
            self._share_capacity(before, shot)
        elif self.sharing == "home":
            if self.up[home]:
                for u in self.topo.uav_names:
                    if self.up[u] and self.pos[u] == self.pos[home]:
                        self._into_home(home, self.has[u] - self.has[home], {u})
                        self.has[home] |= self.has[u]
        else:
            done: set[str] = set()
            for r in self.topo.radios:
                if r in done or not self.up[r]:
                    continue
                comp = self.component(r)
                union = set().union(*(self.has[n] for n in comp))
                if home in comp:
                    for t in union - self.has[home]:
                        self._into_home(home, {t}, {n for n in comp if t in before[n] or n in shot.get(t, ())})
                for n in comp:
                    self.has[n] |= union
                done |= comp
        for t in self.has[home]:
            self.received.setdefault(t, self.step)

    def _into_home(self, home: str, pictures: Iterable[str], senders: set[str]) -> None:
        for t in pictures:
            self.into_home.setdefault(t, set()).update(senders)

    def _share_capacity(self, before: Mapping[str, set[str]], shot: Mapping[str, set[str]]) -> None:
        """asp/capacity.lp's rule, step by step (the two must agree; tests hold them together)."""
        if self.capacity.quanta:
            return self._share_quanta(before, shot)
        home, cap = self.topo.home.name, self.capacity
        g = self.share_graph()
        comps: dict[str, set[str]] = {}

        def comp(n: str) -> set[str]:
            if n not in comps:
                for m in (c := nx.node_connected_component(g, n)):
                    comps[m] = c
            return comps[n]

        avail: dict[str, set[str]] = {}
        for t in self.taken:
            if t in before[home]:
                continue  # home holds it: nobody sends it any more
            holders = {n for n, h in before.items() if t in h} | set(shot.get(t, ()))
            if holders:
                avail[t] = holders
        lacks: dict[str, set[str]] = {}
        for t, holders in avail.items():
            reach = set().union(*(comp(a) for a in holders))
            if reach - holders:
                lacks[t] = reach - holders
        order = sorted(lacks, key=lambda t: (self.taken[t][0], asp_order(t)))
        chosen: dict[str, set[str]] = {}  # picture -> the senders working on it (their oldest)
        for a in sorted({a for t in lacks for a in avail[t]}):
            for t in [t for t in order if a in avail[t]][:cap.slots]:
                chosen.setdefault(t, set()).add(a)
        gain = {t: set().union(*(comp(a) for a in chosen[t])) & lacks[t] for t in chosen}
        for t, nodes in gain.items():
            if home in nodes:
                self._into_home(home, {t}, chosen[t] & comp(home))
            for n in nodes:
                got = self.progress[n].get(t, 0) + 1
                self.progress[n][t] = got
                if got >= cap.units:
                    self.has[n].add(t)

    def _share_quanta(self, before: Mapping[str, set[str]], shot: Mapping[str, set[str]]) -> None:
        """asp/airtime.lp's rule, where a picture spans steps: airtime quanta per radio,
        spent oldest picture first along each picture's route home, or over one hop where no
        holder is in home's component (the two must agree; tests hold them together)."""
        home, cap = self.topo.home.name, self.capacity
        g = self.share_graph()
        dist = nx.single_source_shortest_path_length(g, home) if home in g else {}
        prev_home, prev_links = self._prev_home_comp, self._prev_links
        self._prev_home_comp = frozenset(dist)
        self._prev_links = {frozenset(e) for e in g.edges}
        live = []
        for t in self.taken:
            if t in before[home]:
                continue  # home holds it: nobody sends it any more
            holders = {n for n, h in before.items() if t in h} | set(shot.get(t, ()))
            if holders:
                live.append((self.taken[t][0], asp_order(t), t, holders))
        live.sort(key=lambda x: x[:2])
        # Who sends what: a route home from the holder nearest home, or one hop.
        routes: dict[str, list[str]] = {}
        hops: dict[str, dict[str, list[str]]] = {}
        for *_, t, holders in live:
            near = [h for h in holders if h in dist]
            if near:
                route = [min(near, key=lambda h: (dist[h], asp_order(h)))]
                while dist[route[-1]] > 1:
                    here = route[-1]
                    route.append(min((m for m in g[here] if dist.get(m) == dist[here] - 1), key=asp_order))
                routes[t] = route
            else:
                lacking = {a: sorted(m for m in g[a] if m not in holders) for a in holders if a in g}
                hops[t] = {a: to for a, to in lacking.items() if to}
        senders = {r[0] for r in routes.values()} | {a for by in hops.values() for a in by}
        budget = {n: cap.quanta for n in g}
        for a in senders:
            kept = a in prev_home if a in dist else any(frozenset((a, m)) in prev_links for m in g[a])
            if not kept:
                budget[a] -= cap.setup_quanta
        for *_, t, _holders in live:
            if t in routes:
                route = routes[t]
                need = cap.need_relayed if dist[route[0]] > 1 else cap.need
                got = self.progress[home].get(t, 0)
                work = min([need - got] + [budget[r] for r in route])
                if work > 0:
                    for r in route:
                        budget[r] -= work
                    got = self.progress[home][t] = got + work
                    self._into_home(home, {t}, {route[0]})
                if got >= need:  # (a route of one hop needs less than the one before)
                    self.has[home].add(t)
            elif t in hops:
                given: dict[str, int] = {}
                for a in sorted(hops[t], key=asp_order):
                    want = max(cap.need - self.progress[n].get(t, 0) for n in hops[t][a])
                    work = min(want, budget[a])
                    if work <= 0:
                        continue
                    budget[a] -= work
                    for n in hops[t][a]:
                        given[n] = max(given.get(n, 0), work)
                for n, work in given.items():
                    self.progress[n][t] = min(self.progress[n].get(t, 0) + work, cap.need)
                    if self.progress[n][t] >= cap.need:
                        self.has[n].add(t)


def replay(topo: Topology, tracks: Mapping[str, Sequence[Pos]], sharing: str = "network",
           events: bool = True, network: str | None = None) -> Metrics:
    """The metrics of UAVs flying ``tracks`` (each UAV's position at steps 0, 1, ...; the last
    one holds afterwards), under the scenario's events unless ``events`` is False, in the
    network model ``network`` (default the scenario's ``planner.network``)."""
    import msgspec

    world = World(topo if events else msgspec.structs.replace(topo, events=()), sharing, network)
    for u, track in tracks.items():
        if track and tuple(track[0]) != world.pos[u]:
            raise ValueError(f"{u}'s track starts at {list(track[0])}, not at its start {list(world.pos[u])}")
    steps = max((len(t) for t in tracks.values()), default=1) - 1
    for s in range(1, steps + 1):
        world.place({u: tuple(t[min(s, len(t) - 1)]) if t else world.pos[u] for u, t in
                     {u: tracks.get(u, []) for u in topo.uav_names}.items()})
    return world.metrics()


def transfer_steps(topo: Topology, paths: Mapping[str, Sequence[Sequence[int]]], node: str, *, linger: int = 0,
                   down: Mapping[int, Iterable[str]] | None = None, network: str | None = None) -> set[int]:
    """The steps in which the plan moves a picture towards home across ``node``.

    ``paths`` maps each UAV to its planned position at steps 0, 1, ... (the last one holds
    afterwards). In every step in which home gets work on a picture in the world model
    (``network``, default the scenario's: with ``capacity`` a picture may take several steps,
    with ``instant`` only the step it arrives), every node on a shortest path (in that step's
    link graph) from the nearest sender to home is on the transfer. Approximate by design:
    failures are ignored unless given in ``down`` (step -> radios down), and only home-bound
    transfers count. ``linger`` extends each window by that many following steps (execution
    lags the plan when the network is slower than the model).
    """
    import msgspec

    paths = {u: [(int(p[0]), int(p[1])) for p in path] for u, path in paths.items() if len(path)}
    if not paths:
        return set()
    home = topo.home.name
    horizon = max(len(p) for p in paths.values())
    plain = msgspec.structs.replace(topo, events=())
    w = World(plain, "network", network, forced_down=(lambda s: down.get(s, ())) if down else None)
    steps: set[int] = set()
    for s in range(horizon):
        if s:
            w.place({u: path[min(s, len(path) - 1)] if u in paths else w.pos[u] for u, path in
                     ((u, paths.get(u, [])) for u in topo.uav_names)})
        if not w.into_home:
            continue
        g = w.graph().copy()
        g.remove_nodes_from([n for n, ok in w.up.items() if not ok])
        if home not in g:
            continue
        lengths, routes = nx.single_source_dijkstra(g, home)
        for t in sorted(w.into_home):
            have = [h for h in w.into_home[t] if h in lengths]
            if not have:
                continue
            src = min(have, key=lambda h: (lengths[h], h))
            if node in routes.get(src, ()):
                steps.update(range(s, s + linger + 1))
    return steps
