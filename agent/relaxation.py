"""Lower bounds from relaxations of mission planning, each shown to be a relaxation here.

*Visiting.* A picture is taken only by a UAV standing on its target, no later than the step
it reaches home, and a UAV moves at most one waypoint per step. So if T_u are the targets
UAV u photographs, the mission lasts at least max_u walk(u, T_u), the shortest walk from u's
start through T_u -- ending at home under ``unaware``, where a picture reaches home only on
its UAV. The least such value over every way of covering the targets is a lower bound on
the mission length; it is computed exactly (Held-Karp per start, then an exact
inclusion-exclusion count of covers for each candidate length). Beyond
:data:`MAX_EXACT_TARGETS` targets only that many are kept: fewer targets relax further.

*Delivering (aware).* A picture also has to reach home, and how fast it can is bounded
by a relaxation of the radio network (:func:`delivery_delays`): d_T steps at least pass
between the step T's picture is taken and the step home holds it, so in a plan of length L
it is taken by step L - d_T. The UAV that takes it first is then at T by that deadline,
and the visiting relaxation with these deadlines (Held-Karp over visits in time: a walk
arrives at each of its targets no later than its deadline) is again a relaxation; the
least L whose deadlines admit a cover is the bound. Without deadlines it is the visiting
bound, and it is also at least max_T (nearest start to T + d_T).

*Carrying (unaware).* Without radio, a picture reaches home only when a UAV holding it lands
there, so its staleness is at least its target's lattice distance to home, at any length.
*Optimistic*: staleness is 0. *Aware*: a picture is stale for d_T steps at least, so the
total staleness is at least the sum of the d_T, at any length.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from agent import facts
from agent.bound import LowerBound
from agent.errors import NoPlanError
from testbed.model import geometry
from testbed.model.topology import Pos, Topology

MAX_EXACT_TARGETS = 16  # 2**16 subsets x 16 ends: a few MB and well under a second
_INF = np.int32(1 << 28)


def lower_bound(topo: Topology, strategy: str = "aware", delays: dict[Pos, int] | None = None) -> LowerBound:
    """The visiting (and delivering, carrying) relaxation's bound for ``topo`` under ``strategy``
    (``delays``: :func:`delivery_delays`, if already computed)."""
    if strategy == "aware" and delays is None:
        delays = delivery_delays(topo)
    length = visiting_bound(topo, strategy, delays if strategy == "aware" else None)
    if strategy == "unaware":
        back = facts.lattice_distances(topo, topo.home.pos)
        return LowerBound(length, sum(back[tuple(p)] for p in topo.target_positions.values()))
    if strategy == "optimistic":
        return LowerBound(length, 0)
    # Each picture is stale from its taking to its arrival, d_T steps at least, at any length.
    stale = sum(delays[tuple(p)] for p in topo.target_positions.values()) if delays else 0  # type: ignore[index]
    return LowerBound(length, stale or None)


def visiting_bound(topo: Topology, strategy: str = "aware", delays: dict[Pos, int] | None = None) -> int:
    """The least makespan of walks that visit every target (see the module docstring); with
    ``delays`` (d_T per target position, :func:`delivery_delays`), the least L at which walks
    can visit every target T by L - d_T."""
    targets = _kept_targets(topo, delays)
    m = len(targets)
    dist = [facts.lattice_distances(topo, p) for p in targets]
    d = np.array([[dist[i].get(q, _INF) for q in targets] for i in range(m)], dtype=np.int32)
    back = np.array([dist[i].get(tuple(topo.home.pos), _INF) for i in range(m)], dtype=np.int32)
    starts = sorted({tuple(p) for p in topo.uav_starts.values()})
    count = {s: sum(1 for p in topo.uav_starts.values() if tuple(p) == s) for s in starts}
    first = {s: np.array([dist[i].get(s, _INF) for i in range(m)], dtype=np.int32) for s in starts}  # reversible
    walks = {s: _walks(first[s], d, back if strategy == "unaware" else None) for s in starts}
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
    if not delays or not any(delays.values()):
        return lo
    delay = np.array([delays[t] for t in targets], dtype=np.int64)
    # At L = lo + max d every deadline is >= lo, so the covering walks of makespan lo meet
    # them: the least feasible L lies in [lo, lo + max d]; feasibility grows with L.
    hi = lo + int(delay.max())
    while lo < hi:
        mid = (lo + hi) // 2
        deadline = np.minimum(mid - delay, _INF)
        timed = {s: _walks(first[s], d, None, deadline) for s in starts}
        if _covers(timed, count, int(_INF) - 1, m):
            hi = mid
        else:
            lo = mid + 1
    return lo


def deadline_rounds(delays: dict[Pos, int] | None) -> int:
    """How many deadline Held-Karp passes :func:`visiting_bound` makes (a binary search)."""
    top = max(delays.values(), default=0) if delays else 0
    return top.bit_length()


def delivery_delays(topo: Topology) -> dict[Pos, int]:
    """d_T for each target position T: at least this many steps pass between the step T's
    picture is taken and the step home holds it, under the aware strategy (either network
    model); raises NoPlanError if no picture from T can ever reach home.

    Why this is a relaxation. Say a waypoint is *held* at step s when a UAV holding the
    picture may be there at s, and a component of fixed radios (home and relays joined by
    fixed links) is held when one of its radios holds it. Within a step a picture spreads
    from its holders along paths of that step's links (the capacity model moves it along
    the same paths, only slower or not at all), and a simple path passes through at most U
    UAVs (U = team size, its first holder included), each on a waypoint; a link joins two
    UAVs within range, a UAV and a fixed radio within range, or two fixed radios within
    range. Allowing a UAV on *any* waypoint on such a path (whichever UAV, wherever it could
    really be, working or not) only adds paths. Between steps a holding UAV moves to a
    neighbouring waypoint or stays, and fixed radios keep what they hold. So by induction
    over the steps, the held sets computed below from {T} at the step of taking contain
    every real holder's place at every later step, and home holds the picture no earlier
    than the first step its component is held: d_T steps after the taking.
    """
    wps = list(geometry.waypoints(topo.map))
    index = {p: i for i, p in enumerate(wps)}
    nbrs = geometry.neighbours(topo.map)
    r2 = facts.range2(topo)
    near = [[index[q] for q in wps if q != p and geometry.dist2(p, q) <= r2] for p in wps]
    step = [[index[q] for q in nbrs.get(p, ())] for p in wps]
    comp = _fixed_components(topo, r2)
    comps = sorted(set(comp.values()))
    covering = [sorted({comp[r] for r, f in topo.fixed_positions.items() if geometry.dist2(p, tuple(f)) <= r2})
                for p in wps]
    covered: dict[int, list[int]] = {c: [] for c in comps}
    for i, cs in enumerate(covering):
        for c in cs:
            covered[c].append(i)
    home = comp[topo.home.name]
    team = len(topo.uav_names)
    out: dict[Pos, int] = {}
    for t in sorted({tuple(p) for p in topo.target_positions.values()}):
        held_w, held_c = {index[t]}, set()  # type: ignore[index]
        delay = 0
        while True:
            held_w, held_c = _flood(held_w, held_c, near, covering, covered, team)
            if home in held_c:
                break
            grown = held_w | {j for i in held_w for j in step[i]}
            if grown == held_w and delay > 0:  # nothing new can be held: home never is
                raise NoPlanError(f"{topo.name}: no picture from the target at {list(t)} can reach home")
            held_w, delay = grown, delay + 1
        out[t] = delay  # type: ignore[index]
    return out


def _fixed_components(topo: Topology, r2: int) -> dict[str, int]:
    """Each fixed radio's connected component under fixed links (union-find, by index)."""
    names = list(topo.fixed_positions)
    pos = [tuple(topo.fixed_positions[n]) for n in names]
    parent = list(range(len(names)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(names)):
        for j in range(i):
            if geometry.dist2(pos[i], pos[j]) <= r2:
                parent[root(i)] = root(j)
    return {n: root(i) for i, n in enumerate(names)}


def _flood(
    held_w: set[int], held_c: set[int], near: list[list[int]], covering: list[list[int]],
    covered: dict[int, list[int]], team: int,
) -> tuple[set[int], set[int]]:
    """Everything reachable within one step from the holders by a path through at most
    ``team`` UAVs (0-1 BFS on the number of UAVs on the path; fixed components cost 0)."""
    cost_w = dict.fromkeys(held_w, 1)
    cost_c = dict.fromkeys(held_c, 0)
    queue: deque[tuple[bool, int, int]] = deque((True, i, 1) for i in held_w)
    queue.extendleft((False, c, 0) for c in held_c)
    while queue:
        is_w, node, cost = queue.popleft()
        if (cost_w if is_w else cost_c).get(node) != cost:
            continue  # a cheaper way here was found after this entry
        if is_w:
            for c in covering[node]:
                if cost_c.get(c, team + 1) > cost:
                    cost_c[c] = cost
                    queue.appendleft((False, c, cost))
            nxt = near[node]
        else:
            nxt = covered[node]
        if cost + 1 <= team:
            for j in nxt:
                if cost_w.get(j, team + 1) > cost + 1:
                    cost_w[j] = cost + 1
                    queue.append((True, j, cost + 1))
    return set(cost_w), set(cost_c)


def _kept_targets(topo: Topology, delays: dict[Pos, int] | None = None) -> list[Pos]:
    """Target positions, at most MAX_EXACT_TARGETS of them (the farthest from the starts,
    counting their delivery delays)."""
    points = sorted({tuple(p) for p in topo.target_positions.values()})
    if len(points) <= MAX_EXACT_TARGETS:
        return points
    near = {s: facts.lattice_distances(topo, s) for s in {tuple(p) for p in topo.uav_starts.values()}}
    extra = delays or {}
    far = sorted(points, key=lambda q: (-min(d.get(q, math.inf) for d in near.values()) - extra.get(q, 0), q))
    return sorted(far[:MAX_EXACT_TARGETS])


def _walks(first: np.ndarray, d: np.ndarray, back: np.ndarray | None,
           deadline: np.ndarray | None = None) -> np.ndarray:
    """walk[S]: the shortest walk from the start through the target set S (bitmask),
    ending anywhere or, with ``back``, at home; with ``deadline``, arriving at each target of
    S by its deadline (_INF where no such walk). Held-Karp, one popcount layer at a time:
    f[S, j] is the earliest arrival at j having visited S; arriving earlier never hurts (a
    UAV may wait), so keeping only the earliest feasible arrival per (S, j) is exact."""
    m = len(first)
    size = 1 << m
    late = np.full(m, _INF, dtype=np.int64) if deadline is None else deadline
    f = np.full((size, m), _INF, dtype=np.int32)
    for j in range(m):
        f[1 << j, j] = first[j] if first[j] <= late[j] else _INF
    masks = np.arange(size)
    popcount = np.zeros(size, dtype=np.int8)
    for j in range(m):
        popcount += ((masks >> j) & 1).astype(np.int8)
    for k in range(2, m + 1):
        layer = masks[popcount == k]
        for j in range(m):
            sel = layer[(layer >> j) & 1 == 1]
            prev = f[sel ^ (1 << j)]  # walks through S \ {j}, by their end i
            arrive = np.minimum((prev + d[:, j][None, :]).min(axis=1), _INF)
            f[sel, j] = np.where(arrive <= late[j], arrive, _INF)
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

