"""A first plan for large instances, in Python: which UAV photographs which target, in which
order, and where it goes to deliver (decomposition into assignment and routing).

A route is a sequence of stops, each a target or ``DELIVER`` (fly to the nearest waypoint
in contact with home through fixed radios; under ``unaware``, home itself). After its last
target a UAV always delivers. Routes are scored from lattice distances alone, counting only
what a UAV delivers itself: links between UAVs can only bring pictures home sooner, so the
replayed plan (agent.validate) is never worse than its score. Local search (relocate a
target, add or drop a delivery stop, reverse a stretch) improves the assignment; it is
deterministic and bounded by a number of evaluations, never by the clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from agent import facts
from agent.validate import Replayer
from testbed.model import geometry
from testbed.model.topology import Pos, Topology

DELIVER = "@deliver"
Routes = dict[str, list[str]]
Cost = tuple[int, int, int]  # (latest delivery, total staleness, sum of deliveries): lower is better


@dataclass(frozen=True)
class _Leg:
    time: int  # step at which the stop is reached
    at: Pos


class Router:
    """Distances and delivery points of a topology, and the paths and scores of routes."""

    def __init__(self, topo: Topology, strategy: str = "aware", replayer: Replayer | None = None) -> None:
        self.topo, self.strategy = topo, strategy
        self.replayer = replayer or Replayer(topo, strategy)
        self.targets = dict(topo.target_positions)
        self.starts = {u: tuple(p) for u, p in topo.uav_starts.items()}
        points = sorted({*map(tuple, self.targets.values()), *self.starts.values()})
        self._dist = {p: facts.lattice_distances(topo, p) for p in points}
        if strategy == "unaware":
            zone = {tuple(topo.home.pos)}
        else:
            zone = {p for p in geometry.waypoints(topo.map) if self.replayer.in_home_zone(p)}
        self.zone = zone
        self._drop: dict[Pos, tuple[int, Pos] | None] = {}
        self._paths: dict[tuple[Pos, Pos], list[Pos]] = {}

    # --- distances ---------------------------------------------------------------------
    def dist(self, a: Pos, b: Pos) -> int:
        d = self._dist.get(a)
        if d is None:
            d = self._dist[a] = facts.lattice_distances(self.topo, a)
        return d.get(b, 1 << 20)

    def drop_point(self, p: Pos) -> tuple[int, Pos] | None:
        """(moves, waypoint): the nearest place to deliver from ``p``; None if none is reachable."""
        if p not in self._drop:
            d = self._dist.get(p) or facts.lattice_distances(self.topo, p)
            best = min(((d[q], q) for q in self.zone if q in d), default=None)
            self._drop[p] = best
        return self._drop[p]

    def needs_delivery(self) -> bool:
        return self.strategy != "optimistic"

    # --- scoring -----------------------------------------------------------------------
    def score(self, uav: str, route: list[str]) -> tuple[int, int]:
        """(step its last own picture is delivered, their total staleness) for one route."""
        pos, t = self.starts[uav], 0
        carried: list[int] = []  # taken steps of pictures on board
        finish = stale = 0
        in_zone = pos in self.zone
        for stop in [*route, DELIVER]:
            if stop == DELIVER:
                if not carried or not self.needs_delivery():
                    continue
                if not in_zone:
                    drop = self.drop_point(pos)
                    if drop is None:
                        return (1 << 20, 1 << 20)
                    t += drop[0]
                    pos = drop[1]
                    in_zone = True
            else:
                q = self.targets[stop]
                t += self.dist(pos, q)
                pos = q
                in_zone = q in self.zone
                carried.append(t)
                if not self.needs_delivery():
                    finish = max(finish, t)
                    carried.clear()
                    continue
            if in_zone and carried:
                stale += sum(t - c for c in carried)
                finish = max(finish, t)
                carried.clear()
        return finish, stale

    def cost(self, routes: Routes) -> Cost:
        scores = [self.score(u, r) for u, r in sorted(routes.items())]
        return max(s[0] for s in scores), sum(s[1] for s in scores), sum(s[0] for s in scores)

    # --- paths -------------------------------------------------------------------------
    def _segment(self, a: Pos, b: Pos) -> list[Pos]:
        key = (a, b)
        if key not in self._paths:
            self._paths[key] = geometry.shortest_path(self.topo.map, a, b)
        return self._paths[key]

    def path(self, uav: str, route: list[str]) -> list[Pos]:
        """The lattice path that flies ``route`` (positions at steps 0, 1, ...)."""
        pos = self.starts[uav]
        path = [pos]
        carried = False  # pictures on board not yet delivered
        for stop in [*route, DELIVER]:
            if stop != DELIVER:
                goal = self.targets[stop]
            elif carried and self.needs_delivery() and pos not in self.zone and self.drop_point(pos):
                goal = self.drop_point(pos)[1]  # type: ignore[index]
            else:
                continue
            path += self._segment(pos, goal)[1:]
            pos = goal
            carried = stop != DELIVER and pos not in self.zone
        return path

    def paths(self, routes: Routes) -> dict[str, list[Pos]]:
        return {u: self.path(u, routes.get(u, [])) for u in self.starts}


def plan_routes(router: Router, evaluations: int) -> tuple[Routes, int]:
    """Routes for every UAV and the evaluations spent: cheapest insertion, then local search
    within ``evaluations`` scorings of the whole team (deterministic: fixed orders, no clock)."""
    uavs = sorted(router.starts)
    routes: Routes = {u: [] for u in uavs}
    home = tuple(router.topo.home.pos)
    order = sorted(router.targets, key=lambda t: (-router.dist(home, router.targets[t]), t))
    budget = [evaluations]
    for t in order:
        _insert_best(router, routes, t, budget, force=True)
    improved = True
    while improved and budget[0] > 0:
        improved = False
        for t in order:
            if budget[0] <= 0:
                break
            improved |= _relocate(router, routes, t, budget)
        for u in uavs:
            if budget[0] <= 0:
                break
            improved |= _delivery_stops(router, routes, u, budget)
            improved |= _two_opt(router, routes, u, budget)
    return routes, evaluations - budget[0]


def _insert_best(router: Router, routes: Routes, t: str, budget: list[int], force: bool = False) -> Cost | None:
    """Insert target ``t`` where the whole cost is least; returns that cost."""
    best: tuple[Cost, str, int] | None = None
    for u in sorted(routes):
        r = routes[u]
        for i in range(len(r) + 1):
            if budget[0] <= 0 and best is not None and not force:
                break
            routes[u] = r[:i] + [t] + r[i:]
            budget[0] -= 1
            c = router.cost(routes)
            if best is None or c < best[0]:
                best = (c, u, i)
        routes[u] = r
    assert best is not None
    c, u, i = best
    routes[u] = routes[u][:i] + [t] + routes[u][i:]
    return c


def _relocate(router: Router, routes: Routes, t: str, budget: list[int]) -> bool:
    before = router.cost(routes)
    owner = next(u for u, r in routes.items() if t in r)
    saved = {u: list(r) for u, r in routes.items()}
    routes[owner] = [s for s in routes[owner] if s != t]
    after = _insert_best(router, routes, t, budget, force=True)
    if after is not None and after < before:
        return True
    routes.clear()
    routes.update(saved)
    return False


def _delivery_stops(router: Router, routes: Routes, u: str, budget: list[int]) -> bool:
    """Add a delivery stop between two targets, or drop one, where that lowers the cost."""
    if not router.needs_delivery():
        return False
    best = router.cost(routes)
    r = routes[u]
    done = False
    for i in range(1, len(r)):
        if budget[0] <= 0 or i >= len(r):  # r shrinks when a stop is dropped
            break
        trial = r[:i] + r[i + 1:] if r[i] == DELIVER else r[:i] + [DELIVER] + r[i:]
        if r[i - 1] == DELIVER and r[i] != DELIVER:
            continue
        routes[u] = trial
        budget[0] -= 1
        c = router.cost(routes)
        if c < best:
            best, r, done = c, trial, True
        routes[u] = r
    return done


def _two_opt(router: Router, routes: Routes, u: str, budget: list[int]) -> bool:
    best = router.cost(routes)
    r = routes[u]
    done = False
    for i in range(len(r) - 1):
        for j in range(i + 2, len(r) + 1):
            if budget[0] <= 0:
                return done
            trial = r[:i] + r[i:j][::-1] + r[j:]
            routes[u] = trial
            budget[0] -= 1
            c = router.cost(routes)
            if c < best:
                best, r, done = c, trial, True
            routes[u] = r
    return done


def equal_length(paths: Mapping[str, list[Pos]], length: int) -> dict[str, list[Pos]]:
    """Every path cut or padded (the UAV stays) to ``length + 1`` positions."""
    return {u: (list(p) + [p[-1]] * (length + 1 - len(p)))[: length + 1] for u, p in paths.items()}
