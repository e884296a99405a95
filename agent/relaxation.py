"""Lower bounds from relaxations of mission planning, each shown to be a relaxation here.

*Visiting.* A picture is taken only by a UAV standing on its target, no later than the step
it reaches home, and a UAV moves at most one waypoint per step. So if T_u are the targets
UAV u photographs, the mission lasts at least max_u walk(u, T_u), the shortest walk from u's
start through T_u -- ending at home under ``unaware``, where a picture reaches home only on
its UAV. The least such value over every way of covering the targets is a lower bound on
the mission length; it is computed exactly (Held-Karp per start, then an exact
inclusion-exclusion count of covers for each candidate length). Beyond
:data:`MAX_EXACT_TARGETS` targets only that many are kept: fewer targets relax further.

*Carrying (unaware).* Without radio, a picture reaches home only when a UAV holding it lands
there, so its staleness is at least its target's lattice distance to home, at any length.
*Optimistic*: staleness is 0. For ``aware`` no staleness bound is claimed from here.
"""

from __future__ import annotations

import math

import numpy as np

from agent import facts
from agent.bound import LowerBound
from agent.errors import NoPlanError
from testbed.model.topology import Pos, Topology

MAX_EXACT_TARGETS = 16  # 2**16 subsets x 16 ends: a few MB and well under a second
_INF = np.int32(1 << 28)


def lower_bound(topo: Topology, strategy: str = "aware") -> LowerBound:
    """The visiting (and carrying) relaxation's bound for ``topo`` under ``strategy``."""
    length = visiting_bound(topo, strategy)
    if strategy == "unaware":
        back = facts.lattice_distances(topo, topo.home.pos)
        return LowerBound(length, sum(back[tuple(p)] for p in topo.target_positions.values()))
    if strategy == "optimistic":
        return LowerBound(length, 0)
    return LowerBound(length)


def visiting_bound(topo: Topology, strategy: str = "aware") -> int:
    """The least makespan of walks that visit every target (see the module docstring)."""
    targets = _kept_targets(topo)
    m = len(targets)
    dist = [facts.lattice_distances(topo, p) for p in targets]
    d = np.array([[dist[i].get(q, _INF) for q in targets] for i in range(m)], dtype=np.int32)
    back = np.array([dist[i].get(tuple(topo.home.pos), _INF) for i in range(m)], dtype=np.int32)
    starts = sorted({tuple(p) for p in topo.uav_starts.values()})
    count = {s: sum(1 for p in topo.uav_starts.values() if tuple(p) == s) for s in starts}
    walks = {}
    for s in starts:
        first = np.array([dist[i].get(s, _INF) for i in range(m)], dtype=np.int32)  # moves are reversible
        walks[s] = _walks(first, d, back if strategy == "unaware" else None)
    for i, t in enumerate(targets):
        if all(walks[s][1 << i] >= _INF for s in starts):
            raise NoPlanError(f"{topo.name}: no UAV can reach the target at {list(t)}")
    lo = 0
    hi = int(min(w[-1] for w in walks.values()))  # one UAV visits everything: a cover
    while lo < hi:  # the least makespan with a cover (feasibility grows with the makespan)
        mid = (lo + hi) // 2
        if _covers(walks, count, mid, m):
            hi = mid
        else:
            lo = mid + 1
    return lo


def _kept_targets(topo: Topology) -> list[Pos]:
    """Target positions, at most MAX_EXACT_TARGETS of them (the farthest from the starts)."""
    points = sorted({tuple(p) for p in topo.target_positions.values()})
    if len(points) <= MAX_EXACT_TARGETS:
        return points
    near = {s: facts.lattice_distances(topo, s) for s in {tuple(p) for p in topo.uav_starts.values()}}
    far = sorted(points, key=lambda q: (-min(d.get(q, math.inf) for d in near.values()), q))
    return sorted(far[:MAX_EXACT_TARGETS])


def _walks(first: np.ndarray, d: np.ndarray, back: np.ndarray | None) -> np.ndarray:
    """walk[S]: the shortest walk from the start through the target set S (bitmask),
    ending anywhere or, with ``back``, at home. Held-Karp, one popcount layer at a time."""
    m = len(first)
    size = 1 << m
    f = np.full((size, m), _INF, dtype=np.int32)
    for j in range(m):
        f[1 << j, j] = first[j]
    masks = np.arange(size)
    popcount = np.zeros(size, dtype=np.int8)
    for j in range(m):
        popcount += ((masks >> j) & 1).astype(np.int8)
    for k in range(2, m + 1):
        layer = masks[popcount == k]
        for j in range(m):
            sel = layer[(layer >> j) & 1 == 1]
            prev = f[sel ^ (1 << j)]  # walks through S \ {j}, by their end i
            f[sel, j] = np.minimum((prev + d[:, j][None, :]).min(axis=1), _INF)
    ends = f if back is None else np.minimum(f + back[None, :], _INF)
    walk = ends.min(axis=1)
    walk[0] = 0
    return walk


def _covers(walks: dict[Pos, np.ndarray], count: dict[Pos, int], makespan: int, m: int) -> bool:
    """Can the UAVs (``count`` per start) cover every target with walks of <= makespan?

    The number of tuples (T_u) with each walk(T_u) <= makespan and union all targets is
    sum over X of (-1)^(m - |X|) prod_u a_u(X), a_u(X) = #{S subset of X: feasible for u}
    (inclusion-exclusion); counted exactly with Python integers.
    """
    size = 1 << m
    product = None
    for s, walk in walks.items():
        a = (walk <= makespan).astype(np.int64)
        for j in range(m):  # zeta transform: a[X] = number of feasible subsets of X
            a = a.reshape(-1, 2, 1 << j)
            a[:, 1, :] += a[:, 0, :]
            a = a.reshape(size)
        term = a.astype(object) ** count[s]
        product = term if product is None else product * term
    masks = np.arange(size)
    parity = np.zeros(size, dtype=np.int64)
    for j in range(m):
        parity ^= (masks >> j) & 1
    sign = np.where((m - parity) % 2 == 0, 1, -1)  # (-1)^(m - |X|), parity of |X| suffices
    return int((product * sign.astype(object)).sum()) > 0

