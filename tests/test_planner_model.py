"""An independent, brute-force model of the planning semantics (topology-format.md), and its tests.

Written without ASP, for the planner tests: ``replay`` computes the metrics of given paths,
``optimum`` searches every joint move sequence (level by level, merging equal states) for
the lexicographic optimum (mission length, then total staleness). Both network models: the
paper's ``instant`` and ``capacity`` (docs/capacity.md: a sender works on at most ``slots``
pictures a step, oldest first, a picture needs ``units`` steps of work, end to end over the
step's links, the receiver keeps what it got, nothing is sent once home holds it), written
here from that description, not from asp/capacity.lp or testbed/model/world.py.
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


def capacity_step(topo: Topology, strategy: str, step: int, pos: dict[str, Pos], state: tuple) -> tuple:
    """The capacity model: (held, progress, taken) after the UAVs are at ``pos`` at ``step``.

    held: frozenset of (node, target) whole copies; progress: frozenset of (node, target,
    units); taken: frozenset of (target, step taken)."""
    held, progress, taken = set(state[0]), dict(((n, t), k) for n, t, k in state[1]), dict(state[2])
    slots, units = _capacity_of(topo)
    home = topo.home.name
    old = set(held)
    shot = {(u, t) for u, p in pos.items() for t, tp in topo.target_positions.items() if tp == p}
    held |= shot
    for _, t in shot:
        taken.setdefault(t, step)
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
    return frozenset(held), frozenset((n, t, k) for (n, t), k in progress.items()), frozenset(taken.items())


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
    return frozenset() if network == "instant" else (frozenset(), frozenset(), frozenset())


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
