"""An independent, brute-force model of the planning semantics (topology-format.md), and its tests.

Written without ASP, for the planner tests: ``replay`` computes the metrics of given paths,
``optimum`` searches every joint move sequence (level by level, merging equal states) for
the lexicographic optimum (mission length, then total staleness). Both network models: the
paper's ``instant`` and ``capacity`` (docs/capacity.md: where a step carries whole pictures,
a sender works on at most ``slots`` pictures a step, oldest first, end to end over the
step's links; where a picture spans steps, radios spend airtime quanta along each picture's
route home, oldest picture first, or over one hop where no holder is in home's component;
the receiver keeps what it got, nothing is sent once home holds it), written here from that
description, not from asp/capacity.lp, asp/airtime.lp or testbed/model/world.py.
"""

from __future__ import annotations

import itertools

from testbed.model import geometry
from testbed.model.topology import Topology

Pos = tuple[int, int]


def _components(topo: Topology, pos: dict[str, Pos], strategy: str = "aware") -> list[set[str]]:
    """Radio nodes joined by paths of links (every radio works), per the strategy's links."""
    r2 = topo.radio.range**2
    where = {**topo.fixed_positions, **pos}
    nodes = list(topo.radios)
    parent = {n: n for n in nodes}

    def find(n: str) -> str:
        while parent[n] != n:
            n = parent[n]
        return n

    home = topo.home.name
    for a, b in itertools.combinations(nodes, 2):
        if strategy == "aware":
            linked = geometry.dist2(where[a], where[b]) <= r2
        elif strategy == "optimistic":
            linked = True
        else:  # unaware: a UAV at home's waypoint, with home
            linked = home in (a, b) and where[a] == where[b]
        if linked:
            parent[find(a)] = find(b)
    groups: dict[str, set[str]] = {}
    for n in nodes:
        groups.setdefault(find(n), set()).add(n)
    return list(groups.values())


def _capacity_of(topo: Topology) -> tuple[int, int]:
    from testbed.model import capacity

    cap = capacity.of(topo)
    return cap.slots, cap.units


def _links(topo: Topology, pos: dict[str, Pos], strategy: str) -> dict[str, set[str]]:
    """Each radio's neighbours in this step, per the strategy's links."""
    r2 = topo.radio.range**2
    where = {**topo.fixed_positions, **pos}
    home = topo.home.name
    out: dict[str, set[str]] = {n: set() for n in topo.radios}
    for a, b in itertools.combinations(list(topo.radios), 2):
        if strategy == "aware":
            linked = geometry.dist2(where[a], where[b]) <= r2
        elif strategy == "optimistic":
            linked = True
        else:
            linked = home in (a, b) and where[a] == where[b]
        if linked:
            out[a].add(b)
            out[b].add(a)
    return out


def _take(topo: Topology, step: int, pos: dict[str, Pos], state: tuple) -> tuple:
    """The capacity state unpacked, with this step's pictures taken: (held, progress,
    taken, held at the previous step, this step's (uav, target) shots)."""
    held, progress, taken = set(state[0]), dict(((n, t), k) for n, t, k in state[1]), dict(state[2])
    old = set(held)
    shot = {(u, t) for u, p in pos.items() for t, tp in topo.target_positions.items() if tp == p}
    held |= shot
    for _, t in shot:
        taken.setdefault(t, step)
    return held, progress, taken, old, shot


def _name_key(n: str) -> tuple:
    return ("-" in n, n)  # clingo: constants before strings


def airtime_step(topo: Topology, strategy: str, step: int, pos: dict[str, Pos], state: tuple) -> tuple:
    """The capacity model where a picture spans steps: (held, progress, taken, last step's
    links) after the UAVs are at ``pos`` at ``step``; progress: frozenset of (node, target,
    quanta)."""
    from testbed.model import capacity

    cap = capacity.of(topo)
    held, progress, taken, old, shot = _take(topo, step, pos, state)
    last = {n: set(v) for n, v in state[3]} if state[3] else {n: set() for n in topo.radios}
    home = topo.home.name
    nbrs = _links(topo, pos, strategy)

    def hops_from_home(links: dict[str, set[str]]) -> dict[str, int]:
        hops, frontier, level = {home: 0}, {home}, 0
        while frontier:
            level += 1
            frontier = {m for n in frontier for m in links[n] if m not in hops}
            hops.update(dict.fromkeys(frontier, level))
        return hops

    hops = hops_from_home(nbrs)
    was_home = set(hops_from_home(last))
    pictures = sorted((t for t in taken if (home, t) not in old), key=lambda t: (taken[t], _name_key(t)))
    routes, hop_out = {}, {}
    for t in pictures:
        holders = {n for n, x in old | shot if x == t}
        near = [h for h in holders if h in hops]
        if near:
            route = [min(near, key=lambda h: (hops[h], _name_key(h)))]
            while hops[route[-1]] > 1:
                route.append(min((m for m in nbrs[route[-1]] if hops.get(m) == hops[route[-1]] - 1), key=_name_key))
            routes[t] = route
        else:
            hop_out[t] = {a: sorted(nbrs[a] - holders) for a in holders if nbrs[a] - holders}
    budget = {n: cap.quanta for n in topo.radios}
    for a in {r[0] for r in routes.values()} | {a for by in hop_out.values() for a in by}:
        kept = a in was_home if a in hops else bool(nbrs[a] & last[a])
        if not kept:
            budget[a] -= cap.setup_quanta
    for t in pictures:
        if t in routes:
            route = routes[t]
            need = cap.need_relayed if hops[route[0]] > 1 else cap.need
            got = progress.get((home, t), 0)
            work = min([need - got] + [budget[r] for r in route])
            if work > 0:
                for r in route:
                    budget[r] -= work
                got = progress[(home, t)] = got + work
            if got >= need:
                held.add((home, t))
        elif t in hop_out:
            given: dict[str, int] = {}
            for a in sorted(hop_out[t], key=_name_key):
                work = min(max(cap.need - progress.get((n, t), 0) for n in hop_out[t][a]), budget[a])
                if work > 0:
                    budget[a] -= work
                    for n in hop_out[t][a]:
                        given[n] = max(given.get(n, 0), work)
            for n, work in given.items():
                progress[(n, t)] = min(progress.get((n, t), 0) + work, cap.need)
                if progress[(n, t)] >= cap.need:
                    held.add((n, t))
    links = frozenset((n, frozenset(v)) for n, v in nbrs.items())
    return frozenset(held), frozenset((n, t, k) for (n, t), k in progress.items()), frozenset(taken.items()), links


def capacity_step(topo: Topology, strategy: str, step: int, pos: dict[str, Pos], state: tuple) -> tuple:
    """The capacity model: (held, progress, taken) after the UAVs are at ``pos`` at ``step``.

    held: frozenset of (node, target) whole copies; progress: frozenset of (node, target,
    units); taken: frozenset of (target, step taken)."""
    from testbed.model import capacity

    if capacity.of(topo).quanta:
        return airtime_step(topo, strategy, step, pos, state)
    held, progress, taken, old, shot = _take(topo, step, pos, state)
    slots, units = _capacity_of(topo)
    home = topo.home.name
    group_of = {n: frozenset(g) for g in _components(topo, pos, strategy) for n in g}
    senders = {}  # target -> nodes with a whole copy to send
    for t in taken:
        if (home, t) not in old:
            senders[t] = {n for n, x in old | shot if x == t}
    wanting = {}
    for t, ss in senders.items():
        reach = set().union(*(group_of[n] for n in ss)) - ss
        if reach:
            wanting[t] = reach

    def key(t: str) -> tuple:
        return (taken[t], "-" in t, t)  # clingo: constants before strings

    work = {}
    for a in {a for t in wanting for a in senders[t]}:
        mine = sorted((t for t in wanting if a in senders[t]), key=key)
        for t in mine[:slots]:
            work[t] = work.get(t, set()) | (group_of[a] & wanting[t])
    for t, nodes in work.items():
        for n in nodes:
            progress[(n, t)] = progress.get((n, t), 0) + 1
            if progress[(n, t)] >= units:
                held.add((n, t))
    return frozenset(held), frozenset((n, t, k) for (n, t), k in progress.items()), frozenset(taken.items()), None


def step_state(topo: Topology, strategy: str, pos: dict[str, Pos], has: frozenset) -> frozenset:
    """Pictures held after the UAVs are at ``pos`` (instant model): taken, then shared per the strategy."""
    held = set(has)
    for u, p in pos.items():
        for t, tp in topo.target_positions.items():
            if tp == p:
                held.add((u, t))
    home = topo.home.name
    if strategy == "aware":
        for group in _components(topo, pos):
            pics = {t for n, t in held if n in group}
            held |= {(n, t) for n in group for t in pics}
    elif strategy == "optimistic":
        pics = {t for _, t in held}
        held |= {(n, t) for n in topo.radios for t in pics}
    elif strategy == "unaware":
        for u, p in pos.items():
            if p == topo.home.pos:
                held |= {(home, t) for n, t in held if n == u}
    else:
        raise ValueError(strategy)
    return frozenset(held)


def _metrics_step(topo: Topology, has: frozenset) -> tuple[int, bool]:
    """(pictures taken but not home, every picture home) for one step."""
    home = topo.home.name
    taken = {t for _, t in has}
    at_home = {t for n, t in has if n == home}
    return len(taken - at_home), at_home == set(topo.target_positions)


def _advance(topo: Topology, strategy: str, network: str, step: int, pos: dict[str, Pos], state):
    """One step of either model; the state is a frozenset of held pictures (instant) or the
    capacity model's triple. Returns (state, held)."""
    if network == "instant":
        h = step_state(topo, strategy, pos, state)
        return h, h
    nxt = capacity_step(topo, strategy, step, pos, state)
    return nxt, nxt[0]


def _empty(network: str):
    return frozenset() if network == "instant" else (frozenset(), frozenset(), frozenset(), None)


def replay(topo: Topology, strategy: str, paths: dict[str, list[Pos]], network: str = "instant") -> dict:
    """Metrics of executing ``paths`` (positions at steps 0..n); checks every move."""
    nbrs = geometry.neighbours(topo.map)
    n = len(next(iter(paths.values())))
    for u, path in paths.items():
        assert tuple(path[0]) == tuple(topo.uav_starts[u]), f"{u} does not start at its start"
        for a, b in zip(path, path[1:]):
            assert tuple(a) == tuple(b) or tuple(b) in nbrs[tuple(a)], f"{u}: illegal move {a} -> {b}"
    state = _empty(network)
    taken: dict[str, int] = {}
    received: dict[str, int] = {}
    for s in range(n):
        state, has = _advance(topo, strategy, network, s, {u: tuple(p[s]) for u, p in paths.items()}, state)
        for node, t in has:
            taken.setdefault(t, s)
            if node == topo.home.name:
                received.setdefault(t, s)
    complete = set(received) == set(topo.target_positions)
    return {
        "complete": complete,
        "taken": taken,
        "received": received,
        "mission_length": max(received.values()) if complete else None,
        "total_staleness": sum(received[t] - taken[t] for t in received) if complete else None,
    }


def optimum(topo: Topology, strategy: str, horizon: int, network: str = "instant") -> tuple[int, int] | None:
    """(mission length, total staleness) of the best plan within ``horizon``, or None."""
    nbrs = geometry.neighbours(topo.map)
    uavs = list(topo.uav_names)
    start = tuple(tuple(topo.uav_starts[u]) for u in uavs)
    state0, has0 = _advance(topo, strategy, network, 0, dict(zip(uavs, start)), _empty(network))
    stale0, done0 = _metrics_step(topo, has0)
    if done0:
        return (0, 0)
    level: dict[tuple, int] = {(start, state0): stale0}  # state -> least staleness so far
    for s in range(1, horizon + 1):
        nxt: dict[tuple, int] = {}
        best_done: int | None = None
        for (pos, has), stale in level.items():
            options = [(p, *nbrs[p]) for p in pos]
            for move in itertools.product(*options):
                state, h = _advance(topo, strategy, network, s, dict(zip(uavs, move)), has)
                add, done = _metrics_step(topo, h)
                total = stale + add
                if done:
                    best_done = total if best_done is None else min(best_done, total)
                key = (move, state)
                if key not in nxt or nxt[key] > total:
                    nxt[key] = total
        if best_done is not None:
            return (s, best_done)
        level = nxt
    return None


# --- the reference model itself ------------------------------------------------------------
def _line(rng: float):
    from testbed.model.topology import parse

    return parse({
        "name": "line", "map": {"width": 3, "height": 1}, "radio": {"range": rng},
        "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "r1", "pos": [1, 0]}],
        "uavs": [{"name": "u1"}], "targets": [{"name": "t1", "pos": [3, 0]}],
    })


def test_reference_relays_forward_within_a_step():
    topo = _line(1.0)  # base - r1 - (2,0) - t1: at (2,0) the UAV reaches home through r1 only
    seen = replay(topo, "aware", {"u1": [(0, 0), (1, 0), (2, 0), (3, 0), (2, 0)]})
    assert seen["taken"] == {"t1": 3} and seen["received"] == {"t1": 4}


def test_reference_unaware_needs_home():
    topo = _line(5.0)
    seen = replay(topo, "unaware", {"u1": [(0, 0), (1, 0), (2, 0), (3, 0), (2, 0)]})
    assert not seen["complete"]
    assert optimum(topo, "unaware", 6) == (6, 3)
    assert optimum(topo, "aware", 6) == (3, 0)
