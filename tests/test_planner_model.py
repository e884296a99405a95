"""An independent, brute-force model of the planning semantics (topology-format.md), and its tests.

Written without ASP, for the planner tests: ``replay`` computes the metrics of given paths,
``optimum`` searches every joint move sequence (level by level, merging equal states) for
the lexicographic optimum (mission length, then total staleness).
"""

from __future__ import annotations

import itertools

from testbed.model import geometry
from testbed.model.topology import Topology

Pos = tuple[int, int]


def _components(topo: Topology, pos: dict[str, Pos]) -> list[set[str]]:
    """Radio nodes joined by paths of links (every radio works)."""
    r2 = topo.radio.range**2
    where = {**topo.fixed_positions, **pos}
    nodes = list(topo.radios)
    parent = {n: n for n in nodes}

    def find(n: str) -> str:
        while parent[n] != n:
            n = parent[n]
        return n

    for a, b in itertools.combinations(nodes, 2):
        if geometry.dist2(where[a], where[b]) <= r2:
            parent[find(a)] = find(b)
    groups: dict[str, set[str]] = {}
    for n in nodes:
        groups.setdefault(find(n), set()).add(n)
    return list(groups.values())


def step_state(topo: Topology, strategy: str, pos: dict[str, Pos], has: frozenset) -> frozenset:
    """Pictures held after the UAVs are at ``pos``: taken, then shared per the strategy."""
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


def replay(topo: Topology, strategy: str, paths: dict[str, list[Pos]]) -> dict:
    """Metrics of executing ``paths`` (positions at steps 0..n); checks every move."""
    nbrs = geometry.neighbours(topo.map)
    n = len(next(iter(paths.values())))
    for u, path in paths.items():
        assert tuple(path[0]) == tuple(topo.uav_starts[u]), f"{u} does not start at its start"
        for a, b in zip(path, path[1:]):
            assert tuple(a) == tuple(b) or tuple(b) in nbrs[tuple(a)], f"{u}: illegal move {a} -> {b}"
    has: frozenset = frozenset()
    taken: dict[str, int] = {}
    received: dict[str, int] = {}
    for s in range(n):
        has = step_state(topo, strategy, {u: tuple(p[s]) for u, p in paths.items()}, has)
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


def optimum(topo: Topology, strategy: str, horizon: int) -> tuple[int, int] | None:
    """(mission length, total staleness) of the best plan within ``horizon``, or None."""
    nbrs = geometry.neighbours(topo.map)
    uavs = list(topo.uav_names)
    start = tuple(tuple(topo.uav_starts[u]) for u in uavs)
    has0 = step_state(topo, strategy, dict(zip(uavs, start)), frozenset())
    stale0, done0 = _metrics_step(topo, has0)
    if done0:
        return (0, 0)
    level: dict[tuple, int] = {(start, has0): stale0}  # state -> least staleness so far
    for s in range(1, horizon + 1):
        nxt: dict[tuple, int] = {}
        best_done: int | None = None
        for (pos, has), stale in level.items():
            options = [(p, *nbrs[p]) for p in pos]
            for move in itertools.product(*options):
                h = step_state(topo, strategy, dict(zip(uavs, move)), has)
                add, done = _metrics_step(topo, h)
                total = stale + add
                if done:
                    best_done = total if best_done is None else min(best_done, total)
                key = (move, h)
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
