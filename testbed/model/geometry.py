"""The waypoint lattice and distances: pure functions shared by the emulator and the reasoner.

A waypoint is a lattice point ``(i*spacing, j*spacing)`` inside the map. Radios are within
range when their squared distance is at most ``range**2`` (squared, so comparisons are exact
on integer coordinates).
"""

from __future__ import annotations

from functools import cache

from testbed.model.topology import MapSpec, Pos


def dist2(a: Pos, b: Pos) -> int:
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2


def within_range(a: Pos, b: Pos, rng: float) -> bool:
    return dist2(a, b) <= rng * rng


@cache
def waypoints(m: MapSpec) -> tuple[Pos, ...]:
    """Every non-blocked waypoint, sorted (x, then y)."""
    blocked = {tuple(p) for p in m.blocked}
    return tuple(
        (x, y)
        for x in range(0, m.width + 1, m.spacing)
        for y in range(0, m.height + 1, m.spacing)
        if (x, y) not in blocked
    )


@cache
def neighbours(m: MapSpec) -> dict[Pos, tuple[Pos, ...]]:
    """The waypoints a UAV can move to in one step from each waypoint (4 or 8 neighbours)."""
    free = set(waypoints(m))
    s = m.spacing
    offsets = [(s, 0), (-s, 0), (0, s), (0, -s)]
    if m.moves == 8:
        offsets += [(s, s), (s, -s), (-s, s), (-s, -s)]
    return {
        p: tuple(sorted((p[0] + dx, p[1] + dy) for dx, dy in offsets if (p[0] + dx, p[1] + dy) in free))
        for p in waypoints(m)
    }


def shortest_path(m: MapSpec, start: Pos, goal: Pos) -> list[Pos]:
    """A shortest lattice path from start to goal (both included); [] if unreachable.

    Ties are broken deterministically (neighbours are sorted), so diverted UAVs fly the same
    route in every run.
    """
    from collections import deque

    start, goal = tuple(start), tuple(goal)  # type: ignore[assignment]
    nbrs = neighbours(m)
    if start not in nbrs or goal not in nbrs:
        return []
    parent: dict[Pos, Pos | None] = {start: None}
    queue = deque([start])
    while queue:
        p = queue.popleft()
        if p == goal:
            path = [p]
            while (q := parent[path[-1]]) is not None:
                path.append(q)
            return path[::-1]
        for q in nbrs[p]:
            if q not in parent:
                parent[q] = p
                queue.append(q)
    return []

